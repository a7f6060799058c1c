"""The paper's `VisuoTactileNet` in PyTorch, for the benchmark's comparison.

Only `vtl.bench` imports this module (its ``torch`` worker), and this is the
only module of vtl that imports PyTorch, an optional dependency (the ``bench``
extra: ``pip install -e '.[bench]'``).
"""

from __future__ import annotations

import math
import time

import torch
from torch import nn

from vtl import models


def torch_model(net: models.VisuoTactileNet) -> nn.Module:
  """`net` in PyTorch, with NCHW / NCDHW layouts: the same layers, sizes and
  batch-norm settings (and so the same parameter count).

  The module maps images (B, 1, S, S) to tactile grids
  (B, 3, rows, cols, 90).
  """
  if (net.encoder_pooling != "flatten" or net.tactile_target != "sequence"
      or net.image_channels != 1 or net.encoder_highlights):
    raise ValueError("the PyTorch reference is the paper's network: "
                     "encoder_pooling='flatten', tactile_target='sequence', "
                     "image_channels=1, encoder_highlights=False; got "
                     f"{net.encoder_pooling!r}, {net.tactile_target!r}, "
                     f"{net.image_channels}, {net.encoder_highlights}")

  def norm(cls, c):
    return cls(c, eps=models.BATCH_NORM_EPSILON,
               momentum=1 - models.BATCH_NORM_MOMENTUM)

  act = {"relu": nn.ReLU, "tanh": nn.Tanh, "sigmoid": nn.Sigmoid,
         "linear": nn.Identity}
  encoder, channels = [], 1
  for spec, out in zip(models.IMAGE_ENCODER, net.encoder_channels):
    encoder += [nn.Conv2d(channels, out, spec.kernel, spec.stride, spec.padding),
                norm(nn.BatchNorm2d, out), act[spec.activation]()]
    channels = out
  features = channels * math.prod(models.image_encoder_output_shape(
      net.image_size))
  decoder, channels = [], 1
  outs = (*net.decoder_channels, models.NUM_AXES)
  for i, (spec, out) in enumerate(zip(models.TACTILE_DECODER, outs)):
    decoder.append(nn.ConvTranspose3d(channels, out, spec.kernel, spec.stride,
                                      spec.padding))
    if i < len(outs) - 1:
      decoder.append(norm(nn.BatchNorm3d, out))
    decoder.append(act[spec.activation]())
    channels = out
  seed = net.num_taxels * models.DECODER_SEED_STEPS

  class Net(nn.Module):

    def __init__(self):
      super().__init__()
      self.encoder = nn.Sequential(*encoder)
      self.latent = nn.Sequential(nn.Linear(features, net.latent_dim),
                                  norm(nn.BatchNorm1d, net.latent_dim),
                                  act[net.latent_activation]())
      self.expand = nn.Sequential(nn.Linear(net.latent_dim, seed),
                                  norm(nn.BatchNorm1d, seed), nn.ReLU())
      self.decoder = nn.Sequential(*decoder)

    def forward(self, x):
      z = self.latent(self.encoder(x).flatten(1))
      grid = self.expand(z).view(-1, 1, *net.taxel_layout,
                                 models.DECODER_SEED_STEPS)
      return self.decoder(grid)

  return Net()


def time_training(net: models.VisuoTactileNet, members: int, steps: int,
                  repeats: int, batch_size: int, learning_rate: float,
                  warmup: int = 1) -> list[float]:
  """Seconds of each of `repeats` timed epochs (after `warmup` untimed ones)
  in which `members` PyTorch copies of `net` each train `steps` Adam steps
  on random batches of `batch_size`, one model after another.

  Raises:
    RuntimeError: if the last loss is not finite.
  """
  torch.manual_seed(0)
  generator = torch.Generator().manual_seed(0)
  images = torch.rand(steps, batch_size, 1, net.image_size, net.image_size,
                      generator=generator) * 2 - 1
  targets = torch.randn(steps, batch_size, models.NUM_AXES, *net.taxel_layout,
                        net.sequence_length, generator=generator)
  nets = [torch_model(net) for _ in range(members)]
  optimizers = [torch.optim.Adam(n.parameters(), learning_rate) for n in nets]

  def epoch():
    for model, optimizer in zip(nets, optimizers):
      for x, y in zip(images, targets):
        optimizer.zero_grad(set_to_none=True)
        loss = torch.mean((model(x) - y)**2)
        loss.backward()
        optimizer.step()
    return float(loss)

  times = []
  for i in range(warmup + repeats):
    tick = time.perf_counter()
    loss = epoch()
    if i >= warmup:
      times.append(time.perf_counter() - tick)
  if not math.isfinite(loss):
    raise RuntimeError("torch: non-finite loss in the benchmark")
  return times


def threads() -> int:
  """The threads PyTorch's CPU operations use."""
  return torch.get_num_threads()

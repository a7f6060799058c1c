"""The paper's networks as Flax modules: `VisuoTactileNet` and `ClassificationNet`.

`VisuoTactileNet` (Table I) maps an edge image to a tactile sequence through a
small latent z:

    image (B, S, S, C) in [-1, 1] (C = 1 in the paper)
      -> 2D conv encoder, 4 layers            -> (B, 9, 9, 32) for S = 200
      -> dense `latent_dim` (the latent z)    -> (B, 4)
      -> dense rows * cols * 10, reshaped     -> (B, rows, cols, 10, 1)
      -> 3D transposed-conv decoder, 4 layers -> (B, rows, cols, 90, 3)
      -> tactile (B, 90, rows * cols, 3) in (-1, 1): time, taxel, x/y/z axis.

`ClassificationNet` (Table II) is the paper's comparison: image and tactile
encoders, 10 features each, concatenated, a 4-unit tanh latent, logits over the
known materials. `RegressionNet` is the supervised ceiling: Table I's image
encoder (the same layers) with a linear head onto material properties.

The encoder's last feature map is flattened into the latent layer as in the
paper (``encoder_pooling="flatten"``) or averaged over its positions
(``"mean"``, `pool_features`), which makes the latent layer's input a
translation-invariant set of texture energies. With ``encoder_highlights``
a fixed path beside the convolutions adds each input channel's highlight
statistics (`HighlightFeatures`: the bright specks a glossy surface throws
back, which the learnt path does not compute) to that input.

Batch norm follows every layer but each network's last; its statistics live in
the ``batch_stats`` collection. Both networks are plain linen modules: call
``init`` / ``apply`` and keep ``params`` and ``batch_stats`` as pytrees, so an
ensemble is ``jax.vmap`` over them. Paper values are the defaults, and
`vtl.defaults.model_config` holds the same values as a config section, which
`model_from_config` builds a network from.

``python -m vtl.models`` prints the per-layer table and the parameter count
(133,615 for the paper's VisuoTactileNet).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable, Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import ml_collections

from vtl import defaults
from vtl import layers
from vtl import preprocess

Shape = tuple[int, ...]

NUM_AXES = 3  # x and y shear, z pressure
DECODER_SEED_STEPS = 10  # time steps of the reshaped dense output; 4 layers grow it to 90
# Chainer's batch-norm defaults, the framework the paper used.
BATCH_NORM_MOMENTUM = 0.9
BATCH_NORM_EPSILON = 2e-5


@dataclasses.dataclass(frozen=True)
class LayerSpec:
  """One convolution of the paper's tables, in Chainer's convention."""
  kernel: Shape
  stride: Shape
  padding: Shape
  activation: str


# Table I (and Table II's image encoder). Channel counts are model fields.
IMAGE_ENCODER = (
    LayerSpec((8, 8), (2, 2), (0, 0), "relu"),
    LayerSpec((8, 8), (2, 2), (0, 0), "relu"),
    LayerSpec((4, 4), (2, 2), (0, 0), "relu"),
    LayerSpec((4, 4), (2, 2), (0, 0), "tanh"),
)
# Table I's decoder: axes are (taxel row, taxel column, time).
TACTILE_DECODER = (
    LayerSpec((1, 1, 3), (1, 1, 1), (0, 0, 0), "relu"),
    LayerSpec((1, 1, 3), (1, 1, 2), (0, 0, 0), "relu"),
    LayerSpec((2, 2, 4), (1, 1, 2), (0, 0, 3), "relu"),
    LayerSpec((2, 2, 4), (1, 1, 2), (1, 1, 2), "tanh"),
)
# Table II's tactile encoder, same axes as the decoder.
TACTILE_ENCODER = (
    LayerSpec((2, 2, 4), (1, 1, 2), (0, 0, 0), "relu"),
    LayerSpec((2, 2, 4), (1, 1, 2), (0, 0, 0), "relu"),
    LayerSpec((1, 1, 3), (1, 1, 2), (0, 0, 0), "relu"),
    LayerSpec((1, 1, 3), (1, 1, 1), (0, 0, 0), "tanh"),
)

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "relu": nn.relu,
    "tanh": jnp.tanh,
    "sigmoid": nn.sigmoid,
    "linear": lambda x: x,
}


def activation(name: str) -> Callable[[jax.Array], jax.Array]:
  """The activation function called `name` (see `ACTIVATIONS`)."""
  try:
    return ACTIVATIONS[name]
  except KeyError:
    raise ValueError(f"unknown activation {name!r}; choose one of "
                     f"{sorted(ACTIVATIONS)}") from None


def grid_to_sequence(grid: jax.Array) -> jax.Array:
  """(B, rows, cols, T, 3) -> (B, T, rows * cols, 3); taxel index = row * cols + col."""
  b, rows, cols, t, c = grid.shape
  return grid.reshape(b, rows * cols, t, c).transpose(0, 2, 1, 3)


def sequence_to_grid(sequence: jax.Array, layout: Sequence[int]) -> jax.Array:
  """(B, T, rows * cols, 3) -> (B, rows, cols, T, 3), the inverse of `grid_to_sequence`."""
  b, t, n, c = sequence.shape
  rows, cols = layout
  return sequence.transpose(0, 2, 1, 3).reshape(b, rows, cols, t, c)


def _batch_norm(train: bool, name: str) -> layers.BatchNorm:
  return layers.BatchNorm(use_running_average=not train,
                      momentum=BATCH_NORM_MOMENTUM,
                      epsilon=BATCH_NORM_EPSILON, name=name)


class ConvBlocks(nn.Module):
  """A stack of (transposed) convolution -> batch norm -> activation layers.

  Attributes:
    specs: kernel, stride, padding and activation per layer.
    channels: output channels per layer.
    transpose: use `layers.ConvTranspose` instead of `layers.Conv`.
    batch_norm_last: whether the last layer has batch norm (not when it is the
      network's output layer).
    prefix: layer names are ``{prefix}1``, ``{prefix}2``, ...; norms ``bn1``, ...
    dtype: the convolutions' matmul operand dtype (`layers.DTYPES`).
  """
  specs: Sequence[LayerSpec]
  channels: Sequence[int]
  transpose: bool = False
  batch_norm_last: bool = True
  prefix: str = "conv"
  dtype: str = "float32"

  @nn.compact
  def __call__(self, x: jax.Array, train: bool) -> jax.Array:
    layer = layers.ConvTranspose if self.transpose else layers.Conv
    for i, (spec, features) in enumerate(zip(self.specs, self.channels), 1):
      x = layer(features, spec.kernel, spec.stride, spec.padding,
                dtype=self.dtype, name=f"{self.prefix}{i}")(x)
      if i < len(self.specs) or self.batch_norm_last:
        x = _batch_norm(train, f"bn{i}")(x)
      x = activation(spec.activation)(x)
    return x


class DenseBlock(nn.Module):
  """Dense -> batch norm -> activation."""
  features: int
  activation: str

  @nn.compact
  def __call__(self, x: jax.Array, train: bool) -> jax.Array:
    x = nn.Dense(self.features, name="dense")(x)
    x = _batch_norm(train, "bn")(x)
    return activation(self.activation)(x)


class HighlightFeatures(nn.Module):
  """The image encoder's fixed highlight path: each input channel's
  `preprocess.highlight_statistics` (the 99.5th percentile and the mean
  positive part of the image minus its Gaussian blur, as the texture floor's
  highlight features), batch-normed so they enter the latent layer at the
  pooled features' scale. (B, S, S, C) -> (B, 2 C), channel by channel."""

  @nn.compact
  def __call__(self, images: jax.Array, train: bool) -> jax.Array:
    stats = preprocess.highlight_statistics(
        jnp.moveaxis(images, -1, 1).astype(jnp.float32), jnp)
    return _batch_norm(train, "bn")(stats.reshape(images.shape[0], -1))


def _check_channels(what: str, channels: Sequence[int], count: int) -> None:
  if len(channels) != count or any(int(c) < 1 for c in channels):
    raise ValueError(f"{what} needs {count} positive channel counts, got "
                     f"{tuple(channels)}")


def _check_common(image_size: int, encoder_channels: Sequence[int],
                  latent_dim: int, latent_activation: str,
                  taxel_layout: Sequence[int], compute_dtype: str,
                  encoder_pooling: str, image_channels: int = 1) -> None:
  layers.check_dtype(compute_dtype)
  if image_channels < 1:
    raise ValueError(f"image_channels must be at least 1, got "
                     f"{image_channels}")
  if encoder_pooling not in defaults.ENCODER_POOLINGS:
    raise ValueError(f"unknown encoder_pooling {encoder_pooling!r}; choose "
                     f"one of {list(defaults.ENCODER_POOLINGS)}")
  _check_channels("encoder_channels", encoder_channels, len(IMAGE_ENCODER))
  if latent_dim < 1:
    raise ValueError(f"latent_dim must be at least 1, got {latent_dim}")
  activation(latent_activation)
  if (len(taxel_layout) != 2 or min(taxel_layout) < 1):
    raise ValueError("taxel_layout must be (rows, cols) of the taxel grid, "
                     f"e.g. (4, 4) or (1, 16); got {tuple(taxel_layout)}")
  smallest = min_image_size()
  if image_size < smallest:
    raise ValueError(f"image_size={image_size} is too small for the encoder's "
                     f"strided convolutions; the smallest is {smallest}")


def image_encoder_output_shape(image_size: int) -> Shape:
  """Spatial shape after the four image-encoder layers (9, 9 for 200)."""
  shape: Shape = (image_size, image_size)
  for spec in IMAGE_ENCODER:
    shape = layers.conv_output_shape(shape, spec.kernel, spec.stride,
                                     spec.padding)
  return shape


def min_image_size() -> int:
  """The smallest square input the image encoder accepts."""
  size = 1
  while min(image_encoder_output_shape(size)) < 1:
    size += 1
  return size


def _check_images(images: jax.Array, image_size: int,
                  image_channels: int = 1) -> None:
  expected = (image_size, image_size, image_channels)
  if images.ndim != 4 or images.shape[1:] != expected:
    raise ValueError(f"images must be (batch, {', '.join(map(str, expected))}"
                     f") edge maps, got shape {tuple(images.shape)}")


def image_encoder(channels: Sequence[int], latent_dim: int,
                  latent_activation: str, dtype: str, highlights: bool = False
                  ) -> tuple[ConvBlocks, DenseBlock, HighlightFeatures | None]:
  """Table I's image encoder: the four convolutions, the latent layer and
  (`highlights`) the fixed highlight path, else None.

  Built in a module's ``setup`` (as its ``encoder``, ``latent`` and
  ``highlights``), so every network with this encoder has the same parameter
  names.
  """
  return (ConvBlocks(IMAGE_ENCODER, tuple(channels), prefix="conv",
                     dtype=dtype),
          DenseBlock(latent_dim, latent_activation),
          HighlightFeatures() if highlights else None)


def pool_features(features: jax.Array, pooling: str) -> jax.Array:
  """The image encoder's (B, H, W, C) feature map -> (B, F) inputs of the
  layer after it: flattened (F = H W C, the paper's) or each channel's
  mean over the positions (F = C; `defaults.ENCODER_POOLINGS`)."""
  if pooling == "mean":
    return features.mean(axis=(1, 2))
  return features.reshape(features.shape[0], -1)


def encoder_features(encoder: ConvBlocks,
                     highlights: HighlightFeatures | None, images: jax.Array,
                     train: bool, pooling: str = "flatten") -> jax.Array:
  """(B, S, S, C) images -> the layer after the encoder's inputs: the
  feature map pooled by `pool_features`, then the highlight path's
  statistics when there is one."""
  features = pool_features(encoder(images, train), pooling)
  if highlights is None:
    return features
  return jnp.concatenate([features, highlights(images, train)], axis=-1)


def encode_images(encoder: ConvBlocks, latent: DenseBlock, images: jax.Array,
                  image_size: int, train: bool, pooling: str = "flatten",
                  image_channels: int = 1,
                  highlights: HighlightFeatures | None = None) -> jax.Array:
  """(B, S, S, C) edge images in [-1, 1] -> z (B, latent_dim) through
  `image_encoder`'s layers (`encoder_features`)."""
  _check_images(images, image_size, image_channels)
  return latent(encoder_features(encoder, highlights, images, train, pooling),
                train)


class VisuoTactileNet(nn.Module):
  """The paper's encoder-decoder (Table I): edge image -> z -> tactile sequence.

  Attributes:
    image_size: side of the square input edge image, in pixels (paper: 200).
    image_channels: channels of the input, one per edge operator
      (`preprocess.edge_operators`; paper: 1, the Sobel edges).
    encoder_channels: output channels of the four encoder convolutions.
    encoder_pooling: how their last feature map enters the latent layer,
      one of `defaults.ENCODER_POOLINGS` (`pool_features`): "flatten" (the
      paper's) or "mean" over positions.
    encoder_highlights: add the fixed highlight path's statistics
      (`HighlightFeatures`) to the latent layer's input (paper: False).
    latent_dim: number of latent units z (paper: 4).
    latent_activation: activation of z, one of `ACTIVATIONS` (paper: relu).
    decoder_channels: output channels of the first three decoder layers; the
      last one outputs the target's channels.
    taxel_layout: (rows, cols) of the taxel grid the decoder's reshape assumes,
      (4, 4) as on the uSkin, or (1, 16) as one row.
    compute_dtype: dtype of the convolutions' matmul operands, ``"float32"``
      or ``"bfloat16"`` (accumulation, parameters and batch norm stay float32).
    tactile_target: what the decoder reconstructs, one of
      `defaults.TACTILE_TARGETS` (`preprocess.tactile_target`): the paper's
      normalised "sequence" (the 3 axes) or its "envelope" (each axis' level
      and spread, 6 channels).
  """
  image_size: int = 200
  image_channels: int = 1
  encoder_channels: Sequence[int] = (32, 32, 32, 32)
  encoder_pooling: str = "flatten"
  encoder_highlights: bool = False
  latent_dim: int = 4
  latent_activation: str = "relu"
  decoder_channels: Sequence[int] = (32, 32, 32)
  taxel_layout: Sequence[int] = (4, 4)
  compute_dtype: str = "float32"
  tactile_target: str = "sequence"

  def __post_init__(self):
    _check_common(self.image_size, self.encoder_channels, self.latent_dim,
                  self.latent_activation, self.taxel_layout,
                  self.compute_dtype, self.encoder_pooling,
                  self.image_channels)
    _check_channels("decoder_channels", self.decoder_channels,
                    len(TACTILE_DECODER) - 1)
    if self.tactile_target not in defaults.TACTILE_TARGETS:
      raise ValueError(f"unknown tactile_target {self.tactile_target!r}; "
                       f"choose one of {list(defaults.TACTILE_TARGETS)}")
    super().__post_init__()

  @property
  def num_taxels(self) -> int:
    return math.prod(self.taxel_layout)

  @property
  def output_channels(self) -> int:
    """Channels of each taxel's decoded step: 3 axes, or 6 envelope ones."""
    return len(defaults.TARGET_CHANNELS[self.tactile_target])

  @property
  def sequence_length(self) -> int:
    """Output time steps (90 with the paper's decoder)."""
    shape = (*self.taxel_layout, DECODER_SEED_STEPS)
    for spec in TACTILE_DECODER:
      shape = layers.conv_transpose_output_shape(shape, spec.kernel,
                                                 spec.stride, spec.padding)
    return shape[-1]

  def setup(self):
    self.encoder, self.latent, self.highlights = image_encoder(
        self.encoder_channels, self.latent_dim, self.latent_activation,
        self.compute_dtype, self.encoder_highlights)
    self.expand = DenseBlock(self.num_taxels * DECODER_SEED_STEPS, "relu")
    self.decoder = ConvBlocks(TACTILE_DECODER,
                              (*self.decoder_channels,
                               self.output_channels),
                              transpose=True, batch_norm_last=False,
                              prefix="deconv", dtype=self.compute_dtype)

  def encode(self, images: jax.Array, train: bool = False) -> jax.Array:
    """(B, S, S, C) edge images in [-1, 1] -> latent z, (B, latent_dim)."""
    return encode_images(self.encoder, self.latent, images, self.image_size,
                         train, self.encoder_pooling, self.image_channels,
                         self.highlights)

  def decode(self, z: jax.Array, train: bool = False) -> jax.Array:
    """Latent z, (B, latent_dim) -> tactile (B, 90, taxels, channels): the
    normalised sequence (3 axes, in about (-1, 1)) or its envelope."""
    if z.ndim != 2 or z.shape[1] != self.latent_dim:
      raise ValueError(f"z must be (batch, {self.latent_dim}), got shape "
                       f"{tuple(z.shape)}")
    rows, cols = self.taxel_layout
    seed = self.expand(z, train).reshape(-1, rows, cols, DECODER_SEED_STEPS, 1)
    return grid_to_sequence(self.decoder(seed, train))

  def __call__(self, images: jax.Array,
               train: bool = False) -> tuple[jax.Array, jax.Array]:
    """Returns (tactile (B, 90, taxels, 3), z (B, latent_dim))."""
    z = self.encode(images, train)
    return self.decode(z, train), z


def _fit_kernels(specs: Sequence[LayerSpec],
                 in_shape: Shape) -> tuple[LayerSpec, ...]:
  """Clips kernels to the extent they slide over (the (1, 16) row layout)."""
  fitted = []
  shape = in_shape
  for spec in specs:
    kernel = tuple(min(k, n + 2 * p)
                   for k, n, p in zip(spec.kernel, shape, spec.padding))
    fitted.append(dataclasses.replace(spec, kernel=kernel))
    shape = layers.conv_output_shape(shape, kernel, spec.stride, spec.padding)
  return tuple(fitted)


class ClassificationNet(nn.Module):
  """The paper's comparison network (Table II): image + tactile -> material logits.

  The image goes through the same encoder as `VisuoTactileNet`, the tactile
  sequence through a 3D conv encoder; each is mapped to `feature_dim` features
  (dense, batch norm, relu), concatenated, and mixed into a `latent_dim` tanh
  latent, from which a dense layer gives the logits.

  Attributes:
    image_size, image_channels, encoder_channels, encoder_pooling,
      encoder_highlights, taxel_layout: as in `VisuoTactileNet`.
    tactile_channels: output channels of the four tactile-encoder layers
      (the paper's table prints 31 for the last, most likely a typo for 32).
    sequence_length: time steps of the tactile input (90).
    feature_dim: features per modality before the concatenation (paper: 10).
    latent_dim: units of the latent layer (paper: 4).
    latent_activation: its activation (paper: tanh).
    num_classes: number of known materials (paper: 15).
    compute_dtype: as in `VisuoTactileNet`.
  """
  image_size: int = 200
  image_channels: int = 1
  encoder_channels: Sequence[int] = (32, 32, 32, 32)
  encoder_pooling: str = "flatten"
  encoder_highlights: bool = False
  tactile_channels: Sequence[int] = (32, 32, 32, 32)
  taxel_layout: Sequence[int] = (4, 4)
  sequence_length: int = 90
  feature_dim: int = 10
  latent_dim: int = 4
  latent_activation: str = "tanh"
  num_classes: int = 15
  compute_dtype: str = "float32"

  def __post_init__(self):
    _check_common(self.image_size, self.encoder_channels, self.latent_dim,
                  self.latent_activation, self.taxel_layout,
                  self.compute_dtype, self.encoder_pooling,
                  self.image_channels)
    _check_channels("tactile_channels", self.tactile_channels,
                    len(TACTILE_ENCODER))
    if self.feature_dim < 1 or self.num_classes < 2:
      raise ValueError("feature_dim must be >= 1 and num_classes >= 2, got "
                       f"{self.feature_dim} and {self.num_classes}")
    shape = (*self.taxel_layout, self.sequence_length)
    for spec in _fit_kernels(TACTILE_ENCODER, shape):
      shape = layers.conv_output_shape(shape, spec.kernel, spec.stride,
                                       spec.padding)
    if min(shape) < 1:
      raise ValueError(f"sequence_length={self.sequence_length} is too short "
                       "for the tactile encoder")
    super().__post_init__()

  @property
  def num_taxels(self) -> int:
    return math.prod(self.taxel_layout)

  def setup(self):
    # Table I's image encoder, its dense layer the image's features.
    self.image_encoder, self.image_features, self.image_highlights = (
        image_encoder(self.encoder_channels, self.feature_dim, "relu",
                      self.compute_dtype, self.encoder_highlights))
    self.tactile_encoder = ConvBlocks(
        _fit_kernels(TACTILE_ENCODER,
                     (*self.taxel_layout, self.sequence_length)),
        tuple(self.tactile_channels), prefix="conv", dtype=self.compute_dtype)
    self.tactile_features = DenseBlock(self.feature_dim, "relu")
    self.latent = DenseBlock(self.latent_dim, self.latent_activation)
    self.classifier = nn.Dense(self.num_classes)

  def encode(self, images: jax.Array, tactile: jax.Array,
             train: bool = False) -> jax.Array:
    """Edge images (B, S, S, C) and tactile (B, T, taxels, 3) -> z (B, latent_dim)."""
    _check_images(images, self.image_size, self.image_channels)
    expected = (self.sequence_length, self.num_taxels, NUM_AXES)
    if tactile.ndim != 4 or tactile.shape[1:] != expected:
      raise ValueError(f"tactile must be (batch, {', '.join(map(str, expected))})"
                       f", got shape {tuple(tactile.shape)}")
    if tactile.shape[0] != images.shape[0]:
      raise ValueError(f"{images.shape[0]} images but {tactile.shape[0]} "
                       "tactile sequences")
    b = images.shape[0]
    image = encoder_features(self.image_encoder, self.image_highlights,
                             images, train, self.encoder_pooling)
    touch = self.tactile_encoder(sequence_to_grid(tactile, self.taxel_layout),
                                 train).reshape(b, -1)
    features = jnp.concatenate(
        [self.image_features(image, train), self.tactile_features(touch, train)],
        axis=-1)
    return self.latent(features, train)

  def __call__(self, images: jax.Array, tactile: jax.Array,
               train: bool = False) -> tuple[jax.Array, jax.Array]:
    """Returns (logits (B, num_classes), z (B, latent_dim))."""
    z = self.encode(images, tactile, train)
    return self.classifier(z), z


class RegressionNet(nn.Module):
  """The supervised ceiling: `VisuoTactileNet`'s image encoder (the same
  layers, `image_encoder`) and a linear head from z to material properties.

  image (B, S, S, C) -> conv encoder -> z (B, latent_dim) -> dense ->
  (B, num_targets) standardised property estimates.

  Attributes:
    image_size, image_channels, encoder_channels, encoder_pooling,
      encoder_highlights, latent_dim, latent_activation, compute_dtype: as
      in `VisuoTactileNet`.
    taxel_layout: unused by the network; kept so a run's data checks (taxel
      count) read the same field as every model's.
    num_targets: properties estimated (3: roughness, hardness, friction).
  """
  image_size: int = 200
  image_channels: int = 1
  encoder_channels: Sequence[int] = (32, 32, 32, 32)
  encoder_pooling: str = "flatten"
  encoder_highlights: bool = False
  latent_dim: int = 4
  latent_activation: str = "relu"
  taxel_layout: Sequence[int] = (4, 4)
  num_targets: int = 3
  compute_dtype: str = "float32"

  def __post_init__(self):
    _check_common(self.image_size, self.encoder_channels, self.latent_dim,
                  self.latent_activation, self.taxel_layout,
                  self.compute_dtype, self.encoder_pooling,
                  self.image_channels)
    if self.num_targets < 1:
      raise ValueError(f"num_targets must be at least 1, got {self.num_targets}")
    super().__post_init__()

  def setup(self):
    self.encoder, self.latent, self.highlights = image_encoder(
        self.encoder_channels, self.latent_dim, self.latent_activation,
        self.compute_dtype, self.encoder_highlights)
    self.head = nn.Dense(self.num_targets)

  def encode(self, images: jax.Array, train: bool = False) -> jax.Array:
    """(B, S, S, C) edge images in [-1, 1] -> latent z, (B, latent_dim)."""
    return encode_images(self.encoder, self.latent, images, self.image_size,
                         train, self.encoder_pooling, self.image_channels,
                         self.highlights)

  def __call__(self, images: jax.Array,
               train: bool = False) -> tuple[jax.Array, jax.Array]:
    """Returns (estimates (B, num_targets), z (B, latent_dim))."""
    z = self.encode(images, train)
    return self.head(z), z


MODELS: dict[str, type[nn.Module]] = {
    "visuo_tactile": VisuoTactileNet,
    "classification": ClassificationNet,
    "regression": RegressionNet,
}


def _model_fields(cls: type[nn.Module]) -> dict[str, Any]:
  return {f.name: f.default for f in dataclasses.fields(cls)
          if f.name not in ("parent", "name")}


def model_from_config(config: ml_collections.ConfigDict | dict) -> nn.Module:
  """Builds the model named ``config.name`` from the config's other fields.

  Raises:
    ValueError: for an unknown model name or a field the model does not have.
  """
  fields = dict(config)
  name = fields.pop("name", None)
  if name not in MODELS:
    raise ValueError(f"model.name must be one of {sorted(MODELS)}, got {name!r}")
  cls = MODELS[name]
  known = _model_fields(cls)
  unknown = sorted(set(fields) - set(known))
  if unknown:
    raise ValueError(f"{cls.__name__} has no field(s) {unknown}; its fields "
                     f"are {sorted(known)}")
  return cls(**{k: tuple(v) if isinstance(v, list) else v
                for k, v in fields.items()})


def example_inputs(model: nn.Module, batch_size: int = 1) -> tuple[jax.Array, ...]:
  """Zero inputs of the right shapes for `model` (for init and summaries)."""
  images = jnp.zeros((batch_size, model.image_size, model.image_size,
                      model.image_channels))
  if isinstance(model, ClassificationNet):
    tactile = jnp.zeros((batch_size, model.sequence_length, model.num_taxels,
                         NUM_AXES))
    return images, tactile
  return (images,)


def count_params(params: Any) -> int:
  """Number of scalars in a params pytree."""
  return sum(math.prod(x.shape) for x in jax.tree_util.tree_leaves(params))


@dataclasses.dataclass(frozen=True)
class LayerRow:
  """One row of the per-layer summary."""
  name: str  # module path, e.g. "encoder/conv1"
  kind: str  # module class, e.g. "Conv"
  geometry: str  # kernel / stride / padding of a convolution, else ""
  output_shape: Shape  # without the batch axis
  params: int


_LEAF_MODULES = (layers.Conv, layers.ConvTranspose, nn.Dense, layers.BatchNorm)


def summarize(model: nn.Module) -> list[LayerRow]:
  """Per-layer output shapes and trainable parameter counts, in call order.

  Nothing is computed: shapes come from `jax.eval_shape`.
  """
  calls: list[tuple[tuple[str, ...], str, str, Shape]] = []

  def record(next_fun, args, kwargs, context):
    out = next_fun(*args, **kwargs)
    module = context.module
    if context.method_name == "__call__" and isinstance(module, _LEAF_MODULES):
      geometry = ""
      if isinstance(module, (layers.Conv, layers.ConvTranspose)):
        geometry = " / ".join("x".join(map(str, v)) for v in (
            module.kernel_size, module.strides, module.padding))
      calls.append((module.path, type(module).__name__, geometry,
                    tuple(out.shape[1:])))
    return out

  def init():
    with nn.intercept_methods(record):
      return model.init(jax.random.key(0), *example_inputs(model))

  variables = jax.eval_shape(init)
  params = variables["params"]
  rows = []
  for path, kind, geometry, shape in calls:
    subtree = params
    for key in path:
      subtree = subtree[key]
    rows.append(LayerRow("/".join(path), kind, geometry, shape,
                         count_params(subtree)))
  return rows


def format_summary(rows: Sequence[LayerRow], title: str = "") -> str:
  """The summary as a text table, with the total at the bottom."""
  header = ("layer", "type", "kernel / stride / pad", "output shape",
            "params")
  body = [(r.name, r.kind, r.geometry, "x".join(map(str, r.output_shape)),
           f"{r.params:,}") for r in rows]
  total = sum(r.params for r in rows)
  widths = [max(len(x) for x in col) for col in zip(header, *body)]
  line = lambda cells: "  ".join(  # noqa: E731
      c.rjust(w) if i == len(header) - 1 else c.ljust(w)
      for i, (c, w) in enumerate(zip(cells, widths)))
  rule = "-" * len(line(header))
  out = ([title] if title else []) + [line(header), rule]
  out += [line(cells) for cells in body]
  out += [rule, f"Total trainable parameters: {total:,} "
          "(batch-norm scale and offset included)"]
  return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> None:
  parser = argparse.ArgumentParser(
      prog="python -m vtl.models",
      description="Print the per-layer table of the paper's networks.")
  parser.add_argument("--net", choices=sorted(MODELS), default="visuo_tactile",
                      help="which network (default: %(default)s)")
  args = parser.parse_args(argv)
  model = model_from_config(defaults.model_config(args.net))
  titles = {"visuo_tactile": "VisuoTactileNet (Table I), paper defaults",
            "classification": "ClassificationNet (Table II), paper defaults",
            "regression": "RegressionNet (Table I's encoder, a property "
                          "head), defaults"}
  print(format_summary(summarize(model), titles[args.net]))


if __name__ == "__main__":
  main()

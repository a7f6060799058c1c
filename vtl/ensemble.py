"""The ensemble's pure functions: written for one member, vmapped over many.

- `train_step(state, ids, dataset, member)`: gather a batch of the member's
  training samples from the resident dataset, normalise its tactile targets
  with the member's own scale, one optimiser step;
- `train_epoch`: the member's seeded permutation of its training samples,
  `lax.scan` over the steps (each batch's images moved by the square's
  symmetries first where the run augments them, `augment_images`);
- `evaluate`: mean losses over a set of samples, in eval mode, chunk by chunk.

`Ensemble` applies each once through `jax.vmap` over the member axis (in
groups of members, `member_vmap`, to bound memory) under `jax.jit`, with the
state donated. Members differ only by what `Member` holds: init key, data
key, training samples (their split), tactile scale, targets and optimiser
hyperparameters. Three tasks share the machinery: `Reconstruction` (the
paper's network, MSE), `Classification` (its comparison network, cross
entropy) and `Regression` (the supervised ceiling, MSE on properties).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Mapping, Sequence
from typing import Any

import flax
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from vtl import defaults
from vtl import distributed
from vtl import errors
from vtl import models
from vtl import preprocess

# The sample sets a reconstruction is evaluated on: the known materials'
# validation and test trials, and every trial of the unknown materials.
EVALUATED_PARTS = ("validation", "test", "unknown")
# What a reconstruction's training targets average over
# (`defaults.train_config`'s target_average).
TARGET_AVERAGES = defaults.TARGET_AVERAGES
# How a reconstruction loss weighs its target's channels (`channel_weights`).
CHANNEL_WEIGHTINGS = defaults.CHANNEL_WEIGHTINGS
# What a training batch's images go through first (`augment_images`).
AUGMENTATIONS = defaults.AUGMENTATIONS
# The fold-in of a member's data key that its augmentation keys come from;
# its epoch permutations fold in the epoch, which never reaches this.
_AUGMENT_STREAM = 2**31 - 1


# ----------------------------------------------------------------------------
# Pytrees: the dataset (shared), a member's traits, a member's state.


@flax.struct.dataclass
class Dataset:
  """The whole dataset on device, shared by every member.

  Attributes:
    edges: (N, crops, S, S, C) uint8 edge crops, C input channels.
    tactile: (N, L, taxels, 3) float32 calibrated, resampled counts.
    material: (N,) int32 material index of each trial.
    material_trials: (M, K) int32 each material's training-role trials,
      padded with -1 (`material_trials`); what a target averaged over a
      material's recordings averages (None: no such target).
  """
  edges: jax.Array
  tactile: jax.Array
  material: jax.Array
  material_trials: jax.Array | None = None

  @property
  def crops(self) -> int:
    return self.edges.shape[1]


def material_trials(material: np.ndarray, train: np.ndarray) -> np.ndarray:
  """(M, K) int32: row m the trials (indices into `material` (N,)) of
  material m for which `train` (N,) bool holds, in order, padded with -1 to
  the longest row's K."""
  count = int(material.max()) + 1 if len(material) else 0
  rows = [np.flatnonzero(train & (material == m)) for m in range(count)]
  out = np.full((count, max([len(r) for r in rows] + [1])), -1, np.int32)
  for m, row in enumerate(rows):
    out[m, :len(row)] = row
  return out


def channel_weights(material_targets: np.ndarray,
                    weighting: str = "material") -> np.ndarray:
  """(C,) float32 weights of a reconstruction target's channels from the
  mean targets of a member's known materials (M, ..., C), e.g. each
  material's mean over its training trials (M, L, taxels, C).

  "uniform": every channel 1 (the paper's MSE). "material": each channel
  the inverse of its between-material variance (over the materials, averaged
  over the other axes), scaled so the weights average 1. A channel in which
  the known materials differ little then counts as much as one in which they
  differ much: under uniform weights the MSE is mostly the shear's level
  (friction), and the pressure, where hardness and roughness are, is a tenth
  of it.

  Raises:
    ValueError: an unknown weighting, fewer than 2 materials, non-finite
      targets, or a channel in which the materials do not differ at all.
  """
  if weighting not in CHANNEL_WEIGHTINGS:
    raise ValueError(f"unknown channel weighting {weighting!r}; choose one of "
                     f"{list(CHANNEL_WEIGHTINGS)}")
  means = np.asarray(material_targets, np.float64)
  if means.ndim < 2 or len(means) < 2:
    raise ValueError("channel weights need the mean targets of >= 2 known "
                     f"materials (M, ..., C), got shape {means.shape}")
  if weighting == "uniform":
    return np.ones(means.shape[-1], np.float32)
  if not np.all(np.isfinite(means)):
    raise ValueError("the known materials' mean targets hold NaN or inf")
  spread = means.var(axis=0).reshape(-1, means.shape[-1]).mean(axis=0)
  if np.any(spread <= 0):
    raise ValueError(f"the known materials' mean targets do not differ in "
                     f"channel(s) {np.flatnonzero(spread <= 0).tolist()}, so "
                     "no weight makes them count; use "
                     "train.channel_weighting=uniform")
  weights = 1.0 / spread
  return (weights / weights.mean()).astype(np.float32)


@flax.struct.dataclass
class Member:
  """What makes one member different; stacked on axis 0 for an ensemble.

  Attributes:
    init_key: key of the initial weights.
    data_key: key of the data order (folded with the epoch).
    train: (n,) int32 training sample ids, trial * crops + crop.
    scale: its tactile scale, center and half_range (3,) each.
    classes: (M,) int32 class of each material for the classifier, -1 for
      the unknown materials.
    targets: (M, T) float32 each material's regression targets (the
      supervised ceiling's standardised properties): its known materials'
      train, its held-out ones' only score the "unknown" part, NaN for
      materials in neither (`train.regression_targets`).
    hyperparameters: None, or the optimiser's hyperparameters of this member
      (() float32 each, e.g. learning_rate, weight_decay), replacing the
      ones an `optax.inject_hyperparams` optimiser starts with.
    channel_weights: None (every channel the same), or (C,) float32 the
      weight of each target channel in its reconstruction loss
      (`channel_weights`).
  """
  init_key: jax.Array
  data_key: jax.Array
  train: jax.Array
  scale: preprocess.TactileScale
  classes: jax.Array
  targets: jax.Array
  hyperparameters: Any = None
  channel_weights: Any = None

  @classmethod
  def placeholders(cls, count: int) -> Member:
    """`count` members of the right shapes for a checkpoint's abstract state
    (only shapes are read: nothing is initialised or trained from them)."""
    zeros = np.zeros((count, 1), np.int32)
    return cls(init_key=jax.random.split(jax.random.key(0), count),
               data_key=jax.random.split(jax.random.key(1), count),
               train=zeros,
               scale=preprocess.TactileScale(np.zeros((count, 3), np.float32),
                                             np.ones((count, 3), np.float32)),
               classes=zeros, targets=np.zeros((count, 1, 1), np.float32))


@dataclasses.dataclass(frozen=True)
class EvalSet:
  """Per-member sample ids of one evaluation part, padded, with a mask.

  ids and mask are (E, n); n is a multiple of the evaluation chunk.
  """
  ids: np.ndarray
  mask: np.ndarray


@flax.struct.dataclass
class TrainState:
  """One member's training state, and its best so far by validation loss."""
  params: Any
  batch_stats: Any
  opt_state: Any
  epoch: jax.Array  # int32, epochs done
  best_params: Any
  best_batch_stats: Any
  best_loss: jax.Array  # float32, validation loss of the best epoch
  best_epoch: jax.Array  # int32, 0 before the first evaluation


# ----------------------------------------------------------------------------
# Tasks: what a batch is and what is minimised.


def decorrelation(z: jax.Array, eps: float = 1e-6) -> jax.Array:
  """Mean squared correlation between different latent units over a batch
  z (B, U): 0 when they are uncorrelated, 1 when they are copies of one
  another. A unit constant over the batch correlates with nothing."""
  centred = z - z.mean(axis=0)
  scaled = centred / jnp.sqrt((centred**2).mean(axis=0) + eps)
  correlation = scaled.T @ scaled / z.shape[0]
  units = z.shape[1]
  off_diagonal = correlation * (1 - jnp.eye(units))
  return jnp.sum(off_diagonal**2) / max(units * (units - 1), 1)


def spectral_mse(prediction: jax.Array, target: jax.Array) -> jax.Array:
  """Mean squared difference of the amplitude spectra over time (axis 1) of
  two (B, L, ...) sequences, scaled as the MSE is (Parseval: the spectrum
  of a sequence carries its energy times L).

  Blind to where in time an oscillation sits: a sequence and its circular
  shift score 0, one oscillating at another amplitude or frequency does
  not. The MSE of a signal whose phase is random is least for a prediction
  that averages the oscillation away; this term is least for one that
  oscillates as the signal does.
  """
  length = prediction.shape[1]
  spectrum = lambda a: jnp.abs(jnp.fft.rfft(a, axis=1))  # noqa: E731
  return jnp.mean((spectrum(prediction) - spectrum(target))**2) / length


@dataclasses.dataclass(frozen=True)
class Reconstruction:
  """The paper's task: edge image -> normalised tactile sequence, MSE; or,
  with `target` "envelope", -> that sequence's envelope
  (`preprocess.tactile_target`).

  Two optional training-loss terms (evaluation losses stay the MSE), each
  weight times a batch's value:
  - `decorrelation`: the `decorrelation` of z, pushing the units to carry
    different directions;
  - `spectral`: the `spectral_mse` of the reconstruction, rewarding the
    oscillations (roughness) the MSE averages away where their phase is
    random.
  """
  parts: tuple[str, ...] = EVALUATED_PARTS
  loss_names: tuple[str, ...] = ("loss", "mse_x", "mse_y", "mse_z")
  decorrelation: float = 0.0
  spectral: float = 0.0
  target: str = "sequence"
  average: str = "trial"

  def penalty(self, outputs, targets) -> jax.Array:
    """The batch-level terms the training loss adds to the mean MSE."""
    reconstruction, z = outputs
    total = jnp.float32(0)
    if self.decorrelation:
      total += self.decorrelation * decorrelation(z)
    if self.spectral:
      total += self.spectral * spectral_mse(reconstruction, targets)
    return total

  def batch(self, dataset: Dataset, member: Member, ids: jax.Array,
            train: bool = False):
    trial, crop = ids // dataset.crops, ids % dataset.crops
    images = preprocess.decode_edges(dataset.edges[trial, crop])
    if train and self.average == "material":
      return (images,), self.material_targets(dataset, member, trial)
    targets = preprocess.tactile_target(dataset.tactile[trial], member.scale,
                                        self.target)
    return (images,), targets

  def material_targets(self, dataset: Dataset, member: Member,
                       trial: jax.Array) -> jax.Array:
    """The target of each of `trial`'s materials: the mean of its
    training-role trials' targets (a trial's recording less its own noise:
    its plate tilt, relief phase and sensor noise)."""
    if dataset.material_trials is None:
      raise ValueError("a target averaged over each material's trials needs "
                       "the dataset's material_trials (train.device_dataset)")
    rows = dataset.material_trials[dataset.material[trial]]  # (B, K)
    valid = (rows >= 0).astype(jnp.float32)
    targets = preprocess.tactile_target(
        dataset.tactile[jnp.maximum(rows, 0)], member.scale, self.target)
    weights = (valid / valid.sum(axis=1, keepdims=True))[:, :, None, None, None]
    return (targets * weights).sum(axis=1)

  def losses(self, outputs, targets, member: Member, ids, dataset):
    del ids, dataset
    reconstruction, _ = outputs
    squared = (reconstruction - targets)**2  # (B, L, taxels, channels)
    # Each axis' MSE over its channels (the envelope's level and spread),
    # unweighted; the loss weighs the channels as the member says.
    per_axis = squared.reshape(*squared.shape[:3], -1,
                               preprocess.NUM_AXES).mean(axis=(1, 2, 3))
    if member.channel_weights is None:
      loss = per_axis.mean(axis=-1)
    else:
      loss = (squared * member.channel_weights).mean(axis=(1, 2, 3))
    return {"loss": loss, "mse_x": per_axis[:, 0],
            "mse_y": per_axis[:, 1], "mse_z": per_axis[:, 2]}


@dataclasses.dataclass(frozen=True)
class Classification:
  """The paper's comparison: image + tactile -> known material, cross entropy."""
  parts: tuple[str, ...] = ("validation", "test")
  loss_names: tuple[str, ...] = ("loss", "accuracy")

  def batch(self, dataset: Dataset, member: Member, ids: jax.Array,
            train: bool = False):
    del train
    (images,), tactile = Reconstruction().batch(dataset, member, ids)
    labels = member.classes[dataset.material[ids // dataset.crops]]
    return (images, tactile), labels

  def penalty(self, outputs, labels) -> jax.Array:
    del outputs, labels
    return jnp.float32(0)

  def losses(self, outputs, labels, member: Member, ids, dataset):
    del member, ids, dataset
    logits, _ = outputs
    safe = jnp.maximum(labels, 0)  # unknown materials never reach a loss
    loss = optax.softmax_cross_entropy_with_integer_labels(logits, safe)
    return {"loss": loss,
            "accuracy": (jnp.argmax(logits, -1) == safe).astype(jnp.float32)}


@dataclasses.dataclass(frozen=True)
class Regression:
  """The supervised ceiling: edge image -> its material's standardised
  properties (`Member.targets`), MSE.

  Training sees the known materials' targets only; the "unknown" part's
  loss is an evaluation on the held-out materials (in a cross-validation,
  the fold's known materials held out of its training).
  """
  parts: tuple[str, ...] = EVALUATED_PARTS
  loss_names: tuple[str, ...] = ("loss",)

  def batch(self, dataset: Dataset, member: Member, ids: jax.Array,
            train: bool = False):
    del train
    (images,), _ = Reconstruction().batch(dataset, member, ids)
    return (images,), member.targets[dataset.material[ids // dataset.crops]]

  def penalty(self, outputs, targets) -> jax.Array:
    del outputs, targets
    return jnp.float32(0)

  def losses(self, outputs, targets, member: Member, ids, dataset):
    del member, ids, dataset
    estimates, _ = outputs
    return {"loss": ((estimates - targets)**2).mean(axis=-1)}


def dihedral(images: jax.Array, moves: jax.Array) -> jax.Array:
  """(B, S, S, C) square images, each moved by one of the square's 8
  symmetries: `moves` (B, 3) bool says, per image, whether to flip its rows,
  then its columns, then transpose it (every rotation by 90 degrees and
  every mirror image is one of these 8, the identity all False)."""
  def where(flag, moved, kept):
    return jnp.where(flag[:, None, None, None], moved, kept)

  images = where(moves[:, 0], images[:, ::-1], images)
  images = where(moves[:, 1], images[:, :, ::-1], images)
  return where(moves[:, 2], jnp.swapaxes(images, 1, 2), images)


def check_augment(augment: str) -> None:
  """Raises ValueError naming the choices if `augment` is none of them."""
  if augment not in AUGMENTATIONS:
    raise ValueError(f"unknown augmentation {augment!r}; choose one of "
                     f"{list(AUGMENTATIONS)}")


def augment_images(images: jax.Array, key: jax.Array,
                   augment: str = "none") -> jax.Array:
  """A training batch's (B, S, S, C) images as `augment` says: "none",
  unchanged; "dihedral", each moved by one of the square's 8 symmetries
  drawn uniformly from `key` (`dihedral`). A material's feel does not
  change when its image turns by 90 degrees or is mirrored, and its crops
  are already rotated at random: this multiplies their views by 8."""
  check_augment(augment)
  if augment == "none":
    return images
  return dihedral(images, jax.random.bernoulli(key, 0.5,
                                               (images.shape[0], 3)))


def augment_key(member: Member, epoch: jax.Array, step: jax.Array) -> jax.Array:
  """The key of the member's augmentation at `step` of `epoch`: its own
  stream of its data key, apart from the epochs' permutations."""
  stream = jax.random.fold_in(member.data_key, _AUGMENT_STREAM)
  return jax.random.fold_in(jax.random.fold_in(stream, epoch), step)


def task_for(model: nn.Module, decorrelation: float = 0.0,
             spectral: float = 0.0, average: str = "trial"):
  """The task `model` trains on; `decorrelation`, `spectral`: the
  `Reconstruction` loss terms' weights, `average`: what its training targets
  average over (the other tasks have none of these)."""
  if isinstance(model, models.ClassificationNet):
    return Classification()
  if isinstance(model, models.RegressionNet):
    return Regression()
  if average not in TARGET_AVERAGES:
    raise ValueError(f"unknown target average {average!r}; choose one of "
                     f"{list(TARGET_AVERAGES)}")
  return Reconstruction(decorrelation=decorrelation, spectral=spectral,
                        target=model.tactile_target, average=average)


# ----------------------------------------------------------------------------
# One member.


def init_state(member: Member, *, model: nn.Module,
               tx: optax.GradientTransformation) -> TrainState:
  variables = model.init(member.init_key, *models.example_inputs(model))
  params, batch_stats = variables["params"], variables["batch_stats"]
  opt_state = tx.init(params)
  if member.hyperparameters is not None:
    opt_state = opt_state._replace(hyperparams={
        **opt_state.hyperparams, **member.hyperparameters})
  return TrainState(params=params, batch_stats=batch_stats,
                    opt_state=opt_state, epoch=jnp.int32(0),
                    best_params=params, best_batch_stats=batch_stats,
                    best_loss=jnp.float32(jnp.inf), best_epoch=jnp.int32(0))


def training_batch(task, dataset: Dataset, member: Member, ids: jax.Array,
                   epoch: jax.Array | int, step: jax.Array | int,
                   augment: str = "none"):
  """The inputs and targets a training step of `epoch` sees at its `step`:
  the task's batch of `ids`, its images moved as `augment` says
  (`augment_images`, drawn from `augment_key`)."""
  inputs, targets = task.batch(dataset, member, ids, train=True)
  if augment == "none":
    return inputs, targets
  images = augment_images(inputs[0], augment_key(member, epoch, step), augment)
  return (images, *inputs[1:]), targets


def train_step(state: TrainState, ids: jax.Array, dataset: Dataset,
               member: Member, *, model: nn.Module, task,
               tx: optax.GradientTransformation, step: jax.Array | int = 0,
               augment: str = "none") -> tuple[TrainState, jax.Array]:
  """One optimiser step of one member on the samples `ids` (B,), the
  `step`-th of its epoch (`training_batch`)."""
  inputs, targets = training_batch(task, dataset, member, ids, state.epoch,
                                   step, augment)

  def loss_fn(params):
    outputs, updates = model.apply(
        {"params": params, "batch_stats": state.batch_stats}, *inputs,
        train=True, mutable=["batch_stats"])
    losses = task.losses(outputs, targets, member, ids, dataset)
    return (losses["loss"].mean() + task.penalty(outputs, targets),
            updates["batch_stats"])

  (loss, batch_stats), grads = jax.value_and_grad(loss_fn, has_aux=True)(
      state.params)
  updates, opt_state = tx.update(grads, state.opt_state, state.params)
  params = optax.apply_updates(state.params, updates)
  return state.replace(params=params, batch_stats=batch_stats,
                       opt_state=opt_state), loss


def epoch_batches(member: Member, epoch: jax.Array, batch_size: int) -> jax.Array:
  """The member's batches of an epoch: (steps, batch_size) sample ids."""
  steps = member.train.shape[0] // batch_size
  order = jax.random.permutation(jax.random.fold_in(member.data_key, epoch),
                                 member.train.shape[0])
  return member.train[order[:steps * batch_size]].reshape(steps, batch_size)


def train_epoch(state: TrainState, dataset: Dataset, member: Member, *,
                model: nn.Module, task, tx: optax.GradientTransformation,
                batch_size: int, augment: str = "none"
                ) -> tuple[TrainState, jax.Array]:
  """One epoch of one member: returns the new state and the mean step loss."""
  def step(state, batch):
    ids, index = batch
    return train_step(state, ids, dataset, member, model=model, task=task,
                      tx=tx, step=index, augment=augment)

  batches = epoch_batches(member, state.epoch, batch_size)
  state, losses = jax.lax.scan(
      step, state, (batches, jnp.arange(len(batches), dtype=jnp.int32)))
  return state.replace(epoch=state.epoch + 1), losses.mean()


def evaluate(params, batch_stats, dataset: Dataset, member: Member,
             ids: jax.Array, mask: jax.Array, *, model: nn.Module, task,
             chunk: int) -> dict[str, jax.Array]:
  """Mean of each loss over the masked samples `ids` (n,), in eval mode."""
  variables = {"params": params, "batch_stats": batch_stats}

  def body(totals, chunk_ids_mask):
    chunk_ids, chunk_mask = chunk_ids_mask
    inputs, targets = task.batch(dataset, member, chunk_ids)
    outputs = model.apply(variables, *inputs, train=False)
    losses = task.losses(outputs, targets, member, chunk_ids, dataset)
    weight = chunk_mask.astype(jnp.float32)
    return {k: totals[k] + jnp.sum(v * weight) for k, v in losses.items()}, None

  totals, _ = jax.lax.scan(body, {k: jnp.float32(0) for k in task.loss_names},
                           (ids.reshape(-1, chunk), mask.reshape(-1, chunk)))
  count = jnp.maximum(mask.sum(), 1)
  return {k: v / count for k, v in totals.items()}


def infer(params, batch_stats, dataset: Dataset, member: Member, ids: jax.Array,
          *, model: nn.Module, task, chunk: int, output: str) -> jax.Array:
  """Per-sample outputs of samples `ids` (n,), in eval mode, `chunk` at a time.

  output: ``"latent"`` -> z, (n, latent_dim); ``"prediction"`` -> the model's
  first output, e.g. the normalised tactile sequence (n, L, taxels, 3).
  n must be a multiple of `chunk`.
  """
  variables = {"params": params, "batch_stats": batch_stats}

  def body(carry, chunk_ids):
    inputs, _ = task.batch(dataset, member, chunk_ids)
    if output == "latent":
      out = model.apply(variables, *inputs, train=False, method="encode")
    else:
      out = model.apply(variables, *inputs, train=False)[0]
    return carry, out

  _, out = jax.lax.scan(body, None, ids.reshape(-1, chunk))
  return out.reshape(-1, *out.shape[2:])


def encode(params, batch_stats, images: jax.Array, *, model: nn.Module
           ) -> jax.Array:
  """Latents z (n, latent_dim) of edge crops (n, S, S, C) in [-1, 1], eval mode."""
  return model.apply({"params": params, "batch_stats": batch_stats}, images,
                     train=False, method="encode")


def decode(params, batch_stats, z: jax.Array, *, model: nn.Module) -> jax.Array:
  """Normalised tactile sequences (n, L, taxels, 3) decoded from z (n, U)."""
  return model.apply({"params": params, "batch_stats": batch_stats}, z,
                     train=False, method="decode")


# ----------------------------------------------------------------------------
# The ensemble: the functions above, vmapped once and jitted.


def member_vmap(fn, in_axes: Sequence[int | None], group: int = 0):
  """`jax.vmap(fn, in_axes)` over the member axis, `group` members at a time.

  Memory grows with the members computed together (XLA's CPU convolutions
  over many weight sets keep large buffers), so an ensemble larger than
  `group` runs as a `lax.map` over groups of `group` vmapped members. With
  vtl's layers, 1 is also the fastest: vmapped over weights, XLA's
  convolutions become grouped ones, 2-3x slower per member.
  Arguments with axis None are shared. The result is the same as one vmap.
  """
  vmapped = jax.vmap(fn, in_axes=in_axes)
  if not group:
    return vmapped

  def grouped(*args):
    members = [a for a, axis in zip(args, in_axes) if axis == 0]
    count = jax.tree_util.tree_leaves(members)[0].shape[0]
    size = max(d for d in range(1, min(group, count) + 1) if count % d == 0)
    if size == count:
      return vmapped(*args)
    split = lambda x: x.reshape(count // size, size, *x.shape[1:])  # noqa: E731
    mapped = tuple(jax.tree_util.tree_map(split, a) for a, axis in
                   zip(args, in_axes) if axis == 0)

    def one_group(group_args):
      it = iter(group_args)
      return vmapped(*(next(it) if axis == 0 else a
                       for a, axis in zip(args, in_axes)))

    out = jax.lax.map(one_group, mapped)
    return jax.tree_util.tree_map(lambda x: x.reshape(count, *x.shape[2:]), out)

  return grouped


# The initial state's program is mostly threefry (Flax's initialisers),
# which XLA's CPU backend compiles 4-7x faster at optimisation level 1 than
# at its default 2, to the same bits (level 0 changes them); it runs once.
INIT_COMPILER_OPTIONS = {"xla_backend_optimization_level": 1}


class Ensemble:
  """Jitted, vmapped init, epoch and evaluation for a model and optimiser.

  `member_group` bounds how many members run together on a device
  (`member_vmap`); 0 runs them all at once. With a `mesh`, the members are
  split over its devices (`distributed.shard_members`), and the inputs must
  be on it (`distributed.put_members`, `put_replicated`).
  """

  def __init__(self, model: nn.Module, tx: optax.GradientTransformation,
               batch_size: int, eval_chunk: int, member_group: int = 0,
               mesh: jax.sharding.Mesh | None = None,
               decorrelation: float = 0.0, spectral: float = 0.0,
               average: str = "trial", augment: str = "none"):
    check_augment(augment)
    self.model, self.tx = model, tx
    self.task = task_for(model, decorrelation, spectral, average)
    self.eval_chunk, self.mesh = eval_chunk, mesh
    kwargs = dict(model=model, task=self.task)

    def over_members(fn, in_axes, group):
      name = fn.func.__name__
      fn = member_vmap(fn, in_axes, group)
      fn = fn if mesh is None else distributed.shard_members(fn, mesh, in_axes)
      # Compile logs and profiles name the function, not the wrapper.
      fn.__name__ = fn.__qualname__ = name
      return fn

    # In groups too: the same parameters as one vmap, and with one member at
    # a time its compile (Flax's initialisers, threefry fusions) halves.
    self.init = jax.jit(over_members(
        functools.partial(init_state, model=model, tx=tx), (0,), member_group),
        compiler_options=INIT_COMPILER_OPTIONS)
    self.epoch = jax.jit(over_members(
        functools.partial(train_epoch, tx=tx, batch_size=batch_size,
                          augment=augment, **kwargs),
        (0, None, 0), member_group), donate_argnums=0)
    self._evaluate = jax.jit(over_members(
        functools.partial(evaluate, chunk=eval_chunk, **kwargs),
        (0, 0, None, 0, 0, 0), member_group))
    # Samples every member shares ((n,) ids), or each member's own ((E, n)).
    self._infer = {
        (output, own): jax.jit(over_members(
            functools.partial(infer, chunk=eval_chunk, output=output, **kwargs),
            (0, 0, None, 0, 0 if own else None), member_group))
        for output in ("latent", "prediction") for own in (False, True)}
    # Inputs from outside the dataset (`vtl.predict`): images shared by
    # every member; latents one set per member.
    self._encode = jax.jit(over_members(
        functools.partial(encode, model=model), (0, 0, None), member_group))
    self._decode = jax.jit(over_members(
        functools.partial(decode, model=model), (0, 0, 0), member_group))

  def abstract_state(self, members: Member) -> TrainState:
    """The shapes and shardings of `init(members)`, computing nothing."""
    return distributed.with_member_sharding(
        jax.eval_shape(self.init, members), self.mesh)

  def evaluate(self, params, batch_stats, dataset: Dataset, members: Member,
               evalsets: Mapping[str, Any]) -> dict[str, dict[str, np.ndarray]]:
    """{part: {loss name: (E,) values}} for every part the task evaluates.

    `evalsets` maps each part to an object with (E, n) `ids` and `mask`.
    """
    out = {}
    for part in self.task.parts:
      values = self._evaluate(params, batch_stats, dataset, members,
                              evalsets[part].ids, evalsets[part].mask)
      out[part] = distributed.to_host(values)
    return out

  def infer(self, params, batch_stats, dataset: Dataset, members: Member,
            ids: np.ndarray, output: str = "latent") -> np.ndarray:
    """(E, n, ...) outputs of every member for the samples `ids`: the same
    samples (n,), or each member its own (E, n), which infers only what
    each member needs where members need different samples.

    See `infer` for `output`; ids are padded to the evaluation chunk and the
    padding dropped.
    """
    outputs = sorted({o for o, _ in self._infer})
    if output not in outputs:
      raise ValueError(f"output must be one of {outputs}, got {output!r}")
    ids = np.asarray(ids, np.int32)
    if ids.ndim not in (1, 2):
      raise ValueError(f"ids must be (n,) or (members, n), got {ids.shape}")
    n = ids.shape[-1]
    size = -(-n // self.eval_chunk) * self.eval_chunk
    own = ids.ndim == 2
    # Each row padded with its own first ids again, as np.resize pads.
    padded = np.take(ids, np.arange(size) % max(n, 1), axis=-1)
    if own and self.mesh is not None:
      padded = distributed.put_members(padded, self.mesh)
    out = self._infer[output, own](params, batch_stats, dataset, members,
                                   jnp.asarray(padded))
    return distributed.to_host(out)[:, :n]

  def encode(self, params, batch_stats, images: np.ndarray) -> np.ndarray:
    """(E, n, U) latents of every member for edge crops (n, S, S, C) in
    [-1, 1].

    Crops go through in chunks of `eval_chunk`; a last, shorter chunk is
    padded to a power of two, so a few sizes compile once each.
    """
    images = np.asarray(images, np.float32)
    return self._chunked(lambda x: self._encode(params, batch_stats, x),
                         images, axis=0)

  def decode(self, params, batch_stats, z: np.ndarray) -> np.ndarray:
    """(E, n, L, taxels, 3) normalised tactile sequences from each member's
    own latents z (E, n, U)."""
    z = np.asarray(z, np.float32)
    return self._chunked(lambda x: self._decode(params, batch_stats, x), z,
                         axis=1)

  def _chunked(self, fn, x: np.ndarray, axis: int) -> np.ndarray:
    """`fn` over `x` in chunks along `axis` (the output's axis 1)."""
    n, outputs = x.shape[axis], []
    for start in range(0, n, self.eval_chunk):
      chunk = np.take(x, np.arange(start, min(start + self.eval_chunk, n)),
                      axis=axis)
      size = chunk.shape[axis]
      padded = min(self.eval_chunk, 1 << max(size - 1, 0).bit_length())
      if padded > size:
        pad = [(0, 0)] * x.ndim
        pad[axis] = (0, padded - size)
        chunk = np.pad(chunk, pad)
      outputs.append(distributed.to_host(fn(jnp.asarray(chunk)))[:, :size])
    return np.concatenate(outputs, axis=1)


@jax.jit
def keep_best(state: TrainState, validation_loss: jax.Array) -> TrainState:
  """Per member: the current parameters become the best if they validate better."""
  better = validation_loss < state.best_loss

  def pick(new, old):
    return jnp.where(better.reshape(-1, *([1] * (new.ndim - 1))), new, old)

  return state.replace(
      best_params=jax.tree_util.tree_map(pick, state.params, state.best_params),
      best_batch_stats=jax.tree_util.tree_map(pick, state.batch_stats,
                                              state.best_batch_stats),
      best_loss=jnp.where(better, validation_loss, state.best_loss),
      best_epoch=jnp.where(better, state.epoch, state.best_epoch))


def learning_rate_scale(train, steps_per_epoch: int | None
                        ) -> optax.Schedule | None:
  """What the learning rate is multiplied by at each optimiser step, for the
  train section `train`: None for ``lr_schedule`` "constant"; for "cosine",
  0 rising linearly to 1 over ``warmup_steps``, then a cosine decay to 0 at
  the run's last step, ``epochs`` x `steps_per_epoch`.

  `steps_per_epoch` None: the schedule only gives an optimiser state its
  structure (a run restored to evaluate or predict from it), its values
  unused.
  """
  if train.get("lr_schedule", "constant") == "constant":
    return None
  warmup = int(train.warmup_steps)
  total = (warmup + 1 if steps_per_epoch is None
           else int(train.epochs) * int(steps_per_epoch))
  if total <= warmup:
    raise errors.ConfigError(
        f"train.warmup_steps={warmup} is not shorter than the run's "
        f"{total} optimiser steps ({train.epochs} epochs of "
        f"{steps_per_epoch}); lower train.warmup_steps or train more epochs")
  return optax.warmup_cosine_decay_schedule(
      init_value=0.0, peak_value=1.0, warmup_steps=warmup, decay_steps=total,
      end_value=0.0)


def optimizer(config, steps_per_epoch: int | None = None
              ) -> optax.GradientTransformation:
  """The run config's optimiser: Adam at ``train.learning_rate`` (the
  paper's); for the supervised ceiling (model "regression") AdamW with
  ``train.weight_decay``, its hyperparameters in the optimiser state so each
  member can have its own (`Member.hyperparameters`). A schedule
  (`learning_rate_scale`) scales each update after it, which is the same as
  scaling each member's own learning rate."""
  if config.model.name == "regression":
    base = optax.inject_hyperparams(optax.adamw)(
        learning_rate=config.train.learning_rate,
        weight_decay=config.train.weight_decay)
  else:
    base = optax.adam(config.train.learning_rate)
  scale = learning_rate_scale(config.train, steps_per_epoch)
  return base if scale is None else optax.chain(
      base, optax.scale_by_schedule(scale))


def from_config(config, steps_per_epoch: int | None = None) -> Ensemble:
  """The run config's model and optimiser (its ``model`` and ``train``
  sections), jitted over members split across every device of every process
  (`distributed.ensemble_mesh`); `steps_per_epoch` as `learning_rate_scale`
  takes it (needed to train on a schedule)."""
  return Ensemble(models.model_from_config(config.model),
                  optimizer(config, steps_per_epoch),
                  config.train.batch_size, config.train.eval_chunk,
                  config.train.member_group, distributed.ensemble_mesh(),
                  config.train.latent_decorrelation,
                  config.train.spectral_loss,
                  config.train.get("target_average", "trial"),
                  config.train.get("augment", "none"))

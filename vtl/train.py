"""Training an ensemble: members from a dataset, the epoch loop, resume.

`train(config, workdir, data)` builds the ensemble's members (seeds x
held-out-material splits), trains them with `vtl.ensemble`, evaluates every
`eval_every` epochs (keeping each member's best parameters by validation
loss), checkpoints with orbax every `checkpoint_every` epochs, and resumes
from the last checkpoint when rerun. `load_run` reads a trained run back.
Nothing loops over members in Python. The main job (`vtl.main`) chains
training and the latent-space evaluation.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import pathlib
import time
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import tqdm

from vtl import configuration
from vtl import data as data_lib
from vtl import defaults
from vtl import distributed
from vtl import ensemble as ensemble_lib
from vtl import metrics
from vtl import preprocess
from vtl import properties as properties_lib
from vtl import rundir
from vtl.data import splits as splits_lib
from vtl.ensemble import Dataset
from vtl.ensemble import Ensemble
from vtl.ensemble import EvalSet
from vtl.ensemble import Member
from vtl.ensemble import TrainState
from vtl.ensemble import keep_best
from vtl.errors import ConfigError
from vtl.rundir import FinishedRun
from vtl.rundir import MemberRecord

log = logging.getLogger("vtl")


class NonFiniteLossError(FloatingPointError):
  """A member's loss became NaN or infinite; the message names it."""


def _sample_ids(trials: np.ndarray, crops: int) -> np.ndarray:
  return (trials[:, None] * crops + np.arange(crops)).reshape(-1).astype(np.int32)


def _pad(rows: Sequence[np.ndarray], multiple: int = 1) -> tuple[np.ndarray, np.ndarray]:
  """Stacks ragged rows of ids, each repeated to a common length, and a mask
  of the original entries (an empty row becomes masked zeros). Evaluation
  sets only: training sets are of equal size (`check_equal_training_sets`)."""
  length = max(1, max(len(r) for r in rows))
  length = math.ceil(length / multiple) * multiple
  ids = np.stack([np.resize(r if len(r) else np.zeros(1), length)
                  for r in rows]).astype(np.int32)
  mask = np.stack([np.arange(length) < len(r) for r in rows])
  return ids, mask


def regression_targets(properties: np.ndarray,
                       property_names: Sequence[str],
                       fitted_on: np.ndarray,
                       scored: np.ndarray | None = None) -> np.ndarray:
  """The supervised ceiling's targets: (M, T) float32 `SUPERVISED_TARGETS`.

  Each property (in log space for `SUPERVISED_LOG_TARGETS`) standardised by
  its mean and standard deviation over the materials `fitted_on` (M,) bool;
  rows of materials neither `fitted_on` nor `scored` (M,) bool are NaN, and
  their values are never read. All NaN when the data lack a target's ground
  truth (`check_config` refuses training a regression on them).
  """
  names = defaults.SUPERVISED_TARGETS
  fitted_on = np.asarray(fitted_on, bool)
  rows = fitted_on | (np.zeros_like(fitted_on) if scored is None
                      else np.asarray(scored, bool))
  out = np.full((len(fitted_on), len(names)), np.nan, np.float32)
  if not set(names) <= set(property_names) or not fitted_on.any():
    return out
  values = np.asarray(properties, np.float64)[
      :, [list(property_names).index(n) for n in names]][rows]
  if not np.all(np.isfinite(values)):
    return out
  logged = [n in defaults.SUPERVISED_LOG_TARGETS for n in names]
  if np.any(values[:, logged] <= 0):
    return out
  values[:, logged] = np.log(values[:, logged])
  fit = values[fitted_on[rows]]
  std = fit.std(axis=0)
  out[rows] = (values - fit.mean(axis=0)) / np.where(std > 0, std, 1.0)
  return out


class UnevenSplitsError(ConfigError):
  """The splits hold different numbers of training trials (see
  `check_equal_training_sets`)."""


def check_equal_training_sets(data: data_lib.VisuoTactileData) -> None:
  """Refuses splits whose training sets differ in size.

  Every member steps through `len(train) // batch_size` batches of its own
  samples, in one program for all members, so members must hold equally
  many: padding a shorter split by repeating its samples would train that
  member on duplicates, and on another number of steps than it would get
  alone.

  Raises:
    UnevenSplitsError: naming each split's training trial count.
  """
  counts = {s.name: len(data.indices(s, "train")) for s in data.splits}
  if len(set(counts.values())) > 1:
    listed = ", ".join(f"{name}: {n}" for name, n in counts.items())
    raise UnevenSplitsError(
        f"the splits hold different numbers of training trials ({listed}); "
        "an ensemble trains every member on as many samples as the others. "
        "Give every material the same number of training trials (drop the "
        "extra recordings), or train the splits as separate runs "
        "(data.split.count=1 with another data.split.seed each)")


def material_mean_targets(data: data_lib.VisuoTactileData,
                          split: int | splits_lib.MaterialSplit,
                          target: str) -> np.ndarray:
  """(M, L * taxels * channels) each material's `target` averaged over its
  training-role trials, scaled with split `split`'s tactile scale (a
  `MaterialSplit` or its position in `data.splits`)."""
  scale = (data.splits[split] if isinstance(split, int) else split).scale
  train = data.role == splits_lib.TRAIN
  values = np.asarray(preprocess.tactile_target(data.tactile, scale, target))
  missing = [int(data.material_ids[m]) for m in range(len(data.material_ids))
             if not np.any(train & (data.material == m))]
  if missing:
    raise ValueError(f"materials {missing} have no training-role trials; "
                     "lower data.validation_trials or data.test_trials")
  return np.stack([values[train & (data.material == m)].mean(axis=0).ravel()
                   for m in range(len(data.material_ids))])


def split_channel_weights(data: data_lib.VisuoTactileData,
                          split: int | splits_lib.MaterialSplit, target: str,
                          weighting: str) -> np.ndarray:
  """(C,) `ensemble.channel_weights` of `target`'s channels from the mean
  targets of split `split`'s known materials (their training trials)."""
  split = data.splits[split] if isinstance(split, int) else split
  means = material_mean_targets(data, split, target)[split.known]
  channels = len(defaults.TARGET_CHANNELS[target])
  return ensemble_lib.channel_weights(means.reshape(len(means), -1, channels),
                                      weighting)


def target_latents(data: data_lib.VisuoTactileData,
                   split: int | splits_lib.MaterialSplit, target: str,
                   components: int, channel_weighting: str = "uniform",
                   channels: Sequence[str] = ()) -> np.ndarray:
  """(M, k) the material mean targets' projections on their first k =
  min(`components`, known materials) principal axes, fitted on split
  `split`'s known materials only: the least-squares k-unit code of the
  means, each channel weighted as the loss weighs it
  (`split_channel_weights` for a `channel_weighting` other than
  "uniform"), of the target's `channels` only (names of
  `defaults.TARGET_CHANNELS`; empty: all)."""
  split = data.splits[split] if isinstance(split, int) else split
  names = defaults.TARGET_CHANNELS[target]
  means = material_mean_targets(data, split, target)
  means = means.reshape(len(means), -1, len(names))
  if channel_weighting != "uniform":
    means = means * np.sqrt(split_channel_weights(data, split, target,
                                                  channel_weighting))
  if channels:
    unknown = sorted(set(channels) - set(names))
    if unknown:
      raise ValueError(f"{target!r} has no channels {unknown}; its channels "
                       f"are {list(names)}")
    means = means[..., [c for c, n in enumerate(names) if n in channels]]
  means = means.reshape(len(means), -1)
  mean, axes = metrics.fit_pca(means[split.known], components)
  return (means - mean) @ axes.T


def proxy_code(data: data_lib.VisuoTactileData, hardness: str = "taxels",
               trials: str = "train", relief: str = "product") -> np.ndarray:
  """(M, 4) the paper's tactile proxies of each material's recordings
  (`defaults.proxy_names(relief)`: z oscillations, largest |z|, largest
  |y| and the product of the first two, or the relief's z range), the
  mean over its training-role trials (`trials` "train") or all its trials
  ("all"; `defaults.PROXY_TRIALS`), the largest |z| and the fourth read as
  `hardness` and `relief` say (`vtl.properties.paper_proxies`), in the fit
  space the evaluation's proxy reference has (`vtl.properties.TRANSFORMS`:
  log1p, each a count or a magnitude >= 0 spread over orders of
  magnitude). No labels: computed from the recordings, as a tactile
  target's code is."""
  if trials not in defaults.PROXY_TRIALS:
    raise ConfigError(f"proxy trials={trials!r}: choose from "
                      f"{defaults.PROXY_TRIALS}")
  rows = (data.role == splits_lib.TRAIN if trials == "train"
          else np.ones(len(data.role), bool))
  names = defaults.proxy_names(relief)
  return properties_lib.to_fit_space(
      [properties_lib.transform_for("proxies", n) for n in names],
      properties_lib.material_proxies(data.tactile, data.noise, data.material,
                                      len(data.material_ids), rows, hardness,
                                      relief),
      [f"proxy {n}" for n in names])


def split_regression_targets(data: data_lib.VisuoTactileData,
                             split: splits_lib.MaterialSplit, target: str,
                             components: int,
                             channel_weighting: str = "uniform",
                             whiten: bool = True,
                             channels: Sequence[str] = (),
                             weights: Sequence[float] = (),
                             proxy_hardness: str = "taxels",
                             proxy_trials: str = "train",
                             proxy_relief: str = "product") -> np.ndarray:
  """(M, T) float32 what a regression member of split `split` fits
  (`train.regression_target`), NaN outside its known and unknown materials.

  "properties": `regression_targets`, the ground truth (the supervised
  ceiling). "proxies" (`defaults.PROXIES`): no labels, `proxy_code` (of
  `proxy_hardness`, `proxy_trials` and `proxy_relief`; its `channels`,
  proxies' names, only; empty: all), each standardised on the known
  materials (`components` and `channel_weighting` do not apply). A tactile
  target's name: no labels, the first `components`
  principal components of the materials' mean target (`target_latents` of
  its `channels`, fitted on the known materials), each standardised by its
  standard deviation over the known materials, as the properties are
  (`whiten`);
  else all divided by the first's, so the squared error weighs them as the
  target's own reconstruction error does. Then each column is scaled by
  the square root of its entry of `weights` (empty: none), so its squared
  error counts that many times (`train.regression_weights`).
  """
  if target == "properties":
    return _weighted(regression_targets(data.properties, data.property_names,
                                        split.known, split.unknown), weights)
  if target == defaults.PROXIES:
    code = proxy_code(data, proxy_hardness, proxy_trials, proxy_relief)
    if channels:
      names = defaults.proxy_names(proxy_relief)
      code = code[:, [names.index(c) for c in channels]]
    code = code - code[split.known].mean(axis=0)
  else:  # principal components, centred on the known materials
    code = target_latents(data, split, target, components,
                          channel_weighting, channels)
  std = code[split.known].std(axis=0)
  if not whiten:
    std = np.full_like(std, std[0])
  out = np.full(code.shape, np.nan, np.float32)
  rows = split.known | split.unknown
  out[rows] = code[rows] / np.where(std > 0, std, 1.0)
  return _weighted(out, weights)


def _weighted(targets: np.ndarray, weights: Sequence[float]) -> np.ndarray:
  """(M, T) `targets` with column t scaled by sqrt(weights[t]), so its
  squared error counts weights[t] times (empty `weights`: as they are).

  Raises:
    ConfigError: `weights` not one finite number > 0 per column.
  """
  if not len(weights):
    return targets
  weights = np.asarray(weights, np.float64)
  if (weights.shape != (targets.shape[1],) or not np.all(np.isfinite(weights))
      or np.any(weights <= 0)):
    raise ConfigError(
        f"train.regression_weights={tuple(weights.tolist())!r}: must be one "
        f"finite number > 0 per regression target, and there are "
        f"{targets.shape[1]}")
  return (targets * np.sqrt(weights)).astype(np.float32)


# `split_regression_targets`' arguments of the supervised ceiling's members.
GROUND_TRUTH_CODE = {"target": "properties", "components": 0}


def regression_code(config: ml_collections.ConfigDict) -> dict[str, Any]:
  """`split_regression_targets`' arguments after `split` for a run's
  `config`: what its regression members fit (`train.regression_target`,
  model.num_targets components, train.channel_weighting,
  train.regression_whiten, train.regression_channels,
  train.regression_weights and the proxies' reading), defaults for fields
  a run written before them lacks."""
  return dict(target=config.train.get("regression_target", "properties"),
              components=int(config.model.get("num_targets", 0)),
              channel_weighting=config.train.get("channel_weighting",
                                                 "uniform"),
              whiten=bool(config.train.get("regression_whiten", True)),
              channels=tuple(config.train.get("regression_channels", ())),
              weights=tuple(config.train.get("regression_weights", ())),
              proxy_hardness=config.train.get("regression_proxy_hardness",
                                              "taxels"),
              proxy_trials=config.train.get("regression_proxy_trials",
                                            "train"),
              proxy_relief=config.train.get("regression_proxy_relief",
                                            "product"))


def make_members(data: data_lib.VisuoTactileData, seeds: int, seed: int,
                 eval_chunk: int, channel_weighting: str = "uniform",
                 tactile_target: str = "sequence",
                 regression: dict[str, Any] | None = None,
                 key_stream: int = 0
                 ) -> tuple[Member, dict[str, EvalSet], list[MemberRecord]]:
  """Members for every (split, seed) pair, their evaluation sets and records.

  Member (seed s, split k) draws its initialisation and batch order from
  ``key(seed)`` with s and k folded in; `key_stream` > 0 folds it in first
  (`train.key_stream`): the same members, started and shuffled elsewhere.

  `channel_weighting` other than "uniform" gives each member the weights of
  its reconstruction target's (`tactile_target`) channels from its known
  materials' mean targets (`ensemble.channel_weights`). Each member's
  regression targets are `split_regression_targets(**regression)` (None:
  the ground truth, the ceiling's; `regression_code` of a config)."""
  regression = regression or GROUND_TRUTH_CODE
  crops = data.edges.shape[1]
  base = jax.random.key(seed)
  if key_stream:
    base = jax.random.fold_in(base, key_stream)
  keys, train, scales, classes, targets, records = [], [], [], [], [], []
  weights = []
  parts = {p: [] for p in ensemble_lib.EVALUATED_PARTS}
  for k, split in enumerate(data.splits):
    known_ids = data.material_ids[split.known]
    class_of = np.full(len(data.material_ids), -1, np.int32)
    class_of[split.known] = np.arange(split.known.sum())
    # Standardised on the known materials; the unknown ones are scored where
    # the split holds them out of a known set's cross-validation fold.
    split_targets = split_regression_targets(data, split, **regression)
    split_weights = None  # the paper's uniform MSE
    if channel_weighting != "uniform":
      split_weights = split_channel_weights(data, split, tactile_target,
                                            channel_weighting)
      log.info("split %s: target channel weights %s", split.name,
               " ".join(f"{w:.3f}" for w in split_weights))
    for s in range(seeds):
      keys.append(jax.random.fold_in(jax.random.fold_in(base, s), k))
      train.append(_sample_ids(data.indices(split, "train"), crops))
      for p in parts:
        parts[p].append(_sample_ids(data.indices(split, p), crops))
      scales.append(split.scale)
      classes.append(class_of)
      targets.append(split_targets)
      weights.append(split_weights)
      records.append(MemberRecord(
          len(records), s, split.name, tuple(int(i) for i in known_ids),
          split.scale, None if split_weights is None
          else tuple(float(w) for w in split_weights)))
  check_equal_training_sets(data)
  init_keys, data_keys = zip(*(jax.random.split(key) for key in keys))
  members = Member(
      init_key=jnp.stack(init_keys), data_key=jnp.stack(data_keys),
      train=jnp.asarray(np.stack(train)),
      scale=preprocess.TactileScale(
          jnp.asarray(np.stack([sc.center for sc in scales])),
          jnp.asarray(np.stack([sc.half_range for sc in scales]))),
      classes=jnp.asarray(np.stack(classes)),
      targets=jnp.asarray(np.stack(targets)),
      channel_weights=(None if split_weights is None
                       else jnp.asarray(np.stack(weights))))
  evalsets = {p: EvalSet(*_pad(parts[p], eval_chunk)) for p in parts}
  return members, evalsets, records


def device_dataset(data: data_lib.VisuoTactileData) -> Dataset:
  """The arrays every member reads, on device; `material_trials` lists each
  material's training-role trials (what a material-averaged target means)."""
  return Dataset(edges=jnp.asarray(data.edges), tactile=jnp.asarray(data.tactile),
                 material=jnp.asarray(data.material),
                 material_trials=jnp.asarray(ensemble_lib.material_trials(
                     data.material, data.role == splits_lib.TRAIN)))


def check_config(config: ml_collections.ConfigDict,
                 data: data_lib.VisuoTactileData) -> None:
  """Config choices that must agree with each other and with the data,
  after each field's range (`vtl.configuration.validate`).

  Raises:
    vtl.errors.ConfigError: naming the fields and what to change.
  """
  configuration.validate(config)
  # The channels follow data.edges.operator, which `validate` checks
  # against model.image_channels; the side depends on data.crops.resize.
  side = data.edges.shape[-2]
  if config.model.image_size != side:
    raise ConfigError(f"model.image_size={config.model.image_size} but the data's "
                     f"edge crops are {side} px; set model.image_size={side} or "
                     "data.crops.resize to the model's input size")
  taxels = math.prod(config.model.taxel_layout)
  if data.tactile.shape[2] != taxels:
    raise ConfigError(f"the data has {data.tactile.shape[2]} taxels but "
                     f"model.taxel_layout {tuple(config.model.taxel_layout)} "
                     f"has {taxels}")
  if config.model.name == "classification":
    known = {int(s.known.sum()) for s in data.splits}
    if known != {config.model.num_classes}:
      raise ConfigError(f"model.num_classes={config.model.num_classes} but the "
                       f"splits have {sorted(known)} known materials")
  target = config.train.get("regression_target", "properties")
  if config.model.name == "regression" and target == defaults.PROXIES:
    size = (len(config.train.get("regression_channels", ()))
            or defaults.PROXY_CODE_SIZE)
    if config.model.num_targets != size:
      raise ConfigError(
          f"model.num_targets={config.model.num_targets}: the "
          f"{defaults.PROXIES!r} code of train.regression_channels="
          f"{tuple(config.train.get('regression_channels', ()))} has {size} "
          "components")
  elif config.model.name == "regression" and target != "properties":
    for split in data.splits:
      if split.known.sum() <= config.model.num_targets:
        raise ConfigError(
            f"model.num_targets={config.model.num_targets} principal "
            f"components of {target!r} need more known materials than "
            f"that; split {split.name} has {int(split.known.sum())} (the "
            "distilled encoder's cross-validation fold keeps 1 - "
            "1/evaluation.supervised_folds of them): lower "
            "evaluation.distilled_components (0 takes model.latent_dim)")
  elif config.model.name == "regression":
    for split in data.splits:
      targets = regression_targets(data.properties, data.property_names,
                                   split.known)
      if not np.all(np.isfinite(targets[split.known])):
        raise ConfigError(
            f"model regression (the supervised baseline) needs the ground "
            f"truth {list(defaults.SUPERVISED_TARGETS)} of every known "
            f"material, finite, {list(defaults.SUPERVISED_LOG_TARGETS)} > 0; "
            f"split {split.name} of {data.info.get('dataset', 'the data')} "
            f"(properties {list(data.property_names)}) has not. Remove "
            "'supervised' from evaluation.baselines for this dataset")
  check_equal_training_sets(data)
  samples = min(len(data.indices(s, "train")) for s in data.splits) * data.edges.shape[1]
  if samples < config.train.batch_size:
    raise ConfigError(f"train.batch_size={config.train.batch_size} exceeds the "
                     f"{samples} training samples of a split")


class _TensorBoard:
  """Each evaluation's losses as TensorBoard scalars, one series per member."""

  def __init__(self, directory: pathlib.Path):
    self.directory, self._writer = directory, None

  def write(self, records: Sequence[Mapping]) -> None:
    if self._writer is None:
      from tensorboardX import SummaryWriter  # noqa: PLC0415  only when logging
      self._writer = SummaryWriter(str(self.directory))
    for record in records:
      for key, value in record.items():
        if key not in ("epoch", "member", "seed", "split"):
          self._writer.add_scalar(f"{key}/member_{record['member']}", value,
                                  record["epoch"])
    self._writer.flush()

  def close(self) -> None:
    if self._writer is not None:
      self._writer.close()


def _records(epoch: int, member_records: Sequence[MemberRecord],
             train_loss: np.ndarray,
             metrics: Mapping[str, Mapping[str, np.ndarray]],
             state: TrainState) -> list[dict]:
  """metrics.jsonl's records of one evaluation, one per member."""
  records = []
  best_epoch, best_loss = distributed.to_host((state.best_epoch, state.best_loss))
  for member in member_records:
    i = member.index
    record = {"epoch": epoch, "member": i, "seed": member.seed,
              "split": member.split, "train_loss": float(train_loss[i]),
              "best_epoch": int(best_epoch[i]),
              "best_validation_loss": float(best_loss[i])}
    for part, values in metrics.items():
      for name, value in values.items():
        record[f"{part}_{name}"] = float(value[i])
    records.append(record)
  return records


@dataclasses.dataclass
class TrainResult:
  """What `train` hands back: the trained run and how its training went.

  Attributes:
    run: the ensemble, its state and members.
    metrics: the last evaluation's records.
    timings: wall seconds of each epoch's training call (the first includes
      compilation) and of each evaluation.
    best_metrics: {part: {loss: (E,)}} of each member's best parameters,
      from the evaluation that made them the best; None when that evaluation
      ran before this call (a resumed run) for some member.
  """
  run: FinishedRun
  metrics: list[dict]
  timings: dict[str, list[float]]
  best_metrics: dict[str, dict[str, np.ndarray]] | None = None


class BestMetrics:
  """Each member's losses at its best evaluation so far.

  The evaluation that makes a member's parameters its best has just scored
  exactly those parameters, so keeping its losses spares evaluating the
  best parameters again after training.
  """

  def __init__(self, members: int):
    self.epoch = np.full(members, -1)  # whose losses are held, per member
    self.metrics: dict[str, dict[str, np.ndarray]] = {}

  def update(self, metrics: Mapping[str, Mapping[str, np.ndarray]],
             state: TrainState) -> None:
    """Takes `metrics` (of `state`'s current parameters) for the members
    whose best parameters they now are."""
    best_epoch, epoch = distributed.to_host((state.best_epoch, state.epoch))
    improved = best_epoch == epoch
    for part, values in metrics.items():
      held = self.metrics.setdefault(part, {})
      for name, value in values.items():
        old = held.get(name, np.full(len(improved), np.nan, np.float32))
        held[name] = np.where(improved, value, old)
    self.epoch = np.where(improved, epoch, self.epoch)

  def of(self, state: TrainState) -> dict[str, dict[str, np.ndarray]] | None:
    """The held losses if they are of every member's best parameters in
    `state`, else None."""
    if not np.array_equal(self.epoch, distributed.to_host(state.best_epoch)):
      return None
    return {part: dict(values) for part, values in self.metrics.items()}


def train(config: ml_collections.ConfigDict, workdir: str | pathlib.Path,
          data: data_lib.VisuoTactileData, allow_config_change: bool = False,
          progress: bool = True) -> TrainResult:
  """Trains the config's ensemble on `data`, resuming from `workdir` if it can.

  Raises:
    NonFiniteLossError: naming the member (seed, split) and epoch whose loss
      is NaN or infinite; checkpoints of earlier epochs stay.
    vtl.rundir.ConfigMismatchError: when `workdir` holds a run of another
      config.
  """
  check_config(config, data)
  run_dir = rundir.RunDir(workdir)
  run_dir.check_config(config, allow_config_change)
  distributed.barrier("vtl: config checked")  # before process 0 rewrites it
  # Before anything is written: building it checks the schedule against the
  # data's steps per epoch.
  ensemble, members, evalsets, member_records = build_ensemble(config, data)
  mesh = ensemble.mesh
  writes = distributed.is_main_process()
  if writes:
    run_dir.start(config)
  if writes:
    run_dir.write_members(member_records)
  dataset = distributed.put_replicated(device_dataset(data), mesh)
  log.info("ensemble of %d members (%d seed(s) x %d split(s)), %s, on %d "
           "device(s)", len(member_records), config.seeds, len(data.splits),
           type(ensemble.model).__name__, mesh.size)

  checkpoints = run_dir.checkpoint_manager(config.train.keep_checkpoints)
  tensorboard = _TensorBoard(run_dir.tensorboard_dir)
  # A damaged latest checkpoint: resume from the one before (process 0 sets
  # it aside; everyone then sees the same checkpoints).
  state, damaged = rundir.restore_intact(
      checkpoints, ensemble.abstract_state(members),
      run_dir.damaged_checkpoints_dir if writes else None)
  distributed.barrier("vtl: checkpoints restored")
  if damaged and not writes:
    checkpoints.reload()
  start = 0 if state is None else int(distributed.to_host(state.epoch)[0])
  if state is None:
    state = ensemble.init(members)
  elif writes:
    run_dir.truncate_metrics(start)
  if start:
    log.info("resuming from the checkpoint of epoch %d", start)
  epochs = config.train.epochs
  records: list[dict] = []
  bar = tqdm.tqdm(total=epochs, initial=start,
                  disable=not progress or not writes,
                  desc="training", unit="epoch")
  timings = {"epochs_s": [], "evaluations_s": []}
  best_metrics = BestMetrics(len(member_records))
  try:
    for epoch in range(start + 1, epochs + 1):
      tick = time.perf_counter()
      state, train_loss = ensemble.epoch(state, dataset, members)
      train_loss = distributed.to_host(train_loss)
      timings["epochs_s"].append(time.perf_counter() - tick)
      bad = np.flatnonzero(~np.isfinite(train_loss))
      if len(bad):
        who = ", ".join(f"member {i} (seed {member_records[i].seed}, split "
                        f"{member_records[i].split})" for i in bad)
        raise NonFiniteLossError(
            f"non-finite training loss at epoch {epoch} for {who}; the run "
            "stopped, checkpoints of earlier epochs are kept in "
            f"{run_dir.checkpoints_dir}")
      last = epoch == epochs
      if epoch % config.train.eval_every == 0 or last:
        tick = time.perf_counter()
        metrics = ensemble.evaluate(state.params, state.batch_stats, dataset,
                                    members, evalsets)
        state = keep_best(state, distributed.put_members(
            metrics["validation"]["loss"], mesh))
        best_metrics.update(metrics, state)
        timings["evaluations_s"].append(time.perf_counter() - tick)
        records = _records(epoch, member_records, train_loss, metrics, state)
        if writes:
          run_dir.append_metrics(records)
          tensorboard.write(records)
      if epoch % config.train.checkpoint_every == 0 or last:
        rundir.save_checkpoint(checkpoints, epoch, state)
      bar.update(1)
      bar.set_postfix(train_loss=f"{train_loss.mean():.4f}",
                      **({"val_loss": f"{np.mean([r['validation_loss'] for r in records]):.4f}"}
                         if records else {}))
  finally:
    bar.close()
    checkpoints.wait_until_finished()
    checkpoints.close()
    tensorboard.close()
  run = FinishedRun(config, state, member_records, ensemble, dataset, members,
                    evalsets, int(distributed.to_host(state.epoch)[0]))
  return TrainResult(run, records, timings, best_metrics.of(state))


def steps_per_epoch(members: Member, batch_size: int) -> int:
  """Optimiser steps in an epoch of every member (`ensemble.epoch_batches`:
  the last incomplete batch is dropped)."""
  return int(members.train.shape[-1]) // batch_size


def build_ensemble(config: ml_collections.ConfigDict,
                   data: data_lib.VisuoTactileData
                   ) -> tuple[Ensemble, Member, dict[str, EvalSet],
                              list[MemberRecord]]:
  """The config's jitted ensemble and its members on `data` (no state yet)."""
  members, evalsets, member_records = make_members(
      data, config.seeds, config.seed, config.train.eval_chunk,
      # Only a reconstruction's loss weighs target channels.
      (config.train.get("channel_weighting", "uniform")
       if config.model.name == "visuo_tactile" else "uniform"),
      config.model.get("tactile_target", "sequence"), regression_code(config),
      config.train.get("key_stream", 0))
  ensemble = ensemble_lib.from_config(
      config, steps_per_epoch(members, config.train.batch_size))
  mesh = ensemble.mesh
  if "candidates" in config.train:
    members, evalsets, member_records = with_candidates(
        members, evalsets, member_records, config.train.candidates)
  members = distributed.put_members(members, mesh)
  evalsets = {p: EvalSet(*distributed.put_members((e.ids, e.mask), mesh))
              for p, e in evalsets.items()}
  return ensemble, members, evalsets, member_records


def candidate_settings(candidates: Mapping) -> list[dict[str, float]]:
  """Every {learning_rate, weight_decay} of a grid
  {learning_rates: (...), weight_decays: (...)}, learning rate major."""
  return [{"learning_rate": float(lr), "weight_decay": float(wd)}
          for lr in candidates["learning_rates"]
          for wd in candidates["weight_decays"]]


def with_candidates(members: Member, evalsets: Mapping[str, EvalSet],
                    records: Sequence[MemberRecord], candidates: Mapping
                    ) -> tuple[Member, dict[str, EvalSet], list[MemberRecord]]:
  """Each member once per `candidate_settings(candidates)`, as member
  `i * C + c` with candidate c's optimiser hyperparameters; its record's
  split is suffixed ``/c<c>``. Everything else (keys, samples) as member i."""
  settings = candidate_settings(candidates)
  count = len(settings)
  tiled = jax.tree_util.tree_map(lambda x: jnp.repeat(x, count, axis=0),
                                 members)
  tiled = tiled.replace(hyperparameters={
      name: jnp.asarray(np.tile([s[name] for s in settings], len(records)),
                        jnp.float32)
      for name in settings[0]})
  sets = {p: EvalSet(np.repeat(e.ids, count, axis=0),
                     np.repeat(e.mask, count, axis=0))
          for p, e in evalsets.items()}
  tiled_records = [dataclasses.replace(r, index=r.index * count + c,
                                       split=f"{r.split}/c{c}")
                   for r in records for c in range(count)]
  return tiled, sets, tiled_records


def best_loss_summary(best: Mapping[str, Mapping[str, np.ndarray]],
                      best_epoch: np.ndarray) -> dict:
  """best_losses.json's content: each loss's mean, std and per-member
  values, and each member's best epoch."""
  summary = {part: {name: {"mean": float(np.mean(v)), "std": float(np.std(v)),
                           "per_member": [float(x) for x in v]}
                    for name, v in values.items()}
             for part, values in best.items()}
  summary["best_epoch"] = [int(e) for e in best_epoch]
  return summary


def best_losses(result: TrainResult) -> dict[str, dict[str, np.ndarray]]:
  """{part: {loss: (E,)}} of every member's best parameters: kept from
  training (`BestMetrics`), or evaluated where a resume lost them."""
  if result.best_metrics is not None:
    return result.best_metrics
  run = result.run
  return run.ensemble.evaluate(run.state.best_params,
                               run.state.best_batch_stats, run.dataset,
                               run.members, run.evalsets)


def load_run(workdir: str | pathlib.Path,
             data: data_lib.VisuoTactileData | None = None,
             config: ml_collections.ConfigDict | None = None,
             set_aside_damaged: bool = False) -> FinishedRun:
  """Reads a run's config and latest intact checkpoint from `workdir`,
  writing nothing unless `set_aside_damaged` (for a caller holding the
  workdir's lock): then later checkpoints that do not restore move to
  damaged_checkpoints/.

  Raises:
    vtl.rundir.RunNotFoundError: without config.json or without a checkpoint.
    vtl.rundir.CheckpointError: no checkpoint restores.
  """
  run_dir = rundir.RunDir(workdir)
  config = run_dir.read_config() if config is None else config
  data = load_data(config) if data is None else data
  check_config(config, data)
  ensemble, members, evalsets, member_records = build_ensemble(config, data)
  state, _ = run_dir.restore_state(ensemble, members, set_aside_damaged)
  epochs_done = int(distributed.to_host(state.epoch)[0])
  dataset = distributed.put_replicated(device_dataset(data), ensemble.mesh)
  return FinishedRun(config, state, member_records, ensemble, dataset, members,
                     evalsets, epochs_done)


def load_data(config: ml_collections.ConfigDict) -> data_lib.VisuoTactileData:
  """The config's dataset, in memory."""
  return data_lib.load(config.data,
                       num_taxels=math.prod(config.model.taxel_layout))

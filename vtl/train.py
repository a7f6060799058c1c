"""Training runs: members from a dataset, the epoch loop, a run's files.

`train_and_evaluate(config, workdir)` is the main job: load the data, build
the ensemble's members (seeds x held-out-material splits), train it with
`vtl.ensemble`, evaluate every `eval_every` epochs (keeping each member's best
parameters by validation loss), checkpoint with orbax every
`checkpoint_every` epochs, and resume from the last checkpoint when rerun.
Nothing loops over members in Python.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import pathlib
import time
from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import optax
import orbax.checkpoint as ocp
import tqdm

from vtl import configuration
from vtl import data as data_lib
from vtl import distributed
from vtl import models
from vtl.ensemble import PARTS
from vtl.ensemble import Dataset
from vtl.ensemble import Ensemble
from vtl.ensemble import Member
from vtl.ensemble import TrainState
from vtl.ensemble import keep_best

log = logging.getLogger("vtl")


@dataclasses.dataclass(frozen=True)
class EvalSet:
  """Per-member sample ids of one evaluation part, padded, with a mask.

  ids and mask are (E, n); n is a multiple of the evaluation chunk.
  """
  ids: np.ndarray
  mask: np.ndarray


@dataclasses.dataclass(frozen=True)
class MemberInfo:
  """Who a member is, for logs and files."""
  index: int
  seed: int
  split: str
  known: tuple[int, ...]  # material ids trained on
  scale_center: tuple[float, ...]
  scale_half_range: tuple[float, ...]


# ----------------------------------------------------------------------------
# Host side: members from a dataset, the run loop, files.


class NonFiniteLossError(FloatingPointError):
  """A member's loss became NaN or infinite; the message names it."""


class ConfigMismatchError(ValueError):
  """The workdir holds a run of another config."""


def _sample_ids(trials: np.ndarray, crops: int) -> np.ndarray:
  return (trials[:, None] * crops + np.arange(crops)).reshape(-1).astype(np.int32)


def _pad(rows: Sequence[np.ndarray], multiple: int = 1) -> tuple[np.ndarray, np.ndarray]:
  """Stacks ragged rows of ids, each repeated to a common length, and a mask
  of the original entries (an empty row becomes masked zeros)."""
  length = max(1, max(len(r) for r in rows))
  length = math.ceil(length / multiple) * multiple
  ids = np.stack([np.resize(r if len(r) else np.zeros(1), length)
                  for r in rows]).astype(np.int32)
  mask = np.stack([np.arange(length) < len(r) for r in rows])
  return ids, mask


def make_members(data: data_lib.VisuoTactileData, seeds: int, seed: int,
                 eval_chunk: int) -> tuple[Member, dict[str, EvalSet],
                                           list[MemberInfo]]:
  """Members for every (split, seed) pair, their evaluation sets and descriptions."""
  crops = data.edges.shape[1]
  base = jax.random.key(seed)
  keys, train, centers, ranges, classes, infos = [], [], [], [], [], []
  parts = {p: [] for p in PARTS}
  for k, split in enumerate(data.splits):
    known_ids = data.material_ids[split.known]
    class_of = np.full(len(data.material_ids), -1, np.int32)
    class_of[split.known] = np.arange(split.known.sum())
    for s in range(seeds):
      keys.append(jax.random.fold_in(jax.random.fold_in(base, s), k))
      train.append(_sample_ids(data.indices(split, "train"), crops))
      for p in PARTS:
        parts[p].append(_sample_ids(data.indices(split, p), crops))
      centers.append(split.scale.center)
      ranges.append(split.scale.half_range)
      classes.append(class_of)
      infos.append(MemberInfo(len(infos), s, split.name,
                              tuple(int(i) for i in known_ids),
                              tuple(float(c) for c in split.scale.center),
                              tuple(float(r) for r in split.scale.half_range)))
  if len({len(t) for t in train}) > 1:
    log.warning("members have different numbers of training samples %s; "
                    "shorter ones repeat samples to the longest",
                    sorted({len(t) for t in train}))
  init_keys, data_keys = zip(*(jax.random.split(key) for key in keys))
  members = Member(init_key=jnp.stack(init_keys), data_key=jnp.stack(data_keys),
                   train=jnp.asarray(_pad(train)[0]),
                   center=jnp.asarray(np.stack(centers)),
                   half_range=jnp.asarray(np.stack(ranges)),
                   classes=jnp.asarray(np.stack(classes)))
  evalsets = {p: EvalSet(*_pad(parts[p], eval_chunk)) for p in PARTS}
  return members, evalsets, infos


def device_dataset(data: data_lib.VisuoTactileData) -> Dataset:
  return Dataset(edges=jnp.asarray(data.edges), tactile=jnp.asarray(data.tactile),
                 material=jnp.asarray(data.material))


def check_config(config: ml_collections.ConfigDict,
                 data: data_lib.VisuoTactileData) -> None:
  """Config choices that must agree with each other and with the data."""
  side = data.edges.shape[-1]
  if config.model.image_size != side:
    raise ValueError(f"model.image_size={config.model.image_size} but the data's "
                     f"edge crops are {side} px; set model.image_size={side} or "
                     "data.crops.resize to the model's input size")
  taxels = math.prod(config.model.taxel_layout)
  if data.tactile.shape[2] != taxels:
    raise ValueError(f"the data has {data.tactile.shape[2]} taxels but "
                     f"model.taxel_layout {tuple(config.model.taxel_layout)} "
                     f"has {taxels}")
  if config.model.name == "classification":
    known = {int(s.known.sum()) for s in data.splits}
    if known != {config.model.num_classes}:
      raise ValueError(f"model.num_classes={config.model.num_classes} but the "
                       f"splits have {sorted(known)} known materials")
  samples = min(len(data.indices(s, "train")) for s in data.splits) * data.edges.shape[1]
  if samples < config.train.batch_size:
    raise ValueError(f"train.batch_size={config.train.batch_size} exceeds the "
                     f"{samples} training samples of a split")
  for name in ("latent_decorrelation", "spectral_loss"):
    weight = config.train[name]
    if not (math.isfinite(weight) and weight >= 0):
      raise ValueError(f"train.{name}={weight!r}: a loss term's weight must be "
                       "finite and >= 0 (0 turns the term off)")


def restore_latest(checkpoints: ocp.CheckpointManager,
                   abstract_state: TrainState) -> TrainState | None:
  """The latest checkpoint's state, shaped like `abstract_state`; None if none."""
  step = checkpoints.latest_step()
  if step is None:
    return None
  return checkpoints.restore(step, args=ocp.args.StandardRestore(abstract_state))


class Run:
  """A run's files in its workdir: config, metrics, TensorBoard, checkpoints."""

  def __init__(self, workdir: str | pathlib.Path, config: ml_collections.ConfigDict,
               allow_config_change: bool = False):
    self.workdir = pathlib.Path(workdir)
    self.workdir.mkdir(parents=True, exist_ok=True)
    self.config_path = self.workdir / "config.json"
    self.metrics_path = self.workdir / "metrics.jsonl"
    if self.config_path.exists():
      old = configuration.with_added_fields(
          json.loads(self.config_path.read_text()))
      # Where a run executes (distributed.*) does not change its results.
      changed = [c for c in configuration.differences(old, config)
                 if not c.startswith("distributed.")]
      if changed and not allow_config_change:
        raise ConfigMismatchError(
            f"{self.workdir} holds a run of another config; differing fields: "
            + "; ".join(changed) + ". Use another --workdir, or pass "
            "--allow_config_change to continue this run with the new config")
    distributed.barrier("vtl: config checked")  # before process 0 rewrites it
    if distributed.is_main_process():
      self.config_path.write_text(configuration.to_json(config) + "\n")
    self.checkpoints = ocp.CheckpointManager(
        (self.workdir / "checkpoints").absolute(),
        options=ocp.CheckpointManagerOptions(
            max_to_keep=config.train.keep_checkpoints,
            enable_async_checkpointing=False))
    self._writer = None

  @property
  def writer(self):
    if self._writer is None:
      from tensorboardX import SummaryWriter  # imported on first use
      self._writer = SummaryWriter(str(self.workdir / "tensorboard"))
    return self._writer

  def restore(self, abstract_state: TrainState) -> TrainState | None:
    state = restore_latest(self.checkpoints, abstract_state)
    if state is not None and distributed.is_main_process():
      self._truncate_metrics(self.checkpoints.latest_step())
    return state

  def _truncate_metrics(self, epoch: int) -> None:
    """Drops records written after the checkpoint a resume starts from."""
    if not self.metrics_path.exists():
      return
    lines = [line for line in self.metrics_path.read_text().splitlines()
             if line and json.loads(line)["epoch"] <= epoch]
    self.metrics_path.write_text("".join(line + "\n" for line in lines))

  def save(self, epoch: int, state: TrainState) -> None:
    self.checkpoints.save(epoch, args=ocp.args.StandardSave(state), force=True)

  def log(self, records: list[dict]) -> None:
    if not distributed.is_main_process():
      return
    with open(self.metrics_path, "a") as f:
      for record in records:
        f.write(json.dumps(record, sort_keys=True) + "\n")
    for record in records:
      for key, value in record.items():
        if key not in ("epoch", "member", "seed", "split"):
          self.writer.add_scalar(f"{key}/member_{record['member']}", value,
                                 record["epoch"])
    self.writer.flush()

  def close(self) -> None:
    self.checkpoints.wait_until_finished()
    self.checkpoints.close()
    if self._writer is not None:
      self._writer.close()


def _records(epoch: int, infos: Sequence[MemberInfo], train_loss: np.ndarray,
             metrics: Mapping[str, Mapping[str, np.ndarray]],
             state: TrainState) -> list[dict]:
  records = []
  best_epoch, best_loss = distributed.to_host((state.best_epoch, state.best_loss))
  for info in infos:
    i = info.index
    record = {"epoch": epoch, "member": i, "seed": info.seed,
              "split": info.split, "train_loss": float(train_loss[i]),
              "best_epoch": int(best_epoch[i]),
              "best_validation_loss": float(best_loss[i])}
    for part, values in metrics.items():
      for name, value in values.items():
        record[f"{part}_{name}"] = float(value[i])
    records.append(record)
  return records


@dataclasses.dataclass
class TrainResult:
  """What `train` hands back: the final state and who each member is."""
  state: TrainState
  members: list[MemberInfo]
  metrics: list[dict]  # the last evaluation's records
  ensemble: Ensemble
  dataset: Dataset
  member_data: Member
  evalsets: dict[str, EvalSet]
  # Wall seconds of each epoch's training call (the first includes
  # compilation) and of each evaluation.
  timings: dict[str, list[float]]
  # {part: {loss: (E,)}} of each member's best parameters, from the
  # evaluation that made them the best; None when that evaluation ran before
  # this call (a resumed run) for some member.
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
    ConfigMismatchError: when `workdir` holds a run of another config.
  """
  check_config(config, data)
  run = Run(workdir, config, allow_config_change)
  ensemble, members, evalsets, infos = build_ensemble(config, data)
  mesh = ensemble.mesh
  if distributed.is_main_process():
    (run.workdir / "members.json").write_text(json.dumps(
        [dataclasses.asdict(i) for i in infos], indent=2) + "\n")
  dataset = distributed.put_replicated(device_dataset(data), mesh)
  log.info("ensemble of %d members (%d seed(s) x %d split(s)), %s, on %d "
           "device(s)", len(infos), config.seeds, len(data.splits),
           type(ensemble.model).__name__, mesh.size)

  abstract = distributed.with_member_sharding(
      jax.eval_shape(ensemble.init, members), mesh)
  state = run.restore(abstract)
  if state is None:
    state = ensemble.init(members)
  start = int(distributed.to_host(state.epoch)[0])
  if start:
    log.info("resuming from the checkpoint of epoch %d", start)
  epochs = config.train.epochs
  records: list[dict] = []
  bar = tqdm.tqdm(total=epochs, initial=start,
                  disable=not progress or not distributed.is_main_process(),
                  desc="training", unit="epoch")
  timings = {"epochs_s": [], "evaluations_s": []}
  best_metrics = BestMetrics(len(infos))
  try:
    for epoch in range(start + 1, epochs + 1):
      tick = time.perf_counter()
      state, train_loss = ensemble.epoch(state, dataset, members)
      train_loss = distributed.to_host(train_loss)
      timings["epochs_s"].append(time.perf_counter() - tick)
      bad = np.flatnonzero(~np.isfinite(train_loss))
      if len(bad):
        who = ", ".join(f"member {i} (seed {infos[i].seed}, split "
                        f"{infos[i].split})" for i in bad)
        raise NonFiniteLossError(
            f"non-finite training loss at epoch {epoch} for {who}; the run "
            "stopped, checkpoints of earlier epochs are kept in "
            f"{run.workdir / 'checkpoints'}")
      last = epoch == epochs
      if epoch % config.train.eval_every == 0 or last:
        tick = time.perf_counter()
        metrics = ensemble.evaluate(state.params, state.batch_stats, dataset,
                                    members, evalsets)
        state = keep_best(state, distributed.put_members(
            metrics["validation"]["loss"], mesh))
        best_metrics.update(metrics, state)
        timings["evaluations_s"].append(time.perf_counter() - tick)
        records = _records(epoch, infos, train_loss, metrics, state)
        run.log(records)
      if epoch % config.train.checkpoint_every == 0 or last:
        run.save(epoch, state)
      bar.update(1)
      bar.set_postfix(train_loss=f"{train_loss.mean():.4f}",
                      **({"val_loss": f"{np.mean([r['validation_loss'] for r in records]):.4f}"}
                         if records else {}))
  finally:
    bar.close()
    run.close()
  return TrainResult(state, infos, records, ensemble, dataset, members, evalsets,
                     timings, best_metrics.of(state))


def make_ensemble(config: ml_collections.ConfigDict) -> Ensemble:
  """The config's model and optimiser, jitted over members split across every
  device of every process (`distributed.ensemble_mesh`)."""
  return Ensemble(models.model_from_config(config.model),
                  optax.adam(config.train.learning_rate),
                  config.train.batch_size, config.train.eval_chunk,
                  config.train.member_group, distributed.ensemble_mesh(),
                  config.train.latent_decorrelation,
                  config.train.spectral_loss)


def build_ensemble(config: ml_collections.ConfigDict,
                   data: data_lib.VisuoTactileData
                   ) -> tuple[Ensemble, Member, dict[str, EvalSet], list[MemberInfo]]:
  """The config's jitted ensemble and its members on `data` (no state yet)."""
  ensemble = make_ensemble(config)
  mesh = ensemble.mesh
  members, evalsets, infos = make_members(data, config.seeds, config.seed,
                                          config.train.eval_chunk)
  members = distributed.put_members(members, mesh)
  evalsets = {p: EvalSet(*distributed.put_members((e.ids, e.mask), mesh))
              for p, e in evalsets.items()}
  return ensemble, members, evalsets, infos


class RunNotFoundError(FileNotFoundError):
  """A workdir without a run (no config.json or no checkpoint)."""


@dataclasses.dataclass
class FinishedRun:
  """A run read back from its workdir: what evaluation and prediction need."""
  config: ml_collections.ConfigDict
  state: TrainState
  members: list[MemberInfo]
  ensemble: Ensemble
  dataset: Dataset
  member_data: Member
  evalsets: dict[str, EvalSet]
  epochs_done: int


def read_config(workdir: str | pathlib.Path) -> ml_collections.ConfigDict:
  """The config a workdir's run was trained with (its config.json)."""
  path = pathlib.Path(workdir) / "config.json"
  if not path.is_file():
    raise RunNotFoundError(
        f"{path} does not exist: {workdir} holds no vtl run. Train one with "
        "python -m vtl.main --config CONFIG --workdir DIR")
  return ml_collections.ConfigDict(
      configuration.with_added_fields(json.loads(path.read_text())))


def read_members(workdir: str | pathlib.Path) -> list[MemberInfo]:
  """Who each member of a workdir's run is (its members.json)."""
  path = pathlib.Path(workdir) / "members.json"
  if not path.is_file():
    raise RunNotFoundError(
        f"{path} does not exist: {workdir} holds no started vtl run. Train one "
        "with python -m vtl.main --config CONFIG --workdir DIR")
  return [MemberInfo(**{k: tuple(v) if isinstance(v, list) else v
                        for k, v in m.items()})
          for m in json.loads(path.read_text())]


def load_run(workdir: str | pathlib.Path,
             data: data_lib.VisuoTactileData | None = None,
             config: ml_collections.ConfigDict | None = None) -> FinishedRun:
  """Reads a run's config and latest checkpoint from `workdir`, writing nothing.

  Raises:
    RunNotFoundError: without config.json or without a checkpoint.
  """
  workdir = pathlib.Path(workdir)
  config = read_config(workdir) if config is None else config
  data = load_data(config) if data is None else data
  check_config(config, data)
  ensemble, members, evalsets, infos = build_ensemble(config, data)
  state = restore_checkpoint(workdir, ensemble, members)
  epochs_done = int(distributed.to_host(state.epoch)[0])
  dataset = distributed.put_replicated(device_dataset(data), ensemble.mesh)
  return FinishedRun(config, state, infos, ensemble, dataset, members, evalsets,
                     epochs_done)


def restore_checkpoint(workdir: str | pathlib.Path, ensemble: Ensemble,
                       members: Member) -> TrainState:
  """The latest checkpoint of the run in `workdir`, read without writing,
  onto the ensemble's mesh; `members` (or placeholders of their shapes) give
  the state's shapes.

  Raises:
    RunNotFoundError: without a checkpoint.
  """
  workdir = pathlib.Path(workdir)
  directory = (workdir / "checkpoints").absolute()
  state = None
  if directory.is_dir():
    manager = ocp.CheckpointManager(directory, options=ocp.CheckpointManagerOptions(
        read_only=True, create=False, save_interval_steps=0,
        enable_async_checkpointing=False))
    state = restore_latest(manager, distributed.with_member_sharding(
        jax.eval_shape(ensemble.init, members), ensemble.mesh))
    manager.close()
  if state is None:
    raise RunNotFoundError(
        f"{workdir} has no checkpoint: its training has not finished an epoch. "
        f"Run python -m vtl.main --config CONFIG --workdir {workdir} to train it")
  return state


def load_data(config: ml_collections.ConfigDict) -> data_lib.VisuoTactileData:
  """The config's dataset, in memory."""
  return data_lib.load(config.data,
                       num_taxels=math.prod(config.model.taxel_layout))


def train_and_evaluate(config: ml_collections.ConfigDict,
                       workdir: str | pathlib.Path,
                       allow_config_change: bool = False) -> TrainResult:
  """The main job: load the data, train the ensemble, evaluate the best members.

  Writes best_losses.json (the losses `train` kept from each member's best
  evaluation, `BestMetrics`), then (``config.evaluation.run``) the latent-space
  evaluation (`vtl.evaluate`), and last timings.json: a workdir with
  timings.json holds a finished run.
  """
  # Imported here: evaluation builds on this module's runs.
  from vtl import evaluate  # noqa: PLC0415
  evaluation = evaluate.evaluation_settings(config)  # fails before training
  start = time.perf_counter()
  # Process 0 first: it builds the dataset if it is not there yet.
  data = distributed.main_process_first(lambda: load_data(config),
                                        "vtl: data loaded")
  data_s = time.perf_counter() - start
  log.info("loaded %s: %d trials of %d materials, %.0f MiB, in %.1f s",
               data.info["dataset"], data.num_trials, len(data.material_ids),
               data.nbytes / 2**20, data_s)
  result = train(config, workdir, data, allow_config_change)
  tick = time.perf_counter()
  best = result.best_metrics
  if best is None:  # some member's best evaluation predates a resume
    best = result.ensemble.evaluate(result.state.best_params,
                                    result.state.best_batch_stats,
                                    result.dataset, result.member_data,
                                    result.evalsets)
  summary = {part: {name: {"mean": float(np.mean(v)), "std": float(np.std(v)),
                           "per_member": [float(x) for x in v]}
                    for name, v in values.items()}
             for part, values in best.items()}
  summary["best_epoch"] = [int(e) for e in
                           distributed.to_host(result.state.best_epoch)]
  path = pathlib.Path(workdir) / "best_losses.json"
  timings = {"data_s": data_s, **result.timings,
             "final_evaluation_s": time.perf_counter() - tick,
             "total_s": time.perf_counter() - start}
  if distributed.is_main_process():
    path.write_text(json.dumps(summary, indent=2) + "\n")
  log.info("best validation loss %.4f +- %.4f over %d members (%s)",
               summary["validation"]["loss"]["mean"],
               summary["validation"]["loss"]["std"], len(result.members), path)
  if evaluation.run:
    tick = time.perf_counter()
    evaluate.evaluate_run(workdir, data, FinishedRun(
        config, result.state, result.members, result.ensemble, result.dataset,
        result.member_data, result.evalsets, config.train.epochs), best)
    timings["latent_evaluation_s"] = time.perf_counter() - tick
    timings["total_s"] = time.perf_counter() - start
  if distributed.is_main_process():
    (pathlib.Path(workdir) / "timings.json").write_text(
        json.dumps(timings, indent=2) + "\n")
  return result


"""The run directory: what the commands hand each other on disk.

`python -m vtl.main` writes a run into its workdir, `vtl.evaluate` adds the
latent-space evaluation, `vtl.predict`, `vtl.sweep`, `vtl.bench` and the
notebook read it. This module alone names the files, writes and reads them,
and carries the format's version; everyone else goes through `RunDir`.

| file | written by | what |
|---|---|---|
| ``run.json`` | training, first | the format version and the vtl version that wrote it |
| ``config.json`` | training | the resolved config |
| ``members.json`` | training | each member's seed, split, known materials, tactile scale |
| ``metrics.jsonl`` | training | one record per evaluation per member |
| ``tensorboard/`` | training | the same as TensorBoard scalars |
| ``checkpoints/`` | training | orbax checkpoints of the whole ensemble |
| ``best_losses.json`` | main job | the best parameters' losses per member |
| ``summary.json``, ``report.md``, ``plots/`` | evaluation | the latent space's scores |
| ``predictor.json`` | evaluation | each member's property probes, for `vtl.predict` |
| ``baselines/NAME/`` | evaluation | a baseline's own run (a run directory itself) |
| ``cross_validation.json`` | the supervised baseline | its hyperparameters' cross-validation table, in ``baselines/supervised/`` |
| ``evaluation_timings.json`` | evaluation | its wall seconds per baseline |
| ``timings.json`` | main job | wall seconds of each phase |
| ``finished.json`` | main job, last | marks a finished run |

A directory of another format version is refused: its files may mean
something else. Writing is process 0's job in a multi-process run; the
callers decide who writes, this module only how.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import pathlib
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import ml_collections
import numpy as np

import vtl
from vtl import configuration
from vtl import metrics
from vtl import preprocess

if TYPE_CHECKING:  # the ensemble's types; reading a run's JSON needs no JAX
  import orbax.checkpoint as ocp

  from vtl.ensemble import Dataset
  from vtl.ensemble import Ensemble
  from vtl.ensemble import EvalSet
  from vtl.ensemble import Member
  from vtl.ensemble import TrainState

# Version 1: vtl 0.1.0 (no run.json). 2: run.json, finished.json, no
# model.conv_impl in config.json.
FORMAT_VERSION = 2
PREDICTOR_VERSION = 1

RUN_FILE = "run.json"
CONFIG_FILE = "config.json"
MEMBERS_FILE = "members.json"
METRICS_FILE = "metrics.jsonl"
TENSORBOARD_DIR = "tensorboard"
CHECKPOINTS_DIR = "checkpoints"
BEST_LOSSES_FILE = "best_losses.json"
SUMMARY_FILE = "summary.json"
REPORT_FILE = "report.md"
PLOTS_DIR = "plots"
PREDICTOR_FILE = "predictor.json"
BASELINES_DIR = "baselines"
EVALUATION_TIMINGS_FILE = "evaluation_timings.json"
CROSS_VALIDATION_FILE = "cross_validation.json"
TIMINGS_FILE = "timings.json"
FINISHED_FILE = "finished.json"

TRAIN_COMMAND = "python -m vtl.main --config CONFIG --workdir DIR"


def _orbax():
  """orbax.checkpoint, imported where checkpoints are read or written: a
  sweep's launcher or a reader of a run's JSON files needs no JAX."""
  return importlib.import_module("orbax.checkpoint")


class RunNotFoundError(FileNotFoundError):
  """A workdir without a run (no config.json, members.json or checkpoint)."""


class RunFormatError(ValueError):
  """A workdir written in another format version of the run directory."""


class ConfigMismatchError(ValueError):
  """The workdir holds a run of another config."""


@dataclasses.dataclass(frozen=True)
class MemberRecord:
  """Who a member is, for logs and files (one entry of members.json)."""
  index: int
  seed: int
  split: str
  known: tuple[int, ...]  # material ids trained on
  scale: preprocess.TactileScale  # (3,) center and half_range, float32

  def to_json(self) -> dict:
    return {"index": self.index, "seed": self.seed, "split": self.split,
            "known": list(self.known),
            "scale_center": [float(c) for c in self.scale.center],
            "scale_half_range": [float(r) for r in self.scale.half_range]}

  @classmethod
  def from_json(cls, record: Mapping) -> MemberRecord:
    return cls(int(record["index"]), int(record["seed"]), record["split"],
               tuple(int(m) for m in record["known"]),
               preprocess.TactileScale(
                   np.asarray(record["scale_center"], np.float32),
                   np.asarray(record["scale_half_range"], np.float32)))


@dataclasses.dataclass
class FinishedRun:
  """A trained ensemble in memory: what evaluation and prediction need.

  Attributes:
    config: the run's config.
    state: every member's training state (its best parameters included).
    member_records: who each member is.
    ensemble: the jitted model and optimiser over the members.
    dataset: the dataset on device.
    members: the members' traits (keys, samples, scales), stacked.
    evalsets: {part: the members' evaluation samples}.
    epochs_done: epochs the state has trained.
  """
  config: ml_collections.ConfigDict
  state: TrainState
  member_records: list[MemberRecord]
  ensemble: Ensemble
  dataset: Dataset
  members: Member
  evalsets: dict[str, EvalSet]
  epochs_done: int


def _dumps(content: Any) -> str:
  return json.dumps(content, indent=2) + "\n"


class RunDir:
  """One run's directory. Reading never writes; `check_config` then `start`
  begin or resume a run there."""

  def __init__(self, path: str | pathlib.Path):
    self.path = pathlib.Path(path)

  def __str__(self) -> str:
    return str(self.path)

  # -- paths a caller hands to a writer of its own --------------------------

  @property
  def tensorboard_dir(self) -> pathlib.Path:
    return self.path / TENSORBOARD_DIR

  @property
  def checkpoints_dir(self) -> pathlib.Path:
    return (self.path / CHECKPOINTS_DIR).absolute()

  @property
  def plots_dir(self) -> pathlib.Path:
    return self.path / PLOTS_DIR

  def baseline(self, name: str) -> RunDir:
    """The run directory of baseline `name`'s own run."""
    return RunDir(self.path / BASELINES_DIR / name)

  # -- format and config -----------------------------------------------------

  def check_format(self) -> None:
    """Refuses a run directory of another format version.

    Raises:
      RunFormatError: naming the version found and what to do.
    """
    path = self.path / RUN_FILE
    if path.is_file():
      found = json.loads(path.read_text())
      version, writer = found.get("format_version"), found.get("vtl_version")
    elif (self.path / CONFIG_FILE).is_file():
      version, writer = 1, "0.1.0"
    else:
      return  # no run yet
    if version != FORMAT_VERSION:
      raise RunFormatError(
          f"{self.path} holds a run in run-directory format {version} "
          f"(written by vtl {writer}); this vtl ({vtl.__version__}) reads "
          f"format {FORMAT_VERSION}. Retrain it into a new --workdir with "
          f"{TRAIN_COMMAND}, or read it with vtl {writer}")

  def check_config(self, config: ml_collections.ConfigDict,
                   allow_config_change: bool = False) -> None:
    """Checks that a run here, if any, can go on with `config`.

    Raises:
      RunFormatError: the directory holds a run of another format.
      ConfigMismatchError: it holds a run of another config (unless
        `allow_config_change`); where it runs (``distributed.*``) does not
        count.
    """
    self.check_format()
    path = self.path / CONFIG_FILE
    if not path.is_file():
      return
    changed = [c for c in configuration.differences(
        json.loads(path.read_text()), config)
               if not c.startswith("distributed.")]
    if changed and not allow_config_change:
      raise ConfigMismatchError(
          f"{self.path} holds a run of another config; differing fields: "
          + "; ".join(changed) + ". Use another --workdir, or pass "
          "--allow_config_change to continue this run with the new config")

  def start(self, config: ml_collections.ConfigDict) -> None:
    """Writes run.json and config.json (after `check_config`); a run being
    written is not finished, so an earlier finished marker goes."""
    self.path.mkdir(parents=True, exist_ok=True)
    (self.path / FINISHED_FILE).unlink(missing_ok=True)
    (self.path / RUN_FILE).write_text(_dumps(
        {"format_version": FORMAT_VERSION, "vtl_version": vtl.__version__}))
    (self.path / CONFIG_FILE).write_text(configuration.to_json(config) + "\n")

  def read_config(self) -> ml_collections.ConfigDict:
    """The config the run was trained with.

    Raises:
      RunNotFoundError: no run here. RunFormatError: another format.
    """
    path = self.path / CONFIG_FILE
    if not path.is_file():
      raise RunNotFoundError(
          f"{path} does not exist: {self.path} holds no vtl run. Train one "
          f"with {TRAIN_COMMAND}")
    self.check_format()
    return ml_collections.ConfigDict(json.loads(path.read_text()))

  # -- members ---------------------------------------------------------------

  def write_members(self, records: Sequence[MemberRecord]) -> None:
    (self.path / MEMBERS_FILE).write_text(_dumps([r.to_json() for r in records]))

  def read_members(self) -> list[MemberRecord]:
    """Who each member of the run is.

    Raises:
      RunNotFoundError: the run has not started.
    """
    path = self.path / MEMBERS_FILE
    if not path.is_file():
      raise RunNotFoundError(
          f"{path} does not exist: {self.path} holds no started vtl run. "
          f"Train one with {TRAIN_COMMAND}")
    return [MemberRecord.from_json(m) for m in json.loads(path.read_text())]

  # -- metrics ---------------------------------------------------------------

  def append_metrics(self, records: Iterable[Mapping]) -> None:
    with open(self.path / METRICS_FILE, "a") as f:
      for record in records:
        f.write(json.dumps(record, sort_keys=True) + "\n")

  def read_metrics(self) -> list[dict]:
    """Every evaluation record so far, in order; [] before the first."""
    path = self.path / METRICS_FILE
    if not path.exists():
      return []
    return [json.loads(line) for line in path.read_text().splitlines() if line]

  def truncate_metrics(self, epoch: int) -> None:
    """Drops records written after epoch `epoch` (where a resume starts)."""
    path = self.path / METRICS_FILE
    if path.exists():
      kept = [r for r in self.read_metrics() if r["epoch"] <= epoch]
      path.write_text("".join(json.dumps(r, sort_keys=True) + "\n"
                              for r in kept))

  # -- checkpoints -----------------------------------------------------------

  def checkpoint_manager(self, keep: int) -> ocp.CheckpointManager:
    """A manager that saves the ensemble's state, keeping the last `keep`."""
    ocp = _orbax()
    return ocp.CheckpointManager(
        self.checkpoints_dir, options=ocp.CheckpointManagerOptions(
            max_to_keep=keep, enable_async_checkpointing=False))

  def restore_latest(self, abstract_state: TrainState) -> TrainState | None:
    """The latest checkpoint's state, shaped (and sharded) like
    `abstract_state`, read without writing; None if there is none."""
    if not self.checkpoints_dir.is_dir():
      return None
    ocp = _orbax()
    manager = ocp.CheckpointManager(
        self.checkpoints_dir, options=ocp.CheckpointManagerOptions(
            read_only=True, create=False, save_interval_steps=0,
            enable_async_checkpointing=False))
    try:
      return latest_state(manager, abstract_state)
    finally:
      manager.close()

  def restore_state(self, ensemble: Ensemble, members: Member) -> TrainState:
    """The latest checkpoint's state on the ensemble's mesh, read without
    writing; `members` (or `Member.placeholders`) give its shapes.

    Raises:
      RunNotFoundError: without a checkpoint.
    """
    state = self.restore_latest(ensemble.abstract_state(members))
    if state is None:
      raise RunNotFoundError(
          f"{self.path} has no checkpoint: its training has not finished an "
          f"epoch. Run python -m vtl.main --config CONFIG --workdir "
          f"{self.path} to train it")
    return state

  # -- results ---------------------------------------------------------------

  def _read_if_there(self, name: str) -> Any:
    """File `name`'s JSON content, None if it is not there."""
    path = self.path / name
    return json.loads(path.read_text()) if path.is_file() else None

  def write_best_losses(self, content: Mapping) -> None:
    (self.path / BEST_LOSSES_FILE).write_text(_dumps(content))

  def read_best_losses(self) -> dict | None:
    return self._read_if_there(BEST_LOSSES_FILE)

  def write_summary(self, summary: Mapping, report: str) -> None:
    """summary.json and its report.md."""
    (self.path / SUMMARY_FILE).write_text(_dumps(summary))
    (self.path / REPORT_FILE).write_text(report)

  def read_summary(self) -> dict | None:
    return self._read_if_there(SUMMARY_FILE)

  def write_predictor(self, record: Mapping) -> None:
    (self.path / PREDICTOR_FILE).write_text(json.dumps(record) + "\n")

  def read_predictor(self) -> dict:
    """predictor.json, checked for its version.

    Raises:
      PredictorNotFoundError: absent, or of another version.
    """
    path = self.path / PREDICTOR_FILE
    if not path.is_file():
      raise PredictorNotFoundError(
          f"{path} does not exist: the run's latent-space evaluation, which "
          "fits the property probes, has not run. Finish training with "
          f"python -m vtl.main --config CONFIG --workdir {self.path}, or run "
          f"python -m vtl.evaluate --workdir {self.path}")
    record = json.loads(path.read_text())
    if record.get("version") != PREDICTOR_VERSION:
      raise PredictorNotFoundError(
          f"{path} has version {record.get('version')}, this vtl reads "
          f"{PREDICTOR_VERSION}; rewrite it with python -m vtl.evaluate "
          f"--workdir {self.path}")
    return record

  def write_timings(self, timings: Mapping) -> None:
    (self.path / TIMINGS_FILE).write_text(_dumps(timings))

  def read_timings(self) -> dict:
    return json.loads((self.path / TIMINGS_FILE).read_text())

  def write_cross_validation(self, table: Mapping) -> None:
    """A baseline's hyperparameter cross-validation: every candidate's fold
    scores and the chosen setting."""
    (self.path / CROSS_VALIDATION_FILE).write_text(_dumps(table))

  def read_cross_validation(self) -> dict | None:
    return self._read_if_there(CROSS_VALIDATION_FILE)

  def write_evaluation_timings(self, timings: Mapping) -> None:
    (self.path / EVALUATION_TIMINGS_FILE).write_text(_dumps(timings))

  def read_evaluation_timings(self) -> dict:
    return self._read_if_there(EVALUATION_TIMINGS_FILE) or {}

  # -- the finished marker ---------------------------------------------------

  def mark_finished(self, epochs: int) -> None:
    """Written last by the main job: everything it writes is there."""
    (self.path / FINISHED_FILE).write_text(_dumps(
        {"epochs": int(epochs), "vtl_version": vtl.__version__}))

  def is_finished(self) -> bool:
    return (self.path / FINISHED_FILE).is_file()


class PredictorNotFoundError(FileNotFoundError):
  """A workdir whose run cannot predict (unfinished, unevaluated, stale)."""


def latest_state(manager: ocp.CheckpointManager,
                 abstract_state: TrainState) -> TrainState | None:
  """`manager`'s latest checkpoint, shaped like `abstract_state`; None if none."""
  step = manager.latest_step()
  if step is None:
    return None
  return manager.restore(step,
                         args=_orbax().args.StandardRestore(abstract_state))


def save_checkpoint(manager: ocp.CheckpointManager, epoch: int,
                    state: TrainState) -> None:
  """Saves the ensemble's `state` as the checkpoint of `epoch`."""
  manager.save(epoch, args=_orbax().args.StandardSave(state), force=True)


def predictor_record(*, epochs_done: int, material_ids: Sequence[int],
                     material_names: Sequence[str], latents: np.ndarray,
                     known: np.ndarray, references: Mapping,
                     probes: Sequence[Mapping[str, metrics.Probe]],
                     headline: str) -> dict:
  """predictor.json's content: what `vtl.predict` estimates new images with.

  Args:
    epochs_done: epochs of the checkpoint whose best parameters gave `latents`.
    material_ids, material_names: the M materials.
    latents: (E, M, U) material latents of every member.
    known: (E, M) bool, the materials each member trained on.
    references: {name: `vtl.evaluate.Reference`} property values per material.
    probes: per member, {reference name: its probe fitted on its known
      materials}.
    headline: the reference estimates default to.
  """
  def probe(p: metrics.Probe) -> dict:
    return {"mean": p.mean.tolist(), "std": p.std.tolist(),
            "coef": p.coef.tolist(), "intercept": p.intercept.tolist()}

  return {
      "version": PREDICTOR_VERSION,
      "epochs_done": int(epochs_done),
      "headline_reference": headline,
      "materials": {"ids": [int(m) for m in material_ids],
                    "names": list(material_names)},
      "latents": np.asarray(latents, np.float64).tolist(),
      "known": np.asarray(known, bool).tolist(),
      "references": {
          name: {"properties": list(ref.property_names),
                 "units": dict(ref.units), "values": ref.values.tolist(),
                 "probes": [probe(p[name]) for p in probes]}
          for name, ref in references.items()},
  }


def predictor_probes(record: Mapping, reference: str) -> list[metrics.Probe]:
  """Every member's probe for `reference` from a predictor record."""
  return [metrics.Probe(*(np.asarray(p[k], np.float64)
                          for k in ("mean", "std", "coef", "intercept")))
          for p in record["references"][reference]["probes"]]

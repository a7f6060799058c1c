"""The run directory: what the commands hand each other on disk.

`python -m vtl.main` writes a run into its workdir, `vtl.evaluate` adds the
latent-space evaluation, `vtl.predict`, `vtl.sweep`, `vtl.bench` and the
notebook read it. This module alone names the files, writes and reads them,
and carries the format's version; everyone else goes through `RunDir`.

| file | written by | what |
|---|---|---|
| ``run.json`` | training, first | the format version, the vtl version that wrote it and the commit of each code that started or resumed it |
| ``config.json`` | training | the resolved config |
| ``members.json`` | training | each member's seed, split, known materials, tactile scale |
| ``metrics.jsonl`` | training | one record per evaluation per member |
| ``tensorboard/`` | training | the same as TensorBoard scalars |
| ``checkpoints/`` | training | orbax checkpoints of the whole ensemble |
| ``best_losses.json`` | main job | the best parameters' losses per member |
| ``summary.json``, ``report.md``, ``plots/`` | evaluation | the latent space's scores |
| ``predictor.json`` | evaluation | each member's property probes, for `vtl.predict` |
| ``latents.npz`` | evaluation | each model's material latents and each member's known and held-out materials, to test several runs' members together (`vtl.evaluate.pooled_chance`) |
| ``baselines/NAME/`` | evaluation | a baseline's own run (a run directory itself) |
| ``baselines/NAME_refitR/`` | the supervised and distilled baselines | refit R of ``evaluation.supervised_refits``, on its own keys (`vtl.baselines.refit`) |
| ``cross_validation.json`` | the supervised and distilled baselines | its hyperparameters' cross-validation table, in ``baselines/supervised/`` (``distilled/``) |
| ``evaluation_timings.json`` | evaluation | its wall seconds per baseline |
| ``timings.json`` | main job | wall seconds of each phase |
| ``finished.json`` | main job, last | marks a finished run |
| ``lock.json`` | main job, evaluation | the writer's pid, host, start time, while it runs |
| ``damaged_checkpoints/`` | main job, evaluation | checkpoints that did not restore, set aside |

A directory of another format version is refused: its files may mean
something else. Writing is process 0's job in a multi-process run; the
callers decide who writes, this module only how: one writer at a time
(`WorkdirLock`), every file whole (`write_atomic`), and a checkpoint that
does not restore set aside for the one before (`restore_intact`).
"""

from __future__ import annotations

import dataclasses
import datetime
import fcntl
import importlib
import io
import json
import logging
import os
import pathlib
import re
import socket
import sys
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, Self

import ml_collections
import numpy as np

import vtl
from vtl import configuration
from vtl import errors
from vtl import metrics
from vtl import preprocess
from vtl import properties
from vtl import provenance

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
PREDICTOR_VERSION = 2  # 2: fit-space transforms, edge energies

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
ESTIMATES_FILE = "cross_validation_estimates.npy"
LATENTS_FILE = "latents.npz"
TIMINGS_FILE = "timings.json"
FINISHED_FILE = "finished.json"
LEARNING_CURVE_FILE = "learning_curve.json"
LOCK_FILE = "lock.json"
DAMAGED_CHECKPOINTS_DIR = "damaged_checkpoints"

TRAIN_COMMAND = "python -m vtl.main --config CONFIG --workdir DIR"

log = logging.getLogger("vtl")


def _orbax():
  """orbax.checkpoint, imported where checkpoints are read or written: a
  sweep's launcher or a reader of a run's JSON files needs no JAX."""
  return importlib.import_module("orbax.checkpoint")


class RunNotFoundError(errors.UserError, FileNotFoundError):
  """A workdir without a run (no config.json, members.json or checkpoint)."""


class RunFormatError(errors.UserError, ValueError):
  """A workdir written in another format version of the run directory."""


class ConfigMismatchError(errors.UserError, ValueError):
  """The workdir holds a run of another config."""


class WorkdirLockedError(errors.UserError, RuntimeError):
  """Another process is writing the workdir; the message names it."""


class CheckpointError(errors.UserError, RuntimeError):
  """No checkpoint of the run restores."""


def _this_host() -> str:
  return socket.gethostname()


def _process_alive(pid: int) -> bool:
  try:
    os.kill(pid, 0)
  except ProcessLookupError:
    return False
  except PermissionError:  # another user's process
    return True
  return True


def _try_flock(fd: int) -> bool | None:
  """Takes `fd`'s exclusive flock without waiting: True if taken, False if
  another process holds it, None where the file system has no flock."""
  try:
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
  except BlockingIOError:
    return False
  except OSError:
    return None
  return True


def _parse_holder(data: bytes) -> dict:
  try:
    holder = json.loads(data.decode())
  except (UnicodeDecodeError, ValueError):
    return {}
  return holder if isinstance(holder, dict) else {}


class WorkdirLock:
  """One writer per workdir: ``lock.json`` holds the writer's pid, host,
  start time and command, and stays open under an exclusive `fcntl.flock`
  while it writes.

  A second writer is refused with `WorkdirLockedError`. A lock whose holder
  is gone (same host, and no process holds its flock or its pid is dead) is
  taken over with a warning; one of another host is refused, since its
  holder may still run: delete the file once that process is known gone.
  """

  def __init__(self, directory: str | pathlib.Path, command: str = ""):
    self.directory = pathlib.Path(directory)
    self.path = self.directory / LOCK_FILE
    self.command = command or " ".join(sys.argv)
    self._fd: int | None = None

  def __enter__(self) -> Self:
    self.acquire()
    return self

  def __exit__(self, *exc_info) -> None:
    self.release()

  def acquire(self) -> None:
    """Takes the lock.

    Raises:
      WorkdirLockedError: another live process holds it, naming its pid,
        host and start time.
    """
    self.directory.mkdir(parents=True, exist_ok=True)
    holder = {"pid": os.getpid(), "host": _this_host(),
              "started": datetime.datetime.now().astimezone().isoformat(
                  timespec="seconds"),
              "command": self.command}
    for _ in range(5):
      self._fd = self._publish(holder)
      if self._fd is not None:
        return
      self._refuse_or_clear()
    raise WorkdirLockedError(f"{self.path} keeps changing: other processes "
                             "are taking the lock; try again later")

  def _publish(self, holder: Mapping) -> int | None:
    """Writes the holder to a private file, flocks it, then links it in as
    ``lock.json`` (atomic: a reader never sees half a record); None if a
    lock file is there."""
    temporary = self.path.with_name(f".{LOCK_FILE}.{os.getpid()}.tmp")
    fd = os.open(temporary, os.O_CREAT | os.O_TRUNC | os.O_RDWR, 0o644)
    try:
      os.write(fd, (json.dumps(dict(holder)) + "\n").encode())
      os.fsync(fd)
      _try_flock(fd)
      try:
        os.link(temporary, self.path)
      except FileExistsError:
        os.close(fd)
        return None
      except OSError:  # no hard links here: create it exclusively instead
        os.close(fd)
        try:
          fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_RDWR, 0o644)
        except FileExistsError:
          return None
        _try_flock(fd)
        os.write(fd, (json.dumps(dict(holder)) + "\n").encode())
        os.fsync(fd)
      return fd
    finally:
      temporary.unlink(missing_ok=True)

  def _refuse_or_clear(self) -> None:
    """Raises for a live holder; removes a stale lock file."""
    try:
      fd = os.open(self.path, os.O_RDWR)
    except FileNotFoundError:
      return  # released meanwhile
    try:
      free = _try_flock(fd)
      try:
        if os.stat(self.path).st_ino != os.fstat(fd).st_ino:
          return  # replaced meanwhile: look again
      except FileNotFoundError:
        return
      holder = _parse_holder(os.pread(fd, 1 << 16, 0))
      pid = int(holder.get("pid", -1))
      same_host = holder.get("host") == _this_host()
      gone = same_host and (free is True
                            or (free is None and not _process_alive(pid)))
      if not gone:
        raise WorkdirLockedError(lock_message(self.path, holder))
      log.warning("%s: taking over a stale lock of pid %s on this host "
                  "(started %s), which no longer runs", self.path, pid,
                  holder.get("started", "?"))
      os.unlink(self.path)
    finally:
      os.close(fd)

  def release(self) -> None:
    """Removes the lock file (if still ours) and drops the flock."""
    if self._fd is None:
      return
    try:
      if os.stat(self.path).st_ino == os.fstat(self._fd).st_ino:
        os.unlink(self.path)
    except FileNotFoundError:
      pass
    finally:
      os.close(self._fd)
      self._fd = None


def lock_message(path: pathlib.Path, holder: Mapping) -> str:
  """The one line that refuses a second writer of the workdir."""
  return (f"{path.parent} is being written by another process: pid "
          f"{holder.get('pid', '?')} on host {holder.get('host', '?')}, started "
          f"{holder.get('started', '?')} ({holder.get('command', '?')}). Wait "
          "for it to end or use another --workdir; if that process is gone "
          f"(e.g. its host crashed), delete {path}")


def lock_holder(directory: str | pathlib.Path) -> dict | None:
  """Who holds `directory`'s lock ({pid, host, started, command}), or None
  when nobody does or the lock is stale (its holder on this host is gone).
  Reads only."""
  path = pathlib.Path(directory) / LOCK_FILE
  try:
    fd = os.open(path, os.O_RDONLY)
  except FileNotFoundError:
    return None
  try:
    free = _try_flock(fd)
    if free:
      fcntl.flock(fd, fcntl.LOCK_UN)
    holder = _parse_holder(os.pread(fd, 1 << 16, 0))
  finally:
    os.close(fd)
  same_host = holder.get("host") == _this_host()
  if same_host and (free is True or (
      free is None and not _process_alive(int(holder.get("pid", -1))))):
    return None
  return holder


@dataclasses.dataclass(frozen=True)
class DamagedCheckpoint:
  """A checkpoint that did not restore."""
  step: int  # its epoch
  file: pathlib.Path  # the file found unreadable, else its step directory
  error: str  # the error, on one line
  moved_to: pathlib.Path | None  # where it was set aside; None: left in place


# The JSON files of an orbax checkpoint, checked to name a damaged one.
_CHECKPOINT_JSON = ("_CHECKPOINT_METADATA", "_METADATA", "_sharding")


def _damaged_file(step_dir: pathlib.Path, error: BaseException) -> pathlib.Path:
  """The file of `step_dir` behind `error`: a JSON file that does not parse,
  else a path of it the error names, else `step_dir`."""
  for path in sorted(step_dir.rglob("*")):
    if path.is_file() and (path.name in _CHECKPOINT_JSON
                           or path.parent.name == "array_metadatas"):
      try:
        json.loads(path.read_bytes().decode())
      except (UnicodeDecodeError, ValueError):
        return path
  named = re.search(re.escape(str(step_dir)) + r"[^\s\"':]*", str(error))
  return pathlib.Path(named.group(0)) if named else step_dir


def _set_aside(step_dir: pathlib.Path, damaged_dir: pathlib.Path) -> pathlib.Path:
  """Moves a checkpoint's directory into `damaged_dir` (never deleting, never
  replacing an earlier one)."""
  damaged_dir.mkdir(parents=True, exist_ok=True)
  target, n = damaged_dir / step_dir.name, 1
  while target.exists():
    target, n = damaged_dir / f"{step_dir.name}.{n}", n + 1
  os.rename(step_dir, target)
  return target


def restore_intact(manager: ocp.CheckpointManager, abstract_state: TrainState,
                   damaged_dir: pathlib.Path | None = None
                   ) -> tuple[TrainState | None, list[DamagedCheckpoint]]:
  """The latest checkpoint of `manager` that restores, shaped like
  `abstract_state`, and the later ones that did not.

  Each damaged checkpoint is logged in one line (epoch, file, error) and,
  with `damaged_dir`, moved there (out of the manager's count of kept
  checkpoints; the manager reloads). Without it nothing is written.

  Returns:
    (state, damaged): state None when there is no checkpoint.

  Raises:
    CheckpointError: checkpoints exist but none restores (a model changed
      under --allow_config_change does this too); nothing is moved.
  """
  failures = []
  state = restored = None
  for step in sorted(manager.all_steps(), reverse=True):
    try:
      state = manager.restore(step,
                              args=_orbax().args.StandardRestore(abstract_state))
      restored = step
      break
    except Exception as error:  # noqa: BLE001 - orbax, tensorstore and json raise many kinds
      failures.append((step, error))
  if state is None:
    if failures:
      step, error = failures[0]
      raise CheckpointError(
          f"none of the checkpoints {sorted(s for s, _ in failures)} in "
          f"{manager.directory} restores (epoch {step}: "
          f"{type(error).__name__}: {errors.one_line(error, 200)}). If the "
          "model's config changed, resume with the run's own config; else "
          "move the checkpoints folder aside to train anew")
    return None, []
  directory = pathlib.Path(manager.directory)
  damaged = []
  for step, error in failures:
    step_dir = directory / str(step)
    file = _damaged_file(step_dir, error)
    text = f"{type(error).__name__}: {errors.one_line(error, 200)}"
    moved = _set_aside(step_dir, damaged_dir) if damaged_dir else None
    damaged.append(DamagedCheckpoint(step, file, text, moved))
    log.warning("the checkpoint of epoch %d does not restore (%s: %s); %s, "
                "using the checkpoint of epoch %d", step, file, text,
                f"moved to {moved}" if moved else "left in place", restored)
  if damaged_dir and failures:
    manager.reload()
  return state, damaged


@dataclasses.dataclass(frozen=True)
class MemberRecord:
  """Who a member is, for logs and files (one entry of members.json)."""
  index: int
  seed: int
  split: str
  known: tuple[int, ...]  # material ids trained on
  scale: preprocess.TactileScale  # (3,) center and half_range, float32
  # Its reconstruction loss's target channel weights (None: uniform).
  channel_weights: tuple[float, ...] | None = None

  def to_json(self) -> dict:
    record = {"index": self.index, "seed": self.seed, "split": self.split,
              "known": list(self.known),
              "scale_center": [float(c) for c in self.scale.center],
              "scale_half_range": [float(r) for r in self.scale.half_range]}
    if self.channel_weights is not None:
      record["channel_weights"] = list(self.channel_weights)
    return record

  @classmethod
  def from_json(cls, record: Mapping) -> MemberRecord:
    return cls(int(record["index"]), int(record["seed"]), record["split"],
               tuple(int(m) for m in record["known"]),
               preprocess.TactileScale(
                   np.asarray(record["scale_center"], np.float32),
                   np.asarray(record["scale_half_range"], np.float32)),
               (tuple(float(w) for w in record["channel_weights"])
                if "channel_weights" in record else None))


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


def write_atomic(path: pathlib.Path, content: str | bytes) -> None:
  """Writes `content` (text or bytes) to `path` whole or not at all: into a
  temporary file beside it, flushed to disk, then renamed over it, so a kill
  at any moment leaves the old file or the new one, never half of one."""
  temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
  try:
    with open(temporary, "wb" if isinstance(content, bytes) else "w") as f:
      f.write(content)
      f.flush()
      os.fsync(f.fileno())
    os.replace(temporary, path)
  finally:
    temporary.unlink(missing_ok=True)


class RunDir:
  """One run's directory. Reading never writes (a writer holding `lock` may
  ask `restore_latest` to set damaged checkpoints aside); `check_config`
  then `start` begin or resume a run there."""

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

  @property
  def damaged_checkpoints_dir(self) -> pathlib.Path:
    """Where checkpoints that do not restore are set aside."""
    return (self.path / DAMAGED_CHECKPOINTS_DIR).absolute()

  def lock(self, command: str = "") -> WorkdirLock:
    """The workdir's writer lock, to hold (``with``) while writing here."""
    return WorkdirLock(self.path, command)

  def lock_holder(self) -> dict | None:
    """Who writes here now (`lock_holder`), None if nobody."""
    return lock_holder(self.path)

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
        count, nor a field its config.json lacks that `config` sets to its
        default (`configuration.added_at_default`).
    """
    self.check_format()
    path = self.path / CONFIG_FILE
    if not path.is_file():
      return
    old = json.loads(path.read_text())
    # Fields vtl gained since the run was written count as unchanged at
    # their default: the run trained as they say.
    changed = [c for c in configuration.differences(
        old, config, ignore=configuration.added_at_default(old, config))
               if not c.startswith("distributed.")]
    if changed and not allow_config_change:
      raise ConfigMismatchError(
          f"{self.path} holds a run of another config; differing fields: "
          + "; ".join(changed) + ". Use another --workdir, or pass "
          "--allow_config_change to continue this run with the new config")

  def start(self, config: ml_collections.ConfigDict) -> None:
    """Writes run.json and config.json (after `check_config`); a run being
    written is not finished, so an earlier finished marker goes.

    run.json's "code" lists the `provenance.run_state` (the commit and the
    machine) of the code that started the run and of each other code or
    machine that resumed it, in order: the same config gives the same
    numbers only with the same code on the same CPU.
    """
    self.path.mkdir(parents=True, exist_ok=True)
    (self.path / FINISHED_FILE).unlink(missing_ok=True)
    path = self.path / RUN_FILE
    code = json.loads(path.read_text()).get("code", []) if path.is_file() else []
    current = provenance.run_state()
    if not code or code[-1] != current:
      code.append(current)
    write_atomic(path, _dumps({"format_version": FORMAT_VERSION,
                               "vtl_version": vtl.__version__, "code": code}))
    write_atomic(self.path / CONFIG_FILE, configuration.to_json(config) + "\n")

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
    write_atomic(self.path / MEMBERS_FILE, _dumps([r.to_json() for r in records]))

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
    """Adds `records` to metrics.jsonl: the file is rewritten with them and
    renamed into place, so a kill leaves every record whole."""
    path = self.path / METRICS_FILE
    old = path.read_text() if path.exists() else ""
    write_atomic(path, old + "".join(json.dumps(r, sort_keys=True) + "\n"
                                     for r in records))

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
      write_atomic(path, "".join(json.dumps(r, sort_keys=True) + "\n"
                                 for r in kept))

  # -- checkpoints -----------------------------------------------------------

  def checkpoint_manager(self, keep: int) -> ocp.CheckpointManager:
    """A manager that saves the ensemble's state, keeping the last `keep`."""
    ocp = _orbax()
    return ocp.CheckpointManager(
        self.checkpoints_dir, options=ocp.CheckpointManagerOptions(
            max_to_keep=keep, enable_async_checkpointing=False))

  def _reader(self, read_only: bool = True) -> ocp.CheckpointManager:
    """A manager over the kept checkpoints that saves nothing; read-only
    unless the caller may set damaged checkpoints aside."""
    ocp = _orbax()
    return ocp.CheckpointManager(
        self.checkpoints_dir, options=ocp.CheckpointManagerOptions(
            read_only=read_only, create=False, save_interval_steps=0,
            enable_async_checkpointing=False))

  def restore_latest(self, abstract_state: TrainState,
                     set_aside: bool = False
                     ) -> tuple[TrainState | None, list[DamagedCheckpoint]]:
    """The latest checkpoint that restores, shaped (and sharded) like
    `abstract_state` (None if there is none), and the later ones that did
    not (`restore_intact`): moved to damaged_checkpoints/ if `set_aside`
    (a writer holding the lock), else left and nothing written."""
    if not self.checkpoints_dir.is_dir():
      return None, []
    manager = self._reader(read_only=not set_aside)
    try:
      return restore_intact(manager, abstract_state,
                            self.damaged_checkpoints_dir if set_aside else None)
    finally:
      manager.close()

  def checkpoint_steps(self) -> list[int]:
    """The epochs of the kept checkpoints, in order; [] if none."""
    if not self.checkpoints_dir.is_dir():
      return []
    manager = self._reader()
    try:
      return sorted(int(s) for s in manager.all_steps())
    finally:
      manager.close()

  def restore_step(self, ensemble: Ensemble, members: Member,
                   step: int) -> TrainState:
    """The checkpoint of epoch `step`'s state on the ensemble's mesh, read
    without writing."""
    manager = self._reader()
    try:
      return manager.restore(step, args=_orbax().args.StandardRestore(
          ensemble.abstract_state(members)))
    finally:
      manager.close()

  def restore_state(self, ensemble: Ensemble, members: Member,
                    set_aside: bool = False
                    ) -> tuple[TrainState, list[DamagedCheckpoint]]:
    """The latest intact checkpoint's state on the ensemble's mesh and the
    damaged ones after it (`restore_latest`); `members` (or
    `Member.placeholders`) give its shapes.

    Raises:
      RunNotFoundError: without a checkpoint.
      CheckpointError: none restores.
    """
    state, damaged = self.restore_latest(ensemble.abstract_state(members),
                                         set_aside)
    if state is None:
      raise RunNotFoundError(
          f"{self.path} has no checkpoint: its training has not finished an "
          f"epoch. Run python -m vtl.main --config CONFIG --workdir "
          f"{self.path} to train it")
    return state, damaged

  # -- results ---------------------------------------------------------------

  def _read_if_there(self, name: str) -> Any:
    """File `name`'s JSON content, None if it is not there."""
    path = self.path / name
    return json.loads(path.read_text()) if path.is_file() else None

  def write_best_losses(self, content: Mapping) -> None:
    write_atomic(self.path / BEST_LOSSES_FILE, _dumps(content))

  def read_best_losses(self) -> dict | None:
    return self._read_if_there(BEST_LOSSES_FILE)

  def write_summary(self, summary: Mapping, report: str) -> None:
    """summary.json and its report.md."""
    write_atomic(self.path / SUMMARY_FILE, _dumps(summary))
    write_atomic(self.path / REPORT_FILE, report)

  def read_summary(self) -> dict | None:
    return self._read_if_there(SUMMARY_FILE)

  def write_predictor(self, record: Mapping) -> None:
    write_atomic(self.path / PREDICTOR_FILE, json.dumps(record) + "\n")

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
    write_atomic(self.path / TIMINGS_FILE, _dumps(timings))

  def read_timings(self) -> dict:
    return json.loads((self.path / TIMINGS_FILE).read_text())

  def write_cross_validation(self, table: Mapping) -> None:
    """A baseline's hyperparameter cross-validation: every candidate's fold
    scores and the chosen setting."""
    write_atomic(self.path / CROSS_VALIDATION_FILE, _dumps(table))

  def read_cross_validation(self) -> dict | None:
    return self._read_if_there(CROSS_VALIDATION_FILE)

  def write_estimates(self, values: np.ndarray) -> None:
    """A finished cross-validation's (epochs, members, M, T) material-mean
    estimates (`vtl.baselines.cross_validation_estimates`), so an evaluation
    run again reads them instead of inferring every epoch's checkpoint."""
    buffer = io.BytesIO()
    np.save(buffer, np.asarray(values), allow_pickle=False)
    write_atomic(self.path / ESTIMATES_FILE, buffer.getvalue())

  def read_estimates(self) -> np.ndarray | None:
    """The estimates `write_estimates` kept; None if none."""
    path = self.path / ESTIMATES_FILE
    return np.load(path, allow_pickle=False) if path.is_file() else None

  def write_latents(self, material: Mapping[str, np.ndarray],
                    material_ids: np.ndarray, known: np.ndarray,
                    held_out: Mapping[str, np.ndarray]) -> None:
    """What the evaluation scored: each model's (E, M, U) material latents,
    the (M,) material ids, the (E, M) known materials and each held-out
    part's (E, M) materials, so members of several runs can be scored
    together (`vtl.evaluate.pooled_chance`)."""
    arrays = {"material_ids": np.asarray(material_ids),
              "known": np.asarray(known, bool),
              **{f"held_out/{part}": np.asarray(rows, bool)
                 for part, rows in held_out.items()},
              **{f"material/{model}": np.asarray(latents, np.float64)
                 for model, latents in material.items()}}
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    write_atomic(self.path / LATENTS_FILE, buffer.getvalue())

  def read_latents(self) -> dict | None:
    """{"material": {model: (E, M, U)}, "material_ids", "known", "held_out":
    {part: (E, M)}} as `write_latents` wrote them; None if the run was
    evaluated before vtl kept them."""
    path = self.path / LATENTS_FILE
    if not path.is_file():
      return None
    out = {"material": {}, "held_out": {}}
    with np.load(path, allow_pickle=False) as arrays:
      for key in arrays.files:
        group, _, name = key.partition("/")
        if name:
          out[group][name] = arrays[key]
        else:
          out[key] = arrays[key]
    return out

  def write_evaluation_timings(self, timings: Mapping) -> None:
    write_atomic(self.path / EVALUATION_TIMINGS_FILE, _dumps(timings))

  def read_evaluation_timings(self) -> dict:
    return self._read_if_there(EVALUATION_TIMINGS_FILE) or {}

  def write_learning_curve(self, curve: Mapping) -> None:
    write_atomic(self.path / LEARNING_CURVE_FILE, _dumps(curve))

  def read_learning_curve(self) -> dict | None:
    return self._read_if_there(LEARNING_CURVE_FILE)

  # -- the finished marker ---------------------------------------------------

  def mark_finished(self, epochs: int) -> None:
    """Written last by the main job: everything it writes is there."""
    write_atomic(self.path / FINISHED_FILE, _dumps(
        {"epochs": int(epochs), "vtl_version": vtl.__version__}))

  def is_finished(self) -> bool:
    return (self.path / FINISHED_FILE).is_file()


class PredictorNotFoundError(errors.UserError, FileNotFoundError):
  """A workdir whose run cannot predict (unfinished, unevaluated, stale)."""


def save_checkpoint(manager: ocp.CheckpointManager, epoch: int,
                    state: TrainState) -> None:
  """Saves the ensemble's `state` as the checkpoint of `epoch`."""
  manager.save(epoch, args=_orbax().args.StandardSave(state), force=True)


def predictor_record(*, epochs_done: int, material_ids: Sequence[int],
                     material_names: Sequence[str], latents: np.ndarray,
                     known: np.ndarray, references: Mapping,
                     probes: Sequence[Mapping[str, metrics.Probe]],
                     headline: str, edge_energy: np.ndarray) -> dict:
  """predictor.json's content: what `vtl.predict` estimates new images with.

  Args:
    epochs_done: epochs of the checkpoint whose best parameters gave `latents`.
    material_ids, material_names: the M materials.
    latents: (E, M, U) material latents of every member.
    known: (E, M) bool, the materials each member trained on.
    references: {name: `vtl.evaluate.Reference`} property values per material
      and the fit space of each property's probe (its `transforms`).
    probes: per member, {reference name: its probe fitted on its known
      materials, predicting in fit space}.
    headline: the reference estimates default to.
    edge_energy: (M,) each material's mean `preprocess.edge_energy` over
      its trials' crops.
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
      "edge_energy": np.asarray(edge_energy, np.float64).tolist(),
      "references": {
          name: {"properties": list(ref.property_names),
                 "units": dict(ref.units), "values": ref.values.tolist(),
                 "transforms": [t.to_json() for t in ref.transforms],
                 "probes": [probe(p[name]) for p in probes]}
          for name, ref in references.items()},
  }


def predictor_probes(record: Mapping, reference: str) -> list[metrics.Probe]:
  """Every member's probe for `reference` from a predictor record."""
  return [metrics.Probe(*(np.asarray(p[k], np.float64)
                          for k in ("mean", "std", "coef", "intercept")))
          for p in record["references"][reference]["probes"]]


def predictor_transforms(record: Mapping, reference: str
                         ) -> tuple[properties.Transform, ...]:
  """The fit space of each property of `reference` from a predictor record."""
  return tuple(properties.Transform.from_json(t)
               for t in record["references"][reference]["transforms"])

"""The run directory under misuse and faults: one writer at a time, a damaged
checkpoint set aside, writes that a kill cannot leave half done."""

import json
import logging
import os
import re
import shutil
import signal
import socket
import subprocess
import sys

import jax
import numpy as np
import pytest

from vtl import main
from vtl import predict
from vtl import rundir
from vtl import train

# --- the workdir lock ----------------------------------------------------------


def _dead_pid() -> int:
  """The pid of a process that has ended."""
  child = subprocess.Popen([sys.executable, "-c", "pass"])
  child.wait()
  return child.pid


def test_a_second_writer_is_refused_naming_the_holder(tmp_path):
  run_dir = rundir.RunDir(tmp_path / "run")
  with run_dir.lock("first"):
    holder = json.loads((run_dir.path / rundir.LOCK_FILE).read_text())
    assert holder["pid"] == os.getpid()
    assert holder["host"] == socket.gethostname()
    assert run_dir.lock_holder() == holder
    with pytest.raises(rundir.WorkdirLockedError,
                       match=rf"pid {os.getpid()} on host "
                       rf"{socket.gethostname()}, started "
                       rf"{re.escape(holder['started'])} \(first\)\..*delete "):
      run_dir.lock("second").acquire()
  assert not (run_dir.path / rundir.LOCK_FILE).exists()  # released
  assert run_dir.lock_holder() is None
  with run_dir.lock("third"):  # free again
    assert run_dir.lock_holder()["command"] == "third"


def test_the_lock_of_another_process_holds_until_it_dies(tmp_path):
  holder = subprocess.Popen(
      [sys.executable, "-c",
       "import sys; from vtl import rundir; "
       f"rundir.RunDir({str(tmp_path)!r}).lock('other').acquire(); "
       "print('held', flush=True); sys.stdin.read()"],
      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
  try:
    assert holder.stdout.readline().strip() == "held"
    with pytest.raises(rundir.WorkdirLockedError, match=f"pid {holder.pid} "):
      rundir.RunDir(tmp_path).lock().acquire()
  finally:
    holder.send_signal(signal.SIGKILL)  # no cleanup: the lock file stays
    holder.wait()
  assert json.loads((tmp_path / rundir.LOCK_FILE).read_text())["pid"] == holder.pid
  assert rundir.RunDir(tmp_path).lock_holder() is None  # stale
  with rundir.RunDir(tmp_path).lock("after"):
    assert rundir.RunDir(tmp_path).lock_holder()["pid"] == os.getpid()


def test_a_stale_lock_on_this_host_is_taken_over_with_a_warning(tmp_path,
                                                                 caplog):
  pid = _dead_pid()
  (tmp_path / rundir.LOCK_FILE).write_text(json.dumps(
      {"pid": pid, "host": socket.gethostname(),
       "started": "2020-01-01T00:00:00+00:00", "command": "crashed"}))
  with caplog.at_level(logging.WARNING, logger="vtl"):
    with rundir.RunDir(tmp_path).lock("new"):
      holder = json.loads((tmp_path / rundir.LOCK_FILE).read_text())
      assert (holder["pid"], holder["command"]) == (os.getpid(), "new")
  assert f"taking over a stale lock of pid {pid} on this host" in caplog.text


def test_a_lock_of_another_host_is_refused(tmp_path):
  (tmp_path / rundir.LOCK_FILE).write_text(json.dumps(
      {"pid": _dead_pid(), "host": "elsewhere-42",
       "started": "2020-01-01T00:00:00+00:00", "command": "remote"}))
  assert rundir.RunDir(tmp_path).lock_holder()["host"] == "elsewhere-42"
  with pytest.raises(rundir.WorkdirLockedError,
                     match=rf"on host elsewhere-42, .*delete {tmp_path}"):
    rundir.RunDir(tmp_path).lock().acquire()


def test_the_main_job_refuses_a_locked_workdir_before_writing(tmp_path,
                                                              main_job):
  workdir = tmp_path / "run"
  with rundir.RunDir(workdir).lock("holder"):
    with pytest.raises(rundir.WorkdirLockedError, match=f"pid {os.getpid()} "):
      main.train_and_evaluate(main_job[1], workdir)
  assert sorted(p.name for p in workdir.iterdir()) == []


# --- atomic writes -------------------------------------------------------------


def _interrupt_renames(monkeypatch):
  def killed(*args):
    raise KeyboardInterrupt  # as a kill between writing and renaming
  monkeypatch.setattr(rundir.os, "replace", killed)


def test_an_interrupted_write_leaves_the_old_file_whole(tmp_path, monkeypatch):
  run_dir = rundir.RunDir(tmp_path)
  run_dir.write_best_losses({"validation": 1.0})
  run_dir.append_metrics([{"epoch": 1, "member": 0}])
  _interrupt_renames(monkeypatch)
  with pytest.raises(KeyboardInterrupt):
    run_dir.write_best_losses({"validation": 2.0, "more": list(range(1000))})
  with pytest.raises(KeyboardInterrupt):
    run_dir.append_metrics([{"epoch": 2, "member": 0}])
  with pytest.raises(KeyboardInterrupt):
    run_dir.truncate_metrics(0)
  assert run_dir.read_best_losses() == {"validation": 1.0}
  assert run_dir.read_metrics() == [{"epoch": 1, "member": 0}]
  assert sorted(p.name for p in tmp_path.iterdir()) == [
      rundir.BEST_LOSSES_FILE, rundir.METRICS_FILE]  # no temporary left
  monkeypatch.undo()
  run_dir.append_metrics([{"epoch": 2, "member": 0}])
  assert [r["epoch"] for r in run_dir.read_metrics()] == [1, 2]


# --- a damaged checkpoint ------------------------------------------------------


def _files(directory):
  return {str(p.relative_to(directory)): p.read_bytes()
          for p in sorted(directory.rglob("*")) if p.is_file()}


def _damage(step_dir):
  """Overwrites the start of the checkpoint's array metadata, as a disk
  fault would."""
  path = step_dir / "default" / "_METADATA"
  data = bytearray(path.read_bytes())
  data[:64] = b"\xff" * 64
  path.write_bytes(bytes(data))
  return path


def test_a_damaged_latest_checkpoint_falls_back_to_the_previous(
    main_job, tmp_path, caplog):
  source, config, result = main_job
  workdir = tmp_path / "run"
  shutil.copytree(source, workdir)
  run_dir = rundir.RunDir(workdir)
  assert sorted(int(p.name) for p in run_dir.checkpoints_dir.iterdir()) == [1, 2]
  damaged_file = _damage(run_dir.checkpoints_dir / "2")
  damaged = _files(run_dir.checkpoints_dir / "2")

  # Prediction reads only: it says the probes are the damaged checkpoint's.
  with pytest.raises(rundir.PredictorNotFoundError,
                     match=r"probes belong to the checkpoint of epoch 2, "
                     r"which is damaged \(.*_METADATA: UnicodeDecodeError.*"
                     r"re-run python -m vtl.evaluate"):
    predict.Predictor.load(workdir)
  # Reading the run: epoch 1, the damaged one reported and left in place.
  with caplog.at_level(logging.WARNING, logger="vtl"):
    run = train.load_run(workdir)
  assert run.epochs_done == 1
  assert (f"the checkpoint of epoch 2 does not restore ({damaged_file}: "
          "UnicodeDecodeError") in caplog.text
  assert "left in place, using the checkpoint of epoch 1" in caplog.text
  assert _files(run_dir.checkpoints_dir / "2") == damaged

  # Resuming sets it aside, untouched, and trains epoch 2 again from 1: the
  # same parameters as the uninterrupted run.
  data = train.load_data(config)
  resumed = train.train(config, workdir, data, progress=False)
  aside = run_dir.damaged_checkpoints_dir / "2"
  assert _files(aside) == damaged
  assert sorted(int(p.name) for p in run_dir.checkpoints_dir.iterdir()) == [1, 2]
  assert resumed.run.epochs_done == 2
  for a, b in zip(jax.tree.leaves(resumed.run.state.params),
                  jax.tree.leaves(result.run.state.params)):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5,
                               atol=1e-6)
  assert [r["epoch"] for r in run_dir.read_metrics()] == [1, 1, 2, 2]
  assert train.load_run(workdir, data, config).epochs_done == 2  # intact now


def test_no_intact_checkpoint_is_an_error_that_moves_nothing(main_job,
                                                             tmp_path):
  workdir = tmp_path / "run"
  shutil.copytree(main_job[0], workdir)
  run_dir = rundir.RunDir(workdir)
  for step in (1, 2):
    _damage(run_dir.checkpoints_dir / str(step))
  with pytest.raises(rundir.CheckpointError,
                     match=r"none of the checkpoints \[1, 2\] .* restores"):
    train.load_run(workdir, set_aside_damaged=True)
  assert sorted(int(p.name) for p in run_dir.checkpoints_dir.iterdir()) == [1, 2]
  assert not run_dir.damaged_checkpoints_dir.exists()

"""The ensemble sharded over devices and processes gives each member's own numbers.

The sharded runs are smoke main jobs in subprocesses: one with 4 forced CPU
devices (2 members padded to 4), and two processes of one CPU device each,
joined on 127.0.0.1 (a member each). Both are compared member by member
with the same run unsharded in this process (whose compiled programs the
smoke runs of test_train and test_sweep reuse).

How closely: the first epoch's training loss to 1e-5, every loss to 1e-2
(measured: at most 0.28% apart after 2 epochs); the checkpointed
parameters, best parameters and batch statistics to an RMS distance of a
fifth of how far the last epoch moved them in the unsharded run. Float
rounding differs with how many members one program computes (as it does
with `member_group`), and at the smoke network's 1x1 feature maps Adam
turns rounding in near-zero gradients into +-learning-rate steps, so single
parameters differ by as much as training moves them (measured: max 6.4e-3
apart after 2 epochs, which moved them by at most 6.0e-3), but few do: RMS
1.5e-4 apart, against the last epoch's RMS movement of 1.7e-3 (1 epoch = 3
optimiser steps). The negative control: the sharded run's own state one
epoch short fails the same comparison.
"""

import json
import os
import pathlib
import socket
import subprocess
import sys

import jax
import numpy as np
import orbax.checkpoint as ocp
import pytest

from vtl import configuration
from vtl import defaults
from vtl import distributed
from vtl import rundir

ROOT = pathlib.Path(__file__).resolve().parent.parent
SMOKE = ROOT / "configs" / "smoke.py"
ARG = "epochs=2,evaluate=False"  # 2 members: 1 seed x 2 splits


def subprocess_env(data_dir, **extra) -> dict:
  """This checkout first on the path (it may not be the installed one) and
  the test data; the session's compilation cache comes with os.environ
  (conftest.py)."""
  env = dict(os.environ)
  env["PYTHONPATH"] = os.pathsep.join(
      [str(ROOT)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
  env["VTL_DATA_DIR"] = str(data_dir)
  for name in [k for k in env if k.startswith(("SLURM_", "JAX_COORDINATOR"))]:
    del env[name]
  env.pop("XLA_FLAGS", None)
  env.update(extra)
  return env


def main_command(workdir, *flags) -> list[str]:
  return [sys.executable, "-m", "vtl.main", "--config", f"{SMOKE}:{ARG}",
          "--workdir", str(workdir), *flags]


def _records(workdir):
  return [json.loads(line) for line in
          (workdir / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def unsharded(main_job):
  """The session's smoke run: the same training as `ARG` on one device (it
  is evaluated too, which changes none of its training numbers)."""
  workdir, config, result = main_job
  assert configuration.differences(
      configuration.to_dict(configuration.load_config(f"{SMOKE}:{ARG}")),
      configuration.to_dict(config)) == [
          f"data.data_dir: '' -> {config.data.data_dir!r}",
          "evaluation.classification_epochs: 0 -> 2",
          "evaluation.run: False -> True"]
  assert jax.device_count() == 1
  return workdir, result


# The largest RMS distance from the unsharded state, as a fraction of the
# RMS distance the last epoch moved the unsharded state.
MOVEMENT_FRACTION = 0.2


def _rms(a, b) -> float:
  """RMS difference over every leaf of two pytrees of (E, ...) arrays."""
  flat = lambda t: np.concatenate([np.asarray(x, np.float64).ravel()  # noqa: E731
                                   for x in jax.tree_util.tree_leaves(t)])
  return float(np.sqrt(np.mean((flat(a) - flat(b))**2)))


def _restore(workdir, abstract, step):
  with ocp.CheckpointManager((workdir / "checkpoints").absolute()) as manager:
    assert manager.latest_step() == 2
    return manager.restore(step, args=ocp.args.StandardRestore(abstract))


def assert_same_members(workdir, reference, rtol=1e-2):
  ref_dir, result = reference
  got, want = _records(workdir), _records(ref_dir)
  # 2 evaluations x 2 members, once each: no padding member, no second writer.
  assert [(r["epoch"], r["member"]) for r in got] == [
      (e, m) for e in (1, 2) for m in range(2)]
  for a, b in zip(got, want):
    assert (a["seed"], a["split"], a["best_epoch"]) == (
        b["seed"], b["split"], b["best_epoch"])
    if a["epoch"] == 1:
      np.testing.assert_allclose(a["train_loss"], b["train_loss"], rtol=1e-5)
    for key, value in b.items():
      if isinstance(value, float):
        np.testing.assert_allclose(a[key], value, rtol=rtol, err_msg=key)
  assert (json.loads((workdir / "members.json").read_text())
          == json.loads((ref_dir / "members.json").read_text()))
  best, ref_best = (json.loads((d / "best_losses.json").read_text())
                    for d in (workdir, ref_dir))
  assert best["best_epoch"] == ref_best["best_epoch"]
  np.testing.assert_allclose(best["unknown"]["loss"]["per_member"],
                             ref_best["unknown"]["loss"]["per_member"], rtol=rtol)
  # The checkpoint holds the 2 members' states, restorable on one device.
  abstract = distributed.with_member_sharding(
      jax.eval_shape(result.run.ensemble.init, result.run.members),
      distributed.ensemble_mesh())
  state, short = (_restore(workdir, abstract, step) for step in (2, 1))
  ref, ref_short = result.run.state, _restore(ref_dir, abstract, 1)
  assert jax.tree_util.tree_leaves(state.params)[0].shape[0] == 2
  for part, moved_part in (("params", "params"), ("best_params", "params"),
                           ("batch_stats", "batch_stats"),
                           ("best_batch_stats", "batch_stats")):
    moved = _rms(getattr(ref, moved_part), getattr(ref_short, moved_part))
    tolerance = MOVEMENT_FRACTION * moved
    gap = _rms(getattr(state, part), getattr(ref, part))
    assert gap <= tolerance, (
        f"{part}: RMS {gap:.2e} from the unsharded run's, more than "
        f"{MOVEMENT_FRACTION} x the {moved:.2e} its last epoch moved them")
    if part in ("params", "batch_stats"):  # both members moved in epoch 2
      short_gap = _rms(getattr(short, part), getattr(ref, part))
      assert short_gap > tolerance, (part, short_gap, tolerance)
  np.testing.assert_array_equal(state.epoch, ref.epoch)
  np.testing.assert_array_equal(state.best_epoch, ref.best_epoch)


def test_four_devices_give_each_member_its_unsharded_numbers(
    unsharded, small_data_dir, tmp_path):
  env = subprocess_env(small_data_dir,
                       XLA_FLAGS="--xla_force_host_platform_device_count=4")
  run = subprocess.run(main_command(tmp_path), env=env, capture_output=True,
                       text=True, timeout=300, cwd=tmp_path)
  assert run.returncode == 0, run.stderr[-3000:]
  assert "ensemble of 2 members (1 seed(s) x 2 split(s)), VisuoTactileNet, on 4 device(s)" in run.stderr
  assert_same_members(tmp_path, unsharded)
  assert rundir.RunDir(tmp_path).is_finished()


def _free_port() -> int:
  with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


def test_two_processes_train_one_ensemble(unsharded, small_data_dir, tmp_path):
  address = f"127.0.0.1:{_free_port()}"
  env = subprocess_env(small_data_dir)
  logs = [open(tmp_path / f"process_{i}.log", "w+") for i in range(2)]
  procs = [subprocess.Popen(
      main_command(tmp_path / "run",
                   f"--config.distributed.coordinator_address={address}",
                   "--config.distributed.num_processes=2",
                   f"--config.distributed.process_id={i}"),
      env=env, stdout=logs[i], stderr=subprocess.STDOUT, cwd=tmp_path)
           for i in range(2)]
  try:
    codes = [p.wait(timeout=400) for p in procs]
  finally:
    for p in procs:
      if p.poll() is None:
        p.kill()
  text = [(tmp_path / f"process_{i}.log").read_text() for i in range(2)]
  assert codes == [0, 0], text[0][-3000:] + text[1][-3000:]
  assert "on 2 device(s)" in text[0]
  assert "process 1 of 2, 1 of 2 devices here" in text[1]
  assert_same_members(tmp_path / "run", unsharded)
  # Each process wrote its own members' shards of the checkpoint.
  step = tmp_path / "run" / "checkpoints" / "2" / "default"
  assert {p.name for p in step.glob("ocdbt.process_*")} == {
      "ocdbt.process_0", "ocdbt.process_1"}


def test_distributed_settings_that_cannot_work_say_what_to_set(monkeypatch):
  for name in [k for k in os.environ if k.startswith(("SLURM_", "JAX_COORD"))]:
    monkeypatch.delenv(name)
  config = defaults.distributed_config()
  assert distributed.initialize(config) is False  # one process, nothing to do
  config.num_processes, config.process_id = 2, 1
  with pytest.raises(ValueError, match="set distributed.coordinator_address"):
    distributed.initialize(config)
  config = defaults.distributed_config()
  config.coordinator_address = "127.0.0.1:1234"
  with pytest.raises(ValueError, match="distributed.num_processes=N and "
                                       "distributed.process_id=I"):
    distributed.initialize(config)
  config.num_processes, config.process_id = 2, 2
  with pytest.raises(ValueError, match=r"must lie in \[0, 2\)"):
    distributed.initialize(config)



SHARDED_GROUPS = """
import jax, jax.numpy as jnp, numpy as np
from jax.sharding import PartitionSpec as P
from vtl import distributed, ensemble
assert jax.device_count() == 4
mesh = distributed.ensemble_mesh()

def fn(state, shared, member):
  return {"w": state["w"] * shared + member}, jnp.sum(state["w"])

for count in (2, 4, 6, 8):  # padded to 4, 4, 8, 8
  state = {"w": jnp.arange(count * 3.0).reshape(count, 3)}
  member = jnp.arange(count * 1.0)[:, None] * jnp.ones((count, 3))
  want = jax.vmap(fn, in_axes=(0, None, 0))(state, 2.0, member)
  for group in (0, 1, 2):
    sharded = jax.jit(distributed.shard_members(
        ensemble.member_vmap(fn, (0, None, 0), group), mesh, (0, None, 0)))
    got = sharded(distributed.put_members(state, mesh), 2.0,
                  distributed.put_members(member, mesh))
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
      assert a.shape == b.shape, (count, group, a.shape)
      np.testing.assert_array_equal(distributed.to_host(a), b)
    spec = got[0]["w"].sharding.spec
    assert spec == (P("ensemble") if count % 4 == 0 else P()), (count, spec)
print("ok")
"""


def test_member_groups_sharded_over_four_devices_give_one_vmap(small_data_dir,
                                                               tmp_path):
  env = subprocess_env(small_data_dir,
                       XLA_FLAGS="--xla_force_host_platform_device_count=4")
  run = subprocess.run([sys.executable, "-c", SHARDED_GROUPS], env=env,
                       capture_output=True, text=True, timeout=120,
                       cwd=tmp_path)
  assert run.returncode == 0 and run.stdout.strip() == "ok", run.stderr[-3000:]

"""Sweeps: points from a sweep config, runs here and through submitit, one table."""

import csv
import json
import logging
import os
import pathlib
import shutil
import socket
import subprocess
import sys

import numpy as np
import pytest
from test_distributed import subprocess_env

from vtl import configuration
from vtl import plots
from vtl import rundir
from vtl import sweep

ROOT = pathlib.Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"
# Two edge operators: data differs, compiled programs (shapes) do not, so
# every run after the first reuses the compilation cache. 1 epoch each.
SWEEP = f"{CONFIGS / 'sweep_edges.py'}:smoke,epochs=1"
OPERATORS = ("sobel", "laplacian")


def _sweep(workdir, executor, data_dir, *flags):
  return subprocess.run(
      [sys.executable, str(ROOT / "launch" / "sweep.py"), "--config", SWEEP,
       "--workdir", str(workdir), "--executor", executor, *flags],
      env=subprocess_env(data_dir), capture_output=True, text=True,
      timeout=600, cwd=workdir.parent)


def _table(path):
  with open(path, newline="") as f:
    return list(csv.DictReader(f))


def test_points_of_a_product_and_a_zip(tmp_path):
  config = configuration.sweep_config(f"{CONFIGS / 'smoke.py'}",
                              {"model": {"latent_dim": (2, 4)},
                               "data": {"edges": {"operator": ("sobel", "canny")}}})
  points = sweep.expand(config, tmp_path)
  # Axes in the order of their dotted names, the last varying fastest.
  assert [p.values for p in points] == [
      {"data.edges.operator": a, "model.latent_dim": b}
      for a in ("sobel", "canny") for b in (2, 4)]
  assert points[1].name == "data.edges.operator=sobel,model.latent_dim=4"
  assert points[1].workdir == tmp_path / "runs" / points[1].name
  config.kind = "zip"
  assert [p.values for p in sweep.expand(config, tmp_path)] == [
      {"data.edges.operator": "sobel", "model.latent_dim": 2},
      {"data.edges.operator": "canny", "model.latent_dim": 4}]
  command = sweep.main_command(config, points[0])
  assert command[1:3] == ["-m", "vtl.main"]
  assert command[-2:] == ["--config.data.edges.operator=sobel",
                          "--config.model.latent_dim=2"]
  config.axes.model.latent_dim = (2, 4, 8)
  with pytest.raises(ValueError, match="kind='zip' needs axes of one length"):
    sweep.expand(config, tmp_path)
  for axes, message in [({"seeds": (1, 2)}, "seeds and splits"),
                        ({"data": {"split": {"count": (1, 2)}}}, "not swept"),
                        ({"model": {"latent_dims": (2,)}}, "cannot take")]:
    with pytest.raises(ValueError, match=message):
      sweep.expand(configuration.sweep_config(str(CONFIGS / "smoke.py"), axes), tmp_path)


def test_a_point_its_job_would_refuse_is_refused_when_expanded(tmp_path):
  # Two operators stacked need two image channels: a product that keeps one
  # channel for them is refused before any job starts, naming the point.
  config = configuration.sweep_config(
      str(CONFIGS / "smoke.py"),
      {"data": {"edges": {"operator": ("sobel", "sobel+grey")}}})
  with pytest.raises(ValueError, match=r"data.edges.operator=sobel\+grey is "
                     r"not a valid run: .*model.image_channels=1: must be 2"):
    sweep.expand(config, tmp_path)
  # The edge sweep zips the channels to the operator: every point is valid.
  points = sweep.expand(configuration.load_config(
      str(CONFIGS / "sweep_edges.py")), tmp_path)
  assert len(points) == 12
  assert {(p.values["data.edges.operator"], p.values["model.image_channels"])
          for p in points} == {("sobel", 1), ("scharr", 1), ("laplacian", 1),
                               ("canny", 1), ("grey", 1), ("sobel+grey", 2)}
  assert len({p.name for p in points}) == 12


def test_every_sweep_config_takes_smoke():
  for path in sorted(CONFIGS.glob("sweep_*.py")):
    config = configuration.load_config(f"{path}:smoke")
    assert config.base.startswith(str(CONFIGS / "smoke.py")), path
    assert len(sweep.expand(config, "/nonexistent")) == 2, path


def test_summaries_of_either_file_become_the_same_columns(tmp_path):
  best_losses = {"validation": {"loss": {"mean": 0.1, "std": 0.01,
                                         "per_member": [0.09, 0.11]}},
                 "unknown": {"loss": {"mean": 0.2, "std": 0.02,
                                      "per_member": [0.18, 0.22]}},
                 "best_epoch": [3, 2]}
  summary = {"unknown": {"loss": {"mean": 0.3, "std": 0.03},
                         "probe": {"roughness": {"r2": {"mean": 0.5, "std": 0.1,
                                                        "interval": [0.4, 0.6]}}}},
             "validation": {"loss": {"mean": 0.25, "std": 0.025}},
             "members": 2, "note": {"mean": "not a number", "std": 1}}
  assert sweep.flatten_stats(best_losses) == {
      "validation/loss/mean": 0.1, "validation/loss/std": 0.01,
      "unknown/loss/mean": 0.2, "unknown/loss/std": 0.02}
  chance = {"probe_rho": {"mean": 0.4, "std": 0.1, "per_member": [0.3, 0.5]},
            "chance": {"probe_rho": {"mean": 0.0, "p95": 0.5, "p_value": 0.2}}}
  assert sweep.flatten_stats(chance) == {
      "probe_rho/mean": 0.4, "probe_rho/std": 0.1,
      "chance/probe_rho/mean": 0.0, "chance/probe_rho/p95": 0.5,
      "chance/probe_rho/p_value": 0.2}
  config = configuration.sweep_config(str(CONFIGS / "smoke.py"),
                              {"model": {"latent_dim": (2, 4, 8)}})
  points = sweep.expand(config, tmp_path)
  for point, contents in zip(points, [best_losses, summary, None]):
    point.workdir.mkdir(parents=True)
    (point.workdir / rundir.FINISHED_FILE).write_text("{}\n")
    if contents is not None:
      name = "summary.json" if "members" in contents else "best_losses.json"
      (point.workdir / name).write_text(json.dumps(contents))
  (points[0].workdir / rundir.FINISHED_FILE).unlink()  # not finished: left out
  rows = sweep.collect(points, tmp_path / "sweep_summary.csv")
  table = _table(tmp_path / "sweep_summary.csv")
  assert [r["run"] for r in table] == ["model.latent_dim=4"] == [
      r["run"] for r in rows]
  assert list(table[0]) == [
      "run", "model.latent_dim", "summary_file",
      "unknown/loss/mean", "unknown/loss/std",
      "unknown/probe/roughness/r2/mean", "unknown/probe/roughness/r2/std",
      "validation/loss/mean", "validation/loss/std"]
  assert table[0]["summary_file"] == "summary.json"
  assert float(table[0]["unknown/probe/roughness/r2/mean"]) == 0.5
  assert sweep.plot_headline(rows, config.headline, tmp_path / "plot.png") == [
      "validation/loss", "unknown/loss"]
  assert (tmp_path / "plot.png").stat().st_size > 0


def test_a_local_sweep_then_submitit_give_one_table(small_data_dir, tmp_path):
  local = tmp_path / "local"
  local.mkdir()
  run = _sweep(local, "local", small_data_dir)
  assert run.returncode == 0, run.stderr[-3000:]
  table = _table(local / "sweep_summary.csv")
  assert [r["data.edges.operator"] for r in table] == list(OPERATORS)
  assert [r["data.crops.max_rotation"] for r in table] == ["180.0"] * 2
  for row in table:
    workdir = local / "runs" / row["run"]
    best = json.loads((workdir / "best_losses.json").read_text())
    for part in ("validation", "test", "unknown"):
      for stat in ("mean", "std"):
        assert float(row[f"{part}/loss/{stat}"]) == best[part]["loss"][stat]
    config = json.loads((workdir / "config.json").read_text())
    assert config["data"]["edges"]["operator"] == row["data.edges.operator"]
    assert config["train"]["epochs"] == 1
  assert table[0]["validation/loss/mean"] != table[1]["validation/loss/mean"]
  assert (local / "sweep_summary.png").stat().st_size > 0

  # Relaunched: both runs are finished, nothing runs again.
  marks = [(local / "runs" / r["run"] / rundir.FINISHED_FILE).stat().st_mtime_ns
           for r in table]
  again = _sweep(local, "local", small_data_dir)
  assert again.returncode == 0, again.stderr[-3000:]
  assert "2 point(s), 0 to run" in again.stderr
  assert marks == [(local / "runs" / r["run"] / rundir.FINISHED_FILE).stat().st_mtime_ns
                   for r in table]
  assert _table(local / "sweep_summary.csv") == table

  # The Slurm path, through submitit's local executor: the same table. The
  # first point is already finished there (copied), so one job is submitted.
  other = tmp_path / "submitit"
  shutil.copytree(local / "runs" / table[0]["run"],
                  other / "runs" / table[0]["run"])
  run = _sweep(other, "submitit_local", small_data_dir)
  assert run.returncode == 0, run.stderr[-3000:]
  assert "2 point(s), 1 to run" in run.stderr
  assert f"submitted {table[1]['run']}" in run.stderr
  assert f"submitted {table[0]['run']}" not in run.stderr
  assert list((other / "submitit").glob("*_result.pkl"))
  got = _table(other / "sweep_summary.csv")
  assert [r["run"] for r in got] == [r["run"] for r in table]
  assert list(got[0]) == list(table[0])
  for a, b in zip(got, table):
    numbers = [k for k in a if "/" in k]
    np.testing.assert_allclose([float(a[k]) for k in numbers],
                               [float(b[k]) for k in numbers], rtol=1e-6)


def test_the_scaling_study_trains_every_point_about_the_same_steps(tmp_path):
  config = configuration.load_config(str(CONFIGS / "sweep_scaling.py"))
  points = sweep.expand(config, tmp_path)
  assert [p.values["data.split.num_known"] for p in points] == [15, 30, 60,
                                                                120]
  base = configuration.load_config(config.base)
  steps = []
  for point in points:
    run = base.copy_and_resolve_references()
    run.update_from_flattened_dict(point.values)
    assert run.data.name == "synthetic_vt/world300"
    assert run.seeds * run.data.split.count == 8
    assert run.data.split.num_unknown == 60
    assert set(range(16, 26)) <= set(run.data.split.unknown_ids)
    # The held-out set docs/scaling/ scored, whatever the default run's.
    assert run.data.split.seed == 0
    # 4 trials a material: 2 train; 8 crops; batch 15.
    per_epoch = run.data.split.num_known * 2 * 8 // run.train.batch_size
    steps.append(run.train.epochs * per_epoch)
    # As many evaluations of every held-out crop at every point.
    assert run.train.epochs // run.train.eval_every == 16
  assert min(steps) >= 4096 and max(steps) < 4096 * 1.1
  assert run.data.split.held_out_sets == 1
  # held_out_sets=4: every point's split k holds out the set of split seed k.
  spread = configuration.load_config(
      str(CONFIGS / "sweep_scaling.py:held_out_sets=4"))
  assert configuration.load_config(spread.base).data.split.held_out_sets == 4


def _summary(rho_by_model, catalogue=None):
  def entry(rho):
    return {"probe_rho": {"mean": float(np.mean(rho)), "ci95": [-1.0, 1.0],
                          "per_member": list(rho)},
            "chance": {"probe_rho": {"mean": 0.0, "p95": 0.3,
                                     "p_value": 0.5}}}
  parts = lambda rho: {"unknown": {"ground_truth": {  # noqa: E731
      p: entry(rho) for p in ("roughness", "hardness", "friction")}}}
  models = {m: {"properties": parts(rho)} for m, rho in rho_by_model.items()}
  if catalogue is not None:
    models["proposed"]["properties"]["unknown_catalogue"] = {
        "ground_truth": {"hardness": entry(catalogue)}}
  return {"headline": {"reference": "ground_truth",
                       "properties": ["roughness", "hardness", "friction"]},
          "run": {"members": [{"index": 0}, {"index": 1}]}, "models": models}


def test_member_scores_read_every_members_held_out_scores(tmp_path):
  points = []
  for known, rho in ((15, [0.1, 0.3]), (30, [0.5, 0.7])):
    point = sweep.Point(f"num_known={known}", {"data.split.num_known": known},
                        tmp_path / str(known))
    run = rundir.RunDir(point.workdir)
    point.workdir.mkdir()
    run.write_summary(_summary({"proposed": rho, "pca": [0.0, 0.2]},
                               catalogue=[0.9, 0.8]), "")
    run.mark_finished(1)
    points.append(point)
  unfinished = sweep.Point("num_known=60", {"data.split.num_known": 60},
                           tmp_path / "60")
  rows = sweep.member_scores(points + [unfinished])
  # 2 points x 2 models x 3 properties on "unknown", + 2 catalogue rows.
  assert len(rows) == 2 * 2 * 3 + 2
  mine = [r for r in rows if r["model"] == "proposed" and r["part"] ==
          "unknown" and r["property"] == "friction"]
  assert [r["per_member"] for r in mine] == [[0.1, 0.3], [0.5, 0.7]]
  assert [r["mean"] for r in mine] == [pytest.approx(0.2), pytest.approx(0.6)]
  assert {r["p_value"] for r in rows} == {0.5}
  figure = plots.study(rows, "data.split.num_known", tmp_path / "study.png")
  assert figure.stat().st_size > 0


def test_pending_skips_a_running_point_and_a_finished_one(tmp_path, caplog):
  points = [sweep.Point(name, {}, tmp_path / "runs" / name)
            for name in ("finished", "running", "stale", "new")]
  config = configuration.load_config(str(CONFIGS / "smoke.py"))
  finished = rundir.RunDir(points[0].workdir)
  finished.start(config)
  finished.mark_finished(3)
  # A lock left by a process of this host that has ended: not running.
  child = subprocess.Popen([sys.executable, "-c", "pass"])
  child.wait()
  points[2].workdir.mkdir(parents=True)
  (points[2].workdir / rundir.LOCK_FILE).write_text(json.dumps(
      {"pid": child.pid, "host": socket.gethostname(), "started": "then"}))
  with rundir.RunDir(points[1].workdir).lock("python -m vtl.main"):
    with caplog.at_level(logging.INFO, logger="vtl"):
      todo = sweep.pending(points)
  assert [p.name for p in todo] == ["stale", "new"]
  assert "skipping finished: finished" in caplog.text
  assert f"skipping running: running (pid {os.getpid()} on " in caplog.text
  assert sweep.pending(points[1:2]) == points[1:2]  # released: runs again

"""Learning curves: the plateau rule, the per-material-mean floor, and a
curve read from a finished run's checkpoints."""

import shutil

import numpy as np
import pytest

from vtl import curves
from vtl import preprocess as P
from vtl import rundir
from vtl import train


def test_the_plateau_is_the_best_loss_and_converged_only_when_run_twice_as_long():
  epochs = [1, 2, 3, 4, 5, 6, 7, 8]
  losses = [1.0, 0.5, 0.30, 0.21, 0.20, 0.205, 0.21, 0.202]
  p = curves.plateau(epochs, losses, steps_per_epoch=10)
  assert p["best"] == 0.20 and p["best_epoch"] == 5
  # 0.21 <= 0.20 * 1.05: epoch 4 is within 5%.
  assert p["epoch_within"] == 4 and p["steps_within"] == 40
  assert not p["converged"]  # 8 < 2 x 5
  longer = curves.plateau(epochs + [9, 10], losses + [0.203, 0.204], 10)
  assert longer["converged"] and longer["best_epoch"] == 5
  with pytest.raises(ValueError, match="as many epochs as losses"):
    curves.plateau([1, 2], [0.1], 10)


def test_the_material_mean_floor_predicts_each_trial_by_its_materials_mean(
    main_job):
  data = train.load_data(main_job[1])
  split = data.splits[0]
  errors = []
  for trial in data.indices(0, "validation"):
    same = [t for t in data.indices(0, "train")
            if data.material[t] == data.material[trial]]
    mean = np.mean([P.normalize_tactile(data.tactile[t], split.scale)
                    for t in same], axis=0)
    target = P.normalize_tactile(data.tactile[trial], split.scale)
    errors.append(np.mean((mean - target)**2))
  assert curves.material_mean_floor(data, 0) == pytest.approx(
      float(np.mean(errors)), rel=1e-5)


def test_a_learning_curve_scores_every_kept_checkpoint(main_job, tmp_path):
  workdir = tmp_path / "run"
  shutil.copytree(main_job[0], workdir)
  curve = curves.learning_curve(workdir)
  config = main_job[1]
  assert curve["epochs"] == list(range(1, config.train.epochs + 1))
  assert [c["epoch"] for c in curve["checkpoints"]] == rundir.RunDir(
      workdir).checkpoint_steps() == [1, 2]
  records = rundir.RunDir(workdir).read_metrics()
  last = [r["validation_loss"] for r in records if r["epoch"] == 2]
  assert curve["validation_mse"][-1] == pytest.approx(np.mean(last))
  for point in curve["checkpoints"]:
    assert set(point["probe_rho"]) == {"roughness", "hardness", "friction"}
    assert all(-1 <= v <= 1 for v in point["probe_rho"].values())
  assert rundir.RunDir(workdir).read_learning_curve() == curve
  assert (workdir / "plots" / "learning_curve.png").stat().st_size > 0
  assert "per-material-mean floor" in curves.format_curve(curve)

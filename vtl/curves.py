"""Learning curves: how far a run's training got, and what its latent space
knew at each kept checkpoint.

    python -m vtl.curves --workdir runs/curve

For a finished (or stopped) run it writes ``learning_curve.json`` and
``plots/learning_curve.png``:

- the validation MSE of every epoch (from metrics.jsonl), member mean and
  per member, with its **plateau** (`plateau`: the best validation MSE; the
  run is long enough to call it one only if it lasted at least twice the
  epoch of the best) and the steps to come within 5% of it;
- the **per-material-mean floor** (`material_mean_floor`): the validation
  MSE of predicting every trial by the mean normalised sequence of its
  material's training trials, which is what an encoder that only recognises
  the material, and carries no trial-specific information, can reach;
- the unknown materials' probe rho of each headline property at every kept
  checkpoint's current parameters, with its chance level, scored exactly as
  `vtl.evaluate` scores a run. Nothing here chooses anything: the curve is
  read, never used to pick parameters or epochs.

Keep every checkpoint for a curve: ``--config.train.checkpoint_every=1
--config.train.keep_checkpoints=1000``.
"""

from __future__ import annotations

import logging
import pathlib
from collections.abc import Mapping, Sequence

import numpy as np

from vtl import baselines as baselines_lib
from vtl import data as data_lib
from vtl import distributed
from vtl import errors
from vtl import evaluate
from vtl import plots
from vtl import preprocess
from vtl import rundir
from vtl import runtime
from vtl import train as train_lib

log = logging.getLogger(__name__)

# Within this fraction of the plateau counts as reached.
PLATEAU_TOLERANCE = 0.05


def plateau(epochs: Sequence[int], losses: Sequence[float],
            steps_per_epoch: int, tolerance: float = PLATEAU_TOLERANCE) -> dict:
  """Where a validation curve stops improving.

  Args:
    epochs: (n,) increasing epoch numbers; losses: (n,) validation MSE.
    steps_per_epoch: optimiser steps an epoch (to report steps).

  Returns:
    {"best": the lowest loss, "best_epoch", "epoch_within": the first epoch
    within `tolerance` of it, "steps_within": its steps, "converged": whether
    the curve lasted at least twice the best epoch (else the plateau is only
    the lowest loss so far)}.
  """
  epochs = np.asarray(epochs, np.int64)
  losses = np.asarray(losses, np.float64)
  if not len(epochs) or len(epochs) != len(losses):
    raise ValueError(f"need as many epochs as losses, at least one; got "
                     f"{len(epochs)} and {len(losses)}")
  best = int(np.argmin(losses))
  within = int(np.flatnonzero(losses <= losses[best] * (1 + tolerance))[0])
  return {"best": float(losses[best]), "best_epoch": int(epochs[best]),
          "epoch_within": int(epochs[within]),
          "steps_within": int(epochs[within]) * steps_per_epoch,
          "converged": bool(epochs[-1] >= 2 * epochs[best])}


def material_mean_floor(data: data_lib.VisuoTactileData, split: int,
                        target: str = "sequence") -> float:
  """The validation MSE of predicting each known material's validation
  trials by the mean of its training trials (the decoder's `target`, scaled
  with the split's tactile scale, as the training loss sees them;
  `train_lib.material_mean_targets`)."""
  validation = data.indices(split, "validation")
  if not len(validation):
    raise ValueError("the data has no validation trials (data.validation_trials"
                     " = 0): there is no validation MSE to compare with")
  means = train_lib.material_mean_targets(data, split, target)
  values = np.asarray(preprocess.tactile_target(
      data.tactile[validation], data.splits[split].scale, target))
  predicted = means[data.material[validation]]
  return float(np.mean((predicted - values.reshape(len(validation), -1))**2))


def _validation_curves(records: Sequence[Mapping], members: int
                       ) -> tuple[np.ndarray, np.ndarray]:
  """(epochs,), (members, epochs) validation losses from metrics.jsonl."""
  by_epoch: dict[int, dict[int, float]] = {}
  for r in records:
    if "validation_loss" in r:
      by_epoch.setdefault(int(r["epoch"]), {})[int(r["member"])] = float(
          r["validation_loss"])
  epochs = np.array(sorted(e for e, v in by_epoch.items()
                           if len(v) == members), np.int64)
  if not len(epochs):
    raise ValueError("metrics.jsonl has no epoch with every member's "
                     "validation loss: train with train.eval_every=1")
  return epochs, np.array([[by_epoch[e][m] for e in epochs]
                           for m in range(members)])


def learning_curve(workdir: str | pathlib.Path,
                   data: data_lib.VisuoTactileData | None = None) -> dict:
  """The learning curve of the run in `workdir` (see the module docstring);
  writes learning_curve.json and, with plots on, plots/learning_curve.png."""
  run_dir = rundir.RunDir(workdir)
  config = run_dir.read_config()
  data = train_lib.load_data(config) if data is None else data
  train_lib.check_config(config, data)
  ensemble, members, _, records = train_lib.build_ensemble(config, data)
  steps_per_epoch = train_lib.steps_per_epoch(members, config.train.batch_size)
  epochs, losses = _validation_curves(run_dir.read_metrics(), len(records))
  mean_loss = losses.mean(axis=0)
  splits = [baselines_lib.split_index(data, m.split) for m in records]
  floors = [material_mean_floor(data, s, ensemble.task.target)
            for s in splits]
  refs = evaluate.references(data)
  headline_ref = "ground_truth" if "ground_truth" in refs else "proxies"
  refs = {headline_ref: refs[headline_ref]}
  known = evaluate.known_materials(data, records)
  held_out = evaluate.held_out_parts(data, records)
  dataset = distributed.put_replicated(train_lib.device_dataset(data),
                                       ensemble.mesh)
  checkpoints = []
  for step in run_dir.checkpoint_steps():
    try:
      state = run_dir.restore_step(ensemble, members, step)
    except Exception as error:  # noqa: BLE001 - as rundir.restore_intact
      log.warning("the checkpoint of epoch %d does not restore (%s: %s); "
                  "left out of the curve", step, type(error).__name__,
                  errors.one_line(error, 200))
      continue
    latents = baselines_lib.ensemble_latents(
        ensemble, state.params, state.batch_stats, dataset, members, data)
    flat = latents.sample.reshape(len(records), -1, latents.sample.shape[-1])
    summary, _ = evaluate.score_model(latents.material, flat, known, refs,
                                      config.evaluation, held_out)
    scores = summary["properties"]["unknown"][headline_ref]
    checkpoints.append({
        "epoch": int(step), "steps": int(step) * steps_per_epoch,
        "probe_rho": {p: scores[p]["probe_rho"]["mean"]
                      for p in evaluate.HEADLINE},
        "probe_rho_p95": {p: scores[p]["chance"]["probe_rho"]["p95"]
                          for p in evaluate.HEADLINE},
        "probe_rho_p_value": {p: scores[p]["chance"]["probe_rho"]["p_value"]
                              for p in evaluate.HEADLINE}})
    log.info("checkpoint %d: unknown probe rho %s", step,
             checkpoints[-1]["probe_rho"])
  curve = {
      "workdir": str(run_dir.path), "members": len(records),
      "image_size": int(config.model.image_size),
      "batch_size": int(config.train.batch_size),
      "learning_rate": float(config.train.learning_rate),
      "steps_per_epoch": steps_per_epoch,
      "epochs": epochs.tolist(), "validation_mse": mean_loss.tolist(),
      "validation_mse_per_member": losses.tolist(),
      "plateau": plateau(epochs, mean_loss, steps_per_epoch),
      "plateau_per_member": [plateau(epochs, row, steps_per_epoch)
                             for row in losses],
      "material_mean_floor": float(np.mean(floors)),
      "material_mean_floor_per_member": floors,
      "reference": headline_ref, "checkpoints": checkpoints}
  run_dir.write_learning_curve(curve)
  if config.evaluation.plots:
    run_dir.plots_dir.mkdir(exist_ok=True)
    plots.learning_curve(curve, run_dir.plots_dir / "learning_curve.png")
  return curve


def format_curve(curve: Mapping) -> str:
  """The curve's numbers as a few lines of text."""
  p = curve["plateau"]
  lines = [f"validation MSE: best {p['best']:.4f} at epoch {p['best_epoch']} "
           f"of {curve['epochs'][-1]} ({'a plateau' if p['converged'] else 'still improving: not a plateau'}); "
           f"within 5% at epoch {p['epoch_within']} ({p['steps_within']} "
           f"steps); per-material-mean floor {curve['material_mean_floor']:.4f}"]
  for c in curve["checkpoints"]:
    lines.append(f"epoch {c['epoch']:4d}: unknown probe rho " + ", ".join(
        f"{k} {v:+.2f} (chance p95 {c['probe_rho_p95'][k]:.2f})"
        for k, v in c["probe_rho"].items()))
  return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
  import argparse  # noqa: PLC0415
  parser = argparse.ArgumentParser(
      prog="python -m vtl.curves",
      description="A run's learning curve: validation MSE, its plateau, and "
                  "the unknown probe rho at every kept checkpoint.")
  parser.add_argument("--workdir", required=True, help="the run's directory")
  parser.add_argument("--debug", action="store_true",
                      help="show the traceback of a user error too")
  args = parser.parse_args(argv)
  with errors.reported("vtl.curves", args.debug):
    runtime.setup()
    with rundir.RunDir(args.workdir).lock():  # it writes the curve's files
      curve = learning_curve(args.workdir)
  print(format_curve(curve))


if __name__ == "__main__":
  main()

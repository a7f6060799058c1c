"""Runs a sweep of main jobs here or on Slurm, then summarises them.

    python launch/sweep.py --config configs/sweep_latent.py --workdir runs/latent \\
        --executor local --parallel 2
    python launch/sweep.py --config configs/sweep_latent.py --workdir runs/latent \\
        --executor slurm --gpus 1 --time 120 --partition gpu

Every point of the sweep config (`vtl.sweep`) is one ``python -m vtl.main``
run in ``<workdir>/runs/<point>``; finished runs, and runs another launch is
running (their workdir locked), are skipped, so relaunching runs what is
missing. ``--executor local`` runs them here, ``--parallel`` at
a time; ``slurm`` submits one job each with submitit and waits;
``submitit_local`` goes through submitit's local executor instead (the Slurm
path without a cluster). When all are done it writes
``<workdir>/sweep_summary.csv`` and ``sweep_summary.png``, every member's
held-out scores with the commit and config in ``sweep_scores.json``, and,
for a sweep config with ``study_x`` (e.g. configs/sweep_scaling.py), the
scores against that field in ``study_figure``.
"""

import json
import logging
import pathlib
import sys
import time

from absl import app
from absl import flags
from absl import logging as absl_logging
from ml_collections import config_flags

from vtl import configuration
from vtl import plots
from vtl import provenance
from vtl import sweep

_CONFIG = config_flags.DEFINE_config_file(
    "config", None, "Sweep config file, with arguments after a colon.",
    lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "Directory of the sweep.")
_EXECUTOR = flags.DEFINE_enum(
    "executor", "local", ["local", "slurm", "submitit_local"],
    "Where the runs go: here, Slurm, or submitit's local executor.")
_PARALLEL = flags.DEFINE_integer(
    "parallel", 1, "local: runs at a time (each uses every CPU core it gets).")
_GPUS = flags.DEFINE_integer("gpus", 1, "slurm: GPUs per node of each run.")
_NODES = flags.DEFINE_integer(
    "nodes", 1, "slurm: nodes per run; several train its ensemble together.")
_CPUS = flags.DEFINE_integer("cpus_per_task", 8, "slurm: CPU cores per node.")
_TIME = flags.DEFINE_integer("time", 60, "slurm: time limit of a run, minutes.")
_PARTITION = flags.DEFINE_string("partition", "",
                                 "slurm: partition; empty: the default.")
flags.mark_flags_as_required(["config", "workdir"])


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  absl_logging.set_verbosity(absl_logging.WARNING)
  log = logging.getLogger("vtl")
  handler = logging.StreamHandler()
  handler.setFormatter(logging.Formatter("%(asctime)s %(message)s", "%H:%M:%S"))
  log.addHandler(handler)
  log.setLevel(logging.INFO)
  log.propagate = False

  config, workdir = _CONFIG.value, pathlib.Path(_WORKDIR.value)
  workdir.mkdir(parents=True, exist_ok=True)
  points = sweep.expand(config, workdir)
  (workdir / "sweep.json").write_text(json.dumps(
      {"config": configuration.to_dict(config),
       "points": [{"name": p.name, "values": p.values} for p in points]},
      indent=2, default=str) + "\n")
  todo = sweep.pending(points)
  log.info("%d point(s), %d to run, executor %s", len(points), len(todo),
           _EXECUTOR.value)
  start = time.perf_counter()
  failures = []
  if todo and _EXECUTOR.value == "local":
    failures = sweep.run_local(config, todo, _PARALLEL.value)
  elif todo:
    resources = sweep.Resources(
        gpus=_GPUS.value if _EXECUTOR.value == "slurm" else 0,
        nodes=_NODES.value, cpus_per_task=_CPUS.value,
        timeout_min=_TIME.value, partition=_PARTITION.value)
    failures = sweep.run_submitit(
        config, todo, workdir / "submitit", resources,
        cluster="slurm" if _EXECUTOR.value == "slurm" else "local")
  if todo:
    log.info("ran %d point(s) in %.1f s", len(todo), time.perf_counter() - start)
  rows = sweep.collect(points, workdir / "sweep_summary.csv")
  drawn = sweep.plot_headline(rows, config.headline,
                              workdir / "sweep_summary.png")
  log.info("%d of %d run(s) in %s; plotted %s", len(rows), len(points),
           workdir / "sweep_summary.csv", ", ".join(drawn) or "nothing")
  scores = sweep.member_scores(points)
  (workdir / "sweep_scores.json").write_text(json.dumps(
      {**provenance.git_state(), "config": configuration.to_dict(config),
       "rows": scores}, indent=1, default=str) + "\n")
  if scores and config.study_x:
    plots.study(scores, config.study_x, workdir / config.study_figure)
    log.info("every member's scores in %s, figure %s",
             workdir / "sweep_scores.json", workdir / config.study_figure)
  if failures:
    for failure in failures:
      log.error("%s", failure)
    sys.exit(f"{len(failures)} of {len(todo)} run(s) failed; relaunching "
             "reruns them and skips the finished ones")


if __name__ == "__main__":
  app.run(main)

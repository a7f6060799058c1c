"""Sweeps: main-job runs over a grid of config fields, and their summary.

A sweep config (``configs/sweep_*.py``, see `vtl.configuration.sweep_config`) names a base
config (a normal ``vtl.main`` config file) and the fields to vary, as a
product or a zip of their values. Each point becomes one run of
``python -m vtl.main`` in ``<workdir>/runs/<point name>`` (an ensemble of
seeds x splits, as always; seeds and splits are never swept), started here
one after another or N at a time (`run_local`), or submitted to Slurm with
submitit (`run_submitit`). A run the main job marked finished
(`vtl.rundir.RunDir.is_finished`) is skipped, and so is one running now (its
workdir locked), so relaunching a sweep runs only what is missing. `collect` then reads every run's ``summary.json`` (or, before the
main job writes one, ``best_losses.json``) into ``sweep_summary.csv``, one
row per point, and `plot_headline` draws the headline columns per point
with error bars of the standard deviation over the ensemble.
``launch/sweep.py`` is the command line.
"""

from __future__ import annotations

import concurrent.futures
import csv
import dataclasses
import itertools
import logging
import math
import os
import pathlib
import re
import subprocess
import sys
from collections.abc import Mapping, Sequence
from typing import Any

import ml_collections

from vtl import configuration
from vtl import errors
from vtl import rundir

log = logging.getLogger("vtl")

# Fields that make up each point's ensemble, never swept: its seeds and the
# drawing of its splits. How many materials a split knows (num_known) is a
# property of every member alike, and may be swept (the scaling study).
ENSEMBLE_FIELDS = ("seed", "seeds", "data.split.kind", "data.split.count",
                   "data.split.seed", "data.split.num_unknown",
                   "data.split.unknown_ids", "data.split.held_out_sets")


@dataclasses.dataclass(frozen=True)
class Point:
  """One run of a sweep: its name, its field values, its workdir."""
  name: str
  values: dict[str, Any]  # dotted field -> value
  workdir: pathlib.Path


def _axes(config: ml_collections.ConfigDict) -> dict[str, tuple]:
  axes = configuration.flatten(config.axes.to_dict())
  if not axes:
    raise ValueError("the sweep config's axes are empty; name at least one "
                     "field, e.g. config.axes.model.latent_dim = (2, 4)")
  for field, values in axes.items():
    if any(field == f or field.startswith(f + ".") for f in ENSEMBLE_FIELDS):
      raise ValueError(f"axes.{field}: seeds and splits make up each point's "
                       "ensemble and are not swept; set them in the base "
                       "config's arguments instead")
    if not isinstance(values, (tuple, list)) or not values:
      raise ValueError(f"axes.{field} must be a non-empty tuple of values, got "
                       f"{values!r}")
  return {k: tuple(v) for k, v in axes.items()}


def _value_text(value: Any) -> str:
  if isinstance(value, (tuple, list)):
    return "(" + ",".join(_value_text(v) for v in value) + ("," if len(value) == 1 else "") + ")"
  return str(value)


def point_name(values: Mapping[str, Any]) -> str:
  """A workdir name for field values: ``model.latent_dim=2,data.edges.operator=sobel``."""
  text = ",".join(f"{k}={_value_text(v)}" for k, v in values.items())
  return re.sub(r"[^A-Za-z0-9._=,()+-]", "_", text)


def expand(config: ml_collections.ConfigDict, workdir: str | pathlib.Path
           ) -> list[Point]:
  """The sweep's points, each checked against the base config.

  Raises:
    ValueError: for an unknown kind, axes of unequal length under "zip", a
      swept seed or split field, a field the base config does not have, or
      a point `configuration.validate` refuses (e.g. an edge operator with
      another number of image channels).
  """
  axes = _axes(config)
  if config.kind == "product":
    combos = list(itertools.product(*axes.values()))
  elif config.kind == "zip":
    lengths = {k: len(v) for k, v in axes.items()}
    if len(set(lengths.values())) > 1:
      raise ValueError(f"kind='zip' needs axes of one length, got {lengths}; "
                       "use kind='product' for every combination")
    combos = list(zip(*axes.values()))
  else:
    raise ValueError(f"kind must be 'product' or 'zip', got {config.kind!r}")
  base = configuration.load_config(config.base)
  runs = pathlib.Path(workdir) / "runs"
  points = []
  for combo in combos:
    values = dict(zip(axes, combo))
    trial = base.copy_and_resolve_references()
    trial.lock()  # a field the base config lacks fails here, not in a job
    try:
      trial.update_from_flattened_dict(values)
    except (KeyError, TypeError, AttributeError) as error:
      raise ValueError(f"the base config {config.base} cannot take {values}: "
                       f"{error}") from None
    name = point_name(values)
    try:  # a point its job would refuse is refused before any job starts
      configuration.validate(trial)
    except errors.ConfigError as error:
      raise ValueError(f"the point {name} is not a valid run: {error}"
                       ) from None
    points.append(Point(name, values, runs / name))
  return points


def main_command(config: ml_collections.ConfigDict, point: Point) -> list[str]:
  """``python -m vtl.main`` for one point: the base config plus overrides."""
  return ([sys.executable, "-m", "vtl.main", "--config", config.base,
           "--workdir", str(point.workdir)]
          + [f"--config.{k}={_value_text(v)}" for k, v in point.values.items()])


def is_finished(point: Point) -> bool:
  return rundir.RunDir(point.workdir).is_finished()


def run_main(command: Sequence[str], workdir: str | pathlib.Path) -> str:
  """Runs one main job to its end, its output in ``<workdir>/main.log``.

  On Slurm with several tasks every task runs it (the main job joins them);
  tasks after the first log to ``main.<task>.log``. Returns the workdir.

  Raises:
    RuntimeError: when the job fails, with the end of its log.
  """
  workdir = pathlib.Path(workdir)
  workdir.mkdir(parents=True, exist_ok=True)
  task = int(os.environ.get("SLURM_PROCID", "0"))
  path = workdir / ("main.log" if task == 0 else f"main.{task}.log")
  with open(path, "w") as out:
    code = subprocess.run(list(command), stdout=out, stderr=subprocess.STDOUT,
                          check=False).returncode
  if code:
    tail = "".join(path.read_text().splitlines(keepends=True)[-20:])
    raise RuntimeError(f"the main job in {workdir} failed (exit code {code}); "
                       f"the end of {path}:\n{tail}")
  return str(workdir)


def pending(points: Sequence[Point]) -> list[Point]:
  """The points whose run has neither finished nor is running (its workdir
  locked by a live process); logs the others as skipped."""
  todo = []
  for p in points:
    if is_finished(p):
      log.info("skipping %s: finished", p.name)
    elif (holder := rundir.RunDir(p.workdir).lock_holder()) is not None:
      log.info("skipping %s: running (pid %s on %s, started %s)", p.name,
               holder.get("pid", "?"), holder.get("host", "?"),
               holder.get("started", "?"))
    else:
      todo.append(p)
  return todo


def run_local(config: ml_collections.ConfigDict, points: Sequence[Point],
              parallel: int = 1) -> list[str]:
  """Runs the points' main jobs here, `parallel` at a time; returns the
  failures' messages (every job runs even if one fails)."""
  failures = []
  with concurrent.futures.ThreadPoolExecutor(max(1, parallel)) as pool:
    futures = {pool.submit(run_main, main_command(config, p), p.workdir): p
               for p in points}
    for future in concurrent.futures.as_completed(futures):
      point = futures[future]
      try:
        future.result()
        log.info("finished %s", point.name)
      except RuntimeError as error:
        failures.append(str(error))
  return failures


@dataclasses.dataclass(frozen=True)
class Resources:
  """What each submitted main job asks of the cluster."""
  gpus: int = 1  # per node
  nodes: int = 1  # one task per node; several train one ensemble together
  cpus_per_task: int = 8
  timeout_min: int = 60
  partition: str = ""  # empty: the cluster's default


def run_submitit(config: ml_collections.ConfigDict, points: Sequence[Point],
                 folder: str | pathlib.Path, resources: Resources,
                 cluster: str = "slurm") -> list[str]:
  """Submits the points' main jobs with submitit and waits for them.

  `cluster` is "slurm", or "local" (submitit's local executor, the same
  path on one machine, without Slurm). Returns the failures' messages.
  """
  import submitit  # optional: pip install "vtl[launch]"
  executor = submitit.AutoExecutor(folder=str(folder), cluster=cluster)
  parameters = dict(name="vtl-sweep", timeout_min=resources.timeout_min,
                    nodes=resources.nodes, tasks_per_node=1,
                    cpus_per_task=resources.cpus_per_task,
                    gpus_per_node=resources.gpus)
  if resources.partition:
    parameters["slurm_partition"] = resources.partition
  executor.update_parameters(**parameters)
  with executor.batch():
    jobs = [executor.submit(run_main, main_command(config, p), p.workdir)
            for p in points]
  failures = []
  for point, job in zip(points, jobs):
    log.info("submitted %s as job %s", point.name, job.job_id)
  for point, job in zip(points, jobs):
    try:
      job.result()
      log.info("finished %s", point.name)
    except Exception as error:  # noqa: BLE001 - submitit wraps the job's error
      failures.append(f"{point.name} (job {job.job_id}): {error}")
  return failures


def flatten_stats(tree: Mapping, prefix: str = "") -> dict[str, float]:
  """Every nested dict with numeric "mean" and "std" (a STAT), or with
"p95" and "p_value" (a score's chance level), as columns.

  ``{"validation": {"loss": {"mean": 1, "std": 0.1, "per_member": [...]}}}``
  -> ``{"validation/loss/mean": 1, "validation/loss/std": 0.1}``.
  """
  flat = {}
  numeric = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)  # noqa: E731
  for keys in (("mean", "std"), ("mean", "p95", "p_value")):
    if all(numeric(tree.get(k)) for k in keys):
      flat.update({f"{prefix}{k}": float(tree[k]) for k in keys})
  for key, value in tree.items():
    if isinstance(value, Mapping):
      flat.update(flatten_stats(value, f"{prefix}{key}/"))
  return flat


def read_summary(workdir: str | pathlib.Path) -> tuple[str, dict] | None:
  """(file name, contents) of a run's summary: its summary.json, else (a
  run without the latent-space evaluation) its best_losses.json; None if it
  has neither."""
  run_dir = rundir.RunDir(workdir)
  summary = run_dir.read_summary()
  if summary is not None:
    return rundir.SUMMARY_FILE, summary
  best = run_dir.read_best_losses()
  return None if best is None else (rundir.BEST_LOSSES_FILE, best)


def collect(points: Sequence[Point], path: str | pathlib.Path) -> list[dict]:
  """Writes one csv row per finished point: its name, field values, summary
  file and every mean/std of its summary. Returns the rows."""
  rows = []
  for point in points:
    found = read_summary(point.workdir) if is_finished(point) else None
    if found is None:
      log.warning("%s has no finished run with a summary; left out", point.name)
      continue
    name, summary = found
    rows.append({"run": point.name,
                 **{k: _value_text(v) for k, v in point.values.items()},
                 "summary_file": name, **flatten_stats(summary)})
  fields = list(dict.fromkeys(k for r in rows for k in r
                              if "/" not in k))
  stats = sorted({k for r in rows for k in r if "/" in k})
  with open(path, "w", newline="") as f:
    writer = csv.DictWriter(f, fields + stats, restval="")
    writer.writeheader()
    writer.writerows(rows)
  return rows


# The held-out parts `member_scores` reads, where a run's summary has them.
SCORED_PARTS = ("unknown", "unknown_catalogue", "unknown_random")


def member_scores(points: Sequence[Point], score: str = "probe_rho",
                  parts: Sequence[str] = SCORED_PARTS) -> list[dict]:
  """Every finished point's every model's `score` on each held-out part and
  headline property, per member, with its member mean, 95% interval and
  chance level: one dict a (point, model, part, property)."""
  rows = []
  for point in points:
    summary = (rundir.RunDir(point.workdir).read_summary()
               if is_finished(point) else None)
    if summary is None:
      continue
    reference = summary["headline"]["reference"]
    for model, of_model in summary["models"].items():
      for part in parts:
        for prop in summary["headline"]["properties"]:
          entry = of_model["properties"].get(part, {}).get(reference, {}).get(
              prop)
          if entry is None:
            continue
          stat, chance = entry[score], entry.get("chance", {}).get(score, {})
          rows.append({"run": point.name, "values": dict(point.values),
                       "model": model, "part": part, "property": prop,
                       "reference": reference, "score": score,
                       "mean": stat["mean"], "ci95": stat["ci95"],
                       "per_member": stat["per_member"],
                       "chance_mean": chance.get("mean"),
                       "chance_p95": chance.get("p95"),
                       "p_value": chance.get("p_value"),
                       "members": summary["run"]["members"]})
  return rows


def plot_headline(rows: Sequence[Mapping], headline: Sequence[str],
                  path: str | pathlib.Path) -> list[str]:
  """One panel per headline path: its mean per point, +- its std over the
  ensemble. Returns the paths drawn (those some row has)."""
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  drawn = [h for h in headline if any(f"{h}/mean" in r for r in rows)]
  for h in headline:
    if h not in drawn:
      log.warning("no run's summary has %s/mean; not plotted", h)
  if not drawn:
    return []
  width = max(4.0, 0.9 * len(rows) + 1.5)
  fig, axes = plt.subplots(1, len(drawn), figsize=(width * len(drawn), 4),
                           squeeze=False)
  x = range(len(rows))
  for ax, h in zip(axes[0], drawn):
    mean = [r.get(f"{h}/mean", math.nan) for r in rows]
    std = [r.get(f"{h}/std", math.nan) for r in rows]
    ax.errorbar(x, mean, yerr=std, fmt="o", capsize=4)
    ax.set_xticks(list(x), [r["run"].replace(",", "\n") for r in rows],
                  fontsize=7)
    ax.set_title(h)
    ax.set_ylabel("mean +- std over the ensemble")
    ax.grid(alpha=0.3)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)
  return drawn

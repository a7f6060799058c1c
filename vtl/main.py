"""The main job: ``python -m vtl.main --config CONFIG --workdir DIR``.

Loads (and on first use builds) the config's dataset, trains its ensemble of
seeds x held-out-material splits (`vtl.train`), writes the best parameters'
losses, then evaluates the latent space (`vtl.evaluate`, unless
``config.evaluation.run`` is False), and marks the run finished. Everything
goes to DIR (`vtl.rundir` lists the files). Rerunning on DIR resumes from its
last checkpoint. Launched as several processes (Slurm, or
``--config.distributed.coordinator_address`` with ``num_processes`` and
``process_id``), they train one ensemble together. Compiled programs are
cached on disk (``VTL_COMPILATION_CACHE``, default ``~/.cache/vtl/jax``;
empty to disable), so a second run of the same config skips compilation.
Config arguments and overrides::

    python -m vtl.main --config configs/paper.py:dataset=synthetic_vt,seeds=8 \\
        --config.train.epochs=50 --workdir runs/paper
"""

from __future__ import annotations

import contextlib
import logging
import pathlib
import time

import ml_collections
from absl import app
from absl import flags
from ml_collections import config_flags

from vtl import configuration
from vtl import distributed
from vtl import errors
from vtl import evaluate
from vtl import rundir
from vtl import runtime
from vtl import train

log = logging.getLogger("vtl")



def train_and_evaluate(config: ml_collections.ConfigDict,
                       workdir: str | pathlib.Path,
                       allow_config_change: bool = False) -> train.TrainResult:
  """The main job: load the data, train the ensemble, evaluate its latent space.

  Holds the workdir's lock throughout (`vtl.rundir.WorkdirLock`). Writes best_losses.json (the losses `train` kept from each member's best
  evaluation), then (``config.evaluation.run``) the latent-space evaluation,
  timings.json, and last the finished marker (`vtl.rundir.RunDir.is_finished`).

  Raises:
    vtl.errors.UserError: a config out of range, a workdir another process
      writes, a run of another config there, and the like.
  """
  configuration.validate(config)  # fails before anything runs
  evaluate.check_settings(config.evaluation)
  run_dir = rundir.RunDir(workdir)
  # One writer per workdir, for the whole job; process 0 writes for all.
  lock = (run_dir.lock() if distributed.is_main_process()
          else contextlib.nullcontext())
  with lock:
    return _train_and_evaluate(config, run_dir, allow_config_change)


def _train_and_evaluate(config: ml_collections.ConfigDict,
                        run_dir: rundir.RunDir,
                        allow_config_change: bool) -> train.TrainResult:
  workdir = run_dir.path
  run_dir.check_config(config, allow_config_change)  # before loading data
  start = time.perf_counter()
  # Process 0 first: it builds the dataset if it is not there yet.
  data = distributed.main_process_first(lambda: train.load_data(config),
                                        "vtl: data loaded")
  data_s = time.perf_counter() - start
  log.info("loaded %s: %d trials of %d materials, %.0f MiB, in %.1f s",
           data.info["dataset"], data.num_trials, len(data.material_ids),
           data.nbytes / 2**20, data_s)
  result = train.train(config, workdir, data, allow_config_change)
  tick = time.perf_counter()
  best = train.best_losses(result)
  summary = train.best_loss_summary(
      best, distributed.to_host(result.run.state.best_epoch))
  timings = {"data_s": data_s, **result.timings,
             "final_evaluation_s": time.perf_counter() - tick,
             "total_s": time.perf_counter() - start}
  writes = distributed.is_main_process()
  if writes:
    run_dir.write_best_losses(summary)
  log.info("best validation loss %.4f +- %.4f over %d members (%s)",
           summary["validation"]["loss"]["mean"],
           summary["validation"]["loss"]["std"],
           len(result.run.member_records), workdir)
  if config.evaluation.run:
    tick = time.perf_counter()
    evaluate.evaluate_run(workdir, data, result.run, best)
    timings["latent_evaluation_s"] = time.perf_counter() - tick
    timings["total_s"] = time.perf_counter() - start
  if writes:
    run_dir.write_timings(timings)
    run_dir.mark_finished(result.run.epochs_done)
  return result


def define_flags() -> dict[str, flags.FlagHolder]:
  """The command line's flags, defined only when it runs: importing this
  module (for `train_and_evaluate`) registers none."""
  holders = {
      "config": config_flags.DEFINE_config_file(
          "config", None, "Config file, with arguments after a colon.",
          lock_config=True),
      "workdir": flags.DEFINE_string("workdir", None, "Directory of the run."),
      "allow_config_change": flags.DEFINE_bool(
          "allow_config_change", False,
          "Continue a run in --workdir although its config differs."),
      "debug": flags.DEFINE_bool(
          "debug", False, "Show the traceback of a user error too."),
  }
  flags.mark_flags_as_required(["config", "workdir"])
  return holders


def main(argv, holders: dict[str, flags.FlagHolder]):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  with errors.reported("vtl.main", holders["debug"].value):
    config = _config(holders["config"])
    configuration.validate(config)
    log = runtime.setup()
    distributed.initialize(config.distributed)
    if not distributed.is_main_process():
      log.setLevel(logging.WARNING)  # process 0 reports for all
    train_and_evaluate(config, holders["workdir"].value,
                       allow_config_change=holders["allow_config_change"].value)


def _error_text(error: BaseException) -> str:
  # ml_collections quotes a typo's message and puts "Did you mean" after a
  # newline: '\\'epoch\\'\\nDid you mean "epochs" instead of "epoch"?'
  text = str(error).replace("\\n", " ").replace("\\'", "").strip("'\"")
  if isinstance(error, (AttributeError, KeyError)):
    name, _, rest = text.partition(" ")
    text = f"no field {name!r}" + (f": {rest}" if rest else "")
  return errors.one_line(text)


def _config(holder: flags.FlagHolder) -> ml_collections.ConfigDict:
  """--config's value; its file loads here, so its errors are the user's."""
  # The file, without the config's arguments after the colon.
  path = config_flags.get_config_filename(flags.FLAGS[holder.name]).split(":")[0]
  if not pathlib.Path(path).is_file():
    raise errors.ConfigError(
        f"--config: no config file {path} (from {pathlib.Path.cwd()}); give "
        "the path of one, e.g. --config configs/smoke.py")
  try:
    config = holder.value
    configuration.to_dict(config)  # a file that failed to load raises here
    return config
  except (OSError, AttributeError, KeyError, TypeError, ValueError) as error:
    raise errors.ConfigError(f"--config: {_error_text(error)}") from error


def parse_flags(argv: list[str]) -> list[str]:
  """absl's flag parsing, with a config override's typo (raised while
  parsing) as a one-line error."""
  with errors.reported("vtl.main", "--debug" in argv):
    try:
      return app.parse_flags_with_usage(argv)
    except (AttributeError, KeyError, TypeError, ValueError) as error:
      raise errors.ConfigError(f"--config override: {_error_text(error)} "
                               "(the fields are the config file's)"
                               ) from error


if __name__ == "__main__":
  _holders = define_flags()
  app.run(lambda argv: main(argv, _holders), flags_parser=parse_flags)

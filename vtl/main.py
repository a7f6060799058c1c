"""The main job: ``python -m vtl.main --config CONFIG --workdir DIR``.

Loads (and on first use builds) the config's dataset, trains its ensemble of
seeds x held-out-material splits, and writes everything to DIR: the resolved
config, metrics.jsonl, TensorBoard events, orbax checkpoints, the members'
splits and scales, and their best losses. Rerunning on DIR resumes from its
last checkpoint. Launched as several processes (Slurm, or
``--config.distributed.coordinator_address`` with ``num_processes`` and
``process_id``), they train one ensemble together. Compiled programs are cached on disk (``VTL_COMPILATION_CACHE``,
default ``~/.cache/vtl/jax``; empty to disable), so a second run of the same
config skips compilation. Config arguments and overrides::

    python -m vtl.main --config configs/paper.py:dataset=synthetic_vt,seeds=8 \\
        --config.train.epochs=50 --workdir runs/paper
"""

import logging

from absl import app
from absl import flags
from ml_collections import config_flags

from vtl import distributed
from vtl import runtime
from vtl import train

_CONFIG = config_flags.DEFINE_config_file(
    "config", None, "Config file, with arguments after a colon.",
    lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "Directory of the run.")
_ALLOW_CONFIG_CHANGE = flags.DEFINE_bool(
    "allow_config_change", False,
    "Continue a run in --workdir although its config differs.")
flags.mark_flags_as_required(["config", "workdir"])


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  log = runtime.configure_logging()
  runtime.enable_compilation_cache()
  distributed.initialize(_CONFIG.value.distributed)
  if not distributed.is_main_process():
    log.setLevel(logging.WARNING)  # process 0 reports for all
  train.train_and_evaluate(_CONFIG.value, _WORKDIR.value,
                           allow_config_change=_ALLOW_CONFIG_CHANGE.value)


if __name__ == "__main__":
  app.run(main)

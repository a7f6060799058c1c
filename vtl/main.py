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
import os
import pathlib

from absl import app
from absl import flags
from absl import logging as absl_logging
import jax
from ml_collections import config_flags

from vtl import distributed
from vtl import train

_CONFIG = config_flags.DEFINE_config_file(
    "config", None, "Config file, with arguments after a colon.",
    lock_config=True)
_WORKDIR = flags.DEFINE_string("workdir", None, "Directory of the run.")
_ALLOW_CONFIG_CHANGE = flags.DEFINE_bool(
    "allow_config_change", False,
    "Continue a run in --workdir although its config differs.")
flags.mark_flags_as_required(["config", "workdir"])


def enable_compilation_cache() -> str | None:
  """Caches compiled XLA programs in ``$VTL_COMPILATION_CACHE``; returns the path."""
  path = os.environ.get("VTL_COMPILATION_CACHE",
                        str(pathlib.Path.home() / ".cache" / "vtl" / "jax"))
  if not path:
    return None
  jax.config.update("jax_compilation_cache_dir", path)
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
  return path


def main(argv):
  if len(argv) > 1:
    raise app.UsageError(f"unexpected arguments: {argv[1:]}")
  # vtl's own messages, concise; the libraries' INFO chatter stays off.
  absl_logging.set_verbosity(absl_logging.WARNING)
  log = logging.getLogger("vtl")
  handler = logging.StreamHandler()
  handler.setFormatter(logging.Formatter("%(asctime)s %(message)s", "%H:%M:%S"))
  log.addHandler(handler)
  log.setLevel(logging.INFO)
  log.propagate = False
  enable_compilation_cache()
  distributed.initialize(_CONFIG.value.distributed)
  if not distributed.is_main_process():
    log.setLevel(logging.WARNING)  # process 0 reports for all
  train.train_and_evaluate(_CONFIG.value, _WORKDIR.value,
                           allow_config_change=_ALLOW_CONFIG_CHANGE.value)


if __name__ == "__main__":
  app.run(main)

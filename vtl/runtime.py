"""Process-level settings shared by the command-line entry points.

`python -m vtl.main`, `python -m vtl.evaluate` and the benchmark call these
once at start; library code never does.
"""

from __future__ import annotations

import logging
import os
import pathlib
import sys

import jax
from absl import logging as absl_logging


def enable_compilation_cache() -> str | None:
  """Caches compiled XLA programs in ``$VTL_COMPILATION_CACHE``; returns the path.

  Default ``~/.cache/vtl/jax``; an empty value disables the cache.
  """
  path = os.environ.get("VTL_COMPILATION_CACHE",
                        str(pathlib.Path.home() / ".cache" / "vtl" / "jax"))
  if not path:
    return None
  jax.config.update("jax_compilation_cache_dir", path)
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
  return path


class _StderrHandler(logging.StreamHandler):
  """Writes to whatever ``sys.stderr`` is when a record is emitted (a test
  runner or notebook may have replaced the one there at set-up)."""

  def __init__(self):
    super().__init__(sys.stderr)

  @property
  def stream(self):
    return sys.stderr

  @stream.setter
  def stream(self, value):
    del value


def configure_logging() -> logging.Logger:
  """vtl's own messages with a timestamp; the libraries' INFO chatter off."""
  absl_logging.set_verbosity(absl_logging.ERROR)
  log = logging.getLogger("vtl")
  if not log.handlers:
    handler = _StderrHandler()
    handler.setFormatter(logging.Formatter("%(asctime)s %(message)s",
                                           "%H:%M:%S"))
    log.addHandler(handler)
  log.setLevel(logging.INFO)
  log.propagate = False
  return log

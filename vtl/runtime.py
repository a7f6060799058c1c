"""Process settings: XLA's CPU flags, logging, the compilation cache.

The entry points that run XLA programs (`python -m vtl.main`,
`vtl.evaluate`, `vtl.predict`) and the notebook call `setup` once, before
JAX touches a device; the bench's JAX workers, `vtl.predict.Predictor.load`
and the tests' ``conftest.py`` apply `apply_xla_flags` alone. Library code
never changes process settings, and ``import vtl`` changes none.

**XLA's CPU flags** (`xla_flags`). jaxlib 0.10 hands convolutions, and
reductions with their producers, to YNNPACK fusions by default. On this
project's networks those run 5-7x slower than XLA's own (Eigen)
convolutions: the paper network's second encoder convolution takes ~160 ms
forward on a batch of 15 as a YNNPACK fusion and ~25 ms without
(docs/performance.md); a convolution followed by a reduction (batch norm's
statistics) is pulled into such a fusion too. YNNPACK's matmul fusions stay
on: they are the fast ones. The flag is added to ``XLA_FLAGS`` only if the
user has not set ``--xla_cpu_experimental_ynn_fusion_type`` there, only for
the jaxlib minor versions it was measured on (an unknown XLA flag is a fatal
error), and only before JAX creates its CPU backend, which reads
``XLA_FLAGS`` once. Set ``VTL_XLA_DEFAULTS=0`` to leave XLA's defaults alone.
"""

from __future__ import annotations

import importlib.metadata
import logging
import os
import pathlib
import sys

import jax
from absl import logging as absl_logging

XLA_FLAG = "--xla_cpu_experimental_ynn_fusion_type"
XLA_FLAG_VALUE = "-individual_convolution,-reduce"
# jaxlib (major, minor) versions known to have the flag and to be faster with it.
XLA_FLAG_MEASURED = {(0, 10)}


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


def _jaxlib_minor() -> tuple[int, int] | None:
  try:
    major, minor = importlib.metadata.version("jaxlib").split(".")[:2]
    return int(major), int(minor)
  except (importlib.metadata.PackageNotFoundError, ValueError):
    return None


def xla_flags(existing: str, jaxlib: tuple[int, int] | None,
              enabled: str = "1") -> str:
  """``XLA_FLAGS`` with vtl's CPU flag added where it applies."""
  if enabled == "0" or jaxlib not in XLA_FLAG_MEASURED or XLA_FLAG in existing:
    return existing
  return f"{existing} {XLA_FLAG}={XLA_FLAG_VALUE}".strip()


def apply_xla_flags() -> None:
  """Adds vtl's CPU flag to this process's ``XLA_FLAGS`` where it applies.

  Takes effect only before JAX creates its CPU backend (its first device use).
  """
  existing = os.environ.get("XLA_FLAGS", "")
  updated = xla_flags(existing, _jaxlib_minor(),
                      os.environ.get("VTL_XLA_DEFAULTS", "1"))
  if updated != existing:
    os.environ["XLA_FLAGS"] = updated


def setup(compilation_cache: bool = True) -> logging.Logger:
  """An entry point's process settings: XLA's flags, vtl's logging and
  (unless `compilation_cache` is False) the on-disk compilation cache.
  Returns vtl's logger."""
  apply_xla_flags()
  if compilation_cache:
    enable_compilation_cache()
  return configure_logging()

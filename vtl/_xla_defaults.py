"""XLA CPU settings vtl's layers are measured with, applied at ``import vtl``.

jaxlib 0.10 hands convolutions, and reductions with their producers, to
YNNPACK fusions by default. On this project's networks those run 5-7x slower
than XLA's own (Eigen) convolutions: the paper network's second encoder
convolution takes ~160 ms forward on a batch of 15 as a YNNPACK fusion and
~25 ms without (`python -m vtl.bench`, README "Performance"); a convolution
followed by a reduction (batch norm's statistics) is pulled into such a
fusion too. YNNPACK's matmul fusions stay on: they are the fast ones.

The flag is added to ``XLA_FLAGS`` only if the user has not set
``--xla_cpu_experimental_ynn_fusion_type`` there, only for the jaxlib minor
versions it was measured on (an unknown XLA flag is a fatal error), and only
before JAX creates its CPU backend, which reads ``XLA_FLAGS`` once. Set
``VTL_XLA_DEFAULTS=0`` to leave XLA's defaults alone.
"""

from __future__ import annotations

import importlib.metadata
import os

FLAG = "--xla_cpu_experimental_ynn_fusion_type"
VALUE = "-individual_convolution,-reduce"
# jaxlib (major, minor) versions known to have the flag and to be faster with it.
MEASURED = {(0, 10)}


def _jaxlib_minor() -> tuple[int, int] | None:
  try:
    major, minor = importlib.metadata.version("jaxlib").split(".")[:2]
    return int(major), int(minor)
  except (importlib.metadata.PackageNotFoundError, ValueError):
    return None


def flags(existing: str, jaxlib: tuple[int, int] | None,
          enabled: str = "1") -> str:
  """``XLA_FLAGS`` with vtl's default added where it applies."""
  if enabled == "0" or jaxlib not in MEASURED or FLAG in existing:
    return existing
  return f"{existing} {FLAG}={VALUE}".strip()


def apply() -> None:
  """Adds vtl's default to this process's ``XLA_FLAGS`` where it applies."""
  existing = os.environ.get("XLA_FLAGS", "")
  updated = flags(existing, _jaxlib_minor(),
                  os.environ.get("VTL_XLA_DEFAULTS", "1"))
  if updated != existing:
    os.environ["XLA_FLAGS"] = updated

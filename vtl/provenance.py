"""Which code, and which machine, a result came from: the git commit of
vtl's checkout (`git_state`); the CPU, library versions and XLA flags of the
process (`machine_state`).

The same config gives the same numbers with the same code on the same
machine. XLA compiles for the CPU it runs on, so another CPU (other vector
instructions) rounds differently, and a training run, chaotic over
thousands of steps, ends elsewhere: record where a run ran, beside its code.

Standard library only, so any command (the bench's workers, sweeps, the
scripts in launch/) can stamp what it writes without importing JAX.
"""

from __future__ import annotations

import json
import os
import pathlib
import platform
import subprocess
from collections.abc import Mapping, Sequence
from importlib import metadata

# The distributions whose versions a result records.
VERSIONED = ("jax", "jaxlib", "flax", "optax", "numpy")
# The CPU features that change the code XLA's CPU backend emits (x86 vector
# instructions; arm's SIMD), as /proc/cpuinfo names them.
VECTOR_FEATURES = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw",
                   "avx512vl", "avx512_bf16", "avx512_fp16", "amx_bf16",
                   "asimd", "sve", "sve2")


def _git(directory: pathlib.Path, *args: str) -> str | None:
  """git's output in `directory`, or None without git or outside a
  repository."""
  try:
    result = subprocess.run(["git", "-C", str(directory), *args],
                            capture_output=True, text=True, check=False)
  except OSError:  # no git
    return None
  return result.stdout if result.returncode == 0 else None


def git_state(directory: str | os.PathLike | None = None) -> dict:
  """``{"commit": ..., "uncommitted_changes": ...}`` of the checkout where
  `directory` lies (vtl's own source by default): the commit checked out and
  whether tracked files differ from it; both None outside git."""
  directory = pathlib.Path(directory or pathlib.Path(__file__).parent)
  commit = _git(directory, "rev-parse", "HEAD")
  status = _git(directory, "status", "--porcelain", "--untracked-files=no")
  if not commit or status is None:
    return {"commit": None, "uncommitted_changes": None}
  return {"commit": commit.strip(), "uncommitted_changes": bool(status.strip())}


def write_record(path: str | os.PathLike, record: Mapping,
                 indent: int = 1) -> None:
  """Writes a command's `record` (every number it printed, its config and
  `git_state`) to `path` as JSON, creating the directory."""
  path = pathlib.Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  path.write_text(json.dumps(record, indent=indent) + "\n")


def library_versions(names: Sequence[str] = VERSIONED) -> dict[str, str]:
  """Installed versions of the distributions `names` (those not installed
  are left out)."""
  out = {}
  for name in names:
    try:
      out[name] = metadata.version(name)
    except metadata.PackageNotFoundError:
      pass
  return out


def usable_cpus() -> int:
  """CPU cores this process may run on."""
  return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") \
      else os.cpu_count()


def _cpuinfo(text: str) -> tuple[str | None, list[str]]:
  """The first processor's model name and its `VECTOR_FEATURES` from the
  text of /proc/cpuinfo (x86's "model name" and "flags", arm's "Features")."""
  model, features = None, set()
  for line in text.splitlines():
    key, _, value = line.partition(":")
    key = key.strip().lower()
    if key in ("model name", "hardware", "cpu model") and model is None:
      model = value.strip() or None
    elif key in ("flags", "features") and not features:
      features = set(value.split())
  return model, [f for f in VECTOR_FEATURES if f in features]


def machine_state(versioned: Sequence[str] = VERSIONED) -> dict:
  """``{"cpu", "cpu_features", "cpus", "system", "versions", "xla_flags"}``
  of this process: what, beside the code, decides a run's numbers bit for
  bit; "versions" those of the distributions `versioned`. `cpu` and
  `cpu_features` come from /proc/cpuinfo where there is one
  (`platform.processor()` and no features elsewhere)."""
  try:
    model, features = _cpuinfo(
        pathlib.Path("/proc/cpuinfo").read_text(errors="replace"))
  except OSError:
    model, features = None, []
  return {"cpu": model or platform.processor() or None,
          "cpu_features": features, "cpus": usable_cpus(),
          "system": f"{platform.system()} {platform.machine()}",
          "versions": library_versions(versioned),
          "xla_flags": os.environ.get("XLA_FLAGS", "")}


def run_state(directory: str | os.PathLike | None = None) -> dict:
  """`git_state` with this process's `machine_state` under "machine": what
  a run's record keeps of each process that trained it."""
  return {**git_state(directory), "machine": machine_state()}

"""Which code a result came from: the git commit of vtl's checkout.

Standard library only, so any command (the bench's workers, sweeps, the
scripts in launch/) can stamp what it writes without importing JAX.
"""

from __future__ import annotations

import os
import pathlib
import subprocess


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

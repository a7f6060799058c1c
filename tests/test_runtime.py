"""Process settings: XLA's CPU flag is added where it applies, and only by
`runtime.setup`, never by importing vtl."""

import os
import pathlib
import subprocess
import sys

from vtl import runtime

ROOT = pathlib.Path(__file__).resolve().parents[1]
ADDED = f"{runtime.XLA_FLAG}={runtime.XLA_FLAG_VALUE}"


def test_the_flag_respects_the_users_flags_and_unknown_versions():
  assert runtime.xla_flags("", (0, 10)) == ADDED
  assert runtime.xla_flags("--xla_force_host_platform_device_count=4",
                           (0, 10)) == (
      f"--xla_force_host_platform_device_count=4 {ADDED}")
  mine = f"{runtime.XLA_FLAG}=+individual_dot"
  assert runtime.xla_flags(mine, (0, 10)) == mine
  assert runtime.xla_flags("", (0, 11)) == ""  # not measured: XLA's own
  assert runtime.xla_flags("", None) == ""
  assert runtime.xla_flags("", (0, 10), enabled="0") == ""


SETUP = """
import os
import vtl, vtl.train, vtl.evaluate, vtl.predict
print(os.environ.get("XLA_FLAGS", ""))
from vtl import runtime
runtime.setup(compilation_cache=False)
print(os.environ.get("XLA_FLAGS", ""))
"""


def test_only_setup_changes_the_process_flags():
  env = {k: v for k, v in os.environ.items()
         if k not in ("XLA_FLAGS", "VTL_XLA_DEFAULTS")}
  env["PYTHONPATH"] = str(ROOT)
  run = subprocess.run([sys.executable, "-c", SETUP], capture_output=True,
                       text=True, env=env, cwd=ROOT, timeout=300)
  assert run.returncode == 0, run.stderr[-2000:]
  before, after = run.stdout.splitlines()
  assert before == ""  # importing the library left them alone
  measured = runtime._jaxlib_minor() in runtime.XLA_FLAG_MEASURED
  assert after == (ADDED if measured else "")


def test_the_test_session_runs_with_the_flag():
  # conftest.py applies it, as every entry point does.
  if runtime._jaxlib_minor() in runtime.XLA_FLAG_MEASURED:
    assert runtime.XLA_FLAG in os.environ["XLA_FLAGS"]

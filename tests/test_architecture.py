"""The package's layers: each module imports only modules below it, and
loading a config stays light."""

import ast
import pathlib
import shutil
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "vtl"

# Bottom first. A module may import modules of lower layers only, never one
# of its own layer or above; ``vtl.data`` and its submodules count as one.
# (``vtl`` itself, whose version every module may read, imports nothing.)
LAYERS = (
    ("vtl.errors",),
    ("vtl", "vtl.defaults", "vtl.metrics", "vtl.layers", "vtl.provenance"),
    ("vtl.configuration", "vtl.runtime", "vtl.preprocess"),
    ("vtl.properties", "vtl.models", "vtl.distributed", "vtl.plots"),
    ("vtl.data", "vtl.ensemble", "vtl.report", "vtl.torch_reference"),
    ("vtl.rundir",),
    ("vtl.train", "vtl.sweep"),
    ("vtl.baselines", "vtl.predict", "vtl.bench"),
    ("vtl.evaluate",),
    ("vtl.main", "vtl.curves", "vtl.targets"),
)


def module_name(path: pathlib.Path, root: pathlib.Path = ROOT) -> str:
  parts = path.relative_to(root).with_suffix("").parts
  return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def unit(name: str) -> str:
  """The layered unit a module belongs to (``vtl.data.loading`` -> ``vtl.data``)."""
  return "vtl.data" if name.startswith("vtl.data.") else name


def imported_modules(path: pathlib.Path, root: pathlib.Path = ROOT) -> set[str]:
  """Every vtl module `path` (under `root`/vtl) imports, at module level or
  inside functions."""
  name = module_name(path, root)
  package = name if path.name == "__init__.py" else name.rpartition(".")[0]
  found = set()
  for node in ast.walk(ast.parse(path.read_text())):
    if isinstance(node, ast.Import):
      found |= {a.name for a in node.names}
    elif isinstance(node, ast.ImportFrom):
      base = node.module or ""
      if node.level:
        anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
        base = ".".join(anchor + ([base] if base else []))
      found.add(base)
      # `from vtl import data`: the name may be a module.
      found |= {f"{base}.{a.name}" for a in node.names}
  modules = {module_name(p, root) for p in (root / "vtl").rglob("*.py")}
  return {m for m in found if m in modules and m != "vtl"}


def layer_of(name: str) -> int:
  for index, members in enumerate(LAYERS):
    if unit(name) in members:
      return index
  raise AssertionError(f"{name} is in no layer of LAYERS; place it there")


def upward_imports(root: pathlib.Path = ROOT) -> list[str]:
  """'a imports b' for every import of a module at or above a's layer, over
  every module of `root`/vtl."""
  found = []
  for path in sorted((root / "vtl").rglob("*.py")):
    name = module_name(path, root)
    layer = layer_of(name)
    for target in sorted(imported_modules(path, root)):
      if unit(target) == unit(name):
        continue  # within vtl.data
      if layer_of(target) >= layer:
        found.append(f"{name} imports {target}")
  return found


def test_every_module_imports_only_lower_layers():
  assert len(list(PACKAGE.rglob("*.py"))) > 20
  assert upward_imports() == []


def test_the_check_catches_an_upward_import(tmp_path):
  # A copy of the package where train imports evaluate, lazily, inside a
  # function: that breaks the layers as a module-level import would.
  shutil.copytree(PACKAGE, tmp_path / "vtl",
                  ignore=shutil.ignore_patterns("__pycache__"))
  assert upward_imports(tmp_path) == []
  train = tmp_path / "vtl" / "train.py"
  train.write_text(train.read_text() + "\n\ndef _upward():\n"
                   "  from vtl import evaluate\n  return evaluate\n")
  assert upward_imports(tmp_path) == ["vtl.train imports vtl.evaluate"]
  (tmp_path / "vtl" / "newcomer.py").write_text("import numpy\n")
  with pytest.raises(AssertionError, match="vtl.newcomer is in no layer"):
    upward_imports(tmp_path)


def test_prediction_and_the_pure_core_stay_off_training():
  assert "vtl.train" not in imported_modules(PACKAGE / "predict.py")
  assert not {m for m in imported_modules(PACKAGE / "ensemble.py")
              if unit(m) == "vtl.data"}
  # main chains training and evaluation; curves and targets, beside it,
  # only read data (and curves a run's checkpoints) through train's loaders
  # and score them as evaluate does.
  readers = ("curves", "targets")
  for path in PACKAGE.rglob("*.py"):
    chains = {"vtl.train", "vtl.evaluate"} <= imported_modules(path)
    assert not chains or module_name(path) in (
        "vtl.main", *(f"vtl.{r}" for r in readers)), path
  for reader in readers:
    assert "train_lib.train(" not in (PACKAGE / f"{reader}.py").read_text()


LIGHT = """
import sys
from vtl import configuration
for name in {names!r}:
  configuration.load_config(name)
heavy = sorted(m for m in sys.modules
               if m.split(".")[0] in ("tensorflow_datasets", "matplotlib",
                                      "jax", "orbax", "flax")
               or m in ("vtl.evaluate", "vtl.train", "vtl.data.loading"))
print(heavy)
"""


def test_loading_a_config_imports_nothing_heavy():
  names = [str(p) for p in sorted((ROOT / "configs").glob("*.py"))]
  assert len(names) >= 6
  run = subprocess.run([sys.executable, "-c", LIGHT.format(names=names)],
                       capture_output=True, text=True, cwd=ROOT, timeout=120,
                       env={"PYTHONPATH": str(ROOT), "PATH": ""})
  assert run.returncode == 0, run.stderr[-2000:]
  assert run.stdout.strip() == "[]"


@pytest.mark.parametrize("module", ["vtl", "vtl.data", "vtl.data.materials"])
def test_importing_the_package_changes_no_process_settings(module):
  code = ("import os, sys\nbefore = dict(os.environ)\n"
          f"import {module}\n"
          "print(dict(os.environ) == before, "
          "'tensorflow_datasets' in sys.modules)")
  run = subprocess.run([sys.executable, "-c", code], capture_output=True,
                       text=True, cwd=ROOT, timeout=120,
                       env={"PYTHONPATH": str(ROOT), "PATH": ""})
  assert run.returncode == 0, run.stderr[-2000:]
  assert run.stdout.split() == ["True", "False"]

"""Session-wide test setup: a compilation cache, datasets built once, and
one finished, evaluated smoke run shared by the tests that read runs.

The suite runs in two pytest-xdist workers (``-n 2`` in pyproject.toml;
``-n 0`` runs it in this process alone). Every test that reads one of the
session's expensive runs is sent to one worker (``--dist loadgroup``, groups
in `SHARED_RUNS`), so each run is made once; the workers share one
compilation cache.
"""

import os
import pathlib

import jax
import pytest

from vtl import configuration
from vtl import data as data_lib
from vtl import main
from vtl import runtime
from vtl import train

# The library's XLA flags, before any test touches a device (as every entry
# point applies them).
runtime.apply_xla_flags()

CONFIGS = pathlib.Path(__file__).resolve().parents[1] / "configs"

# The compilation cache's size limit (`compilation_cache`).
CACHE_MAX_BYTES = 8 << 30

# Fixture -> the xdist group of every test that uses it: the tests of one run
# share a worker, so its fixture is made once a session, not once a worker
# (a module's fixture too: tests/test_train.py's three loss-curve runs).
SHARED_RUNS = {"main_job": "main_job", "world_job": "world_job",
               "default_build": "world_job", "loss_curves": "loss_curves"}


def pytest_collection_modifyitems(items):
  for item in items:
    group = next((SHARED_RUNS[f] for f in SHARED_RUNS
                  if f in item.fixturenames), None)
    if group is not None:
      item.add_marker(pytest.mark.xdist_group(group))


def _session_root(tmp_path_factory) -> pathlib.Path:
  """The session's temporary folder, the same for every xdist worker (each
  worker's own is a folder in it)."""
  base = tmp_path_factory.getbasetemp()
  return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@pytest.fixture(scope="session", autouse=True)
def compilation_cache(tmp_path_factory):
  """Tests compile the same small programs many times; compile each once.

  One cache for the session: this process's, and through
  ``VTL_COMPILATION_CACHE`` (`runtime.enable_compilation_cache`) that of
  every ``python -m vtl...`` the tests start (main jobs, sweeps, the
  notebook's kernel), so they share compiled programs with each other and
  with this process, and of the session's other xdist worker. Fresh each
  session: nothing carries over between runs.
  """
  path = _session_root(tmp_path_factory) / "jax_cache"
  path.mkdir(exist_ok=True)
  path = str(path)
  jax.config.update("jax_compilation_cache_dir", path)
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
  jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
  # A size limit makes JAX read and write entries under a file lock, so
  # processes writing the cache at once never read half an entry.
  jax.config.update("jax_compilation_cache_max_size", CACHE_MAX_BYTES)
  environment = {"VTL_COMPILATION_CACHE": path,
                 "JAX_COMPILATION_CACHE_MAX_SIZE": str(CACHE_MAX_BYTES)}
  previous = {name: os.environ.get(name) for name in environment}
  os.environ.update(environment)
  yield path
  for name, value in previous.items():
    if value is None:
      del os.environ[name]
    else:
      os.environ[name] = value


@pytest.fixture(scope="session")
def small_data_dir(tmp_path_factory):
  """A data_dir holding synthetic_vt/small (6 materials x 4 trials), built."""
  directory = tmp_path_factory.mktemp("small")
  data_lib.build({"name": "synthetic_vt/small", "data_dir": str(directory)})
  return directory


@pytest.fixture(scope="session")
def small_build(small_data_dir):
  return data_lib.build({"name": "synthetic_vt/small",
                         "data_dir": str(small_data_dir)})


@pytest.fixture(scope="session")
def smoke_data(small_data_dir):
  """synthetic_vt/small as the smoke config loads it (64 px crops), in
  memory; shared, never modified (tests change copies)."""
  config = configuration.config_module(CONFIGS / "smoke.py").get_config()
  config.data.data_dir = str(small_data_dir)
  return train.load_data(config)


@pytest.fixture(scope="session")
def default_build(tmp_path_factory):
  """synthetic_vt (25 materials x 10 trials), built; about 35 s."""
  directory = tmp_path_factory.mktemp("default")
  return data_lib.build({"name": "synthetic_vt", "data_dir": str(directory)})


@pytest.fixture(scope="session")
def main_job(small_data_dir, tmp_path_factory):
  """The main job on the smoke config, 2 epochs: training, then evaluation
  (its classification baseline 2 epochs). Tests only read its workdir."""
  config = configuration.config_module(CONFIGS / "smoke.py").get_config(
      "epochs=2")
  config.data.data_dir = str(small_data_dir)
  config.evaluation.classification_epochs = 2
  workdir = tmp_path_factory.mktemp("main_job")
  result = main.train_and_evaluate(config, workdir)
  return workdir, config, result


@pytest.fixture(scope="session")
def world_job(default_build, tmp_path_factory):
  """The smoke network trained 2 epochs on synthetic_vt (25 materials), 2
  splits of 15 known: enough known materials to tell a held-out material
  from an image unlike any (about 80 s). No baselines, no plots."""
  config = configuration.config_module(CONFIGS / "smoke.py").get_config(
      "epochs=2")
  config.data.name = "synthetic_vt"
  config.data.data_dir = str(pathlib.Path(default_build.data_dir).parents[2])
  config.data.split.num_known = 15
  config.evaluation.update(baselines=(), plots=False)
  workdir = tmp_path_factory.mktemp("world_job")
  result = main.train_and_evaluate(config, workdir)
  return workdir, config, result

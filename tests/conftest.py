"""Session-wide test setup: a compilation cache, datasets built once, and
one finished, evaluated smoke run shared by the tests that read runs."""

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


@pytest.fixture(scope="session", autouse=True)
def compilation_cache(tmp_path_factory):
  """Tests compile the same small programs many times; compile each once.

  One cache for the session: this process's, and through
  ``VTL_COMPILATION_CACHE`` (`runtime.enable_compilation_cache`) that of
  every ``python -m vtl...`` the tests start (main jobs, sweeps, the
  notebook's kernel), so they share compiled programs with each other and
  with this process. Fresh each session: nothing carries over between runs.
  """
  path = str(tmp_path_factory.mktemp("jax_cache"))
  jax.config.update("jax_compilation_cache_dir", path)
  jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
  jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
  previous = os.environ.get("VTL_COMPILATION_CACHE")
  os.environ["VTL_COMPILATION_CACHE"] = path
  yield path
  if previous is None:
    del os.environ["VTL_COMPILATION_CACHE"]
  else:
    os.environ["VTL_COMPILATION_CACHE"] = previous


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

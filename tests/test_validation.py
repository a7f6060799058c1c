"""Bad input is refused before anything runs, and the commands say so in
one line without a traceback."""

import math
import pathlib
import re
import subprocess
import sys

import pytest
from test_distributed import subprocess_env

from vtl import configuration
from vtl import errors
from vtl import main
from vtl import rundir
from vtl.data import splits

CONFIGS = pathlib.Path(__file__).resolve().parents[1] / "configs"


@pytest.fixture()
def smoke_config():
  return configuration.load_config(str(CONFIGS / "smoke.py"))


def test_every_shipped_config_is_in_range():
  for spec in [*map(str, sorted(CONFIGS.glob("[!s]*.py"))),
               f"{CONFIGS / 'smoke.py'}", f"{CONFIGS / 'smoke.py'}:model=classification"]:
    configuration.validate(configuration.load_config(spec))


def test_a_runs_config_json_loads_and_other_files_are_no_config(
    smoke_config, tmp_path):
  path = tmp_path / "config.json"
  path.write_text(configuration.to_json(smoke_config))
  assert (configuration.to_dict(configuration.load_config(str(path)))
          == configuration.to_dict(smoke_config))
  text = tmp_path / "config.txt"
  text.write_text("seeds = 2\n")
  with pytest.raises(errors.ConfigError, match=r"config.txt is not a config "
                     r"file: a config is a Python file with get_config"):
    configuration.load_config(str(text))


@pytest.mark.parametrize("field, value, message", [
    ("train.epochs", -1, r"train.epochs=-1: must be an integer >= 1"),
    ("train.epochs", 2.5, r"train.epochs=2.5: must be an integer >= 1"),
    ("train.batch_size", 0, r"train.batch_size=0: must be an integer >= 1"),
    ("train.learning_rate", -1.0,
     r"train.learning_rate=-1.0: must be a finite number > 0 and <= 10.0"),
    ("train.learning_rate", math.inf, r"train.learning_rate=inf: must be"),
    ("train.keep_checkpoints", 0, r"train.keep_checkpoints=0: must be an "
     r"integer >= 1"),
    ("train.member_group", -1, r"train.member_group=-1: must be an integer >= 0"),
    ("train.lr_schedule", "cosin", r"train.lr_schedule='cosin': must be one "
     r"of 'constant', 'cosine'"),
    ("train.warmup_steps", -5, r"train.warmup_steps=-5: must be an integer "
     r">= 0"),
    ("seeds", 0, r"seeds=0: must be an integer >= 1"),
    ("data.crops.num_crops", 0, r"data.crops.num_crops=0: must be an integer >= 1"),
    ("data.crops.size", 4, r"data.crops.size=4: must be an integer >= 8"),
    ("data.crops.max_rotation", 270.0,
     r"data.crops.max_rotation=270.0: must be a finite number in \[0.0, 180.0\]"),
    ("data.split.count", 0, r"data.split.count=0: must be an integer >= 1"),
    ("data.split.held_out_sets", 0,
     r"data.split.held_out_sets=0: must be an integer >= 1"),
    ("data.validation_trials", -1, r"data.validation_trials=-1: must be"),
    ("evaluation.retrieval_k", 0, r"evaluation.retrieval_k=0: must be"),
    ("evaluation.probe_alphas", (1.0, -1.0), r"evaluation.probe_alphas=.*"
     r"must be a non-empty list of numbers > 0"),
    ("model.encoder_channels", (4, 0, 4, 4), r"model.encoder_channels=.*must"),
    ("evaluation.supervised_folds", 1, r"evaluation.supervised_folds=1: must "
     r"be an integer >= 2"),
    ("evaluation.supervised_criterion", "spearman",
     r"evaluation.supervised_criterion='spearman': must be one of 'rho', 'r2'"),
    ("evaluation.supervised_learning_rates", (), r"supervised_learning_rates="
     r".*must be a non-empty list of numbers > 0"),
    ("evaluation.supervised_weight_decays", (0.0, -0.1),
     r"supervised_weight_decays=.*must be a non-empty list of finite numbers "
     r">= 0"),
    ("data.edges.operator", "sobel+gery",
     r"data.edges.operator='sobel\+gery': unknown edge operator 'gery'"),
    ("data.edges.operator", "sobel+grey",
     r"model.image_channels=1: must be 2, a channel per operator of "
     r"data.edges.operator='sobel\+grey'"),
    ("model.image_channels", 0, r"model.image_channels=0: must be an integer "
     r"in \[1, 4\]"),
])
def test_a_field_out_of_range_is_named_with_its_value_and_range(
    smoke_config, field, value, message):
  configuration.validate(smoke_config)  # as shipped: fine
  # As a run's config.json holds it: plain JSON, no ConfigDict types.
  config = configuration.to_dict(smoke_config)
  *sections, name = field.split(".")
  node = config
  for section in sections:
    node = node[section]
  node[name] = value
  with pytest.raises(errors.ConfigError, match=message):
    configuration.validate(config)


def test_the_main_job_validates_before_writing(smoke_config, tmp_path):
  smoke_config.train.epochs = -1
  with pytest.raises(errors.ConfigError, match="train.epochs=-1"):
    main.train_and_evaluate(smoke_config, tmp_path / "run")
  assert not (tmp_path / "run").exists()


def test_too_many_known_materials_name_the_field():
  with pytest.raises(errors.ConfigError, match=r"data.split.num_known=9: must "
                     r"be between 1 and 5 for the 6 materials"):
    splits.material_splits(range(1, 7), "random", count=1, num_known=9)


def _command(module, *args):
  return [sys.executable, "-m", module, *map(str, args)]


def test_user_errors_are_one_line_without_a_traceback(small_data_dir, tmp_path,
                                                      smoke_config):
  smoke = CONFIGS / "smoke.py"
  data = f"--config.data.data_dir={small_data_dir}"
  locked = rundir.RunDir(tmp_path / "locked")
  locked.start(smoke_config)
  other = rundir.RunDir(tmp_path / "other")
  other.start(smoke_config)
  cases = {
      "locked main": (_command("vtl.main", "--config", smoke, data,
                               "--workdir", locked.path),
                      r"vtl.main: error: .*locked is being written by another "
                      r"process: pid \d+ on host "),
      "locked evaluate": (_command("vtl.evaluate", "--workdir", locked.path),
                          r"vtl.evaluate: error: .*locked is being written"),
      "epochs": (_command("vtl.main", "--config", f"{smoke}:epochs=2", data,
                          "--config.train.epochs=-1", "--workdir",
                          tmp_path / "new"),
                 r"vtl.main: error: config out of range: train.epochs=-1: "
                 r"must be an integer >= 1"),
      "missing config": (_command("vtl.main", "--config", "nowhere.py:seeds=2",
                                  "--workdir", tmp_path / "new"),
                         r"vtl.main: error: --config: no config file "
                         r"nowhere.py \("),
      "mismatch": (_command("vtl.main", "--config", smoke, data,
                            "--config.train.epochs=5", "--workdir", other.path),
                   r"vtl.main: error: .*holds a run of another config; "
                   r"differing fields: .*train.epochs: 3 -> 5"),
      "num_known": (_command("vtl.main", "--config", smoke, data,
                             "--config.data.split.num_known=9", "--workdir",
                             tmp_path / "new"),
                    r"vtl.main: error: data.split.num_known=9: must be between"),
  }
  with locked.lock("the test"):
    running = {name: subprocess.Popen(command, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True,
                                      env=subprocess_env(small_data_dir),
                                      cwd=tmp_path)
               for name, (command, _) in cases.items()}
    results = {name: p.communicate(timeout=300) for name, p in running.items()}
  for name, (_, message) in cases.items():
    _, stderr = results[name]
    assert running[name].returncode == 1, (name, stderr)
    assert "Traceback" not in stderr, (name, stderr)
    lines = [line for line in stderr.splitlines() if "error:" in line]
    assert len(lines) == 1, (name, stderr)
    assert re.search(message, lines[0]), (name, lines[0])
  assert not list((tmp_path / "new").glob("*"))  # nothing written

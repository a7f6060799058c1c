"""What a decoder target's material means tell: `vtl.targets`."""

import dataclasses
import pathlib
import sys

import numpy as np
import pytest

from vtl import baselines
from vtl import configuration
from vtl import errors
from vtl import preprocess
from vtl import targets
from vtl import train
from vtl.data import splits

import fakes
from conftest import CONFIGS


def _pressing(data, signs):
  """`data` whose every trial presses its z axis at its material's log
  hardness (shifted to be positive) times its trial's sign, nothing else."""
  hardness = np.log(data.properties[:, data.property_names.index("hardness")])
  level = hardness - hardness.min() + 1.0
  tactile = np.zeros_like(data.tactile)
  tactile[..., 2] = (level[data.material] * signs)[:, None, None]
  return dataclasses.replace(data, tactile=tactile)


def test_material_mean_targets_average_the_training_trials(smoke_data):
  for target in preprocess.TACTILE_TARGETS:
    means = train.material_mean_targets(smoke_data, 0, target)
    every = np.asarray(preprocess.tactile_target(
        smoke_data.tactile, smoke_data.splits[0].scale, target))
    for m in range(len(smoke_data.material_ids)):
      rows = (smoke_data.material == m) & (smoke_data.role == splits.TRAIN)
      assert rows.sum() == 2
      np.testing.assert_allclose(means[m], every[rows].mean(axis=0).ravel(),
                                 rtol=1e-5, atol=1e-6)


def test_target_latents_are_fitted_on_the_known_materials_only(smoke_data):
  known = smoke_data.splits[0].known
  latents = train.target_latents(smoke_data, 0, "envelope", 4)
  # 3 known materials span 3 axes at most.
  assert known.sum() == 3
  assert latents.shape == (len(smoke_data.material_ids), 3)
  # Another recording for every held-out material moves their latents only.
  tactile = smoke_data.tactile.copy()
  tactile[~known[smoke_data.material]] *= 3.0
  moved = train.target_latents(
      dataclasses.replace(smoke_data, tactile=tactile), 0, "envelope", 4)
  np.testing.assert_allclose(moved[known], latents[known], atol=1e-9)
  assert np.abs(moved[~known] - latents[~known]).max() > 1e-3


def test_weighted_target_latents_code_the_weighted_means(smoke_data):
  """With the loss's channel weights, the code is the PCA of the means with
  each channel scaled by the square root of its weight."""
  weights = train.split_channel_weights(smoke_data, 0, "envelope", "material")
  means = train.material_mean_targets(smoke_data, 0, "envelope")
  scaled = (means.reshape(len(means), -1, 6) * np.sqrt(weights)).reshape(
      len(means), -1)
  known = smoke_data.splits[0].known
  centre = scaled[known].mean(axis=0)
  latents = train.target_latents(smoke_data, 0, "envelope", 2, "material")
  # Its first unit is the scaled means' direction of most variance.
  _, _, axes = np.linalg.svd(scaled[known] - centre, full_matrices=False)
  np.testing.assert_allclose(np.abs(latents[:, 0]),
                             np.abs((scaled - centre) @ axes[0]), rtol=1e-4,
                             atol=1e-6)
  plain = train.target_latents(smoke_data, 0, "envelope", 2)
  assert not np.allclose(np.abs(plain[:, 0]), np.abs(latents[:, 0]))


def test_a_code_of_some_channels_reads_none_of_the_others(smoke_data):
  """Without the stroke's shear (y), the code a distilled encoder fits is
  blind to its recordings; with it, not. (The target's scale is the whole
  recording's, so the unscaled code moves by one factor.)"""
  kept = ("x level", "z level", "x spread", "z spread")
  split = smoke_data.splits[0]
  tactile = smoke_data.tactile.copy()
  tactile[..., 1] = np.random.default_rng(0).permutation(tactile[..., 1])
  shuffled = dataclasses.replace(smoke_data, tactile=tactile)
  for weighting, whiten in (("uniform", True), ("material", False)):
    code, again = (train.split_regression_targets(
        d, split, "envelope", 2, weighting, whiten, kept)
                   for d in (smoke_data, shuffled))
    np.testing.assert_allclose(np.abs(again), np.abs(code), rtol=1e-4,
                               atol=1e-5)
  every, moved = (train.split_regression_targets(d, split, "envelope", 2)
                  for d in (smoke_data, shuffled))
  rows = split.known | split.unknown
  assert not np.allclose(np.abs(moved[rows]), np.abs(every[rows]), atol=1e-2)
  with pytest.raises(ValueError, match=r"'envelope' has no channels "
                     r"\['y levels'\]; its channels are \['x level'"):
    train.target_latents(smoke_data, 0, "envelope", 2, "uniform",
                         ("y levels",))
  # A config naming one is refused before anything runs.
  config = configuration.load_config(str(CONFIGS / "smoke.py"))
  config.model.tactile_target = "envelope"
  config.evaluation.distilled_channels = ("z level", "z spreads")
  with pytest.raises(ValueError, match=r"evaluation.distilled_channels=\("
                     r"'z level', 'z spreads'\): must name channels of the "
                     r"'envelope' target"):
    configuration.validate(config)


def test_a_random_press_direction_hides_hardness_from_the_sequence_only(
    smoke_data):
  config = configuration.load_config(str(CONFIGS / "smoke.py"))
  # Each material's two training trials press the plate opposite ways.
  signs = np.where(smoke_data.trial % 2 == 0, 1.0, -1.0)
  scores = targets.target_scores(_pressing(smoke_data, signs), config)
  assert scores["components"] == 4 and len(scores["splits"]) == 2
  unknown = {t: scores["targets"][t]["unknown"]["hardness"]["mean"]
             for t in preprocess.TACTILE_TARGETS}
  # The envelope keeps how hard each material presses back: it orders the
  # held-out materials exactly; the sequence's material means are all 0.
  assert unknown["envelope"] == pytest.approx(1.0)
  assert unknown["sequence"] == 0.0
  # Pressed one way every time, the sequence tells as much.
  same = targets.target_scores(_pressing(smoke_data, np.ones(len(signs))),
                               config)
  assert same["targets"]["sequence"]["unknown"]["hardness"]["mean"] == (
      pytest.approx(1.0))


def test_overrides_set_fields_and_say_what_is_wrong():
  config = configuration.load_config(str(CONFIGS / "smoke.py"))
  configuration.apply_overrides(config, ["data.split.seed=3",
                                         "model.tactile_target=envelope",
                                         "evaluation.baselines=('pca',)"])
  assert config.data.split.seed == 3
  assert config.model.tactile_target == "envelope"
  assert tuple(config.evaluation.baselines) == ("pca",)
  with pytest.raises(errors.ConfigError, match="'data.split.seed' is not "
                     "FIELD=VALUE"):
    configuration.apply_overrides(config, ["data.split.seed"])
  with pytest.raises(errors.ConfigError, match="cannot set data.split.sed=1"):
    configuration.apply_overrides(config, ["data.split.sed=1"])
  with pytest.raises(errors.ConfigError, match="cannot set data.split.seed=x"):
    configuration.apply_overrides(config, ["data.split.seed=x"])


def test_held_out_sets_scores_the_code_as_vtl_targets_does(smoke_data):
  held_out_sets = fakes.launch_module("held_out_sets")
  config = configuration.load_config(str(CONFIGS / "smoke.py"))
  config.model.tactile_target = "envelope"
  signs = np.where(smoke_data.trial % 2 == 0, 1.0, -1.0)
  data = _pressing(smoke_data, signs)
  log_hardness = np.log(data.properties[:, [data.property_names.index(
      "hardness")]])
  bound = targets.target_scores(data, config)["targets"]["envelope"]
  rng = np.random.default_rng(0)
  for features, expected in ((log_hardness, 1.0),
                             (rng.normal(size=(len(log_hardness), 3)), None)):
    per_split = held_out_sets.seed_scores(data, config, features)
    for j, scores in enumerate(per_split):
      assert set(scores) == set(held_out_sets.SCORES)
      # The code's own score (hardness second of the headline's) is the
      # bound vtl.targets gives that split.
      assert scores["code"]["unknown"][1] == pytest.approx(
          bound["unknown"]["hardness"]["per_split"][j])
      if expected is not None:
        # Features that are the log hardness show it, and so does the code
        # they predict (it is linear in the press level).
        assert scores["texture"]["unknown"][1] == pytest.approx(expected)
        assert scores["texture_code"]["unknown"][1] == pytest.approx(expected)
  assert held_out_sets.rank_of(np.array([0.3, 0.1, 0.5]), 0) == 2


def test_held_out_sets_averages_each_materials_first_photos(
    smoke_data, monkeypatch, capsys):
  held_out_sets = fakes.launch_module("held_out_sets")
  every = baselines.texture_latents(smoke_data)  # (N, crops, F)
  np.testing.assert_allclose(held_out_sets.photo_texture(smoke_data, False),
                             baselines.material_texture(smoke_data))
  first = held_out_sets.photo_texture(smoke_data, False, trials=1)
  for m in range(len(smoke_data.material_ids)):
    row = (smoke_data.material == m) & (smoke_data.trial == 0)
    assert row.sum() == 1
    np.testing.assert_allclose(first[m], every[row].mean(axis=(0, 1)))
  assert not np.allclose(first, baselines.material_texture(smoke_data))
  most = np.bincount(smoke_data.material).min()
  with pytest.raises(ValueError, match=f"only {most} trial"):
    held_out_sets.photo_texture(smoke_data, False, trials=most + 1)
  # From the command line: a usage error that says what was wrong.
  monkeypatch.setattr(sys, "argv", ["held_out_sets.py", "--config",
                                    str(CONFIGS / "smoke.py"), "--trials",
                                    "-1"])
  with pytest.raises(SystemExit):
    held_out_sets.main()
  assert "--trials must be >= 0 (0: every photo), got -1" in (
      capsys.readouterr().err)


def test_choose_code_scores_codes_on_the_known_materials_only(default_build):
  choose_code = fakes.launch_module("choose_code")
  config = configuration.load_config(str(CONFIGS / "smoke.py"))
  config.data.update(name="synthetic_vt", data_dir=str(
      pathlib.Path(default_build.data_dir).parents[2]))
  config.data.split.num_known = 15
  config.model.tactile_target = "envelope"
  data = train.load_data(config)
  data = _pressing(data, np.where(data.trial % 2 == 0, 1.0, -1.0))
  log_hardness = np.log(data.properties[:, [data.property_names.index(
      "hardness")]])
  names = ["texture", "properties", "components", "proxies",
           "proxies_pad_all_trials", "proxies+components"]
  seed = config.data.split.seed
  scores = choose_code.fold_scores(data, config, log_hardness, names, seed)
  assert list(scores) == ["unknown"]  # the catalogue alone: no part apart
  for name in names:
    # 2 splits x 3 folds; hardness (second of the headline) ordered exactly
    # on every fold: the features are it, and every code is monotone in it.
    assert scores["unknown"][name].shape == (6, 3)
    np.testing.assert_allclose(scores["unknown"][name][:, 1], 1.0)
  # A world beyond the catalogue: 4 materials both splits know and 3 the
  # first holds out keep catalogue ids, the others are named as random
  # ones. Each split's known random materials fit; the catalogue's
  # materials no split holds out (the 4) are scored.
  both = np.flatnonzero(data.splits[0].known & data.splits[1].known)
  kept = np.concatenate([both[:4], np.flatnonzero(data.splits[0].unknown)[:3]])
  assert len(both) >= 4
  ids = np.where(np.isin(np.arange(len(data.material_ids)), kept),
                 data.material_ids, data.material_ids + 1000)
  wider = dataclasses.replace(data, material_ids=ids)
  parted = choose_code.fold_scores(wider, config, log_hardness,
                                   ["proxies"], seed)
  catalogue = parted[choose_code.CATALOGUE]["proxies"]
  scored = (ids < 1000) & ~np.any([s.unknown for s in data.splits], axis=0)
  assert catalogue.shape == (2, 3) and scored.sum() == 4
  np.testing.assert_allclose(catalogue[:, 1], 1.0)
  # Its scores read none of them but the scored: the others' labels
  # scrambled, they stay.
  properties = data.properties.copy()
  properties[~scored & (ids < 1000)] = 1.0
  again = choose_code.fold_scores(
      dataclasses.replace(wider, properties=properties), config,
      log_hardness, ["proxies"], seed)[choose_code.CATALOGUE]["proxies"]
  np.testing.assert_array_equal(again, catalogue)
  np.testing.assert_array_equal(parted["unknown"]["proxies"],
                                scores["unknown"]["proxies"])
  # The codes themselves, no stand-in: the features are not read (zeros
  # here), and the ground truth, through the ridge probe on a fold's 5
  # materials, orders every property all but exactly.
  itself = choose_code.fold_scores(data, config, np.zeros_like(log_hardness),
                                   ["properties", "proxies"], seed,
                                   stand_in=False)
  itself = itself["unknown"]
  assert itself["proxies"].shape == (6, 3)
  assert itself["properties"].mean() > 0.9
  assert itself["properties"].mean() > itself["proxies"].mean()
  # Nothing of a split's held-out materials is read: their recordings and
  # labels scrambled, its scores stay (the first split's; its folds are
  # dealt as they were with both).
  rng = np.random.default_rng(1)
  features = rng.normal(size=(len(data.material_ids), 5))
  before = choose_code.fold_scores(data, config, features, names, seed)
  split = data.splits[0]
  assert split.unknown.sum() == 10
  trials = split.unknown[data.material]
  tactile = data.tactile.copy()
  tactile[trials] = rng.normal(size=tactile[trials].shape) * 50
  properties = data.properties.copy()
  properties[split.unknown] = rng.uniform(
      0.1, 9.0, size=properties[split.unknown].shape)
  after = choose_code.fold_scores(
      dataclasses.replace(data, tactile=tactile, properties=properties,
                          splits=data.splits[:1]), config, features, names,
      seed)
  for name in names:
    assert np.all(np.isfinite(before["unknown"][name]))
    np.testing.assert_array_equal(before["unknown"][name][:3],
                                  after["unknown"][name])


def test_choose_code_refuses_an_unknown_code():
  choose_code = fakes.launch_module("choose_code")
  config = configuration.load_config(str(CONFIGS / "smoke.py"))
  choose_code.check_codes(config, ["texture", "proxies+components",
                                   "proxies_pad"])
  with pytest.raises(ValueError, match=r"unknown code 'proxy'; choose from "
                     r"\['components', 'properties', 'proxies', "
                     r"'proxies_all_trials', 'proxies_pad', "
                     r"'proxies_pad_all_trials', "
                     r"'proxies_pad_all_trials_range', 'proxies_range', "
                     r"'texture'\]"):
    choose_code.check_codes(config, ["proxies+proxy"])

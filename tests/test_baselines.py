"""The baselines: the hand-crafted texture floor's features mean what they
say; the supervised ceiling shares the encoder, sees only the known
materials' labels and takes the best setting of its cross-validation."""

import dataclasses
import functools
import pathlib
import shutil
import types

import cv2
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pytest

from vtl import baselines
from vtl import configuration
from vtl import defaults
from vtl import models
from vtl import preprocess as P
from vtl import properties
from vtl import rundir
from vtl import train
from vtl.data import splits

smoke = configuration.config_module(
    pathlib.Path(__file__).resolve().parents[1] / "configs" / "smoke.py")


def _ribs(period: float, angle: float, size: int = 128) -> np.ndarray:
  yy, xx = np.mgrid[:size, :size].astype(np.float64)
  along = xx * np.cos(angle) + yy * np.sin(angle)
  return np.sin(2 * np.pi * along / period)


def _band(period: float, size: int = 128) -> int:
  edges = np.geomspace(2.0 / size, 0.5, P.TEXTURE_BANDS + 1)
  return int(np.digitize(1 / period, edges) - 1)


def test_texture_features_name_every_column():
  features = P.texture_features(np.zeros((3, 2, 32, 32)))
  assert features.shape == (3, 2, len(P.TEXTURE_FEATURES))
  assert np.isfinite(features).all()


@pytest.mark.parametrize("period", [4.0, 12.0])
def test_the_spectrum_peaks_in_the_band_of_the_relief_period(period):
  bands = P.texture_features(_ribs(period, 0.3))[:P.TEXTURE_BANDS]
  assert int(np.argmax(bands)) == _band(period)


def test_orientation_statistics_tell_ribs_from_a_lattice():
  ribs = P.texture_features(_ribs(8.0, 0.5))
  lattice = P.texture_features(_ribs(8.0, 0.5) + _ribs(8.0, 0.5 + np.pi / 2))
  noise = P.texture_features(
      np.random.default_rng(0).uniform(-1, 1, (128, 128)))
  coherence, fourfold = (P.TEXTURE_FEATURES.index(n)
                         for n in ("coherence", "fourfold"))
  assert ribs[coherence] > 0.95 and ribs[fourfold] > 0.9
  assert lattice[coherence] < 0.1 and lattice[fourfold] > 0.4
  assert noise[coherence] < 0.05 and noise[fourfold] < 0.1


def test_texture_features_do_not_depend_on_the_crop_rotation():
  # The crops are rotated at random: a feature that followed the angle would
  # be noise to the probe.
  straight = P.texture_features(_ribs(8.0, 0.0))
  turned = P.texture_features(_ribs(8.0, 0.9))
  strong = straight[:P.TEXTURE_BANDS] > straight[:P.TEXTURE_BANDS].max() - 3
  np.testing.assert_allclose(turned[:P.TEXTURE_BANDS][strong],
                             straight[:P.TEXTURE_BANDS][strong], atol=1.0)
  np.testing.assert_allclose(turned[P.TEXTURE_BANDS:],
                             straight[P.TEXTURE_BANDS:], atol=0.15)


@pytest.mark.parametrize("features", [P.texture_features,
                                      P.highlight_features])
def test_texture_features_refuse_what_is_not_a_square_crop(features):
  with pytest.raises(ValueError, match="square"):
    features(np.zeros((4, 32, 16)))
  with pytest.raises(ValueError, match="NaN|finite"):
    features(np.full((32, 32), np.nan))


def _specks(crop: np.ndarray, count: int, height: float) -> np.ndarray:
  """`crop` with `count` 2 x 2 specks `height` above it (pits if < 0)."""
  out = crop.copy()
  for k in range(count):
    row, col = 8 + 7 * k, 50 - 5 * k
    out[row:row + 2, col:col + 2] += height
  return out


def test_highlight_features_measure_bright_specks_not_the_level():
  # A glossy surface's highlights: a few pixels brighter than around them.
  smooth = 0.3 * _ribs(32.0, 0.4, size=64)
  bright, dark = _specks(smooth, 8, 0.6), _specks(smooth, 8, -0.6)
  peak, mean = (P.HIGHLIGHT_FEATURES.index(n)
                for n in ("highlight_peak", "highlight_mean"))
  plain, shiny = P.highlight_features(smooth), P.highlight_features(bright)
  assert plain[peak] < 0.05 and shiny[peak] > 0.3
  assert shiny[mean] > 1.5 * plain[mean]
  # Pits of the same size are not highlights (only their rims stand out).
  assert P.highlight_features(dark)[peak] < 0.5 * shiny[peak]
  # The same specks on a darker crop: the same highlights; none on a flat one.
  np.testing.assert_allclose(P.highlight_features(bright - 0.2), shiny,
                             atol=1e-6)
  np.testing.assert_array_equal(P.highlight_features(np.full((64, 64), 0.5)),
                                [0.0, 0.0])


def test_the_highlight_arithmetic_is_cv2s_blur_on_numpy_and_on_jax():
  # One function for the texture floor (numpy) and the network's fixed path
  # (jax, jitted): both the excess over OpenCV's Gaussian blur.
  crops = np.random.default_rng(0).uniform(-1, 1, (5, 64, 64)).astype(
      np.float32)
  excess = crops - np.stack([cv2.GaussianBlur(c, (0, 0), P.HIGHLIGHT_SIGMA)
                             for c in crops])
  expected = np.stack([np.percentile(excess, 99.5, axis=(-2, -1)),
                       np.maximum(excess, 0).mean(axis=(-2, -1))], axis=-1)
  np.testing.assert_allclose(P.highlight_features(crops), expected,
                             atol=1e-6)
  on_jax = jax.jit(lambda c: P.highlight_statistics(c, jnp))(crops)
  assert on_jax.dtype == jnp.float32
  np.testing.assert_allclose(on_jax, expected, atol=1e-5)
  # Crops smaller than the kernel reflect their borders as OpenCV does.
  for size in (1, 2, 3, 5):
    small = crops[0, :size, :size]
    np.testing.assert_allclose(
        P._blur_matrix(size) @ small @ P._blur_matrix(size).T,
        cv2.GaussianBlur(small, (0, 0), P.HIGHLIGHT_SIGMA), atol=1e-6)


def test_crop_texture_adds_each_channels_highlights_after_its_texture():
  rng = np.random.default_rng(0)
  crops = P.encode_edges(rng.uniform(-1, 1, (3, 32, 32, 2)))
  plain, both = (baselines.crop_texture(crops, highlights)
                 for highlights in (False, True))
  names = baselines.texture_feature_names("grey+darkest", highlights=True)
  assert both.shape == (3, len(names)) == (3, 2 * (len(P.TEXTURE_FEATURES)
                                                   + len(P.HIGHLIGHT_FEATURES)))
  assert plain.shape[1] == len(baselines.texture_feature_names("grey+darkest"))
  kept = [i for i, n in enumerate(names)
          if n.split(":")[1] in P.TEXTURE_FEATURES]
  np.testing.assert_array_equal(both[:, kept], plain)
  assert names[len(P.TEXTURE_FEATURES)] == "grey:highlight_peak"
  np.testing.assert_allclose(
      both[:, names.index("darkest:highlight_mean")],
      P.highlight_features(P.decode_edges(crops[..., 1]))[:, 1])


def test_the_texture_baseline_adds_highlights_when_its_config_asks(
    smoke_data):
  config = smoke.get_config()
  plain = config.evaluation.to_dict()
  asked = dict(plain, texture_highlights=True)
  older = {k: v for k, v in plain.items() if k != "texture_highlights"}
  latents = {name: baselines.texture(None, smoke_data, types.SimpleNamespace(
      config=ml_collections.ConfigDict({"evaluation": e}),
      member_records=[None, None]))
             for name, e in (("plain", plain), ("asked", asked),
                             ("older", older))}
  operator = config.data.edges.operator
  for name, highlights in (("plain", False), ("asked", True),
                           ("older", False)):  # a run from before the option
    width = len(baselines.texture_feature_names(operator, highlights))
    assert latents[name].sample.shape == (2, *smoke_data.edges.shape[:2],
                                          width)
    assert latents[name].material.shape == (2, len(smoke_data.material_ids),
                                            width)


# ----------------------------------------------------------------------------
# The supervised ceiling.


def _small_data(small_data_dir):
  config = smoke.get_config()
  config.data.data_dir = str(small_data_dir)
  return config, train.load_data(config)


def test_the_regression_net_shares_the_encoder_and_estimates_each_target():
  config = defaults.model_config("regression")
  config.update(image_size=64, encoder_channels=(4,) * 4)
  model = models.model_from_config(config)
  proposed = models.model_from_config(dict(
      defaults.model_config("visuo_tactile"), image_size=64,
      encoder_channels=(4,) * 4))
  images = jnp.zeros((5, 64, 64, 1))
  # Shapes only: nothing is computed.
  variables = jax.eval_shape(model.init, jax.random.key(0), images)
  estimates, z = jax.eval_shape(model.apply, variables, images)
  assert estimates.shape == (5, len(defaults.SUPERVISED_TARGETS)) == (5, 3)
  assert z.shape == (5, 4)
  assert jax.eval_shape(functools.partial(model.apply, method="encode"),
                        variables, images).shape == (5, 4)
  theirs = jax.eval_shape(proposed.init, jax.random.key(0), images)
  for part in ("encoder", "latent"):  # the same layers, the same names
    assert (jax.tree_util.tree_structure(variables["params"][part]) ==
            jax.tree_util.tree_structure(theirs["params"][part]))
  assert set(variables["params"]) == {"encoder", "latent", "head"}


def test_regression_targets_are_standardised_on_the_known_materials():
  names = ("roughness", "hardness", "friction", "relief_frequency")
  rng = np.random.default_rng(0)
  values = rng.uniform(0.5, 20.0, size=(6, 4))
  known = np.array([1, 1, 1, 1, 0, 0], bool)
  scored = np.array([0, 0, 0, 0, 1, 0], bool)
  out = train.regression_targets(values, names, known, scored)
  np.testing.assert_allclose(out[known].mean(axis=0), 0, atol=1e-6)
  np.testing.assert_allclose(out[known].std(axis=0), 1, atol=1e-5)
  logged = np.log(values[:, 1])
  np.testing.assert_allclose(
      out[4, 1], (logged[4] - logged[:4].mean()) / logged[:4].std(), rtol=1e-5)
  assert np.isnan(out[5]).all()  # neither known nor scored: never read
  with pytest.raises(ValueError, match="needs the ground truth"):
    train.check_config(defaults.supervised_config(smoke.get_config()),
                       _fake_data_without_ground_truth())


def _fake_data_without_ground_truth():
  from vtl.data import loading  # noqa: PLC0415
  m, n = 4, 8
  split = loading.Split("paper", np.array([1, 1, 1, 0], bool),
                        None, np.array([0, 0, 0, 1], bool))
  return loading.VisuoTactileData(
      edges=np.zeros((n, 4, 64, 64, 1), np.uint8),
      tactile=np.zeros((n, 90, 16, 3), np.float32),
      noise=np.ones((n, 16, 3), np.float32),
      material=np.arange(n) % m, trial=np.arange(n) // m,
      role=np.zeros(n, np.int8), material_ids=np.arange(1, m + 1),
      material_names=tuple("abcd"),
      properties=np.full((m, 1), np.nan, np.float32),
      property_names=("hardness",), splits=(split,), info={})


def test_the_cross_validation_holds_out_known_materials_only(small_data_dir):
  _, data = _small_data(small_data_dir)
  folds = baselines.cross_validation_data(data, 3, seed=0)
  assert len(folds.splits) == 3 * len(data.splits)
  for j, split in enumerate(data.splits):
    mine = folds.splits[j * 3:(j + 1) * 3]
    held = np.stack([f.unknown for f in mine])
    # Every known material is held out of at most one fold (all of them when
    # the folds divide the known materials), nothing else is.
    assert held.sum(axis=0).max() <= 1 and not held[:, ~split.known].any()
    if split.known.sum() % 3 == 0:
      np.testing.assert_array_equal(held.sum(axis=0),
                                    split.known.astype(int))
    for fold in mine:
      assert not (fold.known & fold.unknown).any()
      np.testing.assert_array_equal(fold.known | fold.unknown, split.known)
  members, _, _ = train.make_members(folds, 1, 0, 16)
  # The held-out materials' labels are nowhere in the folds' members.
  for i, fold in enumerate(folds.splits):
    unseen = ~(fold.known | fold.unknown)
    assert np.isnan(np.asarray(members.targets[i])[unseen]).all()
  with pytest.raises(ValueError, match="supervised_folds=4"):
    baselines.cross_validation_data(data, 4, seed=0)


def test_folds_of_known_materials_train_on_equally_many():
  known = np.zeros(30, bool)
  known[:16] = True  # 16 known in 3 folds: 5 each, one trains in all
  folds = baselines.known_folds(known, 3, seed=0)
  assert folds.sum(axis=1).tolist() == [5, 5, 5]
  assert not (folds.sum(axis=0) > 1).any() and not folds[:, 16:].any()
  trains = [(known & ~f).sum() for f in folds]
  assert trains == [11, 11, 11]


def _fold_data(rng, materials=12, folds=2):
  """A fake cross-validation of one split: materials 0-9 known (two folds
  of 5), 10-11 held out; ground truth for the supervised targets."""
  from vtl.data import loading  # noqa: PLC0415
  known = np.arange(materials) < 10
  held = baselines.known_folds(known, folds, seed=0)
  split = loading.Split("s", known, None, ~known)
  n = materials
  data = loading.VisuoTactileData(
      edges=np.zeros((n, 1, 64, 64, 1), np.uint8),
      tactile=np.zeros((n, 90, 16, 3), np.float32),
      noise=np.ones((n, 16, 3), np.float32),
      material=np.arange(n), trial=np.zeros(n, np.int32),
      role=np.zeros(n, np.int8), material_ids=np.arange(1, n + 1),
      material_names=tuple(str(i) for i in range(n)),
      properties=rng.uniform(0.1, 5.0, (n, 3)).astype(np.float32),
      property_names=defaults.SUPERVISED_TARGETS, splits=(split,), info={})
  cv = baselines.cross_validation_data(data, folds, seed=0)
  for k, fold in enumerate(cv.splits):
    np.testing.assert_array_equal(fold.unknown, held[k])
  return data, cv


def test_fold_rank_scores_read_each_members_own_fold_in_order():
  rng = np.random.default_rng(3)
  data, cv = _fold_data(rng)
  folds, seeds, candidates, epochs = 2, 1, 2, 3
  truth = data.properties.astype(np.float64)
  # Member (fold k, candidate c): candidate 0 estimates the truth after
  # epoch 2 only, candidate 1 its reverse; noise otherwise.
  estimates = rng.normal(size=(epochs, folds * candidates, 12, 3))
  for k in range(folds):
    estimates[1, k * candidates + 0] = truth
    estimates[1, k * candidates + 1] = -truth
  # One target of candidate 0 after epoch 3 estimated too: that target
  # alone scores 1, where the mean over targets would hide which.
  for k in range(folds):
    estimates[2, k * candidates + 0, :, 1] = truth[:, 1]
  scores = baselines.fold_rank_scores(cv, folds, seeds, candidates, estimates)
  assert scores.shape == (candidates, epochs, 1, folds, 3)
  np.testing.assert_allclose(scores[0, 1], 1.0)
  np.testing.assert_allclose(scores[1, 1], -1.0)
  np.testing.assert_allclose(scores[0, 2, ..., 1], 1.0)
  assert np.abs(scores[0, 2, ..., [0, 2]]).max() < 1.0
  assert np.abs(scores[:, 0]).max() < 1.0
  # Only each fold's held-out known materials are read: the held-out
  # materials' values and estimates change nothing.
  hidden = dataclasses.replace(cv, properties=np.where(
      data.splits[0].known[:, None], data.properties, np.nan))
  estimates[:, :, 10:] = np.nan
  np.testing.assert_array_equal(
      baselines.fold_rank_scores(hidden, folds, seeds, candidates, estimates),
      scores)


def test_fold_scores_lay_members_out_by_candidate_epoch_member_and_fold():
  rng = np.random.default_rng(4)
  data, cv = _fold_data(rng)
  folds, seeds, candidates = 2, 2, 3
  truth = data.properties.astype(np.float64)
  # Member ((j * folds + k) * seeds + s) * C + c estimates the truth (rho 1)
  # for one (k, s, c) only, its reverse (rho -1) for all others.
  members = folds * seeds * candidates
  estimates = np.broadcast_to(-truth, (1, members, 12, 3)).copy()
  k, s, c = 1, 0, 2
  estimates[0, (k * seeds + s) * candidates + c] = truth
  scores = baselines.fold_rank_scores(cv, folds, seeds, candidates, estimates)
  assert scores.shape == (candidates, 1, seeds, folds, 3)
  expected = np.full(scores.shape, -1.0)
  expected[c, 0, s, k] = 1.0
  np.testing.assert_allclose(scores, expected)


def test_the_ceiling_takes_the_best_setting_of_its_recorded_table(main_job):
  workdir, config, _ = main_job
  supervised_dir = rundir.RunDir(workdir).baseline("supervised")
  table = supervised_dir.read_cross_validation()
  means = np.array([c["mean"] for c in table["candidates"]])  # (C, epochs)
  c, epoch = np.unravel_index(np.argmax(means), means.shape)
  chosen = table["chosen"]
  assert (chosen["learning_rate"], chosen["weight_decay"], chosen["epochs"]) \
      == (table["candidates"][c]["learning_rate"],
          table["candidates"][c]["weight_decay"], epoch + 1)
  # Chosen by the held-out materials' own score, the R^2 kept beside it.
  assert table["criterion"] == config.evaluation.supervised_criterion == "rho"
  assert all(len(c["r2_mean"]) == means.shape[1] for c in table["candidates"])
  assert np.all(np.abs(means) <= 1.0)
  assert len(table["candidates"]) == (
      len(config.evaluation.supervised_learning_rates)
      * len(config.evaluation.supervised_weight_decays))
  # Each mean is over its recorded fold scores (members x folds).
  scores = np.array(table["candidates"][c]["fold_scores"])
  assert scores.shape == (means.shape[1], 2, config.evaluation.supervised_folds)
  np.testing.assert_allclose(means[c], scores.mean(axis=(1, 2)))
  # Each property's mean beside it, of which the criterion is the mean.
  properties = table["candidates"][c]["property_mean"]
  assert list(properties) == ["roughness", "hardness", "friction"]
  np.testing.assert_allclose(np.mean(list(properties.values()), axis=0),
                             means[c])
  # It may train as long as the proposed model did, and refits as chosen.
  assert means.shape[1] >= config.train.epochs
  refit = supervised_dir.read_config()
  assert (refit.train.learning_rate, refit.train.weight_decay,
          refit.train.epochs) == (chosen["learning_rate"],
                                  chosen["weight_decay"], chosen["epochs"])
  # The cross-validation scored every epoch; the refit only its last.
  def evaluated(run_dir):
    return [r["epoch"] for r in run_dir.read_metrics() if r["member"] == 0]
  assert evaluated(rundir.RunDir(workdir).baseline("supervised_cv")) == list(
      range(1, means.shape[1] + 1))
  assert evaluated(supervised_dir) == [chosen["epochs"]]
  # Its folds hold out the members' known materials, never the unknown ones.
  members = rundir.RunDir(workdir).read_members()
  for fold in table["folds"]:
    member = next(m for m in members
                  if m.split == fold["split"].rpartition("/")[0])
    assert set(fold["held_out"]) <= set(member.known)
    assert set(fold["known"]) | set(fold["held_out"]) == set(member.known)


def test_the_cross_validations_estimates_are_inferred_once(main_job, tmp_path,
                                                           monkeypatch):
  workdir, config, _ = main_job
  copy = tmp_path / "run"
  shutil.copytree(workdir, copy)
  cv_dir = rundir.RunDir(copy).baseline("supervised_cv")
  kept = cv_dir.read_estimates()
  data = train.load_data(config)
  cv_data = baselines.cross_validation_data(
      data, config.evaluation.supervised_folds, config.data.split.seed)
  cv_run = train.load_run(cv_dir.path, cv_data)
  # What the evaluation kept: every epoch's estimates, as inferred anew.
  np.testing.assert_array_equal(
      kept, baselines.cross_validation_estimates(cv_dir, cv_run, cv_data))
  assert kept.shape[:3] == (cv_run.config.train.epochs,
                            len(cv_run.member_records), len(data.material_ids))
  # Each member's estimates are of its own fold's materials alone, and are
  # what the same checkpoint infers of them with every member's samples.
  per_fold = len(cv_run.member_records) // len(cv_data.splits)
  state = cv_dir.restore_step(cv_run.ensemble, cv_run.members,
                              cv_run.config.train.epochs)
  crops = data.edges.shape[1]
  for m in (0, len(cv_run.member_records) - 1):
    split = cv_data.splits[m // per_fold]
    materials = split.known | split.unknown
    np.testing.assert_array_equal(np.isfinite(kept[-1, m]).all(axis=1),
                                  materials)
    trials = np.flatnonzero(materials[data.material]
                            & (data.role != splits.TRAIN))
    shared = cv_run.ensemble.infer(
        state.params, state.batch_stats, cv_run.dataset, cv_run.members,
        (trials[:, None] * crops + np.arange(crops)).ravel(),
        baselines.regression_output(cv_run.config))
    ids, position = np.unique(data.material[trials], return_inverse=True)
    np.testing.assert_array_equal(ids, np.flatnonzero(materials))
    means = baselines.material_latents(
        shared[m].reshape(len(trials), crops, -1), position, len(ids))
    np.testing.assert_allclose(kept[-1, m, ids], means, rtol=1e-5, atol=1e-6)
  table = rundir.RunDir(workdir).baseline("supervised").read_cross_validation()

  def refused(*args):
    raise AssertionError("inferred the checkpoints again")
  monkeypatch.setattr(baselines, "cross_validation_estimates", refused)
  run = train.load_run(copy, data)
  latents = baselines.supervised(rundir.RunDir(copy), data, run,
                                 progress=False)
  again = rundir.RunDir(copy).baseline("supervised").read_cross_validation()
  assert again["chosen"] == table["chosen"]
  assert latents.material.shape[:2] == (len(run.member_records),
                                        len(data.material_ids))
  # Estimates of other epochs are not taken for these.
  cv_dir.write_estimates(kept[:1])
  with pytest.raises(AssertionError, match="inferred the checkpoints again"):
    baselines.supervised(rundir.RunDir(copy), data, run, progress=False)


def test_the_ceiling_trains_at_a_constant_rate_whatever_the_runs_schedule():
  """Its cross-validation chooses the epoch to stop at; a schedule over the
  refit's own (fewer) epochs would not be the one it chose under."""
  config = smoke.get_config()
  config.train.update(lr_schedule="cosine", warmup_steps=2)
  for epochs in (None, 1):
    ceiling = defaults.supervised_config(config, 1e-3, 0.0, epochs)
    assert (ceiling.train.lr_schedule, ceiling.train.warmup_steps) == (
        "constant", 0)
  # The proposed model's own config keeps its schedule.
  assert config.train.lr_schedule == "cosine"


def test_the_ceiling_and_the_distilled_encoder_share_their_own_augmentation():
  config = smoke.get_config()
  config.train.augment = "dihedral"  # the proposed model's: not theirs
  for target in ("properties", "envelope"):
    assert defaults.supervised_config(
        config, target=target).train.augment == "none"
  config.evaluation.supervised_augment = "dihedral"
  config.train.augment = "none"
  for target in ("properties", "envelope"):
    for epochs in (None, 2):  # the cross-validation and the refit
      assert defaults.supervised_config(
          config, 1e-3, 0.0, epochs, target).train.augment == "dihedral"
  # A run written before the field existed: neither augmented.
  del config.evaluation["supervised_augment"]
  assert defaults.supervised_config(config).train.augment == "none"


def test_a_run_older_than_the_distilled_fields_still_gets_its_baselines():
  """config.json of a run written before the code's fields existed: the
  ceiling and the distilled encoder train as their defaults say."""
  config = smoke.get_config()
  config.train.channel_weighting = "material"
  for field in ("channel_weighting", "regression_target", "regression_whiten"):
    del config.train[field]
  del config.evaluation["distilled_whiten"]
  for target in ("properties", "envelope"):
    baseline = defaults.supervised_config(config, target=target)
    assert (baseline.train.regression_target, baseline.train.regression_whiten,
            baseline.train.channel_weighting) == (target, True, "uniform")
  config.train.channel_weighting = "material"
  assert defaults.supervised_config(
      config, target="envelope").train.channel_weighting == "material"


def test_the_baselines_share_the_proposed_encoders_pooling_and_highlights():
  config = smoke.get_config()
  config.model.encoder_pooling = "mean"
  config.model.encoder_highlights = True
  for baseline in (defaults.supervised_config(config),
                   defaults.classification_config(config)):
    assert baseline.model.encoder_pooling == "mean"
    assert baseline.model.encoder_highlights is True
  # A run written before the fields existed used the paper's encoder.
  del config.model["encoder_pooling"], config.model["encoder_highlights"]
  baseline = defaults.supervised_config(config).model
  assert (baseline.encoder_pooling, baseline.encoder_highlights) == (
      "flatten", False)


def _distilled_config(small_data_dir, latent_dim=2):
  """The smoke config whose distilled encoder regresses `latent_dim`
  principal components of the envelope: fewer than its 3 known materials."""
  config, data = _small_data(small_data_dir)
  config.model.update(latent_dim=latent_dim, tactile_target="envelope")
  return config, data


def test_the_distilled_targets_are_the_known_materials_standardised_code(
    smoke_data):
  split = smoke_data.splits[0]
  out = train.split_regression_targets(smoke_data, split, "envelope", 2)
  code = train.target_latents(smoke_data, 0, "envelope", 2)
  rows = split.known | split.unknown
  assert out.shape == (len(smoke_data.material_ids), 2)
  np.testing.assert_allclose(out[split.known].mean(axis=0), 0, atol=1e-5)
  np.testing.assert_allclose(out[split.known].std(axis=0), 1, rtol=1e-5)
  np.testing.assert_allclose(
      out[rows], code[rows] / code[split.known].std(axis=0), rtol=1e-5,
      atol=1e-6)
  assert np.isnan(out[~rows]).all()
  # Unwhitened, the components keep their spreads relative to the first's.
  raw = train.split_regression_targets(smoke_data, split, "envelope", 2,
                                       whiten=False)
  spread = code[split.known].std(axis=0)
  np.testing.assert_allclose(raw[split.known].std(axis=0), spread / spread[0],
                             rtol=1e-5)
  assert spread[1] < 0.9 * spread[0]
  # No labels: the ground truth can be anything.
  blind = dataclasses.replace(
      smoke_data, properties=np.full_like(smoke_data.properties, np.nan))
  np.testing.assert_array_equal(
      train.split_regression_targets(blind, split, "envelope", 2), out)
  # The ceiling's are the properties' own.
  np.testing.assert_array_equal(
      train.split_regression_targets(smoke_data, split, "properties", 2),
      train.regression_targets(smoke_data.properties,
                               smoke_data.property_names, split.known,
                               split.unknown))


def test_the_proxy_code_is_the_known_materials_standardised_log_proxies(
    smoke_data):
  split = smoke_data.splits[0]
  out = train.split_regression_targets(smoke_data, split, "proxies", 0)
  assert defaults.PROXY_CODE_SIZE == len(properties.PROXY_NAMES) == 4
  assert out.shape == (len(smoke_data.material_ids), 4)
  # Each material's training trials' proxies, by the paper's definition.
  train_trials = smoke_data.role == splits.TRAIN
  expected = np.log1p([np.mean([properties.paper_proxies(
      smoke_data.tactile[i], smoke_data.noise[i])
      for i in np.flatnonzero(train_trials & (smoke_data.material == m))],
      axis=0) for m in range(len(smoke_data.material_ids))])
  known, rows = split.known, split.known | split.unknown
  expected = (expected - expected[known].mean(axis=0)) / expected[known].std(
      axis=0)
  np.testing.assert_allclose(out[rows], expected[rows], rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(out[known].std(axis=0), 1, rtol=1e-5)
  assert np.isnan(out[~rows]).all()
  # No labels, and no trial of another role, reach it.
  blind = dataclasses.replace(
      smoke_data, properties=np.full_like(smoke_data.properties, np.nan))
  np.testing.assert_array_equal(
      train.split_regression_targets(blind, split, "proxies", 0), out)
  tactile = smoke_data.tactile.copy()
  tactile[~train_trials] = 0.0
  np.testing.assert_array_equal(train.split_regression_targets(
      dataclasses.replace(smoke_data, tactile=tactile), split, "proxies", 0),
      out)
  # Some of the proxies: their columns, each standardised as before.
  np.testing.assert_array_equal(train.split_regression_targets(
      smoke_data, split, "proxies", 0, channels=("friction", "roughness")),
      out[:, [2, 0]])


def test_the_proxy_code_can_read_the_pad_and_every_recording(smoke_data):
  """`distilled_proxy_hardness="pad"` reads the largest |z| of the taxels'
  mean; `distilled_proxy_trials="all"` averages every trial of a material,
  so a trial of another role moves the code; the ceiling never follows."""
  split = smoke_data.splits[0]
  rows = split.known | split.unknown
  materials = len(smoke_data.material_ids)
  expected = properties.material_proxies(
      smoke_data.tactile, smoke_data.noise, smoke_data.material, materials,
      hardness="pad")
  expected = np.log1p(expected)
  expected = (expected - expected[split.known].mean(axis=0)) / expected[
      split.known].std(axis=0)
  out = train.split_regression_targets(smoke_data, split, "proxies", 0,
                                       proxy_hardness="pad",
                                       proxy_trials="all")
  np.testing.assert_allclose(out[rows], expected[rows], rtol=1e-5, atol=1e-5)
  paper = train.split_regression_targets(smoke_data, split, "proxies", 0)
  assert not np.allclose(out[rows][:, 1], paper[rows][:, 1])
  # Every trial counts: a validation trial's recording moves its material.
  tactile = smoke_data.tactile.copy()
  other = smoke_data.role != splits.TRAIN
  tactile[other] *= 2.0
  moved = dataclasses.replace(smoke_data, tactile=tactile)
  assert not np.allclose(train.split_regression_targets(
      moved, split, "proxies", 0, proxy_trials="all")[rows], out[rows])
  with pytest.raises(ValueError, match=r"proxy trials='test': choose from "
                     r"\('train', 'all'\)"):
    train.split_regression_targets(smoke_data, split, "proxies", 0,
                                   proxy_trials="test")
  # The config's fields reach the distilled encoder's code, not the ceiling's.
  config = smoke.get_config()
  config.evaluation.update(distilled_target="proxies",
                           distilled_proxy_hardness="pad",
                           distilled_proxy_trials="all")
  configuration.validate(config)
  code = train.regression_code(defaults.supervised_config(config,
                                                          target="proxies"))
  assert (code["proxy_hardness"], code["proxy_trials"]) == ("pad", "all")
  ceiling = train.regression_code(defaults.supervised_config(config))
  assert (ceiling["proxy_hardness"], ceiling["proxy_trials"]) == ("taxels",
                                                                  "train")
  config.evaluation.distilled_proxy_hardness = "taxel"
  with pytest.raises(ValueError, match=r"evaluation.distilled_proxy_hardness="
                     r"'taxel': must be one of 'taxels', 'pad'"):
    configuration.validate(config)


def test_the_proxy_code_can_read_the_reliefs_range_for_its_fourth(smoke_data):
  """`distilled_proxy_relief="range"` puts the relief's detrended z range
  where roughness x hardness was, named so in the code and the config;
  the other three and the ceiling stay as they were."""
  split = smoke_data.splits[0]
  rows = split.known | split.unknown
  expected = np.log1p(properties.material_proxies(
      smoke_data.tactile, smoke_data.noise, smoke_data.material,
      len(smoke_data.material_ids), smoke_data.role == splits.TRAIN,
      relief="range"))
  expected = (expected - expected[split.known].mean(axis=0)) / expected[
      split.known].std(axis=0)
  out = train.split_regression_targets(smoke_data, split, "proxies", 0,
                                       proxy_relief="range")
  np.testing.assert_allclose(out[rows], expected[rows], rtol=1e-5, atol=1e-5)
  paper = train.split_regression_targets(smoke_data, split, "proxies", 0)
  np.testing.assert_allclose(out[rows][:, :3], paper[rows][:, :3], rtol=1e-6)
  assert not np.allclose(out[rows][:, 3], paper[rows][:, 3])
  only = train.split_regression_targets(smoke_data, split, "proxies", 0,
                                        channels=("relief_range",),
                                        proxy_relief="range")
  np.testing.assert_allclose(only[rows], out[rows][:, 3:], rtol=1e-6)
  config = smoke.get_config()
  config.evaluation.update(distilled_target="proxies",
                           distilled_proxy_relief="range")
  configuration.validate(config)
  distilled = defaults.supervised_config(config, target="proxies")
  assert baselines.target_names(distilled)[3] == "log1p proxy relief_range"
  assert train.regression_code(defaults.supervised_config(config))[
      "proxy_relief"] == "product"
  # The range's name is a proxy only where the fourth reads it.
  config.evaluation.update(distilled_proxies=("relief_range",))
  configuration.validate(config)
  config.evaluation.distilled_proxy_relief = "product"
  with pytest.raises(ValueError, match=r"evaluation.distilled_proxies="
                     r"\('relief_range',\): must name channels"):
    configuration.validate(config)


def test_a_proxy_weight_scales_its_column_and_only_the_distilled_codes(
    smoke_data):
  """A weight w on a proxy multiplies its standardised column by sqrt(w),
  so its squared error counts w times; the ceiling's targets never follow
  the distilled encoder's weights."""
  split = smoke_data.splits[0]
  rows = split.known | split.unknown
  out = train.split_regression_targets(smoke_data, split, "proxies", 0)
  weighted = train.split_regression_targets(smoke_data, split, "proxies", 0,
                                            weights=(1, 1, 4, 1))
  np.testing.assert_allclose(weighted[rows], out[rows] * [1, 1, 2, 1],
                             rtol=1e-6)
  assert np.isnan(weighted[~rows]).all()
  with pytest.raises(ValueError, match=r"train.regression_weights=\(1.0, "
                     r"4.0\): must be one finite number > 0 per regression "
                     r"target, and there are 4"):
    train.split_regression_targets(smoke_data, split, "proxies", 0,
                                   weights=(1, 4))
  with pytest.raises(ValueError, match="must be one finite number > 0"):
    train.split_regression_targets(smoke_data, split, "proxies", 0,
                                   weights=(1, 1, 0, 1))
  config = smoke.get_config()
  config.evaluation.update(distilled_target="proxies",
                           distilled_proxy_weights=(1, 1, 4, 1))
  configuration.validate(config)
  distilled = defaults.supervised_config(config, target="proxies")
  assert tuple(distilled.train.regression_weights) == (1, 1, 4, 1)
  assert train.regression_code(distilled)["weights"] == (1, 1, 4, 1)
  assert tuple(defaults.supervised_config(
      config).train.regression_weights) == ()
  # One weight per kept proxy, each > 0.
  config.evaluation.distilled_proxies = ("friction",)
  with pytest.raises(ValueError, match=r"evaluation.distilled_proxy_weights="
                     r"\(1, 1, 4, 1\): must be empty \(all 1\) or 1 finite"):
    configuration.validate(config)
  config.evaluation.distilled_proxy_weights = (-2,)
  with pytest.raises(ValueError, match="distilled_proxy_weights=\\(-2,\\)"):
    configuration.validate(config)


def test_the_distilled_encoder_can_regress_the_proxies_instead():
  config = smoke.get_config()
  assert baselines.distilled_target(config) == config.model.tactile_target
  config.evaluation.update(distilled_target="proxies", distilled_components=2,
                           distilled_whiten=False,
                           distilled_channels=("x_level",))
  assert baselines.distilled_target(config) == "proxies"
  run_config = defaults.supervised_config(config, target="proxies")
  assert (run_config.train.regression_target, run_config.model.num_targets,
          run_config.train.regression_whiten,
          tuple(run_config.train.regression_channels)) == (
              "proxies", 4, True, ())
  assert baselines.regression_output(run_config) == "prediction"
  assert baselines.target_names(run_config) == [
      f"log1p proxy {n}" for n in properties.PROXY_NAMES]
  # One proxy alone: a one-unit code, which the other proxies do not share.
  config.evaluation.distilled_proxies = ("friction",)
  run_config = defaults.supervised_config(config, target="proxies")
  assert (run_config.model.num_targets,
          tuple(run_config.train.regression_channels)) == (1, ("friction",))
  assert baselines.target_names(run_config) == ["log1p proxy friction"]
  assert baselines.target_names(defaults.supervised_config(
      config, target="properties")) == list(defaults.SUPERVISED_TARGETS)
  config.evaluation.distilled_proxies = ("friction", "gloss")
  with pytest.raises(ValueError, match=r"evaluation.distilled_proxies=\("
                     r"'friction', 'gloss'\): must name channels of the "
                     r"'proxies' target, of \['roughness', 'hardness'"):
    configuration.validate(config)
  config.evaluation.distilled_proxies = ()
  del config.evaluation["distilled_target"]  # a run written before it
  assert baselines.distilled_target(config) == config.model.tactile_target
  config.evaluation.distilled_target = "proxy"
  with pytest.raises(ValueError, match=r"evaluation.distilled_target='proxy'"
                     r": must be one of '', 'proxies'"):
    configuration.validate(config)


def test_the_distilled_encoder_fits_the_tactile_code_and_reads_no_labels(
    small_data_dir, tmp_path):
  # One unit decoded linearly onto 2 components of the code.
  config, data = _distilled_config(small_data_dir, latent_dim=1)
  config.evaluation.distilled_components = 2
  data = dataclasses.replace(data, splits=data.splits[:1])
  run_config = defaults.supervised_config(config, 1e-3, 0.0, 1, "envelope")
  assert (run_config.model.num_targets, run_config.model.latent_dim) == (2, 1)
  assert run_config.train.regression_target == "envelope"
  assert run_config.train.regression_whiten
  config.evaluation.distilled_whiten = False
  assert not defaults.supervised_config(
      config, target="envelope").train.regression_whiten
  # The ceiling's config, and so its resumable workdir, does not follow it.
  unwhitened = defaults.supervised_config(config).to_dict()
  config.evaluation.update(distilled_whiten=True, distilled_components=0)
  assert defaults.supervised_config(config).to_dict() == unwhitened
  assert defaults.supervised_config(
      config, target="envelope").model.num_targets == 1  # 0: one per unit
  config.evaluation.distilled_components = 2
  rng = np.random.default_rng(0)
  relabelled = dataclasses.replace(
      data, properties=rng.permutation(data.properties) * 5.0)
  params = []
  for name, d in (("original", data), ("relabelled", relabelled)):
    result = train.train(run_config, tmp_path / name, d, progress=False)
    params.append(jax.tree_util.tree_leaves(
        (result.run.state.params, result.run.state.batch_stats)))
  np.testing.assert_array_equal(
      np.asarray(result.run.members.targets[0]),
      train.split_regression_targets(data, data.splits[0], "envelope", 2))
  for a, b in zip(*params):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  # Its latents are the unit, not the head's 2 estimates of the code (and
  # its cross-validation's probe reads the same). The ceiling's are its 3
  # estimates even with 1 unit, and a code's of one component a unit its.
  assert baselines.regression_output(run_config) == "latent"
  for other in (defaults.supervised_config(config),
                defaults.supervised_config(_distilled_config(small_data_dir)[0],
                                           target="envelope")):
    assert baselines.regression_output(other) == "prediction"
  latents = baselines.regression_latents(result.run, data)
  assert latents.material.shape == (len(result.run.member_records),
                                    len(data.material_ids), 1)
  z = result.run.ensemble.infer(
      result.run.state.params, result.run.state.batch_stats,
      result.run.dataset, result.run.members, np.arange(3), "latent")
  np.testing.assert_allclose(latents.sample.reshape(len(z), -1, 1)[:, :3], z,
                             rtol=1e-6)


def test_a_distilled_code_wider_than_the_known_materials_is_refused(
    small_data_dir):
  config, data = _distilled_config(small_data_dir, latent_dim=4)
  with pytest.raises(ValueError, match=r"model.num_targets=4 principal "
                     r"components of 'envelope' need more known materials"):
    train.check_config(defaults.supervised_config(config, target="envelope"),
                       data)
  config.model.latent_dim = 1
  config.evaluation.distilled_components = 3
  with pytest.raises(ValueError, match=r"split .* has 3 .*lower "
                     r"evaluation.distilled_components"):
    train.check_config(defaults.supervised_config(config, target="envelope"),
                       data)
  config.evaluation.distilled_components = -1
  with pytest.raises(ValueError, match=r"evaluation.distilled_components=-1"):
    configuration.validate(config)
  config.evaluation.distilled_components = 0
  config.train.regression_target = "envelop"
  with pytest.raises(ValueError, match=r"train.regression_target='envelop': "
                     r"must be one of 'properties', 'proxies', 'sequence', "
                     r"'envelope'"):
    configuration.validate(config)
  config.train.regression_target = "envelope"
  config.evaluation.distilled_criterion = "rank"
  with pytest.raises(ValueError, match=r"evaluation.distilled_criterion="
                     r"'rank': must be one of 'rho', 'r2'"):
    configuration.validate(config)


def test_the_ceilings_refits_read_only_known_labels_and_average(
    small_data_dir, tmp_path):
  """Refit r trains on its own keys (`train.key_stream`) in its own
  directory, the latents are the refits' mean, and perturbing the held-out
  materials' labels changes no parameter."""
  config, data = _small_data(small_data_dir)
  data = dataclasses.replace(data, splits=data.splits[:1])
  unknown = data.splits[0].unknown
  properties = data.properties.copy()
  properties[unknown] = properties[unknown] * 3.0 + 1.0
  perturbed = dataclasses.replace(data, properties=properties)
  chosen = {"learning_rate": 1e-3, "weight_decay": 0.1, "epochs": 1}
  run_dir = rundir.RunDir(tmp_path / "original")
  latents, first = baselines.refit(run_dir, data, config, "supervised",
                                   "properties", chosen, refits=2,
                                   progress=False)
  assert [p.name for p in sorted((run_dir.path / "baselines").iterdir())] == [
      "supervised", "supervised_refit1"]
  runs = [train.load_run(run_dir.baseline(n).path, data)
          for n in ("supervised", "supervised_refit1")]
  assert [r.config.train.key_stream for r in runs] == [0, 1]
  assert first.train.key_stream == 0
  assert all((r.config.train.learning_rate, r.config.train.weight_decay,
              r.config.train.epochs) == (1e-3, 0.1, 1) for r in runs)
  leaves = [jax.tree_util.tree_leaves((r.state.params, r.state.batch_stats))
            for r in runs]
  assert len(leaves[0]) > 10
  assert not np.allclose(leaves[0][0], leaves[1][0])  # another start
  each = [baselines.regression_latents(r, data) for r in runs]
  np.testing.assert_allclose(latents.sample,
                             (each[0].sample + each[1].sample) / 2, rtol=1e-6)
  np.testing.assert_allclose(latents.material,
                             (each[0].material + each[1].material) / 2,
                             rtol=1e-6)
  # Finished refits are reused, not trained again.
  again, _ = baselines.refit(run_dir, data, config, "supervised",
                             "properties", chosen, refits=2, progress=False)
  np.testing.assert_array_equal(again.material, latents.material)
  # The held-out labels perturbed: refit 0's parameters bit for bit. Its
  # held-out MSE does read them: an evaluation, not a fit.
  other = rundir.RunDir(tmp_path / "perturbed")
  baselines.refit(other, perturbed, config, "supervised", "properties",
                  chosen, progress=False)
  record = other.baseline("supervised").read_metrics()[0]
  assert np.isfinite([record["unknown_loss"], record["train_loss"]]).all()
  trained = train.load_run(other.baseline("supervised").path, perturbed)
  for a, b in zip(leaves[0], jax.tree_util.tree_leaves(
      (trained.state.params, trained.state.batch_stats))):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_refits_of_a_code_wider_than_its_units_are_refused(small_data_dir):
  config, _ = _distilled_config(small_data_dir, latent_dim=1)
  config.evaluation.update(distilled_components=2, supervised_refits=2,
                           baselines=("distilled",))
  with pytest.raises(ValueError, match=r"evaluation.supervised_refits=2: the "
                     r"distilled encoder of evaluation.distilled_components=2 "
                     r"> model.latent_dim=1 has its units as latents"):
    configuration.validate(config)
  config.evaluation.supervised_refits = 0
  with pytest.raises(ValueError, match=r"evaluation.supervised_refits=0: "
                     r"must be an integer >= 1"):
    configuration.validate(config)
  # One refit of it, or refits of a code of one component a unit: fine.
  for components, refits in ((2, 1), (1, 2)):
    config.evaluation.update(distilled_components=components,
                             supervised_refits=refits)
    configuration.validate(config)


def test_fold_probe_scores_fit_on_each_members_training_materials():
  """A member whose code is a linear map of its materials' standardised
  ground truth ranks its fold's held-out materials perfectly through the
  probe; one whose code is noise does not, and the table is laid out as
  `fold_rank_scores`' is."""
  rng = np.random.default_rng(5)
  data, cv = _fold_data(rng)
  folds, seeds, candidates = 2, 2, 3
  members = folds * seeds * candidates
  estimates = rng.normal(size=(1, members, 12, 4))
  k, s, c = 1, 1, 0
  member = (k * seeds + s) * candidates + c
  split = cv.splits[k]
  truth = train.regression_targets(data.properties, data.property_names,
                                   split.known, split.unknown)
  mixing = rng.normal(size=(3, 4))
  rows = split.known | split.unknown
  estimates[0, member] = np.nan  # materials the member has no estimate of
  estimates[0, member, rows] = truth[rows] @ mixing
  scores = baselines.fold_probe_scores(cv, folds, seeds, candidates,
                                       estimates, alpha=1e-9)
  assert scores.shape == (candidates, 1, seeds, folds, 3)
  assert scores[c, 0, s, k] == pytest.approx(np.ones(3))
  means = scores.mean(axis=-1)
  others = np.delete(means.ravel(), np.ravel_multi_index(
      (c, 0, s, k), means.shape))
  assert np.all(others < 0.99)

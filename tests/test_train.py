"""Training: the vmapped ensemble, determinism, resume, and failure handling."""

import contextlib
import dataclasses
import functools
import json
import math
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
import orbax.checkpoint as ocp
import pytest

import oracle_layers

import vtl
from vtl import baselines
from vtl import configuration
from vtl import distributed
from vtl import ensemble as ensemble_lib
from vtl import errors
from vtl import evaluate
from vtl import models
from vtl import preprocess
from vtl import provenance
from vtl import rundir
from vtl import train
from vtl.data import splits

CONFIGS = pathlib.Path(__file__).resolve().parent.parent / "configs"
paper = configuration.config_module(CONFIGS / "paper.py")
default = configuration.config_module(CONFIGS / "default.py")
smoke = configuration.config_module(CONFIGS / "smoke.py")


@pytest.fixture(scope="module")
def smoke_config(small_data_dir):
  config = smoke.get_config()
  config.data.data_dir = str(small_data_dir)
  return config


@pytest.fixture(scope="module")
def config_96(smoke_config):
  """The smoke config on 96 px inputs: they leave a 3x3 map after the
  encoder, so batch norm sees more than the batch; at 1x1, float32 rounding
  in its statistics can swing a member's gradients by 1e-3 whichever way it
  is computed."""
  config = smoke_config.copy_and_resolve_references()
  config.data.crops.resize = config.model.image_size = 96
  return config


@pytest.fixture(scope="module")
def data_96(config_96):
  return train.load_data(config_96)


@pytest.fixture(scope="module")
def ensemble_parts(config_96, data_96):
  config, data = config_96, data_96
  model = models.model_from_config(config.model)
  ensemble = ensemble_lib.Ensemble(model, optax.adam(1e-3), 15, 16)
  members, evalsets, records = train.make_members(data, 2, 0, 16)
  return ensemble, members, evalsets, records, train.device_dataset(data), data


def _member(tree, i):
  return jax.tree_util.tree_map(lambda x: x[i], tree)


def test_another_key_stream_starts_the_same_members_elsewhere(data_96):
  members, _, records = train.make_members(data_96, 2, 0, 16)
  again, _, _ = train.make_members(data_96, 2, 0, 16)
  other, _, other_records = train.make_members(data_96, 2, 0, 16,
                                               key_stream=1)
  keys = [jax.random.key_data(k) for k in (members.init_key, members.data_key)]
  np.testing.assert_array_equal(
      keys[0], jax.random.key_data(again.init_key))  # deterministic
  for mine, theirs in zip(keys, (other.init_key, other.data_key)):
    theirs = np.asarray(jax.random.key_data(theirs))
    # Every member's key differs, and none is another member's.
    assert not {tuple(k) for k in np.asarray(mine)} & {tuple(k) for k in theirs}
  np.testing.assert_array_equal(members.train, other.train)
  np.testing.assert_array_equal(members.targets, other.targets)
  assert records == other_records


def test_vmapped_step_matches_each_member_alone(ensemble_parts):
  ensemble, members, _, records, dataset, _ = ensemble_parts
  # Plain SGD: Adam's first step divides by |gradient|, which turns float
  # rounding in near-zero gradients into +-learning-rate flips.
  tx = optax.sgd(0.1)
  state = jax.jit(jax.vmap(functools.partial(
      ensemble_lib.init_state, model=ensemble.model, tx=tx)),
      compiler_options=ensemble_lib.INIT_COMPILER_OPTIONS)(members)
  ids = jnp.stack([ensemble_lib.epoch_batches(_member(members, i), 0, 15)[0]
                   for i in range(len(records))])

  def step(s, i, m):
    return ensemble_lib.train_step(s, i, dataset, m, model=ensemble.model,
                            task=ensemble.task, tx=tx)

  together, losses = jax.jit(jax.vmap(step))(state, ids, members)
  for i in range(len(records)):
    alone, loss = jax.jit(step)(_member(state, i), ids[i], _member(members, i))
    np.testing.assert_allclose(losses[i], loss, rtol=1e-5, atol=1e-6)
    for a, b in zip(jax.tree_util.tree_leaves(_member(together, i)),
                    jax.tree_util.tree_leaves(alone)):
      np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)


def _symmetries(image):
  """The square's 8 symmetries of an (S, S, C) image, by numpy: its 4
  rotations and those of its mirror image."""
  return [np.rot90(x, k, axes=(0, 1)) for x in (image, image[::-1])
          for k in range(4)]


def test_the_dihedral_moves_are_the_squares_8_symmetries():
  image = np.random.default_rng(0).normal(size=(5, 5, 2)).astype(np.float32)
  moves = np.array([[(k >> b) & 1 for b in range(3)] for k in range(8)], bool)
  moved = np.asarray(ensemble_lib.dihedral(
      jnp.broadcast_to(image, (8, *image.shape)), jnp.asarray(moves)))
  np.testing.assert_array_equal(moved[0], image)  # no move: the identity
  symmetries = _symmetries(image)
  # Each of the 8 moves is one symmetry, and every symmetry is one move.
  match = [[np.array_equal(m, s) for s in symmetries] for m in moved]
  assert np.array_equal(np.sum(match, axis=0), np.ones(8))
  assert np.array_equal(np.sum(match, axis=1), np.ones(8))


def test_augmentation_draws_each_images_move_from_its_key():
  images = jnp.asarray(np.random.default_rng(1).normal(size=(64, 6, 6, 1)),
                       jnp.float32)
  key = jax.random.key(3)
  first = np.asarray(ensemble_lib.augment_images(images, key, "dihedral"))
  np.testing.assert_array_equal(
      first, ensemble_lib.augment_images(images, key, "dihedral"))
  np.testing.assert_array_equal(
      ensemble_lib.augment_images(images, key, "none"), images)
  # Per image, not per batch: some images moved and some not, and another
  # key moves them otherwise.
  kept = np.all(first == np.asarray(images), axis=(1, 2, 3))
  assert 0 < kept.sum() < len(kept)
  other = ensemble_lib.augment_images(images, jax.random.key(4), "dihedral")
  assert not np.array_equal(first, other)
  with pytest.raises(ValueError, match=r"unknown augmentation 'flip'; choose "
                     r"one of \['none', 'dihedral'\]"):
    ensemble_lib.augment_images(images, key, "flip")


def test_a_training_batch_is_augmented_per_member_epoch_and_step(
    ensemble_parts):
  ensemble, members, _, _, dataset, _ = ensemble_parts
  member, other = _member(members, 0), _member(members, 1)
  ids = ensemble_lib.epoch_batches(member, 0, 15)[0]
  batch = jax.jit(functools.partial(ensemble_lib.training_batch, ensemble.task),
                  static_argnames="augment")
  (plain,), targets = batch(dataset, member, ids, 0, 0)
  (images,), augmented_targets = batch(dataset, member, ids, 0, 0,
                                       augment="dihedral")
  np.testing.assert_array_equal(augmented_targets, targets)
  # Each image is one of the 8 symmetries of its own crop, and some moved.
  for image, crop in zip(np.asarray(images), np.asarray(plain)):
    assert any(np.array_equal(image, s) for s in _symmetries(crop))
  assert not np.array_equal(images, plain)
  again = lambda m, epoch, step: np.asarray(batch(  # noqa: E731
      dataset, m, ids, epoch, step, augment="dihedral")[0][0])
  np.testing.assert_array_equal(again(member, 0, 0), images)
  for moved in (again(member, 0, 1), again(member, 1, 0), again(other, 0, 0)):
    assert not np.array_equal(moved, images)


def test_each_member_infers_its_own_samples(ensemble_parts):
  ensemble, members, _, _, dataset, _ = ensemble_parts
  state = ensemble.init(members)
  count = len(jax.tree_util.tree_leaves(members)[0])
  ids = (np.arange(count)[:, None] * 5 + np.array([0, 3, 17])) % 40
  own = ensemble.infer(state.params, state.batch_stats, dataset, members, ids)
  assert own.shape == (count, 3, ensemble.model.latent_dim)
  for m in range(count):  # what every member infers of these, its row
    shared = ensemble.infer(state.params, state.batch_stats, dataset,
                            members, ids[m])
    np.testing.assert_allclose(own[m], shared[m], rtol=1e-5, atol=1e-6)
  with pytest.raises(ValueError, match=r"ids must be \(n,\) or \(members, "
                     rf"n\), got \(1, {count}, 3\)"):
    ensemble.infer(state.params, state.batch_stats, dataset, members,
                   ids[None])


def _first_step(ensemble_parts):
  """The ensemble, its dataset, member 0, plain SGD, the member's initial
  state under it and its first batch of the first epoch."""
  ensemble, members, _, _, dataset, _ = ensemble_parts
  member = _member(members, 0)
  tx = optax.sgd(0.1)
  state = jax.jit(functools.partial(ensemble_lib.init_state,
                                    model=ensemble.model, tx=tx),
                  compiler_options=ensemble_lib.INIT_COMPILER_OPTIONS)(member)
  ids = ensemble_lib.epoch_batches(member, 0, 15)[0]
  return ensemble, dataset, member, tx, state, ids


def test_an_augmented_step_trains_on_its_steps_moves(ensemble_parts):
  ensemble, dataset, member, tx, state, ids = _first_step(ensemble_parts)
  step = jax.jit(functools.partial(ensemble_lib.train_step,
                                   model=ensemble.model, task=ensemble.task,
                                   tx=tx, augment="dihedral"))
  loss = lambda s: float(step(state, ids, dataset, member, step=s)[1])  # noqa: E731
  # The same batch at another step is other views of it (without
  # augmentation the step index is unused).
  assert loss(0) == loss(0) != loss(1)


def test_decorrelation_is_zero_for_independent_units_and_one_for_copies():
  z = np.random.default_rng(0).normal(size=(4000, 4))
  assert float(ensemble_lib.decorrelation(jnp.asarray(z))) < 1e-3
  copies = z[:, :1] * np.array([1.0, 2.0, -1.0, 0.5])
  assert float(ensemble_lib.decorrelation(jnp.asarray(copies))) == (
      pytest.approx(1.0, abs=1e-4))
  dead = copies.copy()
  dead[:, 0] = 3.0  # a constant unit correlates with nothing
  assert float(ensemble_lib.decorrelation(jnp.asarray(dead))) == (
      pytest.approx(0.5, abs=1e-4))  # 6 of the 12 ordered pairs are copies


def test_spectral_mse_ignores_where_an_oscillation_sits_but_not_its_size():
  t = np.arange(90)
  wave = np.sin(2 * np.pi * 6 * t / 90)[None, :, None]
  shifted = np.roll(wave, 7, axis=1)
  spectral = lambda a, b: float(ensemble_lib.spectral_mse(  # noqa: E731
      jnp.asarray(a), jnp.asarray(b)))
  assert spectral(wave, shifted) < 1e-6
  assert float(np.mean((wave - shifted)**2)) > 0.5  # the MSE sees the shift
  # Scaled as the MSE is: against silence, a tone scores about its mean
  # square (half the bins of the full spectrum, half its energy).
  assert spectral(wave, 0 * wave) == pytest.approx(np.mean(wave**2),
                                                   rel=0.03)
  assert spectral(2 * wave, wave) == pytest.approx(spectral(wave, 0 * wave),
                                                   rel=1e-3)
  other = np.sin(2 * np.pi * 11 * t / 90)[None, :, None]
  assert spectral(wave, other) > 0.4


def _cosine(smoke_config, warmup_steps):
  config = smoke_config.copy_and_resolve_references()
  config.train.update(lr_schedule="cosine", warmup_steps=warmup_steps,
                      epochs=4)
  return config


def test_a_cosine_schedule_scales_adams_steps_as_its_formula_says(
    smoke_config, smoke_data):
  config = _cosine(smoke_config, warmup_steps=2)
  runner, members, _, _ = train.build_ensemble(config, smoke_data)
  steps = train.steps_per_epoch(members, config.train.batch_size)
  total = config.train.epochs * steps
  # Every training crop of a split once an epoch, in batches of 8.
  assert steps == (len(smoke_data.indices(smoke_data.splits[0], "train"))
                   * smoke_data.edges.shape[1] // 8) == 3
  # Written out independently of optax: warm-up from 0, then half a cosine
  # down to 0 at the run's last step.
  def scale(t):
    if t < 2:
      return t / 2
    return 0.5 * (1 + math.cos(math.pi * (t - 2) / (total - 2)))
  # A gradient of 1 at every step: Adam's bias-corrected step is then the
  # learning rate itself (to within its epsilon), so each update is
  # -learning_rate x the schedule.
  params = {"w": jnp.ones(3)}
  opt_state = runner.tx.init(params)
  updates = []
  for _ in range(total + 1):
    update, opt_state = runner.tx.update({"w": jnp.ones(3)}, opt_state, params)
    updates.append(float(update["w"][0]))
  want = [-config.train.learning_rate * scale(t) for t in range(total)]
  np.testing.assert_allclose(updates[:total], want, rtol=1e-5, atol=1e-9)
  assert max(updates) <= 0 and updates[0] == 0 and updates[total] == 0
  # Negative control: the paper's constant rate is not that.
  constant, _ = train.build_ensemble(smoke_config, smoke_data)[:2]
  state = constant.tx.init(params)
  update, _ = constant.tx.update({"w": jnp.ones(3)}, state, params)
  assert float(update["w"][0]) == pytest.approx(-config.train.learning_rate,
                                                rel=1e-5)


def test_a_constant_rate_keeps_the_papers_optimiser_state():
  """Runs written before schedules existed restore: with the constant rate
  the optimiser is Adam as it was, its state the same tree."""
  config = configuration.load_config(str(CONFIGS / "default.py"))
  params = {"w": jnp.ones(3)}
  ours = ensemble_lib.optimizer(config, steps_per_epoch=10).init(params)
  papers = optax.adam(config.train.learning_rate).init(params)
  assert (jax.tree_util.tree_structure(ours)
          == jax.tree_util.tree_structure(papers))
  config.train.lr_schedule = "cosine"
  scheduled = ensemble_lib.optimizer(config, steps_per_epoch=10).init(params)
  assert (jax.tree_util.tree_structure(scheduled)
          != jax.tree_util.tree_structure(papers))
  # Restoring a scheduled run to evaluate or predict needs no steps: the
  # same state tree.
  restored = ensemble_lib.optimizer(config).init(params)
  assert (jax.tree_util.tree_structure(restored)
          == jax.tree_util.tree_structure(scheduled))


def test_a_warm_up_as_long_as_the_run_is_refused_before_writing(
    smoke_config, smoke_data, tmp_path):
  config = _cosine(smoke_config, warmup_steps=10_000)
  with pytest.raises(errors.ConfigError, match=r"train.warmup_steps=10000 is "
                     r"not shorter than the run's 12 optimiser steps \(4 "
                     r"epochs of 3\); lower train.warmup_steps"):
    train.train(config, tmp_path / "run", smoke_data, progress=False)
  # Nothing written: the same workdir takes the corrected config.
  assert not (tmp_path / "run").exists() or not any(
      (tmp_path / "run").iterdir())


def test_the_loss_terms_add_to_the_training_loss_only(ensemble_parts):
  ensemble, dataset, member, tx, state, ids = _first_step(ensemble_parts)
  task = ensemble_lib.task_for(ensemble.model, decorrelation=2.0, spectral=3.0)
  assert task.loss_names == ("loss", "mse_x", "mse_y", "mse_z")
  step = jax.jit(functools.partial(ensemble_lib.train_step,
                                   model=ensemble.model, task=task, tx=tx))
  _, loss = step(state, ids, dataset, member)

  @jax.jit
  def parts(state, ids, dataset, member):
    (images,), targets = task.batch(dataset, member, ids)
    outputs, _ = ensemble.model.apply(
        {"params": state.params, "batch_stats": state.batch_stats}, images,
        train=True, mutable=["batch_stats"])
    reconstruction, z = outputs
    plain = ensemble_lib.task_for(ensemble.model)
    losses = (task.losses(outputs, targets, member, ids, dataset),
              plain.losses(outputs, targets, member, ids, dataset))
    return losses, (2.0 * ensemble_lib.decorrelation(z)
                    + 3.0 * ensemble_lib.spectral_mse(reconstruction, targets))

  (weighted, plain), terms = parts(state, ids, dataset, member)
  assert float(terms) > 1e-3
  # Training: the paper's MSE plus the terms; evaluation losses: the MSE alone.
  np.testing.assert_allclose(loss, plain["loss"].mean() + terms, rtol=1e-5)
  for name in task.loss_names:
    np.testing.assert_array_equal(weighted[name], plain[name])


def test_the_envelope_task_scores_each_axis_over_its_level_and_spread(
    ensemble_parts):
  ensemble, members, _, _, dataset, data = ensemble_parts
  member = _member(members, 0)
  task = ensemble_lib.Reconstruction(target="envelope")
  ids = ensemble_lib.epoch_batches(member, 0, 15)[0]
  (_, ), targets = task.batch(dataset, member, ids)
  trials = np.asarray(ids) // data.edges.shape[1]
  np.testing.assert_allclose(
      targets, preprocess.tactile_envelope(data.tactile[trials], member.scale),
      rtol=1e-5, atol=1e-6)
  reconstruction = jnp.zeros_like(targets)
  losses = task.losses((reconstruction, None), targets, member, ids, dataset)
  squared = np.asarray(targets)**2
  for axis, name in enumerate(("mse_x", "mse_y", "mse_z")):
    np.testing.assert_allclose(
        losses[name], squared[..., [axis, axis + 3]].mean(axis=(1, 2, 3)),
        rtol=1e-5)
  np.testing.assert_allclose(losses["loss"], squared.mean(axis=(1, 2, 3)),
                             rtol=1e-5)
  # A member's channel weights weigh its loss, not the per-axis errors.
  weights = jnp.array([2.0, 0.5, 1.0, 1.0, 0.5, 1.0])
  weighted = task.losses((reconstruction, None), targets,
                         member.replace(channel_weights=weights), ids, dataset)
  np.testing.assert_allclose(
      weighted["loss"], (squared * np.asarray(weights)).mean(axis=(1, 2, 3)),
      rtol=1e-5)
  assert not np.allclose(weighted["loss"], losses["loss"])
  for name in ("mse_x", "mse_y", "mse_z"):
    np.testing.assert_array_equal(weighted[name], losses[name])
  # A model decoding the envelope trains on it (task_for reads the model).
  model = ensemble.model.clone(tactile_target="envelope")
  assert ensemble_lib.task_for(model).target == "envelope"
  assert ensemble_lib.task_for(ensemble.model).target == "sequence"


def test_channel_weights_equalise_how_much_the_materials_differ():
  # 5 materials, (L=4, taxels=2, C=3): channel 1's materials differ 2x as
  # much (standard deviation) as channel 0's, channel 2's 10x.
  levels = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])[:, None, None, None]
  means = np.broadcast_to(levels * np.array([1.0, 2.0, 10.0]), (5, 4, 2, 3))
  weights = ensemble_lib.channel_weights(means)
  # Variances 2, 8 and 200: weights 1 : 1/4 : 1/100, averaging 1.
  np.testing.assert_allclose(weights, np.array([1, 0.25, 0.01]) * 3 / 1.26,
                             rtol=1e-5)
  np.testing.assert_array_equal(
      ensemble_lib.channel_weights(means, "uniform"), [1, 1, 1])
  flat = means.copy()
  flat[..., 1] = 0.5
  with pytest.raises(ValueError, match=r"do not differ in channel\(s\) \[1\]"):
    ensemble_lib.channel_weights(flat)
  with pytest.raises(ValueError, match="unknown channel weighting 'materal'"):
    ensemble_lib.channel_weights(means, "materal")
  with pytest.raises(ValueError, match=">= 2 known materials"):
    ensemble_lib.channel_weights(means[:1])


def test_members_weigh_channels_by_their_own_known_materials(config_96,
                                                             data_96):
  data = data_96
  members, _, records = train.make_members(data, 2, 0, 16, "material",
                                           "envelope")
  assert members.channel_weights.shape == (4, 6)
  for i, record in enumerate(records):
    split = data.splits[i // 2]
    means = train.material_mean_targets(data, split, "envelope")[split.known]
    expected = ensemble_lib.channel_weights(means.reshape(len(means), -1, 6))
    np.testing.assert_allclose(members.channel_weights[i], expected, rtol=1e-6)
    np.testing.assert_allclose(record.channel_weights, expected, rtol=1e-6)
    # members.json keeps them.
    again = rundir.MemberRecord.from_json(record.to_json())
    assert again.channel_weights == record.channel_weights
  # The held-out materials' recordings change nothing.
  unknown = data.splits[0].unknown[data.material]
  changed = dataclasses.replace(
      data, tactile=np.where(unknown[:, None, None, None], data.tactile * 3.0,
                             data.tactile))
  again, _, _ = train.make_members(changed, 2, 0, 16, "material", "envelope")
  np.testing.assert_allclose(again.channel_weights[:2],
                             members.channel_weights[:2], rtol=1e-6)
  uniform, _, records = train.make_members(data, 2, 0, 16)
  assert uniform.channel_weights is None and records[0].channel_weights is None
  assert "channel_weights" not in records[0].to_json()


def test_two_edge_operators_train_on_two_channel_crops(small_data_dir,
                                                       smoke_data):
  config = smoke.get_config()
  config.data.data_dir = str(small_data_dir)
  config.data.edges.operator = "sobel+grey"
  config.model.image_channels = 2
  data = train.load_data(config)
  assert data.edges.shape == (*smoke_data.edges.shape[:-1], 2)
  # The first channel is the Sobel edges of a run on them alone.
  np.testing.assert_array_equal(data.edges[..., :1], smoke_data.edges)
  assert not np.array_equal(data.edges[..., 1], data.edges[..., 0])
  ensemble, members, _, records = train.build_ensemble(config, data)
  state = ensemble.init(members)
  # (members, kh, kw, input channels, output channels)
  assert state.params["encoder"]["conv1"]["kernel"].shape[-2] == 2
  state, loss = ensemble.epoch(state, train.device_dataset(data), members)
  assert loss.shape == (len(records),) and np.all(np.isfinite(loss))
  # The texture floor describes each channel; the energy averages them.
  features = baselines.texture_latents(data)
  assert features.shape == (*data.edges.shape[:2],
                            2 * len(preprocess.TEXTURE_FEATURES))
  np.testing.assert_allclose(features[..., :len(preprocess.TEXTURE_FEATURES)],
                             baselines.texture_latents(smoke_data))
  energy = evaluate.material_edge_energy(data, "sobel+grey")
  assert energy.shape == (len(data.material_ids),) and np.all(energy > 0)
  # A config whose model does not take both channels is refused first.
  config.model.image_channels = 1
  with pytest.raises(errors.ConfigError, match="model.image_channels=1: must "
                     "be 2"):
    configuration.validate(config)


def test_material_trials_lists_each_materials_training_trials():
  material = np.array([0, 0, 1, 1, 1, 0, 2])
  train_role = np.array([1, 0, 1, 1, 0, 1, 0], bool)
  np.testing.assert_array_equal(
      ensemble_lib.material_trials(material, train_role),
      [[0, 5], [2, 3], [-1, -1]])


def test_material_averaged_targets_train_on_the_materials_mean(
    ensemble_parts):
  ensemble, members, _, _, dataset, data = ensemble_parts
  member = _member(members, 0)
  ids = ensemble_lib.epoch_batches(member, 0, 15)[0]
  trials = np.asarray(ids) // data.edges.shape[1]
  for target in ("sequence", "envelope"):
    task = ensemble_lib.Reconstruction(target=target, average="material")
    (_, ), averaged = task.batch(dataset, member, ids, train=True)
    (_, ), own = task.batch(dataset, member, ids)
    every = np.asarray(preprocess.tactile_target(data.tactile, member.scale,
                                                 target))
    for row, trial in enumerate(trials):
      same = np.flatnonzero((data.material == data.material[trial])
                            & (data.role == splits.TRAIN))
      assert len(same) > 1
      np.testing.assert_allclose(averaged[row], every[same].mean(axis=0),
                                 rtol=1e-4, atol=1e-5)
      # Evaluation scores each trial's own recording.
      np.testing.assert_allclose(own[row], every[trial], rtol=1e-5, atol=1e-6)
  with pytest.raises(ValueError, match="unknown target average 'trials'"):
    ensemble_lib.task_for(ensemble.model, average="trials")


def test_members_differ_in_weights_and_data_order(ensemble_parts):
  ensemble, members, _, records, _, _ = ensemble_parts
  assert [(i.seed, i.split) for i in records] == [
      (0, "random-0"), (1, "random-0"), (0, "random-1"), (1, "random-1")]
  state = ensemble.init(members)
  kernel = state.params["encoder"]["conv1"]["kernel"]
  for i in range(1, len(records)):
    assert not np.allclose(kernel[0], kernel[i])
  # Same split, other seed: the same training samples in another order.
  a = ensemble_lib.epoch_batches(_member(members, 0), 0, 8)
  b = ensemble_lib.epoch_batches(_member(members, 1), 0, 8)
  assert sorted(np.ravel(a)) == sorted(np.ravel(b))
  assert not np.array_equal(a, b)
  # The order changes from epoch to epoch.
  assert not np.array_equal(a, ensemble_lib.epoch_batches(_member(members, 0), 1, 8))


def test_members_never_see_their_unknown_materials(ensemble_parts):
  ensemble, members, evalsets, records, dataset, smoke_data = ensemble_parts
  for i, info in enumerate(records):
    seen = set()
    for epoch in range(3):
      ids = np.ravel(ensemble_lib.epoch_batches(_member(members, i), epoch, 8))
      trials = ids // dataset.crops
      seen |= set(smoke_data.material_ids[smoke_data.material[trials]].tolist())
    assert seen == set(info.known)  # all known materials, nothing else
    unknown = evalsets["unknown"].ids[i][evalsets["unknown"].mask[i]]
    unknown_ids = set(smoke_data.material_ids[
        smoke_data.material[unknown // dataset.crops]].tolist())
    assert unknown_ids and not unknown_ids & set(info.known)


def _metrics(workdir):
  return [json.loads(line) for line in
          (workdir / "metrics.jsonl").read_text().splitlines()]


def test_the_main_job_writes_its_files_and_learns(main_job):
  workdir, _, result = main_job
  records = _metrics(workdir)
  assert len(records) == 2 * 2  # epochs x members
  first = [r for r in records if r["epoch"] == 1]
  last = [r for r in records if r["epoch"] == 2]
  for a, b in zip(first, last):
    assert b["train_loss"] < a["train_loss"]
    assert set(b) >= {"seed", "split", "test_loss", "unknown_loss",
                      "validation_mse_z", "best_epoch"}
  assert json.loads((workdir / "config.json").read_text())["seeds"] == 1
  assert sorted(p.name for p in (workdir / "checkpoints").iterdir()
                if p.name.isdigit()) == ["1", "2"]
  assert list((workdir / "tensorboard").glob("events.out.tfevents.*"))
  members = json.loads((workdir / "members.json").read_text())
  assert [m["split"] for m in members] == ["random-0", "random-1"]
  assert np.all(np.asarray(result.run.state.best_epoch) >= 1)


def test_best_losses_kept_from_training_equal_evaluating_the_best_parameters(
    main_job):
  result = main_job[2]
  assert result.best_metrics is not None
  run = result.run
  again = run.ensemble.evaluate(run.state.best_params,
                                run.state.best_batch_stats, run.dataset,
                                run.members, run.evalsets)
  assert (result.best_metrics.keys() == again.keys()
          == set(ensemble_lib.EVALUATED_PARTS))
  for part, values in again.items():
    assert result.best_metrics[part].keys() == values.keys()
    for name, value in values.items():
      np.testing.assert_array_equal(result.best_metrics[part][name], value,
                                    err_msg=f"{part} {name}")


def test_best_metrics_hold_each_members_best_evaluation_only():
  from types import SimpleNamespace as State
  best = train.BestMetrics(3)
  best.update({"validation": {"loss": np.array([3., 3., 3.], np.float32)}},
              State(epoch=np.array([1, 1, 1]), best_epoch=np.array([1, 1, 1])))
  # Epoch 2 improves members 0 and 2 only.
  best.update({"validation": {"loss": np.array([2., 9., 1.], np.float32)}},
              State(epoch=np.array([2, 2, 2]), best_epoch=np.array([2, 1, 2])))
  held = best.of(State(best_epoch=np.array([2, 1, 2])))
  np.testing.assert_array_equal(held["validation"]["loss"], [2., 3., 1.])
  # A best epoch this object never saw (before a resume): nothing to offer.
  assert best.of(State(best_epoch=np.array([2, 0, 2]))) is None
  assert train.BestMetrics(3).of(State(best_epoch=np.array([1, 1, 1]))) is None


def _state_differences(got, want) -> list[str]:
  """Paths of the `TrainState` leaves that are not bitwise equal."""
  paths = jax.tree_util.tree_leaves_with_path(want)
  leaves = jax.tree_util.tree_leaves(got)
  assert len(leaves) == len(paths) > 10
  return [jax.tree_util.keystr(path) for (path, b), a in zip(paths, leaves)
          if not np.array_equal(np.asarray(a), np.asarray(b))]


def _restore(workdir, run, step):
  abstract = run.ensemble.abstract_state(run.members)
  with ocp.CheckpointManager((workdir / "checkpoints").absolute()) as manager:
    return manager.restore(step, args=ocp.args.StandardRestore(abstract))


def test_a_main_job_killed_by_sigkill_resumes_to_the_uninterrupted_state(
    main_job, small_data_dir, tmp_path):
  """`python -m vtl.main` killed (SIGKILL: no `finally`, no flush) once its
  first checkpoint exists, rerun: the state (parameters, batch statistics,
  optimiser state, best tracking) and metrics.jsonl are the uninterrupted
  main job's, to the last bit. Both runs are of the same config in two
  processes: same config, same numbers."""
  ref_dir, _, uninterrupted = main_job
  workdir = tmp_path / "run"
  command = [sys.executable, "-m", "vtl.main", "--config",
             f"{CONFIGS / 'smoke.py'}:epochs=2,evaluate=False",
             "--workdir", str(workdir)]
  env = dict(os.environ, VTL_DATA_DIR=str(small_data_dir))
  with open(tmp_path / "killed.log", "w") as log:
    process = subprocess.Popen(command, env=env, stdout=log,
                               stderr=subprocess.STDOUT, cwd=tmp_path)
    try:
      deadline = time.monotonic() + 300
      while not (workdir / "checkpoints" / "1").exists():
        assert process.poll() is None, (tmp_path / "killed.log").read_text()
        assert time.monotonic() < deadline, "no checkpoint 1 in 300 s"
        time.sleep(0.01)
      process.send_signal(signal.SIGKILL)
    finally:
      process.kill()
      process.wait()
  assert process.returncode == -signal.SIGKILL
  # Killed inside epoch 2, before its checkpoint: epoch 2 is trained again.
  assert not (workdir / "checkpoints" / "2").exists()
  assert not rundir.RunDir(workdir).is_finished()
  killed_records = _metrics(workdir)
  assert {r["epoch"] for r in killed_records} <= {1, 2}
  resumed = subprocess.run(command, env=env, capture_output=True, text=True,
                           timeout=300, cwd=tmp_path)
  assert resumed.returncode == 0, resumed.stderr[-3000:]
  assert "resuming from the checkpoint of epoch 1" in resumed.stderr
  assert _metrics(workdir) == _metrics(ref_dir)
  assert (json.loads((workdir / "best_losses.json").read_text())
          == json.loads((ref_dir / "best_losses.json").read_text()))
  want = uninterrupted.run.state
  assert _state_differences(_restore(workdir, uninterrupted.run, 2), want) == []
  # Negative control: the state one epoch short fails the same comparison,
  # in every part (best tracking too: a member's best epoch is 2).
  assert 2 in np.asarray(want.best_epoch).tolist()
  short = _state_differences(_restore(workdir, uninterrupted.run, 1), want)
  for part in ("params", "batch_stats", "opt_state", "epoch", "best_params",
               "best_batch_stats", "best_loss", "best_epoch"):
    assert any(p.startswith(f".{part}") for p in short), part
  assert killed_records[:2] == _metrics(ref_dir)[:2]  # epoch 1's, kept


def test_resume_with_a_changed_config_is_refused(main_job, smoke_data):
  workdir, config, _ = main_job
  changed = config.copy_and_resolve_references()
  changed.train.learning_rate = 0.01
  with pytest.raises(rundir.ConfigMismatchError,
                     match=r"train.learning_rate: 0.001 -> 0.01"):
    train.train(changed, workdir, smoke_data, progress=False)


def test_fields_added_since_a_run_was_written_count_at_their_default(
    smoke_config, tmp_path):
  run_dir = rundir.RunDir(tmp_path)
  run_dir.start(smoke_config)
  # The run as an older vtl wrote it, before these two fields existed.
  written = json.loads((tmp_path / "config.json").read_text())
  del written["model"]["tactile_target"], written["train"]["target_average"]
  (tmp_path / "config.json").write_text(json.dumps(written))
  run_dir.check_config(smoke_config)  # the same run: goes on
  changed = smoke_config.copy_and_resolve_references()
  changed.model.tactile_target = "envelope"
  with pytest.raises(rundir.ConfigMismatchError,
                     match=r"model.tactile_target: '<absent>' -> 'envelope'"):
    run_dir.check_config(changed)
  assert configuration.added_at_default(written, smoke_config) == [
      "model.tactile_target", "train.target_average"]


def test_nan_stops_the_run_naming_the_member_and_epoch(smoke_config, smoke_data,
                                                       tmp_path):
  import dataclasses
  split = smoke_data.splits[0]
  bad = smoke_data.indices(split, "train")[0]
  tactile = smoke_data.tactile.copy()
  tactile[bad, 5] = np.nan
  poisoned = dataclasses.replace(smoke_data, tactile=tactile)
  # Only split 0's members train on the poisoned trial (its material may also
  # be known in split 1).
  in_split_1 = bad in smoke_data.indices(1, "train")
  with pytest.raises(train.NonFiniteLossError) as error:
    train.train(smoke_config, tmp_path, poisoned, progress=False)
  message = str(error.value)
  assert "epoch 1 for member 0 (seed 0, split random-0)" in message
  assert ("split random-1" in message) == in_split_1


def test_nan_keeps_the_last_good_checkpoint(smoke_config, smoke_data, tmp_path,
                                            monkeypatch):
  original = ensemble_lib.Ensemble.__init__

  def nan_at_third(self, *args, **kwargs):
    original(self, *args, **kwargs)
    epoch = self.epoch

    def poisoned(state, *a):
      state, loss = epoch(state, *a)
      if int(np.asarray(state.epoch)[0]) == 3:
        loss = loss.at[1].set(jnp.nan)
      return state, loss

    self.epoch = poisoned

  monkeypatch.setattr(ensemble_lib.Ensemble, "__init__", nan_at_third)
  with pytest.raises(train.NonFiniteLossError,
                     match=r"epoch 3 for member 1 \(seed 0, split random-1\)"):
    train.train(smoke_config, tmp_path, smoke_data, progress=False)
  steps = sorted(int(p.name) for p in (tmp_path / "checkpoints").iterdir()
                 if p.name.isdigit())
  assert steps == [1, 2]


def test_classifier_trains_through_the_same_machinery(main_job, tmp_path):
  # The main job's classification baseline: a run of its own, 2 epochs.
  shutil.copytree(main_job[0] / "baselines" / "classification", tmp_path,
                  dirs_exist_ok=True)
  records = _metrics(tmp_path)
  assert {"validation_accuracy", "test_accuracy"} <= set(records[0])
  assert "unknown_loss" not in records[0]
  first, last = records[:2], records[-2:]
  assert [r["epoch"] for r in first + last] == [1, 1, 2, 2]
  assert all(b["train_loss"] < a["train_loss"] for a, b in zip(first, last))
  config = rundir.RunDir(tmp_path).read_config()
  data = train.load_data(config)
  run = train.load_run(tmp_path, data)
  assert isinstance(run.ensemble.model, models.ClassificationNet)
  # Its evaluation scores its own latents, without baselines or reconstruction.
  summary = evaluate.evaluate_run(tmp_path, data, run)
  assert list(summary["models"]) == ["classification"]
  assert summary["reconstruction"] == {} and summary["comparisons"] == []
  assert not (tmp_path / "plots" / "tactile_reconstruction.png").exists()
  assert (tmp_path / "plots" / "fig7_hardness.png").stat().st_size > 10_000
  assert not (tmp_path / "predictor.json").exists()


def test_config_arguments_and_unknown_overrides():
  config = configuration.load_config(f"{CONFIGS / 'paper.py'}:dataset=pfn_vt,"
                                     "seeds=8")
  assert config.data.name == "pfn_vt" and config.seeds == 8
  assert config.model.image_size == 200 and config.train.batch_size == 15
  assert default.get_config("splits=3").data.split.count == 3
  with pytest.raises(ValueError, match="unknown config argument 'seed'"):
    paper.get_config("seed=3")
  with pytest.raises(ValueError, match="seeds=.*must be a int"):
    paper.get_config("seeds=many")
  assert configuration.differences({"a": {"b": 1}}, {"a": {"b": 2}}) == [
      "a.b: 1 -> 2"]


def test_the_default_run_holds_out_both_deceptive_materials_in_every_member():
  config = default.get_config()
  split = config.data.split
  assert config.data.name == "synthetic_vt/world100_t10"
  assert config.seeds * split.count == 8
  members = splits.material_splits(range(1, 101), split.kind, split.count,
                                   split.num_known, split.seed,
                                   split.num_unknown, split.unknown_ids)
  held_out = {m.unknown for m in members}
  assert len(held_out) == 1 and len(members[0].unknown) == 50
  # Bubble wrap (5) and the paper's unknown 16-25, the printed tatami (16)
  # among them.
  assert {5} | set(range(16, 26)) <= set(members[0].unknown)
  assert all(len(m.known) == 35 and not set(m.known) & set(m.unknown)
             for m in members)
  # About 768 steps a member: 35 materials x 8 training trials x 8 crops
  # in batches of 15 make 149 steps an epoch.
  per_epoch = split.num_known * 8 * config.data.crops.num_crops // 15
  assert per_epoch == 149
  assert 768 <= config.train.epochs * per_epoch < 768 + per_epoch
  assert "supervised" in config.evaluation.baselines


def test_a_run_directory_of_another_format_is_refused(smoke_config, smoke_data,
                                                      tmp_path):
  # A vtl 0.1.0 run: config.json without run.json.
  (tmp_path / "config.json").write_text(configuration.to_json(smoke_config))
  message = r"format 1 \(written by vtl 0.1.0\); this vtl .* reads format 2"
  with pytest.raises(rundir.RunFormatError, match=message):
    rundir.RunDir(tmp_path).read_config()
  with pytest.raises(rundir.RunFormatError, match=message):
    train.train(smoke_config, tmp_path, smoke_data, progress=False)
  (tmp_path / "run.json").write_text('{"format_version": 3, '
                                     '"vtl_version": "9.0"}')
  with pytest.raises(rundir.RunFormatError,
                     match=r"format 3 \(written by vtl 9.0\).*Retrain"):
    rundir.RunDir(tmp_path).read_config()


def test_a_new_run_directory_records_its_format_and_version(main_job):
  workdir = main_job[0]
  assert json.loads((workdir / "run.json").read_text()) == {
      "format_version": rundir.FORMAT_VERSION, "vtl_version": vtl.__version__,
      "code": [provenance.run_state()]}
  assert rundir.RunDir(workdir).read_config().seeds == 1
  assert rundir.RunDir(workdir).is_finished()  # the main job marks it


def test_run_json_keeps_the_commit_and_machine_of_each_code_that_ran_it(
    smoke_config, tmp_path):
  run_dir = rundir.RunDir(tmp_path)
  run_dir.start(smoke_config)
  run_dir.start(smoke_config)  # resumed by the same code: listed once
  path = tmp_path / "run.json"
  here = provenance.run_state()
  assert json.loads(path.read_text())["code"] == [here]
  assert here["commit"] == provenance.git_state()["commit"]
  assert here["machine"]["versions"]["jaxlib"] == jax.lib.__version__
  other = {"commit": "0" * 40, "uncommitted_changes": True}
  elsewhere = {**here, "machine": {**here["machine"], "cpu": "another CPU"}}
  for earlier in (other, elsewhere):  # another code, the same on another CPU
    path.write_text(json.dumps(dict(json.loads(path.read_text()),
                                    code=[earlier])))
    run_dir.start(smoke_config)  # resumed here
    assert json.loads(path.read_text())["code"] == [earlier, here]


def test_a_run_being_written_again_is_not_finished(smoke_config, smoke_data,
                                                  tmp_path):
  run_dir = rundir.RunDir(tmp_path)
  run_dir.start(smoke_config)
  run_dir.mark_finished(3)
  assert run_dir.is_finished()
  # Resumed (say with more epochs): unfinished until the main job ends again.
  run_dir.start(smoke_config)
  assert not run_dir.is_finished()


@pytest.mark.parametrize("field, value, message", [
    ("model.image_size", 17, r"model.image_size=17 but the data.s edge crops"),
    ("train.batch_size", 10**6, r"train.batch_size=1000000 exceeds the"),
    ("train.spectral_loss", -0.3, r"train.spectral_loss=-0.3: .* >= 0"),
    ("model.tactile_target", "envelop",
     r"model.tactile_target='envelop': must be one of 'sequence', 'envelope'"),
    ("train.channel_weighting", "materials",
     r"train.channel_weighting='materials': must be one of 'uniform', "
     r"'material'"),
    ("train.target_average", "materials",
     r"train.target_average='materials': must be one of 'trial', 'material'"),
    ("train.latent_decorrelation", float("nan"),
     r"train.latent_decorrelation=nan: .*finite"),
    ("train.augment", "flips",
     r"train.augment='flips': must be one of 'none', 'dihedral'"),
    ("evaluation.supervised_augment", "rot90",
     r"evaluation.supervised_augment='rot90': must be one of 'none', "
     r"'dihedral'"),
])
def test_check_config_says_which_field_is_wrong(smoke_config, smoke_data,
                                                 field, value, message):
  train.check_config(smoke_config, smoke_data)  # the config as it is: fine
  config = smoke_config.copy_and_resolve_references()
  section, name = field.split(".")
  config[section][name] = value
  with pytest.raises(ValueError, match=message):
    train.check_config(config, smoke_data)


def test_main_rejects_an_unknown_override(tmp_path):
  result = subprocess.run(
      [sys.executable, "-m", "vtl.main", "--config", str(CONFIGS / "smoke.py"),
       "--workdir", str(tmp_path), "--config.train.epocs=3"],
      capture_output=True, text=True, timeout=120, cwd=tmp_path)
  assert result.returncode != 0
  assert "epocs" in result.stderr
  assert not (tmp_path / "config.json").exists()


@pytest.mark.parametrize("group", [0, 1, 2, 4, 6, 8])
def test_member_groups_give_the_same_result_as_one_vmap(group):
  def fn(state, shared, member):
    return {"w": state["w"] * shared + member}, jnp.sum(state["w"])

  state = {"w": jnp.arange(24.0).reshape(6, 4)}
  member = jnp.arange(6.0)[:, None] * jnp.ones((6, 4))
  want = jax.vmap(fn, in_axes=(0, None, 0))(state, 2.0, member)
  got = jax.jit(ensemble_lib.member_vmap(fn, (0, None, 0), group))(state, 2.0, member)
  for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
    np.testing.assert_array_equal(a, b)


def test_an_ensemble_initialised_in_member_groups_equals_one_vmap(
    smoke_config, smoke_data):
  config = smoke_config.copy_and_resolve_references()
  config.train.member_group = 1
  runner, members, _, records = train.build_ensemble(config, smoke_data)
  # The oracle: one vmap, compiled at XLA's default optimisation level (the
  # ensemble's init is compiled at a lower one, `INIT_COMPILER_OPTIONS`).
  oracle = jax.jit(jax.vmap(functools.partial(
      ensemble_lib.init_state, model=runner.model, tx=runner.tx)))(members)
  assert len(records) > 1
  leaves = [jax.tree_util.tree_leaves(s) for s in (runner.init(members),
                                                   oracle)]
  assert len(leaves[0]) == len(leaves[1])
  for a, b in zip(*leaves):
    np.testing.assert_array_equal(a, b)
  # Members do differ: the comparison is not of identical copies.
  kernel = next(x for x in leaves[0] if x.ndim > 2)
  assert not np.array_equal(kernel[0], kernel[1])


@pytest.fixture(scope="module")
def loss_curves(config_96, data_96, tmp_path_factory):
  """(train, validation, unknown) loss per record of the same run (2 epochs
  x 2 members): with vtl's layers in float32, with their definition (the
  tests' oracle) and with vtl's layers on bfloat16 operands."""
  config, data = config_96.copy_and_resolve_references(), data_96
  config.train.epochs = 2  # a second epoch shows the curves stay together
  # Each run traces its own functions (a new ensemble), so the oracle's run
  # does not reuse the others' traces or they its.
  variants = {"oracle": (oracle_layers.definition_layers, "float32"),
              "fast": (contextlib.nullcontext, "float32"),
              "fast_bfloat16": (contextlib.nullcontext, "bfloat16")}
  curves = {}
  for name, (layers_context, dtype) in variants.items():
    config.model.compute_dtype = dtype
    workdir = tmp_path_factory.mktemp(name)
    with layers_context():
      train.train(config, workdir, data, progress=False)
    curves[name] = np.array([[r["train_loss"], r["validation_loss"],
                              r["unknown_loss"]] for r in _metrics(workdir)])
  return curves


def test_fast_layers_and_their_definition_give_the_same_loss_curves(
    loss_curves):
  fast, oracle = loss_curves["fast"], loss_curves["oracle"]
  assert fast.shape == oracle.shape == (4, 3)
  # Adam amplifies float32 rounding differences between them (measured:
  # 5e-6 relative in the first epoch's training loss, 0.36% anywhere in
  # the 2 epochs).
  np.testing.assert_allclose(fast[:2, 0], oracle[:2, 0], rtol=1e-3)
  np.testing.assert_allclose(fast, oracle, rtol=1e-2)
  assert not np.array_equal(fast, oracle)  # two computations, not one twice
  assert not np.array_equal(fast[:2], fast[-2:])


def test_bfloat16_operands_follow_the_float32_loss_curves(loss_curves):
  """float32 parameters, accumulation and batch norm; only the matmul
  operands are rounded to bfloat16 (8 bits of mantissa)."""
  bf16, f32 = loss_curves["fast_bfloat16"], loss_curves["fast"]
  assert bf16.shape == f32.shape == (4, 3)
  assert not np.array_equal(bf16, f32)  # the operands were rounded
  # Measured: 0.27% relative in the first epoch's training loss, at most
  # 0.38% anywhere in the 2 epochs (0.66% in 3).
  np.testing.assert_allclose(bf16[:2, 0], f32[:2, 0], rtol=1e-2)
  np.testing.assert_allclose(bf16, f32, rtol=3e-2)


def _member_from_first_principles(data, config, s, k) -> ensemble_lib.Member:
  """Member (seed s, split k) as the docs define it, an ensemble of one:
  the run's seed folded with s then k, split into init and data keys; every
  crop of split k's training trials; split k's tactile scale."""
  split = data.splits[k]
  key = jax.random.fold_in(jax.random.fold_in(jax.random.key(config.seed), s),
                           k)
  init_key, data_key = jax.random.split(key)
  crops = data.edges.shape[1]
  trials = np.flatnonzero(split.known[data.material] & (data.role == 0))
  classes = np.full(len(data.material_ids), -1, np.int32)
  classes[split.known] = np.arange(split.known.sum())
  one = lambda x: jnp.asarray(np.asarray(x))[None]  # noqa: E731
  return ensemble_lib.Member(
      init_key=init_key[None], data_key=data_key[None],
      train=one((trials[:, None] * crops + np.arange(crops)).ravel()
                .astype(np.int32)),
      scale=jax.tree_util.tree_map(one, split.scale), classes=one(classes),
      # Regression targets: read by the supervised ceiling's task only.
      targets=one(np.zeros((len(data.material_ids), 3), np.float32)))


def test_a_member_of_four_trains_bitwise_as_an_ensemble_of_one(smoke_config,
                                                              smoke_data):
  config = smoke_config.copy_and_resolve_references()
  config.seeds, config.train.member_group = 2, 1  # E = 2 seeds x 2 splits
  runner, members, _, records = train.build_ensemble(config, smoke_data)
  assert [(r.seed, r.split) for r in records] == [
      (0, "random-0"), (1, "random-0"), (0, "random-1"), (1, "random-1")]
  dataset = distributed.put_replicated(train.device_dataset(smoke_data),
                                       runner.mesh)
  state, loss = runner.epoch(runner.init(members), dataset, members)
  # Member 3 (seed 1, split random-1): one a seeds=1 run does not have.
  alone_member = distributed.put_members(
      _member_from_first_principles(smoke_data, config, 1, 1), runner.mesh)
  alone, alone_loss = runner.epoch(runner.init(alone_member), dataset,
                                   alone_member)
  np.testing.assert_array_equal(np.asarray(loss)[3], np.asarray(alone_loss)[0])
  leaves = jax.tree_util.tree_leaves_with_path(alone)
  assert len(leaves) == len(jax.tree_util.tree_leaves(state)) > 10
  for (path, a), b in zip(leaves, jax.tree_util.tree_leaves(state)):
    np.testing.assert_array_equal(np.asarray(b)[3], np.asarray(a)[0],
                                  err_msg=jax.tree_util.keystr(path))
  # Negative control: the same split under the other seed is another member.
  kernel = lambda s: np.asarray(  # noqa: E731
      s.params["encoder"]["conv1"]["kernel"])
  assert not np.array_equal(kernel(state)[2], kernel(alone)[0])
  assert np.asarray(loss)[2] != np.asarray(alone_loss)[0]


def test_splits_of_different_sizes_are_refused_before_anything_is_written(
    smoke_config, smoke_data, tmp_path):
  import dataclasses  # noqa: PLC0415
  train.check_equal_training_sets(smoke_data)  # the smoke splits: equal
  first, second = smoke_data.splits
  # A training trial of a material only the first split knows, made a
  # validation trial: the first split trains on one trial fewer.
  only_first = first.known & ~second.known
  trial = np.flatnonzero(only_first[smoke_data.material]
                         & (smoke_data.role == 0))[0]
  role = smoke_data.role.copy()
  role[trial] = 1
  uneven = dataclasses.replace(smoke_data, role=role)
  counts = [len(uneven.indices(s, "train")) for s in uneven.splits]
  assert counts[0] == counts[1] - 1
  message = (rf"different numbers of training trials \(random-0: {counts[0]}, "
             rf"random-1: {counts[1]}\).*same number of training trials")
  with pytest.raises(train.UnevenSplitsError, match=message):
    train.train(smoke_config, tmp_path, uneven, progress=False)
  assert list(tmp_path.iterdir()) == []
  with pytest.raises(train.UnevenSplitsError, match=message):
    train.make_members(uneven, 1, 0, 16)

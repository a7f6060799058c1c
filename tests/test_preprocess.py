"""Preprocessing of tactile recordings and images."""

import copy
import inspect

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vtl import preprocess as P
from fakes import raw_recording, rotate_hue, stripes, texture


# --- tactile -----------------------------------------------------------------


def test_calibration_makes_the_first_50_steps_mean_zero():
  raw = raw_recording()
  calibrated = P.calibrate_tactile(raw)
  assert calibrated.shape == raw.shape and calibrated.dtype == np.float32
  np.testing.assert_allclose(calibrated[:50].mean(axis=0), 0, atol=1e-3)
  # The stroke itself keeps its shape: calibration only shifts each channel.
  shift = raw.astype(np.float64) - calibrated
  np.testing.assert_allclose(shift, np.broadcast_to(shift[:1], shift.shape),
                             atol=1e-2)


def test_resampling_900_steps_takes_window_means():
  sequence = np.random.default_rng(0).normal(size=(900, 16, 3)).astype(
      np.float32)
  resampled = P.resample_tactile(sequence)
  assert resampled.shape == (90, 16, 3)
  want = sequence.reshape(90, 10, 16, 3).mean(axis=1)
  np.testing.assert_allclose(resampled, want, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("steps", [900, 1000, 333, 90, 45])
def test_resampling_other_lengths(steps):
  t = np.arange(steps, dtype=np.float64)
  ramp = np.broadcast_to((t / steps)[:, None, None], (steps, 16, 3))
  resampled = P.resample_tactile(ramp)
  assert resampled.shape == (90, 16, 3)
  # A ramp resampled by window means (or interpolation) is the ramp sampled
  # at the window centres; windows with fractional edges weigh the samples
  # as steps, which is off by less than one sample's increment.
  centres = (np.arange(90) + 0.5) * steps / 90 - 0.5
  want = np.clip(centres, 0, steps - 1) / steps
  exact = steps % 90 == 0 or steps < 90
  np.testing.assert_allclose(resampled[:, 0, 0], want,
                             atol=1e-5 if exact else 1 / steps)
  constant = np.full((steps, 16, 3), 7.0)
  np.testing.assert_allclose(P.resample_tactile(constant), 7.0, rtol=1e-6)


def test_resampling_suppresses_aliasing():
  # An 11-step oscillation is far above what 90 of 900 steps can carry; plain
  # decimation (every 10th step) aliases it to a slow wave of full amplitude,
  # 10-step means leave |sum of 10 phases| / 10 = 0.1 of it.
  t = np.arange(900)
  fast = np.broadcast_to(np.sin(2 * np.pi * t / 11)[:, None, None],
                         (900, 16, 3))
  assert np.abs(fast[::10]).max() > 0.9
  assert np.abs(P.resample_tactile(fast)).max() < 0.11


def test_prepare_tactile_drops_calibration_and_resamples():
  prepared = P.prepare_tactile(raw_recording())
  assert prepared.shape == (90, 16, 3) and prepared.dtype == np.float32
  calibrated = P.calibrate_tactile(raw_recording())
  np.testing.assert_allclose(prepared[0], calibrated[50:60].mean(axis=0),
                             rtol=1e-4, atol=1e-3)


def test_normalised_training_data_lies_in_minus_one_to_one():
  training = np.stack([P.prepare_tactile(raw_recording(s)) for s in range(8)])
  scale = P.fit_tactile_scale(training)
  assert scale.center.shape == (3,) and scale.half_range.shape == (3,)
  normalized = P.normalize_tactile(training, scale)
  assert normalized.min() >= -1 - 1e-6 and normalized.max() <= 1 + 1e-6
  # Each axis spans the whole range.
  np.testing.assert_allclose(normalized.min(axis=(0, 1, 2)), -1, atol=1e-6)
  np.testing.assert_allclose(normalized.max(axis=(0, 1, 2)), 1, atol=1e-6)
  np.testing.assert_allclose(P.denormalize_tactile(normalized, scale),
                             training, rtol=1e-5, atol=1e-2)


def test_new_recordings_use_the_training_scale():
  training = np.stack([P.prepare_tactile(raw_recording(s)) for s in range(4)])
  scale = P.fit_tactile_scale(training)
  stronger = P.prepare_tactile(raw_recording(9)) * 3
  normalized = P.normalize_tactile(stronger, scale)
  # Not refitted: a recording stronger than any training one leaves [-1, 1].
  assert np.abs(normalized).max() > 1.5
  # The same arithmetic runs on jax arrays (inside a jitted step).
  on_jax = P.normalize_tactile(jnp.asarray(stronger), scale)
  np.testing.assert_allclose(np.asarray(on_jax), normalized, rtol=1e-6)


def _wave(phase=0.0, level=3.0, amplitude=1.0, steps=90, period=9):
  """(steps, 16, 3) counts: x flat 0, y a constant `level`, z `level` plus
  an oscillation of `amplitude` and `period` steps at `phase`."""
  t = np.arange(steps)
  out = np.zeros((steps, 16, 3), np.float32)
  out[..., 1] = level
  out[..., 2] = (level + amplitude * np.sin(2 * np.pi * t / period + phase)
                 )[:, None]
  return out


UNIT_SCALE = P.TactileScale(np.zeros(3, np.float32), np.ones(3, np.float32))


def test_the_envelope_keeps_level_and_spread_but_not_sign_or_phase():
  wave = _wave()
  envelope = P.tactile_envelope(wave, UNIT_SCALE)
  assert envelope.shape == (90, 16, 6)
  assert P.TARGET_CHANNELS["envelope"][2::3] == ("z level", "z spread")
  inner = slice(P.ENVELOPE_WINDOW, -P.ENVELOPE_WINDOW)
  # Over a window of whole periods: the level, and the sine's std a / sqrt 2.
  np.testing.assert_allclose(envelope[inner, :, 1], 3.0, atol=1e-5)
  np.testing.assert_allclose(envelope[inner, :, 2], 3.0, atol=1e-5)
  np.testing.assert_allclose(envelope[inner, :, 5], 1 / np.sqrt(2), atol=1e-4)
  np.testing.assert_allclose(envelope[..., [0, 3, 4]], 0.0, atol=1e-5)
  # A trial pressed the other way (the plate tilted the other way), or with
  # its relief at another phase, has the same envelope ...
  np.testing.assert_allclose(P.tactile_envelope(-wave, UNIT_SCALE), envelope,
                             atol=1e-5)
  np.testing.assert_allclose(P.tactile_envelope(_wave(phase=2.0),
                                                UNIT_SCALE)[inner],
                             envelope[inner], atol=1e-4)
  # ... while a stronger or rougher one does not, though its sequence's MSE
  # from the first could be smaller than that of a phase-shifted copy.
  harder = P.tactile_envelope(_wave(level=5.0), UNIT_SCALE)
  rougher = P.tactile_envelope(_wave(amplitude=2.0), UNIT_SCALE)
  np.testing.assert_allclose(harder[inner, :, 2], 5.0, atol=1e-5)
  np.testing.assert_allclose(rougher[inner, :, 5], 2 / np.sqrt(2), atol=1e-4)


def test_tactile_targets_scale_as_the_training_scale_says():
  wave = _wave()
  scale = P.TactileScale(np.full(3, 1.0, np.float32),
                         np.array([2.0, 4.0, 8.0], np.float32))
  np.testing.assert_array_equal(P.tactile_target(wave, scale),
                                P.normalize_tactile(wave, scale))
  envelope = P.tactile_target(wave, scale, "envelope")
  # Not centred: 0 stays the pressed-still baseline, in half ranges.
  np.testing.assert_allclose(envelope,
                             P.tactile_envelope(wave / scale.half_range,
                                                UNIT_SCALE), atol=1e-6)
  np.testing.assert_allclose(P.target_to_counts(envelope, scale, "envelope"),
                             P.tactile_envelope(wave, UNIT_SCALE), atol=1e-5)
  np.testing.assert_allclose(
      P.target_to_counts(P.tactile_target(wave, scale), scale), wave,
      atol=1e-5)
  # The same arithmetic under jit, as the training step computes it.
  jitted = jax.jit(lambda x: P.tactile_target(x, scale, "envelope"))
  batch = np.stack([wave, -2 * wave])
  np.testing.assert_allclose(np.asarray(jitted(jnp.asarray(batch)))[0],
                             envelope, atol=1e-5)


# --- images ------------------------------------------------------------------


def test_edges_ignore_hue():
  rgb = texture()
  edges = P.edge_image(rgb)
  for shift in (30, 60, 97):
    rotated = rotate_hue(rgb, shift)
    assert np.abs(rotated.astype(int) - rgb).mean() > 20  # colours changed
    np.testing.assert_allclose(P.edge_image(rotated), edges, atol=0.02)


def test_different_textures_give_different_edges():
  fine, coarse = P.edge_image(texture(1, blur=1.5)), P.edge_image(texture(2, blur=6))
  line = P.edge_image(stripes())
  assert np.abs(fine - coarse).mean() > 0.2
  assert np.abs(fine - line).mean() > 0.2
  # Finer relief has more edge energy.
  assert fine.mean() > coarse.mean() + 0.2


def test_edges_ignore_global_lighting_strength():
  rgb = texture(3)
  dimmer = np.round(rgb * 0.6).astype(np.uint8)
  np.testing.assert_allclose(P.edge_image(dimmer), P.edge_image(rgb),
                             atol=0.03)


@pytest.mark.parametrize("operator", [o for o in P.EDGE_OPERATORS
                                      if o not in P.BRIGHTNESS_OPERATORS])
def test_every_edge_operator_maps_to_minus_one_to_one(operator):
  edges = P.edge_image(texture(4, blur=1.5), operator=operator)
  assert edges.shape == (480, 640) and edges.dtype == np.float32
  assert edges.min() >= -1 and edges.max() <= 1
  assert edges.min() < -0.999 and edges.max() > 0  # flat regions, real edges
  flat = P.edge_image(np.full((50, 60, 3), 120, np.uint8), operator=operator)
  np.testing.assert_array_equal(flat, -1)


def test_the_grey_operator_keeps_relative_brightness_without_edges():
  rgb = texture(4, blur=1.5)
  grey = P.edge_image(rgb, operator="grey", blur_sigma=0.0)
  assert grey.shape == (480, 640) and grey.dtype == np.float32
  assert grey.min() >= -1 and grey.max() <= 1
  # The mean brightness maps to 0 (twice it to +1), so the map's mean is
  # near 0, and its order is the brightness's, not the edges'.
  value = P.brightness(rgb)
  assert abs(float(grey.mean())) < 0.05
  bright = value > np.quantile(value, 0.9)
  dark = value < np.quantile(value, 0.1)
  assert grey[bright].mean() > grey[dark].mean() + 0.2
  sobel = P.edge_image(rgb, blur_sigma=0.0)
  assert abs(np.corrcoef(grey.ravel(), sobel.ravel())[0, 1]) < 0.5
  # Lighting-normalised as the edges are; a flat image is 0, a black one -1.
  dimmer = np.round(rgb * 0.6).astype(np.uint8)
  np.testing.assert_allclose(P.edge_image(dimmer, operator="grey"),
                             P.edge_image(rgb, operator="grey"), atol=0.03)
  flat = P.edge_image(np.full((50, 60, 3), 120, np.uint8), operator="grey")
  np.testing.assert_allclose(flat, 0.0, atol=1e-6)
  black = P.edge_image(np.zeros((50, 60, 3), np.uint8), operator="grey")
  np.testing.assert_array_equal(black, -1)


def test_the_darkest_channel_tells_a_highlight_from_a_bright_pigment():
  # A red material with a white highlight and a patch of brighter red: the
  # same brightness (HSV value), so grey cannot tell them apart.
  rgb = np.zeros((60, 90, 3), np.uint8)
  rgb[...] = (200, 40, 40)
  rgb[20:40, 10:30] = (255, 255, 255)  # highlight: the light's colour
  rgb[20:40, 60:80] = (255, 50, 50)  # pigment
  grey = P.edge_image(rgb, operator="grey", blur_sigma=0.0)
  darkest = P.edge_image(rgb, operator="darkest", blur_sigma=0.0)
  assert grey[30, 20] == grey[30, 70]
  assert darkest[30, 20] > darkest[30, 70] + 0.8
  # Over the same mean brightness, so never above the grey, and a flat
  # white image is 0 in both, a black one -1.
  assert np.all(darkest <= grey + 1e-6)
  np.testing.assert_array_equal(P.darkest_channel(rgb)[30, 20], 1.0)
  np.testing.assert_allclose(P.darkest_channel(rgb)[0, 0], 40 / 255)
  for image, value in ((np.full((50, 60, 3), 255, np.uint8), 0.0),
                       (np.zeros((50, 60, 3), np.uint8), -1.0)):
    np.testing.assert_allclose(P.edge_image(image, operator="darkest"),
                               value, atol=1e-6)
  # Lighting-normalised as the grey is; on a grey image it is the grey.
  dimmer = np.round(rgb * 0.6).astype(np.uint8)
  np.testing.assert_allclose(
      P.edge_image(dimmer, operator="darkest", blur_sigma=0.0), darkest,
      atol=0.03)
  mono = texture(4, blur=1.5)[..., 0]
  np.testing.assert_array_equal(P.edge_image(mono, operator="darkest"),
                                P.edge_image(mono, operator="grey"))
  # A combination's channel is the operator's own map; its energy is the
  # grey's measure of texture, not the edges'.
  both = P.edge_maps(rgb, operator="sobel+darkest")
  np.testing.assert_array_equal(both[..., 1], P.edge_image(rgb, "darkest"))
  np.testing.assert_array_equal(both[..., 0], P.edge_image(rgb))
  flat = P.edge_image(np.full((50, 60, 3), 120, np.uint8), operator="darkest")
  np.testing.assert_allclose(P.edge_energy(flat[..., None], "darkest"), 0.0,
                             atol=1e-6)


def test_edge_energy_of_grey_maps_measures_their_texture_not_brightness():
  flat = P.edge_image(np.full((50, 60, 3), 120, np.uint8), operator="grey")
  black = P.edge_image(np.zeros((50, 60, 3), np.uint8), operator="grey")
  textured = P.edge_image(texture(4, blur=1.5), operator="grey")
  energy = P.edge_energy(np.stack([flat, black])[..., None], operator="grey")
  np.testing.assert_allclose(energy, 0.0, atol=1e-6)
  assert float(P.edge_energy(textured[..., None], operator="grey")) > 0.05
  # Read as edges, the flat grey map would count as texture.
  assert float(P.edge_energy(flat[..., None])) == pytest.approx(0.5, abs=1e-6)
  with pytest.raises(ValueError, match="unknown edge operator 'gray'"):
    P.edge_energy(flat[..., None], operator="gray")
  with pytest.raises(ValueError, match=r"must be \(\.\.\., H, W, 1\)"):
    P.edge_energy(flat, operator="grey")


def test_combined_operators_stack_each_operators_own_map():
  rgb = texture(4, blur=1.5)
  both = P.edge_maps(rgb, operator="sobel+grey")
  assert both.shape == (*rgb.shape[:2], 2) and both.dtype == np.float32
  np.testing.assert_array_equal(both[..., 0], P.edge_image(rgb))
  np.testing.assert_array_equal(both[..., 1], P.edge_image(rgb, "grey"))
  np.testing.assert_array_equal(P.edge_maps(rgb), P.edge_image(rgb)[..., None])
  # Crops cut every channel at the same place, as each operator's own crops.
  crops = P.edge_crops(rgb, seed=(0, 3, 1), num_crops=2, crop_size=100,
                       resize=50, operator="sobel+grey")
  assert crops.shape == (2, 50, 50, 2)
  for c, operator in enumerate(("sobel", "grey")):
    np.testing.assert_array_equal(
        crops[..., c], P.edge_crops(rgb, seed=(0, 3, 1), num_crops=2,
                                    crop_size=100, resize=50,
                                    operator=operator)[..., 0])
  # The energy averages each channel's own measure.
  np.testing.assert_allclose(
      P.edge_energy(crops, "sobel+grey"),
      (P.edge_energy(crops[..., :1], "sobel")
       + P.edge_energy(crops[..., 1:], "grey")) / 2)
  assert P.edge_operators("sobel+grey") == ("sobel", "grey")
  with pytest.raises(ValueError, match="names an operator twice"):
    P.edge_operators("grey+grey")
  with pytest.raises(ValueError, match="unknown edge operator 'gery' in "
                     "'sobel\\+gery'"):
    P.edge_maps(rgb, operator="sobel+gery")
  with pytest.raises(ValueError, match="takes each operator's default"):
    P.edge_maps(rgb, operator="sobel+grey", scale=0.5)
  with pytest.raises(ValueError, match="use edge_maps"):
    P.edge_image(rgb, operator="sobel+grey")


def test_grey_and_float_images_match_rgb():
  grey = texture(5)[..., 0]
  rgb = np.repeat(grey[..., None], 3, axis=-1)
  np.testing.assert_array_equal(P.edge_image(grey), P.edge_image(rgb))
  np.testing.assert_allclose(P.edge_image(grey / 255.0), P.edge_image(grey),
                             atol=1e-5)


def test_crops_are_deterministic_per_seed_and_differ_across_seeds():
  rgb = texture(6)
  a, b = P.edge_crops(rgb, seed=(0, 3, 1)), P.edge_crops(rgb, seed=(0, 3, 1))
  assert a.shape == (8, 200, 200, 1) and a.dtype == np.float32
  np.testing.assert_array_equal(a, b)
  c = P.edge_crops(rgb, seed=(0, 3, 2))
  assert np.abs(a - c).mean() > 0.05
  np.testing.assert_array_equal(P.crop_params((480, 640), 7),
                                P.crop_params((480, 640), 7))
  assert not np.allclose(P.crop_params((480, 640), 7),
                         P.crop_params((480, 640), 8))


def test_crops_are_spread_out_and_rotated():
  params = P.crop_params((480, 640), seed=11)
  rows, cols, angles = params.T
  reach = 199 / 2 * np.sqrt(2)  # a 200 crop at 45 degrees
  assert rows.min() >= reach and rows.max() <= 479 - reach
  assert cols.min() >= reach and cols.max() <= 639 - reach
  # Centres cover the valid region: both halves, left and right.
  assert (cols < 320).sum() >= 2 and (cols > 320).sum() >= 2
  distances = np.hypot(rows[:, None] - rows, cols[:, None] - cols)
  assert distances[np.triu_indices(8, 1)].min() > 10
  # Angles are stratified: one per 45-degree bin of [-180, 180].
  bins = np.floor((angles + 180) / 45)
  assert sorted(bins) == list(range(8))


def test_extract_crops_geometry():
  image = np.random.default_rng(0).normal(size=(300, 400)).astype(np.float32)
  params = np.array([[150.0, 200.0, 0.0], [150.0, 200.0, 90.0]])
  straight, quarter = P.extract_crops(image, params, crop_size=11)
  np.testing.assert_allclose(straight, image[145:156, 195:206], atol=1e-5)
  # A quarter turn is the same pixels rotated.
  assert any(np.allclose(quarter, np.rot90(straight, k), atol=1e-4)
             for k in (1, 3))


def test_unrotated_crops_need_less_room():
  params = P.crop_params((210, 210), seed=0, max_rotation=0)
  assert np.all(params[:, 2] == 0)
  with pytest.raises(ValueError, match="needs 283x283"):
    P.crop_params((210, 210), seed=0)


# --- bad input ----------------------------------------------------------------

GOOD_RAW = raw_recording()


@pytest.mark.parametrize("call, message", [
    (lambda: P.calibrate_tactile(GOOD_RAW[:, :15]),
     r"must have shape \(time, 16, 3\), got \(950, 15, 3\)"),
    (lambda: P.calibrate_tactile(GOOD_RAW[..., :2]), r"got \(950, 16, 2\)"),
    (lambda: P.calibrate_tactile(GOOD_RAW[0]), r"must have shape \(time, 16, 3\)"),
    (lambda: P.calibrate_tactile(GOOD_RAW[:40]),
     "40 time steps; need more than the 50 calibration steps"),
    (lambda: P.calibrate_tactile(GOOD_RAW.astype(np.float32) - 40000),
     r"counts in \[0, 65535\]"),
    (lambda: P.calibrate_tactile(np.where(np.arange(950)[:, None, None] == 7,
                                          np.nan, GOOD_RAW)),
     r"48 NaN or infinite value\(s\), the first at index \(7, 0, 0\)"),
    (lambda: P.calibrate_tactile(GOOD_RAW.astype(str)), "integers or floats"),
    (lambda: P.resample_tactile(np.full((100, 16, 3), np.inf)), "NaN or infinite"),
    (lambda: P.resample_tactile(np.zeros((100, 16))), r"\(time, taxels, 3\)"),
    (lambda: P.fit_tactile_scale(np.zeros((4, 90, 16, 3))),
     "axis x, y, z is constant over all training sequences"),
    (lambda: P.fit_tactile_scale(np.zeros((90, 16, 3))),
     r"\(sequences, time, taxels, 3\)"),
    (lambda: P.normalize_tactile(np.zeros((90, 16, 3)), (0, 1)),
     "must be a TactileScale"),
    (lambda: P.normalize_tactile(np.zeros((90, 16, 2)),
                                 P.TactileScale(np.zeros(3), np.ones(3))),
     "must end in the 3 axes"),
    (lambda: P.tactile_target(np.zeros((90, 16, 3)), UNIT_SCALE, "envelop"),
     r"unknown tactile target 'envelop'; choose one of \['sequence', "
     r"'envelope'\]"),
    (lambda: P.tactile_envelope(np.zeros((90, 16, 3)), UNIT_SCALE, window=91),
     r"envelope window must be in \[1, 90\] steps, got 91"),
    (lambda: P.tactile_envelope(np.zeros((16, 3)), UNIT_SCALE),
     r"must be \(..., time, taxels, 3\), got shape \(16, 3\)"),
    (lambda: P.tactile_envelope(np.full((90, 16, 3), np.nan), UNIT_SCALE),
     "NaN or infinite"),
    (lambda: P.target_to_counts(np.zeros((90, 16, 3)), UNIT_SCALE, "envelope"),
     "envelope values must end in its 6 channels"),
    (lambda: P.edge_image(np.zeros((480, 640, 4), np.uint8)), "drop the alpha"),
    (lambda: P.edge_image(np.zeros((480,), np.uint8)), r"\(H, W, 3\) RGB"),
    (lambda: P.edge_image(np.full((48, 64, 3), 2.0)), r"float image must lie in \[0, 1\]"),
    (lambda: P.edge_image(np.full((48, 64, 3), np.nan)), "NaN or infinite"),
    (lambda: P.edge_image(np.zeros((48, 64, 3), np.int32)), "uint8, uint16 or float"),
    (lambda: P.edge_image(np.zeros((48, 64), np.uint8), operator="sobol"),
     "unknown edge operator 'sobol'"),
    (lambda: P.edge_image(np.zeros((48, 64), np.uint8), operator="canny",
                          canny_thresholds=(100, 50)), "low <= high"),
    (lambda: P.edge_crops(np.zeros((150, 150, 3), np.uint8), seed=0),
     "image is 150x150 pixels, smaller than a 200x200 crop"),
    (lambda: P.crop_params((480, 640), seed=0, max_rotation=270),
     r"max_rotation must be in \[0, 180\]"),
    (lambda: P.extract_crops(np.zeros((100, 100)), [[50, 50, 0]], crop_size=200),
     "does not fit inside the 100x100 image"),
    (lambda: P.extract_crops(np.zeros((100, 100)), [[50, 50]]), r"must be \(n, 3\)"),
])
def test_bad_input_raises_a_useful_value_error(call, message):
  with pytest.raises(ValueError, match=message):
    call()


def test_resized_crops_keep_the_field_of_view():
  rgb = texture(8, blur=1.5)
  full = P.edge_crops(rgb, seed=3)
  small = P.edge_crops(rgb, seed=3, resize=50)
  assert small.shape == (8, 50, 50, 1) and small.dtype == np.float32
  # Each small crop is the block mean of the full one.
  np.testing.assert_allclose(small, full.reshape(8, 50, 4, 50, 4, 1).mean(
      axis=(2, 4)), atol=1e-5)
  with pytest.raises(ValueError, match=r"crops must be \(n, S, S\)"):
    P.resize_crops(np.zeros((8, 10, 12)), 5)


# --- purity ------------------------------------------------------------------


def _purity_cases():
  """Each public preprocessing function with inputs it must leave untouched."""
  raw = raw_recording()
  prepared = P.prepare_tactile(raw)
  scale = P.fit_tactile_scale(prepared[None])
  image = texture()
  edges = P.edge_image(image)
  params = P.crop_params(edges.shape, 3, num_crops=4, crop_size=64)
  crops = P.extract_crops(edges, params, 64)
  return {
      "calibrate_tactile": (P.calibrate_tactile, (raw,), {}),
      "resample_tactile": (P.resample_tactile, (prepared,), {}),
      "prepare_tactile": (P.prepare_tactile, (raw,), {}),
      "fit_tactile_scale": (P.fit_tactile_scale, (prepared[None],), {}),
      "normalize_tactile": (P.normalize_tactile, (prepared, scale), {}),
      "denormalize_tactile": (P.denormalize_tactile, (prepared, scale), {}),
      "tactile_envelope": (P.tactile_envelope, (prepared, scale), {}),
      "tactile_target": (P.tactile_target, (prepared, scale, "envelope"), {}),
      "target_to_counts": (P.target_to_counts,
                           (P.tactile_envelope(prepared, scale), scale,
                            "envelope"), {}),
      "brightness": (P.brightness, (image,), {}),
      "darkest_channel": (P.darkest_channel, (image,), {}),
      "edge_image": (P.edge_image, (image,), {}),
      "edge_maps": (P.edge_maps, (image,), {"operator": "sobel+grey"}),
      "centre_crop_params": (P.centre_crop_params, (edges.shape,), {}),
      "upscale": (P.upscale, (image[:40, :50], 300), {}),
      "crop_params": (P.crop_params, (edges.shape, [3, 4]), {"num_crops": 4,
                                                            "crop_size": 64}),
      "extract_crops": (P.extract_crops, (edges, params, 64), {}),
      "resize_crops": (P.resize_crops, (crops, 32), {}),
      "edge_crops": (P.edge_crops, (image, 5), {"num_crops": 4,
                                                "crop_size": 64,
                                                "resize": 32}),
      "encode_edges": (P.encode_edges, (crops,), {}),
      "decode_edges": (P.decode_edges, (P.encode_edges(crops),), {}),
      "min_image_side": (P.min_image_side, (64, 30.0), {}),
      "edge_energy": (P.edge_energy, (crops[..., None],), {}),
      "texture_features": (P.texture_features, (crops,), {}),
      "highlight_features": (P.highlight_features, (crops,), {}),
      "highlight_statistics": (P.highlight_statistics,
                               (crops.astype(np.float32),), {}),
  }


def _public_functions():
  return sorted(name for name, value in vars(P).items()
                if inspect.isfunction(value) and not name.startswith("_")
                and value.__module__ == P.__name__)


def test_every_public_function_has_a_purity_case():
  assert sorted(_purity_cases()) == _public_functions()


@pytest.mark.parametrize("name", sorted(_purity_cases()))
def test_preprocessing_leaves_its_inputs_unmodified(name):
  function, args, kwargs = _purity_cases()[name]
  before = copy.deepcopy((args, kwargs))
  out = function(*args, **kwargs)
  leaves, want_leaves = (jax.tree_util.tree_leaves(t)
                         for t in ((args, kwargs), before))
  assert len(leaves) == len(want_leaves) > 0
  for got, want in zip(leaves, want_leaves):
    assert type(got) is type(want), name
    np.testing.assert_array_equal(got, want, err_msg=name)
    if isinstance(got, np.ndarray):
      assert got.dtype == want.dtype, name
  # The output is new memory: writing to it cannot reach an input.
  for leaf in jax.tree_util.tree_leaves(out):
    for arg in leaves:
      if isinstance(leaf, np.ndarray) and isinstance(arg, np.ndarray):
        assert not np.shares_memory(leaf, arg), name

"""The paper's tactile proxies on inputs whose answers are known."""

import numpy as np
import pytest

from vtl import defaults
from vtl import properties
from vtl.data import simulation


def test_count_peaks_counts_cycles_and_ignores_noise_inside_the_band():
  t = np.linspace(0, 1, 900, endpoint=False)
  falling = -np.sin(2 * np.pi * 6 * t)  # each peak follows a trough
  assert properties.count_peaks(falling, 0.5) == 6
  # A peak counts once the signal was below -band: a rise from the start
  # does not.
  assert properties.count_peaks(-falling, 0.5) == 5
  noise = np.random.default_rng(0).normal(0, 0.1, 900)
  assert properties.count_peaks(noise, 0.5) == 0
  assert properties.count_peaks(falling + noise, 0.5) == 6


def test_paper_proxies_of_a_constructed_sequence():
  t = np.arange(90)
  sequence = np.zeros((90, 16, 3))
  sequence[..., 2] = (-40 * np.sin(2 * np.pi * 5 * t / 90)[:, None]
                      + 2.0 * t[:, None])  # 5 oscillations on a trend
  sequence[..., 1] = 300 * np.exp(-((t - 5) / 3.0)**2)[:, None] + 100
  noise = np.full((16, 3), 2.0)
  roughness, hardness, friction, product = properties.paper_proxies(sequence,
                                                                    noise)
  assert roughness == 5  # the trend is removed before counting
  assert hardness == pytest.approx(np.abs(sequence[..., 2]).max())
  assert friction == pytest.approx(400, rel=1e-3)
  assert product == pytest.approx(roughness * hardness)
  # Oscillations within the noise band do not count.
  assert properties.paper_proxies(sequence, np.full((16, 3), 30.0))[0] == 0


def test_the_pad_reading_takes_the_largest_z_of_the_taxels_mean():
  """Each taxel's largest |z| counts relief that passes under the taxels at
  different phases; the pad's mean force averages it out and keeps what
  all taxels share (a plate's tilt)."""
  t = np.arange(90)
  phases = np.linspace(0, 2 * np.pi, 16, endpoint=False)
  sequence = np.zeros((90, 16, 3))
  sequence[..., 2] = (100 * np.sin(2 * np.pi * 4 * t[:, None] / 90 + phases)
                      + 1.5 * t[:, None])  # relief out of phase, a ramp
  noise = np.full((16, 3), 2.0)
  taxels = properties.paper_proxies(sequence, noise)
  pad = properties.paper_proxies(sequence, noise, hardness="pad")
  assert pad[1] == pytest.approx(1.5 * 89, rel=1e-6)  # the ramp's end
  assert taxels[1] > 1.5 * 89 + 50  # each taxel's crest adds to it
  # Only the hardness proxy and its product change.
  np.testing.assert_array_equal(pad[[0, 2]], taxels[[0, 2]])
  assert pad[3] == pytest.approx(pad[0] * pad[1])
  with pytest.raises(ValueError, match=r"hardness='mean': choose from "
                     r"\('taxels', 'pad'\)"):
    properties.paper_proxies(sequence, noise, hardness="mean")


def test_the_range_reading_takes_the_reliefs_z_range_not_the_tilt():
  """The fourth proxy read as "range" is each taxel's z range about its own
  straight-line trend, averaged: the relief's whatever the plate's tilt;
  the other three stay as they were."""
  t = np.arange(90)
  # Even about the stroke's middle: no trend of its own to remove.
  relief = np.repeat(100 * np.cos(2 * np.pi * 4 * (t[:, None] - 44.5) / 90),
                     16, axis=1)

  def proxies(amplitude, slope, **kwargs):
    sequence = np.zeros((90, 16, 3))
    sequence[..., 2] = amplitude * relief + slope * t[:, None]
    return properties.paper_proxies(sequence, np.full((16, 3), 2.0), **kwargs)

  ranged = proxies(1.0, 1.5, relief="range")
  assert ranged[3] == pytest.approx(np.ptp(relief[:, 0]))
  assert proxies(1.0, 6.0, relief="range")[3] == pytest.approx(ranged[3])
  assert proxies(0.5, 1.5, relief="range")[3] == pytest.approx(ranged[3] / 2)
  np.testing.assert_array_equal(ranged[:3], proxies(1.0, 1.5)[:3])
  assert defaults.proxy_names("range")[3] == "relief_range"
  with pytest.raises(ValueError, match=r"relief='rms': choose from "
                     r"\('product', 'range'\)"):
    proxies(1.0, 1.5, relief="rms")


def test_recording_proxies_use_the_calibration_noise():
  rng = np.random.default_rng(1)
  raw = 30000 + rng.normal(0, 5, (950, 16, 3))
  t = np.arange(950)
  raw[50:, :, 2] -= 500 * np.sin(2 * np.pi * 7 * (t[50:] - 50) / 900)[:, None]
  values = properties.recording_proxies(raw.astype(np.uint16))
  assert values[0] == 7
  np.testing.assert_allclose(
      properties.sequence_noise(raw.astype(np.uint16)), 5 / np.sqrt(10),
      rtol=0.3)


def test_bad_shapes_raise():
  with pytest.raises(ValueError, match=r"sequence must be \(time, taxels, 3\)"):
    properties.paper_proxies(np.zeros((90, 16)), np.zeros((16, 3)))


def test_every_property_the_references_have_has_a_fit_space():
  assert set(properties.TRANSFORMS["ground_truth"]) == set(
      simulation.PROPERTY_NAMES)
  assert set(properties.TRANSFORMS["proxies"]) == {
      n for relief in properties.RELIEF_READINGS
      for n in defaults.proxy_names(relief)}
  assert properties.transform_for("ground_truth", "hardness").kind == "log"
  assert properties.transform_for("ground_truth", "friction").kind == "log"
  assert properties.transform_for("ground_truth", "roughness").kind == "log1p"
  # A dataset's own column is fitted as it is.
  assert properties.transform_for("ground_truth", "shore_a").kind == "identity"


def test_estimates_return_inside_each_propertys_domain():
  log = properties.Transform("log")
  log1p = properties.Transform("log1p", 0.1)
  values = np.array([0.0, 0.05, 2.0])
  np.testing.assert_allclose(log1p.inverse(log1p.forward(values)), values,
                             atol=1e-12)
  np.testing.assert_allclose(log.inverse(log.forward(values[1:])), values[1:])
  far = np.array([-50.0, -3.0, 0.0, 3.0])  # fitted values a probe may give
  assert np.all(log.inverse(far) > 0)
  assert np.all(log1p.inverse(far) >= 0) and log1p.inverse(far)[0] == 0
  identity = properties.IDENTITY
  assert identity.inverse(far)[0] == -50.0  # what log space avoids
  fitted = properties.to_fit_space((log, log1p), np.array([[2.0, 0.0]]))
  np.testing.assert_allclose(fitted, [[np.log(2.0), 0.0]])
  np.testing.assert_allclose(
      properties.from_fit_space((log, log1p), fitted), [[2.0, 0.0]])
  assert properties.Transform.from_json(log1p.to_json()) == log1p


def test_values_outside_a_fit_space_are_refused_with_the_property():
  with pytest.raises(ValueError, match=r"ground_truth hardness must be > 0 "
                     r"to be fitted in log space, got -55"):
    properties.to_fit_space((properties.Transform("log"),),
                            np.array([[-55.0]]), ["ground_truth hardness"])
  with pytest.raises(ValueError, match="roughness must be >= 0"):
    properties.Transform("log1p").forward([-0.1], "roughness")
  with pytest.raises(ValueError, match="unknown transform 'sqrt'"):
    properties.Transform("sqrt")

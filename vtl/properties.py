"""Tactile property references from recordings: the paper's proxies, defined precisely.

The paper coloured its latent plots by values computed from each material's
recordings (Sec. V-B): roughness as the number of oscillations of the z axis,
hardness as the absolute maximum/minimum of z, friction as the absolute
maximum/minimum of y, and roughness x hardness for its Fig. 7a. It does not
define them further; here they are, per recording:

- the recording is calibrated and resampled (`preprocess.prepare_tactile`):
  counts relative to each taxel's baseline, 90 steps of the stroke;
- ``noise`` is each taxel's and axis's standard deviation over the
  calibration steps, which see the sensor still, divided by the square root
  of the raw steps averaged into each resampled step (10 for 900 -> 90);
- **roughness**: per taxel, z minus its straight-line trend over the stroke,
  then the number of peaks: rises above ``+b`` after having been below ``-b``,
  with ``b = 3`` noise standard deviations (a hysteresis band, so noise
  alone counts almost none); the mean over taxels, in oscillations per stroke;
- **hardness**: per taxel, the largest ``|z|`` over the stroke (how far the
  pressing force strays from the calibrated press), the mean over taxels, in
  counts;
- **friction**: per taxel, the largest ``|y|`` over the stroke (the stick-slip
  peak of shear at the start), the mean over taxels, in counts;
- **roughness_x_hardness**: their product, as in the paper's Fig. 7a.

A material's value is the mean over its recordings. All pure numpy.
"""

from __future__ import annotations

import numpy as np

from vtl import preprocess

PROXY_NAMES = ("roughness", "hardness", "friction", "roughness_x_hardness")
PROXY_UNITS = {
    "roughness": "z oscillations per stroke",
    "hardness": "counts, largest |z| from the baseline",
    "friction": "counts, largest |y| from the baseline",
    "roughness_x_hardness": "oscillations x counts",
}
NOISE_BAND = 3.0  # peak-count hysteresis, in noise standard deviations


def count_peaks(signal: np.ndarray, band: float) -> int:
  """Peaks of `signal` that rise above +band after it was below -band."""
  count, armed = 0, False
  for value in np.asarray(signal):
    if value < -band:
      armed = True
    elif value > band and armed:
      count += 1
      armed = False
  return count


def sequence_noise(raw, calibration_steps: int = preprocess.CALIBRATION_STEPS,
                   length: int = preprocess.SEQUENCE_LENGTH,
                   num_taxels: int | None = preprocess.NUM_TAXELS) -> np.ndarray:
  """(taxels, 3) noise std of each step of `prepare_tactile(raw)`.

  The calibration steps see the sensor still, so their std is the raw noise;
  a resampled step averages (T - calibration_steps) / length raw steps.
  """
  calibrated = preprocess.calibrate_tactile(raw, calibration_steps, num_taxels)
  window = (calibrated.shape[0] - calibration_steps) / length
  return calibrated[:calibration_steps].std(axis=0) / np.sqrt(max(window, 1.0))


def paper_proxies(sequence, noise) -> np.ndarray:
  """The paper's proxies of one prepared recording, in `PROXY_NAMES` order.

  Args:
    sequence: (T, taxels, 3) calibrated, resampled counts (`prepare_tactile`).
    noise: (taxels, 3) noise std of each step of `sequence` (`sequence_noise`).

  Returns:
    (4,) float64: roughness, hardness, friction, roughness x hardness.
  """
  seq = np.asarray(sequence, np.float64)
  noise = np.asarray(noise, np.float64)
  if seq.ndim != 3 or seq.shape[-1] != 3 or noise.shape != seq.shape[1:]:
    raise ValueError("sequence must be (time, taxels, 3) and noise (taxels, 3), "
                     f"got {seq.shape} and {noise.shape}")
  t = np.arange(seq.shape[0])
  z = seq[..., 2]
  trend = np.polynomial.polynomial.polyfit(t, z, 1)  # (2, taxels)
  detrended = z - (trend[0] + np.outer(t, trend[1]))
  bands = NOISE_BAND * noise[:, 2]
  roughness = np.mean([count_peaks(detrended[:, i], bands[i])
                       for i in range(seq.shape[1])])
  hardness = np.abs(z).max(axis=0).mean()
  friction = np.abs(seq[..., 1]).max(axis=0).mean()
  return np.array([roughness, hardness, friction, roughness * hardness])


def recording_proxies(raw, calibration_steps: int = preprocess.CALIBRATION_STEPS,
                      length: int = preprocess.SEQUENCE_LENGTH,
                      num_taxels: int | None = preprocess.NUM_TAXELS) -> np.ndarray:
  """`paper_proxies` of a raw recording (T, taxels, 3) counts."""
  sequence = preprocess.prepare_tactile(raw, calibration_steps, length,
                                        num_taxels)
  noise = sequence_noise(raw, calibration_steps, length, num_taxels)
  return paper_proxies(sequence, noise)

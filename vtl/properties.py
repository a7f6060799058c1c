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

A material's value is the mean over its recordings.

**Fit spaces** (`TRANSFORMS`): the space a property's probe is fitted in, so
that what it estimates stays physical. A strictly positive quantity
(stiffness in N/mm, a friction coefficient, a frequency) is fitted as its
log, and estimates ``exp(y)`` are > 0 whatever the latent; one that can be 0
(the roughness of a flat print, a relief amplitude, a count) as
``log1p(x / scale)``, and estimates ``scale * expm1(max(y, 0))`` are >= 0
(fitted values below log1p(0) = 0 lie outside the property's domain and
map to its bound, 0). `scale` is about the smallest non-zero value the
measurement resolves, where the log takes over from the linear part. A
property the table does not name (a `vt_folder` dataset's own columns) is
fitted as it is (``identity``). All pure numpy.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from vtl import defaults
from vtl import preprocess

PROXY_NAMES = defaults.PROXY_NAMES
PROXY_UNITS = {
    "roughness": "z oscillations per stroke",
    "hardness": "counts, largest |z| from the baseline",
    "friction": "counts, largest |y| from the baseline",
    "roughness_x_hardness": "oscillations x counts",
}
NOISE_BAND = 3.0  # peak-count hysteresis, in noise standard deviations
# Where the hardness proxy's largest |z| is read (`paper_proxies`): "taxels",
# the paper's, each taxel's largest |z| from its baseline, averaged over the
# taxels; or "pad", the largest |z| of the taxels' mean, the whole pad's
# pressing force. What tells stiff from soft is how much the force changes
# as the pad travels over a plate that is not quite level; each taxel's
# largest |z| adds the relief passing under it and its own drift, which the
# pad's mean averages out.
HARDNESS_READINGS = defaults.PROXY_HARDNESS_READINGS
# What the fourth proxy reads (`paper_proxies`): "product", roughness times
# hardness (the paper's), or "range", each taxel's z range about its own
# straight-line trend, averaged over the taxels: how far the relief passing
# under a taxel moves its force (its amplitude times the stiffness), which
# the taxels' hardness reading, and so the product, carried with it.
RELIEF_READINGS = defaults.PROXY_RELIEF_READINGS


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


def paper_proxies(sequence, noise, hardness: str = "taxels",
                  relief: str = "product") -> np.ndarray:
  """The paper's proxies of one prepared recording, in `PROXY_NAMES` order
  (`defaults.proxy_names(relief)`).

  Args:
    sequence: (T, taxels, 3) calibrated, resampled counts (`prepare_tactile`).
    noise: (taxels, 3) noise std of each step of `sequence` (`sequence_noise`).
    hardness: where the largest |z| is read (`HARDNESS_READINGS`): each
      taxel's, averaged ("taxels", the paper's), or the taxels' mean's
      ("pad").
    relief: what the fourth reads (`RELIEF_READINGS`): "product", the
      first times the second (the paper's), or "range", each taxel's
      detrended z range, averaged.

  Returns:
    (4,) float64: roughness, hardness, friction, and roughness x hardness
    or the relief's range.
  """
  seq = np.asarray(sequence, np.float64)
  noise = np.asarray(noise, np.float64)
  if seq.ndim != 3 or seq.shape[-1] != 3 or noise.shape != seq.shape[1:]:
    raise ValueError("sequence must be (time, taxels, 3) and noise (taxels, 3), "
                     f"got {seq.shape} and {noise.shape}")
  if hardness not in HARDNESS_READINGS:
    raise ValueError(f"hardness={hardness!r}: choose from {HARDNESS_READINGS}")
  if relief not in RELIEF_READINGS:
    raise ValueError(f"relief={relief!r}: choose from {RELIEF_READINGS}")
  t = np.arange(seq.shape[0])
  z = seq[..., 2]
  trend = np.polynomial.polynomial.polyfit(t, z, 1)  # (2, taxels)
  detrended = z - (trend[0] + np.outer(t, trend[1]))
  bands = NOISE_BAND * noise[:, 2]
  roughness = np.mean([count_peaks(detrended[:, i], bands[i])
                       for i in range(seq.shape[1])])
  largest = (np.abs(z).max(axis=0).mean() if hardness == "taxels"
             else np.abs(z.mean(axis=1)).max())
  friction = np.abs(seq[..., 1]).max(axis=0).mean()
  fourth = (roughness * largest if relief == "product"
            else np.ptp(detrended, axis=0).mean())
  return np.array([roughness, largest, friction, fourth])


def material_proxies(tactile, noise, material: np.ndarray, materials: int,
                     trials: np.ndarray | None = None,
                     hardness: str = "taxels",
                     relief: str = "product") -> np.ndarray:
  """(materials, 4) each material's `paper_proxies` (hardness and the
  fourth read as `hardness` and `relief` say), the mean over its trials
  (those of `trials`, (N,) bool, where given) of each trial's.

  Args:
    tactile: (N, T, taxels, 3) prepared recordings; noise: (N, taxels, 3).
    material: (N,) each trial's material, 0..materials-1.
  """
  trials = (np.ones(len(material), bool) if trials is None
            else np.asarray(trials, bool))
  per_trial = np.stack([paper_proxies(tactile[i], noise[i], hardness, relief)
                        for i in np.flatnonzero(trials)])
  chosen = np.asarray(material)[trials]
  missing = sorted(set(range(materials)) - set(chosen.tolist()))
  if missing:
    raise ValueError(f"materials {missing} have no trials to take the "
                     "proxies of")
  return np.stack([per_trial[chosen == m].mean(axis=0)
                   for m in range(materials)])


def recording_proxies(raw, calibration_steps: int = preprocess.CALIBRATION_STEPS,
                      length: int = preprocess.SEQUENCE_LENGTH,
                      num_taxels: int | None = preprocess.NUM_TAXELS) -> np.ndarray:
  """`paper_proxies` of a raw recording (T, taxels, 3) counts."""
  sequence = preprocess.prepare_tactile(raw, calibration_steps, length,
                                        num_taxels)
  noise = sequence_noise(raw, calibration_steps, length, num_taxels)
  return paper_proxies(sequence, noise)


# ----------------------------------------------------------------------------
# Fit spaces.

TRANSFORM_KINDS = ("identity", "log", "log1p")


@dataclasses.dataclass(frozen=True)
class Transform:
  """A property's fit space: probes are fitted on `forward(values)` and their
  predictions return through `inverse`, onto the property's domain.

  Attributes:
    kind: ``identity`` (any real), ``log`` (domain > 0, estimates > 0) or
      ``log1p`` (domain >= 0, estimates >= 0).
    scale: for ``log1p``, in the property's units: ``log1p(x / scale)``.
  """
  kind: str = "identity"
  scale: float = 1.0

  def __post_init__(self):
    if self.kind not in TRANSFORM_KINDS:
      raise ValueError(f"unknown transform {self.kind!r}; choose one of "
                       f"{list(TRANSFORM_KINDS)}")
    if not self.scale > 0:
      raise ValueError(f"a transform's scale must be > 0, got {self.scale}")

  @property
  def domain(self) -> str:
    return {"identity": "any real number", "log": "> 0",
            "log1p": ">= 0"}[self.kind]

  def forward(self, values, what: str = "values") -> np.ndarray:
    """Values in the property's units -> fit space, same shape.

    Raises:
      ValueError: a value outside the domain (naming `what`).
    """
    x = np.asarray(values, np.float64)
    bad = ((x <= 0) if self.kind == "log" else
           (x < 0) if self.kind == "log1p" else np.zeros(x.shape, bool))
    if np.any(bad):
      raise ValueError(
          f"{what} must be {self.domain} to be fitted in {self.kind} space, "
          f"got {x[bad].ravel()[0]:.6g}; give the property in its documented "
          "units (vtl.properties.TRANSFORMS)")
    if self.kind == "log":
      return np.log(x)
    if self.kind == "log1p":
      return np.log1p(x / self.scale)
    return x

  def inverse(self, fitted) -> np.ndarray:
    """Fit-space values (a probe's predictions) -> the property's units,
    inside its domain: > 0 for ``log``, >= 0 for ``log1p``."""
    y = np.asarray(fitted, np.float64)
    if self.kind == "log":
      return np.exp(y)
    if self.kind == "log1p":
      return self.scale * np.expm1(np.maximum(y, 0.0))
    return y

  def to_json(self) -> dict:
    return {"kind": self.kind, "scale": self.scale}

  @classmethod
  def from_json(cls, record: Mapping) -> Transform:
    return cls(str(record["kind"]), float(record["scale"]))


IDENTITY = Transform()
_LOG = Transform("log")
# Per reference (`vtl.evaluate.references`) and property: the fit space of
# its probes, used by the evaluation's probes and by `vtl.predict`.
TRANSFORMS = {
    # synthetic_vt's ground truth, in vtl.data.simulation.PROPERTY_UNITS.
    "ground_truth": {
        "roughness": Transform("log1p", 0.1),  # peaks per cm; 0 when flat
        "hardness": _LOG,  # N/mm
        "friction": _LOG,  # a static friction coefficient
        "relief_amplitude": Transform("log1p", 0.01),  # mm RMS; 0 when flat
        "relief_frequency": _LOG,  # cycles per mm
        "friction_kinetic": _LOG,
    },
    # The proxies (`PROXY_NAMES`, and the fourth's other reading,
    # `defaults.proxy_names`): counts, each 0 on a still sensor.
    "proxies": {name: Transform("log1p", 1.0) for name in dict.fromkeys(
        (*PROXY_NAMES, *defaults.proxy_names("range")))},
}


def transform_for(reference: str, name: str) -> Transform:
  """The fit space of property `name` of `reference`; identity if unnamed."""
  return TRANSFORMS.get(reference, {}).get(name, IDENTITY)


def to_fit_space(transforms: Sequence[Transform], values: np.ndarray,
                 names: Sequence[str] | None = None) -> np.ndarray:
  """(M, P) values -> fit space, column p by `transforms[p]`.

  Raises:
    ValueError: a value outside its property's domain, naming the property.
  """
  values = np.asarray(values, np.float64)
  if values.ndim != 2 or values.shape[1] != len(transforms):
    raise ValueError(f"values must be (items, {len(transforms)}), got shape "
                     f"{values.shape}")
  names = names or [f"property {p}" for p in range(len(transforms))]
  return np.stack([t.forward(values[:, p], names[p])
                   for p, t in enumerate(transforms)], axis=1)


def from_fit_space(transforms: Sequence[Transform],
                   fitted: np.ndarray) -> np.ndarray:
  """(..., P) fit-space values -> the properties' units, column by column."""
  fitted = np.asarray(fitted, np.float64)
  if fitted.shape[-1] != len(transforms):
    raise ValueError(f"fitted values must end in {len(transforms)} "
                     f"properties, got shape {fitted.shape}")
  return np.stack([t.inverse(fitted[..., p]) for p, t in enumerate(transforms)],
                  axis=-1)

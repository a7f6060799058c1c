"""Pure preprocessing: raw uSkin recordings and camera images to network data.

Arrays in, arrays out (numpy and OpenCV); no I/O, no global state, and every
random choice takes an explicit seed. Each function checks its input and raises
`ValueError` saying what was wrong.

Tactile targets (paper Sec. IV-B), per recording::

    raw (T, 16, 3) uSkin counts in [0, 65535], 100 Hz
      calibrate_tactile     the first 50 steps (sensor pressed, not moving) are
                            the baseline: their mean is subtracted per taxel/axis
      drop those 50 steps, resample_tactile to 90 steps (window means)
                            -> prepare_tactile returns this, (90, 16, 3) counts
      normalize_tactile     with a TactileScale fitted by fit_tactile_scale on
                            the *training* sequences -> [-1, 1] on training data

The paper's decoder reconstructs that normalised sequence. `tactile_target`
gives it, or instead its "envelope": the level and the spread of each
taxel's axis over a moving window, blind to the sign and phase that a random
plate tilt and relief give each trial (`TACTILE_TARGETS`).

The paper normalises before downsampling; both steps are affine along time, so
the order does not change the result, and fitting the scale on the resampled
sequences makes the training data span exactly [-1, 1].

Image inputs::

    image (H, W, 3) RGB, or (H, W) grey
      edge_image            brightness (HSV value, so colour and hue do not
                            matter) -> edge magnitude -> (H, W) in [-1, 1];
                            "darkest": the darkest colour channel instead
      edge_maps             one edge_image per operator of a combination
                            ("sobel+grey") -> (H, W, C), C channels
      crop_params(seed)     spread-out centres and rotations, 8 per trial
      extract_crops         -> (8, 200, 200, C) rotated crops of the maps
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from typing import NamedTuple

import cv2
import numpy as np
import scipy.fft

from vtl import defaults
from vtl.defaults import CALIBRATION_STEPS  # noqa: F401 -- the paper's numbers
from vtl.defaults import CROP_SIZE  # noqa: F401
from vtl.defaults import NUM_CROPS  # noqa: F401
from vtl.defaults import SEQUENCE_LENGTH  # noqa: F401

RAW_COUNT_MAX = 65535  # uSkin counts are 16-bit
NUM_TAXELS = 16
NUM_AXES = 3
AXIS_NAMES = defaults.AXIS_NAMES
# What the decoder reconstructs (`tactile_target`) and each one's channels.
TACTILE_TARGETS = defaults.TACTILE_TARGETS
TARGET_CHANNELS = defaults.TARGET_CHANNELS
# The envelope's moving window, in steps of the 90 (0.9 s of the 9 s stroke).
ENVELOPE_WINDOW = 9
# The paper's edge extraction and its alternatives; "grey" is none, the
# ablation that says what the edges hide: the lighting-normalised brightness.
# "darkest" is each pixel's darkest colour channel on the same scale, which
# the brightness drops: white where a highlight takes the light's colour.
# A "+"-joined combination gives an input channel each (`edge_operators`).
EDGE_OPERATORS = defaults.EDGE_OPERATORS
BRIGHTNESS_OPERATORS = ("grey", "darkest")
edge_operators = defaults.edge_operators
# Edge magnitude mapped to +1 when `edge_image` is given no scale: relative
# brightness per pixel for the gradients, per pixel squared for the Laplacian,
# whose magnitudes run lower on the same texture; for "grey" and "darkest",
# the relative brightness itself (twice the image's mean -> +1, its mean -> 0).
DEFAULT_EDGE_SCALE = {"sobel": 0.25, "scharr": 0.25, "laplacian": 0.15,
                      "grey": 2.0, "darkest": 2.0}

# Below this mean brightness (of 1.0) an image counts as dark, and edges are
# measured against this floor instead of its mean, so noise is not blown up.
_MIN_MEAN_BRIGHTNESS = 0.05


# ----------------------------------------------------------------------------
# Input checks shared by the functions below.


def _numeric_array(x, name: str) -> np.ndarray:
  try:
    array = np.asarray(x)
  except Exception as e:  # e.g. ragged lists
    raise ValueError(f"{name} must be a numeric array: {e}") from None
  if not (np.issubdtype(array.dtype, np.integer)
          or np.issubdtype(array.dtype, np.floating)):
    raise ValueError(f"{name} must hold integers or floats, got dtype "
                     f"{array.dtype}")
  return array


def _check_finite(array: np.ndarray, name: str) -> None:
  if np.issubdtype(array.dtype, np.floating) and not np.all(np.isfinite(array)):
    bad = np.argwhere(~np.isfinite(array))
    raise ValueError(f"{name} contains {len(bad)} NaN or infinite value(s), "
                     f"the first at index {tuple(int(i) for i in bad[0])}")


def _check_sequence(x, name: str, num_taxels: int | None,
                    batched: bool = False) -> np.ndarray:
  """Checks a (time, taxels, 3) array, or (sequences, time, taxels, 3) if batched."""
  array = _numeric_array(x, name)
  axes = ["sequences"] * batched + ["time", "taxels" if num_taxels is None
                                    else str(num_taxels), str(NUM_AXES)]
  if (array.ndim != len(axes) or array.shape[-1] != NUM_AXES
      or (num_taxels is not None and array.shape[-2] != num_taxels)):
    raise ValueError(f"{name} must have shape ({', '.join(axes)}), got "
                     f"{array.shape}")
  _check_finite(array, name)
  return array


# ----------------------------------------------------------------------------
# Tactile.


def calibrate_tactile(raw, calibration_steps: int = CALIBRATION_STEPS,
                      num_taxels: int | None = NUM_TAXELS) -> np.ndarray:
  """Removes each taxel's and axis's baseline, the mean of the first steps.

  Args:
    raw: (T, taxels, 3) raw uSkin counts in [0, 65535] (any integer or float
      dtype), sampled at 100 Hz; the first `calibration_steps` are recorded
      while the sensor presses the surface without moving.
    calibration_steps: number of baseline steps (paper: 50).
    num_taxels: expected taxel count (None accepts any).

  Returns:
    (T, taxels, 3) float32 counts relative to the baseline: the first
    `calibration_steps` steps have mean zero.
  """
  array = _check_sequence(raw, "raw tactile recording", num_taxels)
  if calibration_steps < 1:
    raise ValueError(f"calibration_steps must be >= 1, got {calibration_steps}")
  if array.shape[0] <= calibration_steps:
    raise ValueError(f"raw tactile recording has {array.shape[0]} time steps; "
                     f"need more than the {calibration_steps} calibration steps")
  low, high = array.min(), array.max()
  if low < 0 or high > RAW_COUNT_MAX:
    raise ValueError(f"raw tactile recording must hold uSkin counts in [0, "
                     f"{RAW_COUNT_MAX}], got values in [{low}, {high}]; "
                     "pass the recording before any preprocessing")
  array = array.astype(np.float64)
  baseline = array[:calibration_steps].mean(axis=0)
  return (array - baseline).astype(np.float32)


def resample_tactile(sequence, length: int = SEQUENCE_LENGTH) -> np.ndarray:
  """Resamples a sequence along time to `length` steps, without aliasing.

  Downsampling averages each output step's window of the input (fractional
  windows are weighted), e.g. 900 -> 90 takes means of 10 steps. Upsampling
  interpolates linearly.

  Args:
    sequence: (T, taxels, 3) float values.
    length: output time steps.

  Returns:
    (length, taxels, 3) float32.
  """
  array = _check_sequence(sequence, "tactile sequence", None)
  if length < 1:
    raise ValueError(f"length must be >= 1, got {length}")
  steps = array.shape[0]
  if steps < 1:
    raise ValueError("tactile sequence has no time steps")
  x = array.astype(np.float64)
  if steps >= length:
    cumulative = np.concatenate([np.zeros((1, *x.shape[1:])),
                                 np.cumsum(x, axis=0)])
    edges = np.arange(length + 1) * (steps / length)
    whole = np.minimum(np.floor(edges).astype(int), steps - 1)
    frac = (edges - whole)[:, None, None]
    # Integral of the step function x from 0 to each window edge.
    integral = cumulative[whole] + frac * x[whole]
    out = np.diff(integral, axis=0) / (steps / length)
  else:
    centres = (np.arange(length) + 0.5) * (steps / length) - 0.5
    centres = np.clip(centres, 0, steps - 1)
    lo = np.floor(centres).astype(int)
    hi = np.minimum(lo + 1, steps - 1)
    frac = (centres - lo)[:, None, None]
    out = (1 - frac) * x[lo] + frac * x[hi]
  return out.astype(np.float32)


def prepare_tactile(raw, calibration_steps: int = CALIBRATION_STEPS,
                    length: int = SEQUENCE_LENGTH,
                    num_taxels: int | None = NUM_TAXELS) -> np.ndarray:
  """Raw recording -> calibrated stroke resampled to `length` steps (not normalised).

  Args:
    raw: (T, taxels, 3) raw uSkin counts, see `calibrate_tactile`.
    calibration_steps: baseline steps, dropped after calibration.
    length: output time steps (paper: 90, from 900).
    num_taxels: expected taxel count (None accepts any).

  Returns:
    (length, taxels, 3) float32 counts relative to the baseline.
  """
  calibrated = calibrate_tactile(raw, calibration_steps, num_taxels)
  return resample_tactile(calibrated[calibration_steps:], length)


class TactileScale(NamedTuple):
  """Per-axis affine map of calibrated counts onto [-1, 1].

  ``normalized = (counts - center) / half_range``. A NamedTuple of arrays, so
  it is a pytree: an ensemble can hold one per member and apply it under jit.

  Attributes:
    center: (3,) float32, counts mapped to 0, per axis x, y, z.
    half_range: (3,) float32, counts mapped to +-1 around `center`.
  """
  center: np.ndarray
  half_range: np.ndarray


def fit_tactile_scale(sequences) -> TactileScale:
  """Fits the per-axis scale that maps training sequences onto [-1, 1].

  Fit it on the known materials' training trials only; validation, test,
  unknown materials and new recordings then reuse it.

  Args:
    sequences: (M, T, taxels, 3) prepared training sequences (`prepare_tactile`).

  Returns:
    The TactileScale whose min and max per axis go to -1 and 1.
  """
  array = _check_sequence(sequences, "training tactile sequences", None,
                          batched=True)
  if array.shape[0] == 0 or array.shape[1] == 0:
    raise ValueError("training tactile sequences are empty; fit the scale on "
                     "at least one training sequence")
  low = array.min(axis=(0, 1, 2)).astype(np.float64)
  high = array.max(axis=(0, 1, 2)).astype(np.float64)
  half_range = (high - low) / 2
  flat = [AXIS_NAMES[i] for i in np.flatnonzero(half_range <= 1e-6)]
  if flat:
    raise ValueError(f"axis {', '.join(flat)} is constant over all training "
                     "sequences, so it cannot be scaled to [-1, 1]; check the "
                     "recordings (a disconnected sensor reads constant)")
  return TactileScale(center=((high + low) / 2).astype(np.float32),
                      half_range=half_range.astype(np.float32))


def _check_scale(scale: TactileScale) -> None:
  if not isinstance(scale, TactileScale):
    raise ValueError("scale must be a TactileScale (see fit_tactile_scale), "
                     f"got {type(scale).__name__}")
  for name, value in zip(scale._fields, scale):
    if np.shape(value) != (NUM_AXES,):
      raise ValueError(f"scale.{name} must have shape ({NUM_AXES},), got "
                       f"{np.shape(value)}")


def normalize_tactile(sequence, scale: TactileScale):
  """Calibrated counts (..., taxels, 3) -> normalised values (1 at the training max).

  Plain arithmetic, so it also runs on jax arrays inside a jitted step; numpy
  inputs are checked for NaN. Values beyond the training range stay beyond
  [-1, 1] rather than being clipped.
  """
  _check_scale(scale)
  if isinstance(sequence, np.ndarray):
    _check_finite(sequence, "tactile sequence")
  if np.shape(sequence)[-1:] != (NUM_AXES,):
    raise ValueError(f"tactile sequence must end in the {NUM_AXES} axes, got "
                     f"shape {np.shape(sequence)}")
  return (sequence - scale.center) / scale.half_range


def denormalize_tactile(sequence, scale: TactileScale):
  """Inverse of `normalize_tactile`: normalised values -> calibrated counts."""
  _check_scale(scale)
  if np.shape(sequence)[-1:] != (NUM_AXES,):
    raise ValueError(f"tactile sequence must end in the {NUM_AXES} axes, got "
                     f"shape {np.shape(sequence)}")
  return sequence * scale.half_range + scale.center


def _check_target(target: str) -> None:
  if target not in TACTILE_TARGETS:
    raise ValueError(f"unknown tactile target {target!r}; choose one of "
                     f"{list(TACTILE_TARGETS)}")


def _moving_windows(x, window: int):
  """The `window` shifted copies of (..., L, taxels, 3) over axis -3 (time)
  whose mean is its centred moving mean, the ends padded with their edge
  values so each keeps L steps."""
  xp = x.__array_namespace__()
  before, after = window // 2, window - 1 - window // 2
  first, last = x[..., :1, :, :], x[..., -1:, :, :]
  padded = xp.concatenate([xp.repeat(first, before, axis=-3), x,
                           xp.repeat(last, after, axis=-3)], axis=-3)
  length = x.shape[-3]
  return [padded[..., k:k + length, :, :] for k in range(window)]


def tactile_envelope(sequence, scale: TactileScale,
                     window: int = ENVELOPE_WINDOW):
  """Calibrated counts (..., L, taxels, 3) -> their envelope (..., L,
  taxels, 6): per taxel and axis, the magnitude of the moving mean (its
  level) and the moving standard deviation (its spread) over `window` steps,
  in units of `scale.half_range` (counts are not centred: 0 is the sensor's
  pressed-still baseline).

  A sign flip of a trial's counts leaves it unchanged, and so (away from the
  ends, for a window of whole periods) does a shift of an oscillation's
  phase: it keeps how strongly a material presses back and how large its
  relief's oscillation is, which a random plate tilt and relief phase make
  noise in the sequence itself. Plain arithmetic, so it runs on jax arrays
  under jit.
  """
  _check_scale(scale)
  if np.shape(sequence)[-1:] != (NUM_AXES,) or np.ndim(sequence) < 3:
    raise ValueError(f"tactile sequence must be (..., time, taxels, "
                     f"{NUM_AXES}), got shape {np.shape(sequence)}")
  if not 1 <= window <= np.shape(sequence)[-3]:
    raise ValueError(f"envelope window must be in [1, {np.shape(sequence)[-3]}]"
                     f" steps, got {window}")
  if isinstance(sequence, np.ndarray):
    _check_finite(sequence, "tactile sequence")
    sequence = sequence.astype(np.float32)
  x = sequence / scale.half_range
  xp = x.__array_namespace__()
  shifted = _moving_windows(x, window)
  level = sum(shifted) / window
  # The spread from deviations, not E[x^2] - E[x]^2: a constant's is 0.
  variance = sum((s - level)**2 for s in shifted) / window
  return xp.concatenate([xp.abs(level), xp.sqrt(variance)], axis=-1)


def tactile_target(sequence, scale: TactileScale, target: str = "sequence"):
  """What the decoder reconstructs from calibrated counts (..., L, taxels,
  3): the paper's `normalize_tactile` ("sequence", 3 channels) or the
  `tactile_envelope` ("envelope", 6; `TARGET_CHANNELS` names them)."""
  _check_target(target)
  if target == "envelope":
    return tactile_envelope(sequence, scale)
  return normalize_tactile(sequence, scale)


def target_to_counts(values, scale: TactileScale, target: str = "sequence"):
  """Inverse scaling of `tactile_target`: decoded values (..., channels) ->
  calibrated counts (a "sequence"), or envelope channels in counts."""
  _check_target(target)
  if target == "sequence":
    return denormalize_tactile(values, scale)
  _check_scale(scale)
  channels = len(TARGET_CHANNELS[target])
  if np.shape(values)[-1:] != (channels,):
    raise ValueError(f"{target} values must end in its {channels} channels, "
                     f"got shape {np.shape(values)}")
  return values * np.tile(scale.half_range, channels // NUM_AXES)


# ----------------------------------------------------------------------------
# Images.


def brightness(image) -> np.ndarray:
  """Per-pixel brightness in [0, 1]: the HSV value, max(R, G, B).

  A hue rotation leaves the HSV value unchanged, so everything computed from
  it ignores colour; on a grey image it is the grey level.

  Args:
    image: (H, W, 3) RGB or (H, W) / (H, W, 1) grey; uint8, uint16, or float
      in [0, 1].

  Returns:
    (H, W) float32 in [0, 1].
  """
  return _unit_image(image).max(axis=-1)


def darkest_channel(image) -> np.ndarray:
  """Per-pixel darkest colour channel in [0, 1]: min(R, G, B).

  What `brightness` drops: a specular highlight takes the light's colour, so
  on a coloured material it is bright in every channel, where a bright
  pigment is bright in its own only. On a grey image it is the grey level,
  as `brightness` is.

  Args:
    image: as `brightness` takes it.

  Returns:
    (H, W) float32 in [0, 1].
  """
  return _unit_image(image).min(axis=-1)


def _unit_image(image) -> np.ndarray:
  """A checked image as (H, W, C) float32 in [0, 1], C = 1 or 3."""
  array = _numeric_array(image, "image")
  if array.ndim == 3 and array.shape[-1] in (1, 3):
    pass
  elif array.ndim == 3 and array.shape[-1] == 4:
    raise ValueError("image has 4 channels; pass RGB (drop the alpha channel)")
  elif array.ndim != 2:
    raise ValueError("image must be (H, W, 3) RGB or (H, W) grey, got shape "
                     f"{array.shape}")
  if min(array.shape[:2]) < 3:
    raise ValueError(f"image is {array.shape[0]}x{array.shape[1]} pixels; "
                     "edges need at least 3x3")
  if array.dtype == np.uint8:
    scale = 255.0
  elif array.dtype == np.uint16:
    scale = 65535.0
  elif np.issubdtype(array.dtype, np.floating):
    _check_finite(array, "image")
    if array.min() < 0 or array.max() > 1:
      raise ValueError("a float image must lie in [0, 1], got values in "
                       f"[{array.min():.3g}, {array.max():.3g}]")
    scale = 1.0
  else:
    raise ValueError(f"image must be uint8, uint16 or float in [0, 1], got "
                     f"dtype {array.dtype}")
  channels = array if array.ndim == 3 else array[..., None]
  return channels.astype(np.float32) / np.float32(scale)


def _check_operator(operator: str) -> None:
  if len(edge_operators(operator)) != 1:
    raise ValueError(f"edge_image makes one edge map, got the combination "
                     f"{operator!r}; use edge_maps for one map per operator")


def edge_image(image, operator: str = "sobel", blur_sigma: float = 1.0,
               scale: float | None = None,
               canny_thresholds: Sequence[float] = (40.0, 120.0)) -> np.ndarray:
  """Edge map of an image, in [-1, 1]: -1 where flat, up to +1 on strong edges.

  Brightness (`brightness`) is first divided by its image mean, so a global
  change of lighting strength or of the material's albedo does not change the
  edges; then it is blurred to suppress camera noise and differentiated.

  The default operator, ``sobel`` (gradient magnitude), keeps the *strength*
  of each edge, so the depth of a relief's shading, which is what carries the
  degree of roughness, survives; its magnitude is rotation invariant, which the
  rotated crops need. ``canny`` returns binary edges that drop that strength,
  ``laplacian`` (absolute second derivative) amplifies noise, and ``scharr``
  is a more rotation-accurate gradient at slightly higher noise. ``grey``
  extracts no edges: the blurred relative brightness, scaled as the edges
  are (black -1, the image's mean 0 at the default scale), the ablation
  that shows what edge extraction removes (a material's gloss, its prints).
  ``darkest`` is the same of each pixel's `darkest_channel`, over the same
  mean brightness: the colour the brightness drops, in which a specular
  highlight (the light's colour) stands out from a bright pigment.

  Args:
    image: RGB or grey image, see `brightness`.
    operator: one of `EDGE_OPERATORS`.
    blur_sigma: Gaussian blur before differentiation, in pixels (0 for none).
    scale: for sobel, scharr and laplacian, the edge magnitude mapped to +1
      (larger magnitudes saturate), in relative brightness per pixel: 0.25
      means a step of a quarter of the mean brightness across one pixel; for
      grey and darkest, the relative brightness mapped to +1. None takes the
      operator's `DEFAULT_EDGE_SCALE`.
    canny_thresholds: (low, high) hysteresis thresholds of OpenCV's Canny on
      the 8-bit image whose mean brightness is 128.

  Returns:
    (H, W) float32 in [-1, 1].
  """
  _check_operator(operator)
  return edge_maps(image, operator, blur_sigma, scale,
                   canny_thresholds)[..., 0]


def _relative_brightness(image, blur_sigma: float, darkest: bool
                         ) -> tuple[np.ndarray, np.ndarray | None]:
  """`brightness` over its image mean (floored for dark images), blurred:
  what every operator of `edge_image` differentiates; and, if `darkest`,
  the `darkest_channel` over the same mean brightness, blurred, what
  "darkest" shows (else None)."""
  if not blur_sigma >= 0:
    raise ValueError(f"blur_sigma must be >= 0 pixels, got {blur_sigma}")
  channels = _unit_image(image)  # checked once for both maps
  value = channels.max(axis=-1)  # `brightness`; `darkest_channel` below
  reference = max(float(value.mean()), _MIN_MEAN_BRIGHTNESS)
  maps = [value] + ([channels.min(axis=-1)] if darkest else [])
  maps = [m / reference for m in maps]
  if blur_sigma > 0:
    maps = [cv2.GaussianBlur(m, (0, 0), blur_sigma) for m in maps]
  return maps[0], (maps[1] if darkest else None)


def _edges_of(relative: np.ndarray, operator: str, scale: float | None,
              canny_thresholds: Sequence[float]) -> np.ndarray:
  """One operator's (H, W) edge map in [-1, 1] of a `_relative_brightness`."""
  if scale is None:
    scale = DEFAULT_EDGE_SCALE.get(operator, 1.0)
  if not scale > 0:
    raise ValueError(f"edge scale must be > 0, got {scale}")
  if operator == "canny":
    low, high = (float(t) for t in canny_thresholds)
    if not 0 <= low <= high:
      raise ValueError("canny_thresholds must be (low, high) with "
                       f"0 <= low <= high, got {tuple(canny_thresholds)}")
    eight_bit = np.clip(relative * 128.0, 0, 255).astype(np.uint8)
    edges = cv2.Canny(eight_bit, low, high, L2gradient=True)
    return np.where(edges > 0, 1.0, -1.0).astype(np.float32)

  if operator in BRIGHTNESS_OPERATORS:
    magnitude = relative
  elif operator == "laplacian":
    magnitude = np.abs(cv2.Laplacian(relative, cv2.CV_32F, ksize=1))
  elif operator == "scharr":  # kernel weights sum to 32 per unit gradient
    magnitude = np.hypot(cv2.Scharr(relative, cv2.CV_32F, 1, 0),
                         cv2.Scharr(relative, cv2.CV_32F, 0, 1)) / 32.0
  else:  # sobel; kernel weights sum to 8 per unit gradient
    magnitude = np.hypot(cv2.Sobel(relative, cv2.CV_32F, 1, 0, ksize=3),
                         cv2.Sobel(relative, cv2.CV_32F, 0, 1, ksize=3)) / 8.0
  return (2.0 * np.clip(magnitude / scale, 0.0, 1.0) - 1.0).astype(np.float32)


def edge_maps(image, operator: str = "sobel", blur_sigma: float = 1.0,
              scale: float | None = None,
              canny_thresholds: Sequence[float] = (40.0, 120.0)) -> np.ndarray:
  """An image's network input: the `edge_image` of each operator of
  `operator` (`edge_operators`), stacked as channels.

  Args:
    image: RGB or grey image, see `brightness`.
    operator: one of `EDGE_OPERATORS`, or several joined by "+".
    blur_sigma, canny_thresholds: as `edge_image` takes them, for every
      channel.
    scale: as `edge_image` takes it; for a combination None only (each
      operator its `DEFAULT_EDGE_SCALE`).

  Returns:
    (H, W, C) float32 in [-1, 1], C = the number of operators.
  """
  parts = edge_operators(operator)
  if len(parts) > 1 and scale is not None:
    raise ValueError(f"edge scale {scale} is one operator's; the combination "
                     f"{operator!r} takes each operator's default (scale None)")
  # The brightness once (and the darkest channel, if asked for); each
  # operator differentiates it.
  relative, darkest = _relative_brightness(image, blur_sigma,
                                           "darkest" in parts)
  return np.stack([_edges_of(darkest if part == "darkest" else relative,
                             part, scale, canny_thresholds)
                   for part in parts], axis=-1)


def edge_energy(edges, operator: str = "sobel") -> np.ndarray:
  """How much texture edge maps hold: the mean edge magnitude of each, as a
  fraction of the saturating magnitude (0 for a flat or black image, 1 when
  every pixel saturates), averaged over the channels.

  For a ``"grey"`` or ``"darkest"`` channel (`BRIGHTNESS_OPERATORS`: no
  edges extracted) the same measure of the brightness itself: its mean
  absolute deviation from each map's mean, in the same units (0 for a flat
  or black image).

  Args:
    edges: (..., H, W, C) edge maps or crops in [-1, 1] (`edge_maps`,
      `edge_crops`, `decode_edges`), a channel per operator.
    operator: the `EDGE_OPERATORS` entry, or "+"-joined entries, that made
      them.

  Returns:
    (...) float64 in [0, 1].
  """
  parts = edge_operators(operator)
  x = _numeric_array(edges, "edges")
  if x.ndim < 3 or x.shape[-1] != len(parts):
    raise ValueError(f"edges of {operator!r} must be (..., H, W, "
                     f"{len(parts)}), got shape {x.shape}")
  x = x.astype(np.float64)
  energies = []
  for c, part in enumerate(parts):
    channel = x[..., c]
    if part in BRIGHTNESS_OPERATORS:
      energies.append(np.abs(channel - channel.mean(
          axis=(-2, -1), keepdims=True)).mean(axis=(-2, -1)))
    else:
      energies.append(((channel + 1.0) / 2.0).mean(axis=(-2, -1)))
  return np.mean(energies, axis=0)


def _crop_reach(crop_size: int, max_rotation: float) -> float:
  """Distance from a crop's centre to its farthest pixel centre, per axis."""
  theta = math.radians(min(max_rotation, 45.0))
  return (crop_size - 1) / 2 * (math.cos(theta) + math.sin(theta))


def min_image_side(crop_size: int = CROP_SIZE,
                   max_rotation: float = 180.0) -> int:
  """The smallest image side, in pixels, that holds a `crop_size` crop rotated
  by up to `max_rotation` degrees (`crop_size` itself for unrotated crops)."""
  return math.ceil(2 * _crop_reach(crop_size, max_rotation) + 1 - 1e-9)


def centre_crop_params(image_shape: Sequence[int]) -> np.ndarray:
  """(1, 3) `crop_params` of one unrotated crop at the image's centre."""
  if len(image_shape) < 2 or min(image_shape[:2]) < 1:
    raise ValueError(f"image_shape must start with (H, W), got {image_shape}")
  return np.array([[(image_shape[0] - 1) / 2, (image_shape[1] - 1) / 2, 0.0]])


def upscale(image, min_side: int) -> np.ndarray:
  """`image` (H, W[, C]) enlarged (bicubic, aspect kept) so its shorter side
  is at least `min_side`; unchanged if it already is."""
  array = _numeric_array(image, "image")
  if array.ndim not in (2, 3) or min(array.shape[:2]) < 1:
    raise ValueError(f"image must be (H, W) or (H, W, C), got shape "
                     f"{array.shape}")
  height, width = array.shape[:2]
  if min(height, width) >= min_side:
    return array
  factor = min_side / min(height, width)
  size = (max(min_side, math.ceil(width * factor)),
          max(min_side, math.ceil(height * factor)))
  out = cv2.resize(array, size, interpolation=cv2.INTER_CUBIC)
  if np.issubdtype(array.dtype, np.floating):
    out = np.clip(out, 0.0, 1.0)  # bicubic overshoots; keep images in [0, 1]
  return out.reshape(size[1], size[0], *array.shape[2:])


def crop_params(image_shape: Sequence[int], seed: int | Sequence[int],
                num_crops: int = NUM_CROPS, crop_size: int = CROP_SIZE,
                max_rotation: float = 180.0) -> np.ndarray:
  """Spread-out centres and rotations for `num_crops` square crops.

  The centres are stratified: the region where a rotated crop fits is split
  into a grid of about `num_crops` cells of the image's aspect, and each crop
  takes a random point of its own cell. Angles are stratified over
  [-max_rotation, max_rotation] the same way. The same seed gives the same
  crops.

  Args:
    image_shape: (H, W) of the image, in pixels.
    seed: an int, or a sequence of ints (e.g. (dataset seed, material, trial)).
    num_crops: crops per image (paper: 8 per trial, 64 per material).
    crop_size: side of each crop, in pixels (paper: 200).
    max_rotation: largest rotation, in degrees, in [0, 180].

  Returns:
    (num_crops, 3) float64: centre row, centre column (pixels), rotation
    angle (degrees).
  """
  if len(image_shape) < 2 or min(image_shape[:2]) < 1:
    raise ValueError(f"image_shape must start with (H, W), got {image_shape}")
  if num_crops < 1 or crop_size < 1:
    raise ValueError(f"num_crops and crop_size must be >= 1, got {num_crops} "
                     f"and {crop_size}")
  if not 0 <= max_rotation <= 180:
    raise ValueError(f"max_rotation must be in [0, 180] degrees, got "
                     f"{max_rotation}")
  height, width = (int(s) for s in image_shape[:2])
  reach = _crop_reach(crop_size, max_rotation)
  span_rows, span_cols = height - 1 - 2 * reach, width - 1 - 2 * reach
  if span_rows < 0 or span_cols < 0:
    need = min_image_side(crop_size, max_rotation)
    raise ValueError(
        f"image is {height}x{width} pixels, smaller than a {crop_size}x"
        f"{crop_size} crop rotated by up to {max_rotation:g} degrees, which "
        f"needs {need}x{need}; use a larger image, a smaller crop or less "
        "rotation")
  rng = np.random.default_rng(seed)
  rows = max(1, round(math.sqrt(num_crops * (span_rows + 1) / (span_cols + 1))))
  rows = min(rows, num_crops)
  cols = math.ceil(num_crops / rows)
  cells = rng.choice(rows * cols, size=num_crops, replace=False)
  cell_row, cell_col = np.divmod(cells, cols)
  centre_row = reach + (cell_row + rng.uniform(size=num_crops)) / rows * span_rows
  centre_col = reach + (cell_col + rng.uniform(size=num_crops)) / cols * span_cols
  strata = rng.permutation(num_crops) + rng.uniform(size=num_crops)
  angle = (strata / num_crops * 2 - 1) * max_rotation
  return np.stack([centre_row, centre_col, angle], axis=1)


def extract_crops(image, params, crop_size: int = CROP_SIZE) -> np.ndarray:
  """Cuts rotated square crops out of an image (bilinear), every channel at
  the same place.

  Args:
    image: (H, W) or (H, W, C) float image, e.g. an `edge_image` or
      `edge_maps`; C at most 4.
    params: (n, 3) centre row, centre column, angle in degrees (`crop_params`).
    crop_size: side of each crop, in pixels.

  Returns:
    (n, crop_size, crop_size) float32, or (n, crop_size, crop_size, C).
  """
  array = _numeric_array(image, "image")
  if array.ndim not in (2, 3) or (array.ndim == 3
                                  and not 1 <= array.shape[2] <= 4):
    raise ValueError(f"image must be (H, W) or (H, W, C) with 1-4 channels, "
                     f"got shape {array.shape}")
  _check_finite(array, "image")
  params = _numeric_array(params, "crop params")
  if params.ndim != 2 or params.shape[1] != 3:
    raise ValueError("crop params must be (n, 3) rows of (centre row, centre "
                     f"column, angle), got shape {params.shape}")
  height, width = array.shape[:2]
  source = array.astype(np.float32)
  middle = (crop_size - 1) / 2
  crops = np.empty((len(params), crop_size, crop_size, *array.shape[2:]),
                   np.float32)
  for i, (row, col, angle) in enumerate(params):
    theta = math.radians(angle)
    cos, sin = math.cos(theta), math.sin(theta)
    reach = middle * (abs(cos) + abs(sin))
    if (row - reach < -1e-6 or col - reach < -1e-6
        or row + reach > height - 1 + 1e-6 or col + reach > width - 1 + 1e-6):
      raise ValueError(f"crop {i} (centre {row:.1f}, {col:.1f}, angle "
                       f"{angle:.1f}) does not fit inside the {height}x{width} "
                       "image")
    # Maps each output pixel (x, y) to its source pixel: rotate about the
    # crop's centre, then move the centre to (col, row).
    to_source = np.array([[cos, -sin, col - cos * middle + sin * middle],
                          [sin, cos, row - sin * middle - cos * middle]])
    # A channel at a time: OpenCV interpolates several channels on another
    # path, so a combination's channel would differ from its operator alone.
    for c, channel in enumerate(_channels(source)):
      crops[(i, Ellipsis, c) if source.ndim == 3 else i] = cv2.warpAffine(
          channel, to_source, (crop_size, crop_size),
          flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
          borderMode=cv2.BORDER_REFLECT101)
  return crops


def _channels(image: np.ndarray) -> list[np.ndarray]:
  """(H, W) -> [it]; (H, W, C) -> its C contiguous (H, W) channels."""
  if image.ndim == 2:
    return [image]
  return [np.ascontiguousarray(image[..., c]) for c in range(image.shape[-1])]


def resize_crops(crops, size: int) -> np.ndarray:
  """Area-resamples (n, S, S[, C]) crops to (n, size, size[, C]): the same
  field of view at a coarser resolution (a smaller network input)."""
  crops = _numeric_array(crops, "crops")
  if crops.ndim not in (3, 4) or crops.shape[1] != crops.shape[2]:
    raise ValueError(f"crops must be (n, S, S) or (n, S, S, C), got shape "
                     f"{crops.shape}")
  if not 1 <= size:
    raise ValueError(f"resize size must be >= 1 pixel, got {size}")
  if size == crops.shape[1]:
    return crops.astype(np.float32)
  resized = [np.stack([cv2.resize(channel.astype(np.float32), (size, size),
                                  interpolation=cv2.INTER_AREA)
                       for channel in _channels(crop)], axis=-1)
             for crop in crops]
  return np.stack(resized).reshape(len(crops), size, size, *crops.shape[3:])


def edge_crops(image, seed: int | Sequence[int], num_crops: int = NUM_CROPS,
               crop_size: int = CROP_SIZE, max_rotation: float = 180.0,
               resize: int = 0, centre: bool = False,
               **edge_options) -> np.ndarray:
  """An image's training inputs: `edge_maps`, then seeded rotated crops.

  Args:
    image: RGB or grey image, see `brightness`.
    seed: crop seed, see `crop_params`.
    num_crops, crop_size, max_rotation: see `crop_params`.
    resize: side of the returned crops, area-resampled from `crop_size`
      (0 keeps `crop_size`).
    centre: instead, one unrotated crop at the image's centre
      (`centre_crop_params`; seed and max_rotation unused, num_crops 1).
    **edge_options: passed to `edge_maps` (operator, blur_sigma, ...).

  Returns:
    (num_crops, side, side, C) float32 edge crops in [-1, 1], side = resize
    or crop_size, a channel per operator.
  """
  if centre and num_crops != 1:
    raise ValueError(f"a centre crop is one crop, got num_crops={num_crops}")
  edges = edge_maps(image, **edge_options)
  params = (centre_crop_params(edges.shape) if centre else
            crop_params(edges.shape, seed, num_crops, crop_size, max_rotation))
  crops = extract_crops(edges, params, crop_size)
  return resize_crops(crops, resize) if resize else crops


# ----------------------------------------------------------------------------
# Edge crops as the datasets store them.


def encode_edges(edges: np.ndarray) -> np.ndarray:
  """Edge values in [-1, 1] -> uint8 (0 for -1, 255 for 1)."""
  return np.round((np.asarray(edges) + 1) * 127.5).astype(np.uint8)


def decode_edges(encoded):
  """uint8 from `encode_edges` -> float32 in [-1, 1]; numpy or jax arrays."""
  return encoded.astype("float32") / 127.5 - 1


def _square_crops(crops) -> tuple[tuple[int, ...], np.ndarray]:
  """Checked (..., S, S) crops -> their leading shape and (n, S, S) float32."""
  crops = _numeric_array(crops, "crops")
  if crops.ndim < 2 or crops.shape[-1] != crops.shape[-2]:
    raise ValueError(f"crops must be (..., S, S) square, got {crops.shape}")
  _check_finite(crops, "crops")
  return crops.shape[:-2], crops.reshape(-1, *crops.shape[-2:]).astype(
      np.float32)


# Radial bands of `texture_features`: log-spaced from 2 cycles per crop to
# the Nyquist frequency (0.5 cycles per pixel).
TEXTURE_BANDS = 8
TEXTURE_FEATURES = (tuple(f"band_{k}" for k in range(TEXTURE_BANDS))
                    + ("coherence", "fourfold", "log_energy"))


def texture_features(crops) -> np.ndarray:
  """Hand-crafted texture statistics of edge crops, invariant to rotation.

  The floor of what an image's texture tells without learning: the log power
  in `TEXTURE_BANDS` log-spaced radial bands of the crop's spectrum (its
  scale and strength of texture, Hann-windowed, floored at 1e-6 of the
  crop's power), and three statistics of its gradient orientations,
  weighted by gradient energy: the coherence (|second circular harmonic|,
  1 for one direction, e.g. ribs), the |fourth harmonic| (1 for one
  direction or two perpendicular ones: with a low coherence, a weave or a
  lattice) and the log mean gradient energy.

  Args:
    crops: (..., S, S) edge crops, float in [-1, 1] (`decode_edges`).

  Returns:
    (..., len(TEXTURE_FEATURES)) float64, in the order of TEXTURE_FEATURES.
  """
  lead, flat = _square_crops(crops)
  size = flat.shape[-1]
  window = np.outer(np.hanning(size), np.hanning(size)).astype(np.float32)
  centred = flat - flat.mean(axis=(-2, -1), keepdims=True)
  power = (np.abs(scipy.fft.rfft2(centred * window, workers=-1))**2).reshape(
      len(flat), -1)
  radius = np.sqrt(np.fft.rfftfreq(size)[None, :]**2
                   + np.fft.fftfreq(size)[:, None]**2).ravel()
  band = np.digitize(radius, np.geomspace(2.0 / size, 0.5,
                                          TEXTURE_BANDS + 1)) - 1
  members = (band[:, None] == np.arange(TEXTURE_BANDS)).astype(np.float32)
  band_power = (power @ members) / members.sum(axis=0)
  floor = 1e-6 * power.mean(axis=1, keepdims=True) + 1e-20
  gy, gx = np.gradient(flat, axis=(-2, -1))
  energy = gx**2 + gy**2
  total = energy.sum(axis=(-2, -1)) + 1e-12
  # energy * exp(2i theta) = (gx + i gy)^2; energy * exp(4i theta) = that^2 / energy.
  twice = (gx**2 - gy**2) + 2j * gx * gy
  coherence = np.abs(twice.sum(axis=(-2, -1))) / total
  fourfold = np.abs((twice**2 / np.maximum(energy, 1e-12)).sum(
      axis=(-2, -1))) / total
  features = np.concatenate(
      [np.log(band_power + floor), coherence[:, None], fourfold[:, None],
       np.log(energy.mean(axis=(-2, -1)) + 1e-12)[:, None]], axis=1)
  return features.astype(np.float64).reshape(*lead, len(TEXTURE_FEATURES))


# `highlight_features`: what of a crop stands above its local level (a
# Gaussian of this many crop pixels), the bright specks a glossy surface
# throws back, and its two statistics.
HIGHLIGHT_SIGMA = 1.0
HIGHLIGHT_FEATURES = ("highlight_peak", "highlight_mean")


def _highlight_kernel() -> np.ndarray:
  """The 1-D Gaussian of `HIGHLIGHT_SIGMA` crop pixels that
  `highlight_statistics` blurs with: OpenCV's for float images (4 sigmas
  each side), float64, summing to 1."""
  size = int(round(HIGHLIGHT_SIGMA * 8 + 1)) | 1
  return cv2.getGaussianKernel(size, HIGHLIGHT_SIGMA).ravel()


@functools.lru_cache(maxsize=8)
def _blur_matrix(size: int) -> np.ndarray:
  """(size, size) float64: `_highlight_kernel` along one axis of `size`
  pixels as a matrix, its borders reflected without repeating the edge
  pixel (OpenCV's default), row i the weights of the inputs of output i."""
  if size == 1:  # nothing to reflect: the pixel is its own blur
    return np.ones((1, 1))
  kernel = _highlight_kernel()
  radius = len(kernel) // 2
  matrix = np.zeros((size, size))
  for i in range(size):
    for tap, weight in enumerate(kernel):
      j = i + tap - radius
      while not 0 <= j < size:
        j = -j if j < 0 else 2 * (size - 1) - j
      matrix[i, j] += weight
  return matrix


def _upper_percentile(values, q: float, xp):
  """The q-th percentile over the last axis (numpy's linear rule) from the
  two order statistics it needs: a partition on numpy, `jax.lax.top_k` on
  jax (for 768 crops of 64 px on CPU 40 times faster than a sort, which
  jnp.percentile is)."""
  n = values.shape[-1]
  position = q / 100 * (n - 1)
  low = int(math.floor(position))
  high = min(low + 1, n - 1)
  if xp is np:
    part = np.partition(values, (low, high), axis=-1)
    below, above = part[..., low], part[..., high]
  else:
    import jax  # the network's path; preprocessing itself needs no jax
    # The smallest of the top n - i is sorted[i]. (Read by a reduction: a
    # slice of top_k's output makes XLA's CPU backend sort the whole row.)
    below, above = (jax.lax.top_k(values, n - i)[0].min(axis=-1)
                    for i in (low, high))
  return below + (position - low) * (above - below)


def highlight_statistics(crops, xp=np):
  """`highlight_features`' arithmetic on (..., S, S) float crops of numpy
  (``xp=np``) or jax (``xp=jax.numpy``) arrays, unchecked, in the crops'
  dtype: one function for the texture floor's features and the image
  encoder's fixed highlight path (`vtl.models.HighlightFeatures`), which
  runs inside a jitted network.

  The blur is `_highlight_kernel` along each axis as a matrix product
  (`_blur_matrix`: borders reflected as OpenCV's default), so on numpy
  arrays it is ``cv2.GaussianBlur(c, (0, 0), HIGHLIGHT_SIGMA)`` up to float
  rounding.
  """
  rows, cols = crops.shape[-2:]
  # Blurred about the crop's mean, so a flat crop's excess is 0 whatever the
  # rounding of the kernel's sum (the blur is linear; the excess is the same).
  crops = crops - crops.mean(axis=(-2, -1), keepdims=True)
  blurred = xp.matmul(xp.matmul(_blur_matrix(rows).astype(crops.dtype), crops),
                      _blur_matrix(cols).T.astype(crops.dtype))
  excess = (crops - blurred).reshape(*crops.shape[:-2], rows * cols)
  return xp.stack([_upper_percentile(excess, 99.5, xp),
                   xp.maximum(excess, 0).mean(axis=-1)], axis=-1)


def highlight_features(crops) -> np.ndarray:
  """How much of edge crops stands above its local level: the 99.5th
  percentile of each crop minus its Gaussian blur (`HIGHLIGHT_SIGMA` crop
  pixels) and the mean of its positive part.

  A specular highlight is a small spot brighter than its surroundings,
  which a crop's mean level hides and the texture bands mix with every
  other fine detail (a speck and a fibre's edge both add high-frequency
  power; a pit as much as a speck). Both statistics are 0 for a flat crop,
  near 0 for a smoothly varying one, and do not change when a constant is
  added. The arithmetic is `highlight_statistics`'.

  Args:
    crops: (..., S, S) edge crops, float in [-1, 1] (`decode_edges`).

  Returns:
    (..., len(HIGHLIGHT_FEATURES)) float64, in the order of
    HIGHLIGHT_FEATURES.
  """
  lead, flat = _square_crops(crops)
  features = highlight_statistics(flat)
  return features.astype(np.float64).reshape(*lead, len(HIGHLIGHT_FEATURES))

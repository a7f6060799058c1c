"""A simulator of the paper's data collection: a camera and a uSkin sensor over a material.

For each material (`vtl.data.materials`) it builds one periodic tile of
surface, 51.2 mm square at 0.05 mm per pixel:

- a *structure* height field (the family's loops, stitches, dots, ribs...,
  plus waviness), which is what touch feels and what the ground truth is
  measured on;
- free *fibres* on top, fine enough that the camera sees them and the sensor
  (its silicone and lycra cover smooth about 0.4 mm) hardly feels them;
- an *albedo* (colour, mottle, print).

Each trial then views the tile from a random position and rotation:

- `render_image`: the camera looks down on the start of the stroke, 640x480
  pixels at 20 px/mm: Lambertian shading of the relief under a light of random
  direction and strength, cavities darkened, gloss as specular highlights,
  transparency showing the plate behind, defocus, vignetting, noise, gamma.
- `record_tactile`: a 4x4 taxel pad (4.7 mm pitch) pressed at 5 N, held for
  50 steps (calibration), then stroked 18 mm in +y at 2 mm/s for 900 steps at
  100 Hz. Each taxel's normal force follows the relief under it, smoothed and
  flattened by the surface's compliance (series springs of the sensor skin and
  the surface), with contact lost in deep valleys; plate tilt and robot height
  wobble add slow errors. Shear follows a spring-slider: the skin stretches
  until the static friction limit, slips (the peak of y shear at the start),
  then rings down to kinetic friction; slopes push sideways. The uSkin model
  adds per-taxel offsets and gains, cross-axis coupling, drift and noise, and
  writes uint16 counts.

`ground_truth` measures each material's properties from its structure, in
documented units (`PROPERTY_UNITS`). Everything is numpy and OpenCV, and every
random choice comes from an explicit seed.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import cv2
import numpy as np
import scipy.fft

from vtl.data.materials import Material

PIXEL_MM = 0.05  # tile and camera resolution
TILE_PX = 1024  # the periodic tile is 51.2 mm square
TILE_MM = TILE_PX * PIXEL_MM
IMAGE_SHAPE = (480, 640)  # rows (along the stroke, +y), columns (+x)

SAMPLE_RATE_HZ = 100.0
CALIBRATION_STEPS = 50
STROKE_STEPS = 900
RECORDING_STEPS = CALIBRATION_STEPS + STROKE_STEPS
STROKE_SPEED_MM_S = 2.0  # paper: 2.0e-3 m/s
PRESS_FORCE_N = 5.0  # paper: the 5.0 N contact threshold
TAXEL_GRID = (4, 4)
TAXEL_PITCH_MM = 4.7

# Sensor mechanics.
SKIN_STIFFNESS = 8.0  # N/mm, normal, whole pad: the silicone and lycra cover
SKIN_SHEAR_STIFFNESS = 5.0  # N/mm, tangential, whole pad
SKIN_SMOOTHING_MM = 0.4  # the cover's spatial smoothing of the relief
CONFORM_STIFFNESS = 0.5  # N/mm: a surface this stiff keeps half its relief
FIBRE_FELT_FRACTION = 0.1  # fibres flatten under the press
SLOPE_SHEAR = 0.25  # lateral force per unit slope, as a fraction of load

# Ground truth: an ISO 4287 style band of wavelengths, between the sensor's
# resolution and the waviness of the sample, and the peak-count band.
ROUGHNESS_SHORT_CUTOFF_MM = 2.5
ROUGHNESS_LONG_CUTOFF_MM = 10.0
PEAK_BAND_MM = 0.03

PROPERTY_NAMES = ("roughness", "hardness", "friction", "relief_amplitude",
                  "relief_frequency", "friction_kinetic")
PROPERTY_UNITS = {
    "roughness": "peaks per cm along the stroke (RPc: crossings of +-0.03 mm "
                 "in the 2.5-10 mm wavelength band)",
    "hardness": "N/mm, contact stiffness under the sensor pad",
    "friction": "static friction coefficient against the sensor cover",
    "relief_amplitude": "mm, RMS height in the 2.5-10 mm wavelength band",
    "relief_frequency": "cycles per mm, dominant along the stroke",
    "friction_kinetic": "kinetic friction coefficient",
}


@dataclasses.dataclass(frozen=True)
class Surface:
  """One material's periodic tile, all fields (TILE_PX, TILE_PX) float32.

  Attributes:
    structure: relief in mm without fibres (what touch feels).
    fibres: fibre height in mm.
    height: structure + fibres, what the camera sees.
    albedo: (TILE_PX, TILE_PX, 3) linear RGB reflectance in [0, 1].
    backing: brightness of the plate behind a transparent material, else None.
  """
  structure: np.ndarray
  fibres: np.ndarray
  height: np.ndarray
  albedo: np.ndarray
  backing: np.ndarray | None


# ----------------------------------------------------------------------------
# Periodic fields on the tile.


def _offsets_mm() -> tuple[np.ndarray, np.ndarray]:
  """Wrapped offsets from the tile origin, (1, n) along x and (n, 1) along y."""
  d = ((np.arange(TILE_PX) + TILE_PX // 2) % TILE_PX - TILE_PX // 2) * PIXEL_MM
  return d[None, :], d[:, None]


def _positions_mm() -> tuple[np.ndarray, np.ndarray]:
  p = np.arange(TILE_PX) * PIXEL_MM
  return p[None, :], p[:, None]


def _frequencies() -> tuple[np.ndarray, np.ndarray]:
  """Spatial frequencies (cycles/mm) of the tile's rfft2, (1, n/2+1) and (n, 1)."""
  return (np.fft.rfftfreq(TILE_PX, PIXEL_MM)[None, :],
          np.fft.fftfreq(TILE_PX, PIXEL_MM)[:, None])


def _normalized(field: np.ndarray) -> np.ndarray:
  field = field - field.mean()
  return field / max(float(field.std()), 1e-12)


def _rfft2(field: np.ndarray) -> np.ndarray:
  return scipy.fft.rfft2(field, workers=-1)


def _irfft2(spectrum: np.ndarray) -> np.ndarray:
  return scipy.fft.irfft2(spectrum, s=(TILE_PX, TILE_PX), workers=-1)


def _spectral_noise(rng: np.random.Generator, spectrum) -> np.ndarray:
  """White noise shaped by `spectrum(fx, fy)`, zero mean and unit std."""
  white = rng.standard_normal((TILE_PX, TILE_PX), dtype=np.float32)
  fx, fy = _frequencies()
  return _normalized(_irfft2(_rfft2(white) * spectrum(fx, fy)))


def _lowpass_noise(rng: np.random.Generator, scale_mm: float) -> np.ndarray:
  sigma = 1.0 / (2 * math.pi * scale_mm)
  return _spectral_noise(rng, lambda fx, fy: np.exp(-(fx**2 + fy**2) /
                                                    (2 * sigma**2)))


def _gaussian_blur(field: np.ndarray, sigma_mm: float) -> np.ndarray:
  """Periodic Gaussian blur of a tile field."""
  if sigma_mm <= 0:
    return field
  fx, fy = _frequencies()
  transfer = np.exp(-2 * (math.pi * sigma_mm)**2 * (fx**2 + fy**2))
  return _irfft2(_rfft2(field) * transfer)


def _lattice_count(period_mm: float, even: bool = False) -> int:
  count = max(1, round(TILE_MM / period_mm))
  if even and count % 2:
    count += 1
  return count


def _lattice(rng: np.random.Generator, period_mm: float, jitter: float,
             hexagonal: bool = False, row_scale: float = 1.0) -> np.ndarray:
  """Jittered lattice points on the tile, (N, 2) as (x, y) in mm."""
  cols = _lattice_count(period_mm)
  rows = _lattice_count(period_mm * row_scale * (math.sqrt(3) / 2 if hexagonal
                                                 else 1.0), even=hexagonal)
  dx, dy = TILE_MM / cols, TILE_MM / rows
  j, i = np.meshgrid(np.arange(cols), np.arange(rows))
  x = (j + 0.5 * (i % 2) * hexagonal) * dx
  y = i * dy
  points = np.stack([x.ravel(), y.ravel()], axis=1)
  points += rng.uniform(-jitter, jitter, points.shape) * np.array([dx, dy])
  return points % TILE_MM


def _splat(points_mm: np.ndarray, weights: np.ndarray,
           kernel: np.ndarray) -> np.ndarray:
  """Sum of `kernel` (centred at the tile origin) placed at each point."""
  impulses = np.zeros((TILE_PX, TILE_PX))
  idx = np.round(points_mm / PIXEL_MM).astype(int) % TILE_PX
  np.add.at(impulses, (idx[:, 1], idx[:, 0]), weights)
  return _irfft2(_rfft2(impulses) * _rfft2(kernel))


def _rotate(dx, dy, degrees):
  t = math.radians(degrees)
  return dx * math.cos(t) + dy * math.sin(t), -dx * math.sin(t) + dy * math.cos(t)


# ----------------------------------------------------------------------------
# Relief families: each returns a structure field with peak-to-valley 1.


def _unit_range(field: np.ndarray) -> np.ndarray:
  low, high = np.percentile(field, [0.5, 99.5])
  return (field - low) / max(high - low, 1e-12)


def _loops(rng, relief) -> np.ndarray:
  dx, dy = _offsets_mm()
  p = relief.period
  out = np.zeros((TILE_PX, TILE_PX))
  aspect = 2.0 if relief.shape == "long" else 1.3
  for _ in range(4):  # loops of four orientations, each a lattice of its own
    angle = rng.uniform(0, 180)
    u, v = _rotate(dx, dy, angle)
    r = np.sqrt(u**2 + (v / aspect)**2)
    kernel = np.exp(-((r - 0.3 * p) / (0.1 * p))**2)
    points = _lattice(rng, p * 1.25, max(relief.jitter, 0.3))
    out += _splat(points, rng.uniform(0.6, 1.0, len(points)), kernel)
  return _unit_range(np.tanh(out / np.percentile(out, 90)))


def _clumps(rng, relief) -> np.ndarray:
  return _unit_range(_lowpass_noise(rng, relief.period / 4))


def _weave(rng, relief) -> np.ndarray:
  x, y = _positions_mm()
  block = 2 if relief.shape == "basket" else 1
  count = _lattice_count(relief.period, even=True)
  count += (-count) % (2 * block)
  p = TILE_MM / count
  u, v = x / p, y / p
  tube = lambda f: np.sqrt(np.clip(1 - (2 * (f % 1) - 1)**2, 0, 1))  # noqa: E731
  col, row = np.floor(u / block), np.floor(v / block)
  warp = tube(u) * (0.7 + 0.3 * np.cos(math.pi * ((v / block) - 0.5 - col)))
  weft = tube(v) * (0.7 - 0.3 * np.cos(math.pi * ((u / block) - 0.5 - row)))
  return _unit_range(np.maximum(warp, weft))


def _knit(rng, relief) -> np.ndarray:
  dx, dy = _offsets_mm()
  p = relief.period
  kernel = np.zeros((TILE_PX, TILE_PX))
  for side in (-1, 1):  # the two legs of a V stitch
    u, v = _rotate(dx - side * 0.22 * p, dy, side * 25)
    kernel += np.exp(-(u / (0.13 * p))**2 - (v / (0.32 * p))**2)
  points = _lattice(rng, p, relief.jitter * 0.3, row_scale=0.7)
  return _unit_range(_splat(points, rng.uniform(0.8, 1.0, len(points)), kernel))


def _dots(rng, relief) -> np.ndarray:
  dx, dy = _offsets_mm()
  p = relief.period
  if relief.shape == "diamond":
    d = (np.abs(dx) + np.abs(dy)) / (0.45 * p)
    kernel = np.clip(1 - d, 0, None)**0.5
  else:
    r = np.hypot(dx, dy) / (0.36 * p)
    kernel = np.sqrt(np.clip(1 - r**2, 0, None))
  points = _lattice(rng, p, relief.jitter, hexagonal=relief.shape == "hex")
  weights = rng.uniform(1 - 0.3 * relief.jitter, 1.0, len(points))
  return _unit_range(_splat(points, weights, kernel))


def _pores(rng, relief) -> np.ndarray:
  f0 = 1.0 / relief.period
  noise = _spectral_noise(rng, lambda fx, fy: np.exp(
      -((np.hypot(fx, fy) - f0) / (0.5 * f0))**2))
  holes = 1 / (1 + np.exp(-(noise - 0.7) / 0.2))
  return _unit_range(0.15 * noise - holes)


def _ribs(rng, relief) -> np.ndarray:
  x, y = _positions_mm()
  count = _lattice_count(relief.period)
  p = TILE_MM / count
  wobble = _lowpass_noise(rng, 6.0)[0:1, :]  # the ridges meander along x
  phase = (y + 0.08 * p * wobble) / p
  return _unit_range((0.5 + 0.5 * np.cos(2 * math.pi * phase))**1.5)


def _smooth(rng, relief) -> np.ndarray:
  base = _clumps(rng, dataclasses.replace(relief, period=relief.period * 2))
  if relief.shape == "diamond":  # an embossed diamond grid
    base = 0.3 * base + _dots(rng, relief)
  return _unit_range(base)


_FAMILY_GENERATORS = {
    "loops": _loops, "fibres": _clumps, "weave": _weave, "knit": _knit,
    "dots": _dots, "pores": _pores, "ribs": _ribs, "smooth": _smooth,
}


def _fibre_layer(rng, relief) -> np.ndarray:
  """Thin strands: ridged anisotropic noise along a few directions, in [0, 1]."""
  directions = 1 + round(5 * relief.curl)
  strands = np.zeros((TILE_PX, TILE_PX))
  width = 0.08  # mm
  for k in range(directions):
    # In the material's own frame: straight fibres lie along the stroke;
    # the view turns the frame by `relief.orientation`.
    angle = math.radians(90 + relief.curl * (rng.uniform(-90, 90)
                                             + k * 180 / directions))
    ux, uy = math.cos(angle), math.sin(angle)
    sigma_along = 1 / (2 * math.pi * relief.fibre_length / 3)
    sigma_across = 1 / (2 * math.pi * width)
    noise = _spectral_noise(rng, lambda fx, fy: np.exp(
        -0.5 * ((fx * ux + fy * uy) / sigma_along)**2
        - 0.5 * ((-fx * uy + fy * ux) / sigma_across)**2))
    strands = np.maximum(strands, np.clip(1 - np.abs(noise) / 0.35, 0, 1))
  return strands


def _albedo(rng, material: Material, structure01: np.ndarray,
            fibres01: np.ndarray) -> np.ndarray:
  look = material.appearance
  hue, sat, val = look.color
  hue_field = (hue + look.hue_variation * 0.5 * _lowpass_noise(rng, 3.0)) % 1.0
  hsv = np.stack([hue_field * 360.0, np.full_like(hue_field, sat),
                  np.full_like(hue_field, val)], axis=-1).astype(np.float32)
  if look.print_color is not None:  # coloured dots, e.g. gloves' grip
    mask = structure01 > 0.55
    hsv[..., 0] = np.where(mask, look.print_color * 360.0, hsv[..., 0])
    hsv[..., 1] = np.where(mask, 0.8, hsv[..., 1])
    hsv[..., 2] = np.where(mask, min(1.0, val * 1.05), hsv[..., 2])
  rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
  brightness = 1 + look.mottle * _lowpass_noise(rng, 1.0)
  brightness *= 1 + 0.25 * fibres01  # fibre tips catch more light
  if look.print == "tatami":  # woven reeds printed on flat paper
    x, y = _positions_mm()
    reed = np.abs(np.sin(math.pi * y / (TILE_MM / 56)))**0.3  # dark seams
    grain = _spectral_noise(rng, lambda fx, fy: np.exp(
        -0.5 * (fx / 0.3)**2 - 0.5 * (fy / 5.0)**2))  # streaks along reeds
    binding = np.cos(2 * math.pi * x / (TILE_MM / 4)) > 0.97
    brightness *= np.where(binding, 0.3,
                           np.clip(0.2 + 0.7 * reed + 0.3 * grain, 0.05, 1.2))
  rgb = rgb * brightness[..., None]
  return np.clip(rgb, 0, 1).astype(np.float32)


def make_surface(material: Material, seed: int | Sequence[int]) -> Surface:
  """Generates a material's tile (deterministic per seed)."""
  rng = np.random.default_rng(seed)
  relief = material.relief
  unit = _FAMILY_GENERATORS[relief.family](rng, relief)
  waviness = _lowpass_noise(rng, 8.0) * (0.01 + 0.03 * relief.amplitude)
  structure = relief.amplitude * unit + waviness
  fibres01 = (_fibre_layer(rng, relief) if relief.fibres > 0
              else np.zeros_like(structure))
  fibres = relief.fibres * fibres01
  albedo = _albedo(rng, material, unit, fibres01)
  backing = (0.45 + 0.03 * _lowpass_noise(rng, 0.3)
             if material.appearance.transparency > 0 else None)
  as32 = lambda x: None if x is None else np.ascontiguousarray(  # noqa: E731
      x, dtype=np.float32)
  return Surface(as32(structure), as32(fibres), as32(structure + fibres),
                 as32(albedo), as32(backing))


# ----------------------------------------------------------------------------
# Trials: where the camera and the stroke are.


@dataclasses.dataclass(frozen=True)
class View:
  """Where a trial happens on the tile.

  Attributes:
    center: (x, y) in mm of the image centre, where the stroke starts.
    angle: rotation of the material against the rig, in degrees.
  """
  center: tuple[float, float]
  angle: float


def trial_view(material: Material, rng: np.random.Generator) -> View:
  """A random position and a small rotation on top of the material's own."""
  return View(center=(float(rng.uniform(0, TILE_MM)),
                      float(rng.uniform(0, TILE_MM))),
              angle=material.relief.orientation + float(rng.uniform(-8, 8)))


def _tile_maps(x_mm: np.ndarray,
               y_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Surface coordinates in mm -> remap's pixel maps into the periodic tile."""
  return ((np.asarray(x_mm) / PIXEL_MM % TILE_PX).astype(np.float32),
          (np.asarray(y_mm) / PIXEL_MM % TILE_PX).astype(np.float32))


def _sample(field: np.ndarray, maps: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
  """Bilinear samples of a periodic float32 tile field (any channels)."""
  return cv2.remap(field, maps[0], maps[1], cv2.INTER_LINEAR,
                   borderMode=cv2.BORDER_WRAP)


def _to_surface(view: View, x: np.ndarray, y: np.ndarray):
  """Rig coordinates (mm from the stroke start; y along the stroke) -> tile mm."""
  t = math.radians(view.angle)
  c, s = math.cos(t), math.sin(t)
  return view.center[0] + c * x - s * y, view.center[1] + s * x + c * y


# ----------------------------------------------------------------------------
# Camera.


def render_image(surface: Surface, material: Material, view: View,
                 rng: np.random.Generator) -> np.ndarray:
  """The webcam image of a trial: (480, 640, 3) uint8 RGB."""
  rows, cols = IMAGE_SHAPE
  x = (np.arange(cols) - (cols - 1) / 2) * PIXEL_MM
  y = (np.arange(rows) - (rows - 1) / 2) * PIXEL_MM
  sx, sy = _to_surface(view, *np.meshgrid(x, y))
  maps = _tile_maps(sx, sy)
  height = _sample(surface.height, maps)
  albedo = _sample(surface.albedo, maps)
  look = material.appearance

  gy, gx = np.gradient(height, PIXEL_MM)
  normal = np.stack([-gx, -gy, np.ones_like(gx)], axis=-1)
  normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
  azimuth = rng.uniform(0, 2 * math.pi)
  elevation = math.radians(rng.uniform(30, 70))
  light = np.array([math.cos(elevation) * math.cos(azimuth),
                    math.cos(elevation) * math.sin(azimuth),
                    math.sin(elevation)])
  strength = rng.uniform(0.6, 1.3)
  ambient = rng.uniform(0.15, 0.3)
  # The light falls off across the image, from a random side.
  ramp = (np.cos(azimuth) * x[None, :] + np.sin(azimuth) * y[:, None]) / 20.0
  strength_map = strength * (1 + 0.15 * ramp)

  diffuse = np.clip(normal @ light, 0, None)
  cavity = cv2.GaussianBlur(height, (0, 0), 0.5 / PIXEL_MM) - height
  occlusion = np.clip(1 - 1.2 * np.clip(cavity, 0, None), 0.3, 1)
  halfway = light + np.array([0.0, 0.0, 1.0])
  halfway /= np.linalg.norm(halfway)
  specular = np.clip(normal @ halfway, 0, None)**60 * look.gloss

  shaded = albedo * ((ambient + strength_map * diffuse) * occlusion)[..., None]
  if surface.backing is not None:
    # The plate behind, seen through the relief and displaced by refraction.
    plate = _sample(surface.backing, _tile_maps(sx + 0.3 * gx, sy + 0.3 * gy))
    behind = plate * (ambient + strength_map * light[2])
    shaded = ((1 - look.transparency) * shaded
              + look.transparency * behind[..., None])
  linear = shaded + (strength_map * specular)[..., None]

  linear = cv2.GaussianBlur(linear.astype(np.float32), (0, 0),
                            rng.uniform(0.5, 1.1))
  radius2 = (x[None, :]**2 + y[:, None]**2) / (16.0**2)
  linear *= (1 - 0.25 * radius2)[..., None]
  linear = np.clip(linear, 0, None)
  noise = rng.standard_normal(linear.shape) * np.sqrt(0.0004 * linear +
                                                      0.004**2)
  encoded = np.clip(linear + noise, 0, 1) ** (1 / 2.2)
  return np.round(encoded * 255).astype(np.uint8)


# ----------------------------------------------------------------------------
# Tactile sensor.


@dataclasses.dataclass(frozen=True)
class Sensor:
  """One uSkin sensor's fixed traits (the same sensor records every trial).

  Attributes:
    offsets: (16, 3) counts at rest.
    gains: (16, 3) counts per newton for x, y, z.
    recess: (16,) mm each taxel sits back from the pad's plane.
    cross: (16, 3) cross-axis coupling: x from y shear, z from y shear, x
      from z.
  """
  offsets: np.ndarray
  gains: np.ndarray
  recess: np.ndarray
  cross: np.ndarray


def make_sensor(seed: int | Sequence[int]) -> Sensor:
  rng = np.random.default_rng(seed)
  taxels = TAXEL_GRID[0] * TAXEL_GRID[1]
  gains = np.stack([rng.uniform(3500, 5000, taxels),
                    rng.uniform(3500, 5000, taxels),
                    rng.uniform(2500, 3500, taxels)], axis=1)
  rows, cols = np.divmod(np.arange(taxels), TAXEL_GRID[1])
  edge = (np.abs(rows - 1.5) + np.abs(cols - 1.5)) / 3  # 0 centre .. 1 corner
  return Sensor(offsets=rng.uniform(22000, 42000, (taxels, 3)),
                gains=gains,
                recess=0.06 * edge + rng.uniform(0, 0.02, taxels),
                cross=rng.normal(0, [0.03, 0.05, 0.03], (taxels, 3)))


def conformity(stiffness: float) -> float:
  """Fraction of the relief a surface keeps under the pad (soft ones conform)."""
  return stiffness / (stiffness + CONFORM_STIFFNESS)


@dataclasses.dataclass(frozen=True)
class FeltRelief:
  """The relief as the taxels feel it, with its slopes: (TILE_PX, TILE_PX, 3)
  float32 of height (mm), d/dx and d/dy (mm per mm)."""
  fields: np.ndarray


def felt_relief(surface: Surface, material: Material) -> FeltRelief:
  """The relief the taxels feel: smoothed by the cover and the surface's give."""
  keep = conformity(material.stiffness)
  sigma = math.hypot(SKIN_SMOOTHING_MM, 0.5 * (1 - keep))
  relief = surface.structure + FIBRE_FELT_FRACTION * surface.fibres
  felt = keep * _gaussian_blur(relief - relief.mean(), sigma)
  gy, gx = np.gradient(felt, PIXEL_MM)
  return FeltRelief(np.ascontiguousarray(np.stack([felt, gx, gy], axis=-1),
                                         dtype=np.float32))


def _lowpass_series(rng, steps: int, width: float) -> np.ndarray:
  """Unit-std noise smoothed over about `width` steps."""
  noise = rng.standard_normal(steps + 8 * int(width))
  kernel = np.exp(-0.5 * (np.arange(-4 * int(width), 4 * int(width) + 1)
                          / width)**2)
  smooth = np.convolve(noise, kernel, mode="valid")[:steps]
  return smooth / max(float(smooth.std()), 1e-12)


def _preload_depth(stiffness: np.ndarray, heights: np.ndarray,
                   force: float) -> float:
  """Depth d at which sum_i k * max(0, d + h_i) equals `force` (bisection)."""
  low, high = -heights.max(), -heights.min() + force / stiffness.min()
  for _ in range(60):
    mid = (low + high) / 2
    if np.sum(stiffness * np.clip(mid + heights, 0, None)) < force:
      low = mid
    else:
      high = mid
  return (low + high) / 2


def record_tactile(felt: FeltRelief, material: Material, sensor: Sensor,
                   view: View, rng: np.random.Generator) -> np.ndarray:
  """A trial's raw recording: (950, 16, 3) uint16 counts, x/y shear, z pressure."""
  steps = RECORDING_STEPS
  taxels = TAXEL_GRID[0] * TAXEL_GRID[1]
  t = np.arange(steps) / SAMPLE_RATE_HZ
  moving = np.clip(t - CALIBRATION_STEPS / SAMPLE_RATE_HZ, 0, None)
  # The robot ramps up to speed over 0.1 s.
  travel = STROKE_SPEED_MM_S * np.where(moving < 0.1, moving**2 / 0.2,
                                        moving - 0.05)
  rows, cols = np.divmod(np.arange(taxels), TAXEL_GRID[1])
  tx = (cols - (TAXEL_GRID[1] - 1) / 2) * TAXEL_PITCH_MM
  ty = (rows - (TAXEL_GRID[0] - 1) / 2) * TAXEL_PITCH_MM
  rig_x = np.broadcast_to(tx[None, :], (steps, taxels))
  rig_y = ty[None, :] + travel[:, None]
  height, gx, gy = np.moveaxis(
      _sample(felt.fields, _tile_maps(*_to_surface(view, rig_x, rig_y))), -1, 0)
  angle = math.radians(view.angle)
  along = -math.sin(angle) * gx + math.cos(angle) * gy
  across = math.cos(angle) * gx + math.sin(angle) * gy

  # Normal force per taxel: series springs, contact lost where it lifts off.
  k_pad = (SKIN_STIFFNESS * material.stiffness
           / (SKIN_STIFFNESS + material.stiffness))
  k_taxel = np.full(taxels, k_pad / taxels)
  tilt = rng.normal(0, 0.01, 2)  # mm per mm of plate tilt, along y and x
  wobble = 0.003 * _lowpass_series(rng, steps, 60)
  error = (tilt[0] * travel[:, None] + tilt[1] * tx[None, :]
           + wobble[:, None])
  surface = height - sensor.recess[None, :]
  depth = _preload_depth(k_taxel, surface[0], PRESS_FORCE_N)
  normal = k_taxel * np.clip(depth + surface + error, 0, None)
  total = normal.sum(axis=1)

  # Shear: spring-slider with stick-slip at the start of the stroke.
  mu_s, mu_k = material.friction_static, material.friction_kinetic
  stretch = SKIN_SHEAR_STIFFNESS * travel
  limit = mu_s * total
  slipped = np.cumsum(stretch >= limit) > 0
  first = int(np.argmax(slipped)) if slipped.any() else steps
  since = np.clip(t - t[min(first, steps - 1)], 0, None)
  ring = (mu_s - mu_k) * np.exp(-since / 0.3) * np.cos(2 * math.pi * since /
                                                       0.45)
  jitter = 0.08 * (mu_s - mu_k + 0.05) * _lowpass_series(rng, steps, 3)
  shear = np.where(slipped, (mu_k + ring + jitter) * total, stretch)
  share = normal / np.maximum(total[:, None], 1e-9)
  y_force = shear[:, None] * share + SLOPE_SHEAR * normal * np.clip(along, -2, 2)
  x_force = SLOPE_SHEAR * normal * np.clip(across, -2, 2) + 0.005 * (
      _lowpass_series(rng, steps, 30)[:, None])
  force = np.stack([x_force + sensor.cross[:, 0] * y_force, y_force,
                    normal + sensor.cross[:, 1] * y_force], axis=-1)

  drift = (rng.normal(0, 25, (1, taxels, 3)) * (t / t[-1])[:, None, None]
           + 8 * np.stack([_lowpass_series(rng, steps, 100)
                           for _ in range(taxels * 3)], axis=1).reshape(
                               steps, taxels, 3))
  noise = rng.normal(0, 1, (steps, taxels, 3)) * np.array([4.0, 4.0, 5.0])
  offsets = sensor.offsets + rng.normal(0, 100, (taxels, 3))
  counts = offsets + sensor.gains * force + drift + noise
  return np.clip(np.round(counts), 0, 65535).astype(np.uint16)


# ----------------------------------------------------------------------------
# Ground truth.


def _stroke_profiles(field: np.ndarray, material: Material, count: int = 64,
                     length_mm: float = 40.0) -> np.ndarray:
  """Profiles of a tile field along the stroke direction, (count, samples)."""
  samples = int(length_mm / PIXEL_MM)
  view = View(center=(0.0, 0.0), angle=material.relief.orientation)
  x = np.linspace(0, TILE_MM, count, endpoint=False)[:, None]
  y = np.arange(samples)[None, :] * PIXEL_MM + x * 0.37  # spread the starts
  sx, sy = _to_surface(view, np.broadcast_to(x, (count, samples)), y)
  return _sample(np.asarray(field, np.float32),
                 _tile_maps(sx, sy)).astype(np.float64)


def _peak_count(profile: np.ndarray, band: float) -> int:
  """Peaks that rise above +band after the profile was below -band (RPc)."""
  count, armed = 0, False
  for value in profile:
    if value < -band:
      armed = True
    elif value > band and armed:
      count += 1
      armed = False
  return count


def ground_truth(surface: Surface, material: Material) -> dict[str, float]:
  """A material's properties in `PROPERTY_UNITS`, measured on its structure."""
  short = 0.1874 * ROUGHNESS_SHORT_CUTOFF_MM  # ISO 16610 Gaussian filter sigma
  long = 0.1874 * ROUGHNESS_LONG_CUTOFF_MM
  structure = surface.structure.astype(np.float64)
  band = _gaussian_blur(structure, short) - _gaussian_blur(structure, long)
  profiles = _stroke_profiles(band, material)
  length_cm = profiles.shape[1] * PIXEL_MM / 10
  peaks = np.mean([_peak_count(p, PEAK_BAND_MM) for p in profiles])
  spectrum = np.abs(np.fft.rfft(profiles - profiles.mean(axis=1, keepdims=True),
                                axis=1))**2
  freqs = np.fft.rfftfreq(profiles.shape[1], PIXEL_MM)
  valid = freqs > 1 / ROUGHNESS_LONG_CUTOFF_MM
  dominant = freqs[valid][np.argmax(spectrum.mean(axis=0)[valid])]
  return {
      "roughness": float(peaks / length_cm),
      "hardness": float(material.stiffness),
      "friction": float(material.friction_static),
      "relief_amplitude": float(profiles.std()),
      "relief_frequency": float(dominant),
      "friction_kinetic": float(material.friction_kinetic),
  }


# ----------------------------------------------------------------------------
# A whole material.


@dataclasses.dataclass(frozen=True)
class Trial:
  image: np.ndarray  # (480, 640, 3) uint8 RGB
  tactile: np.ndarray  # (950, 16, 3) uint16 counts


def simulate_material(material: Material, num_trials: int,
                      seed: int) -> tuple[list[Trial], dict[str, float]]:
  """All trials of one material and its ground truth; deterministic per seed."""
  surface = make_surface(material, (seed, material.id, 0))
  felt = felt_relief(surface, material)
  sensor = make_sensor((seed, 0))
  trials = []
  for trial in range(num_trials):
    image, view, rng = _photograph(surface, material, seed, trial)
    tactile = record_tactile(felt, material, sensor, view, rng)
    trials.append(Trial(image, tactile))
  return trials, ground_truth(surface, material)


def _photograph(surface: Surface, material: Material, seed: int, trial: int
                ) -> tuple[np.ndarray, View, np.random.Generator]:
  """A trial's image, its view, and its generator, left where the stroke's
  draws begin."""
  rng = np.random.default_rng((seed, material.id, 1, trial))
  view = trial_view(material, rng)
  return render_image(surface, material, view, rng), view, rng


def render_trials(material: Material, trials: Sequence[int],
                  seed: int) -> list[np.ndarray]:
  """The camera images of `simulate_material(material, ..., seed)`'s trials
  `trials`, without their recordings.

  The tile, views, light and noise are drawn from the same seeds, so a
  material whose looks are changed (`vtl.data.materials.with_parameter`)
  is photographed in the same trials as the one the dataset holds:
  what changes in its images is the change's doing alone.
  """
  surface = make_surface(material, (seed, material.id, 0))
  return [_photograph(surface, material, seed, t)[0] for t in trials]

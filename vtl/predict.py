"""How a surface will feel, from a photo: a trained run applied to new images.

    python -m vtl.predict --workdir runs/default photo.jpg tiles.png
    python -m vtl.predict --workdir runs/default --video stroke.mp4 --fps 2
    python -m vtl.predict --workdir runs/default --camera 0 --fps 5 --frames 100
    python -m vtl.predict ... --format csv --output out.csv --plot figures/
    python -m vtl.predict --workdir runs/default --benchmark

From Python (or a notebook)::

    from vtl import predict
    predictor = predict.Predictor.load("runs/default")
    [estimate] = predictor.predict([predict.read_image("photo.jpg")])
    estimate.properties["roughness"].mean, estimate.properties["roughness"].std

Everything comes from the run's workdir and nothing else: its config.json
(the preprocessing and the network), members.json (each member's tactile
scale and known materials), its checkpoint (each member's best parameters
and batch statistics) and predictor.json, which the latent-space evaluation
(`vtl.evaluate`) writes: every member's ridge probes from latents to the
tactile properties, fitted on its known materials, and the known materials'
latents.

An image goes through the training preprocessing (`vtl.data.files` decoding,
`preprocess.edge_image` with the run's edge settings, 200x200 crops rotated
as in training, resized to the network's input and quantised as the dataset
stores them); its latent is the mean over its crops, as a material's latent
is the mean over its trials' crops. Each member estimates the properties
with its own probe; the estimate is their mean, its uncertainty their
standard deviation (ddof 1): where the members, trained on other seeds and
other known materials, disagree, the estimate is not to be trusted.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import json
import logging
import pathlib
import sys
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence

import jax
import ml_collections
import numpy as np

from vtl import configuration
from vtl import distributed
from vtl import ensemble as ensemble_lib
from vtl import errors
from vtl import metrics
from vtl import preprocess
from vtl import properties as properties_lib
from vtl import rundir
from vtl import runtime
from vtl.data import files
from vtl.ensemble import Ensemble
from vtl.ensemble import Member
from vtl.rundir import PredictorNotFoundError

log = logging.getLogger("vtl")

# Crop geometry of predictions: the dataset's crop seed with this stream, so
# an image of a given size always gets the same crops.
_CROP_STREAM = 7_100_000
FORMATS = ("jsonl", "csv")


# An image is far from every known material when, for the median member,
# its latent's distance to the nearest known material's latent exceeds this
# many times the largest of the known materials' distances to their own
# nearest known neighbour (`Predictor.novelty`; docs/design.md has the
# measurements it was chosen on).
FAR_FROM_KNOWN = 3.0
# A member's estimate is out of range when, in the property's fit space, it
# lies outside the range of the known materials it was fitted on widened by
# this fraction of the range's width on each side (a material at the edge
# of the range is estimated a little beyond it from one image's crops).
OUT_OF_RANGE_MARGIN = 0.25
# An image has no texture when its crops' mean edge energy
# (`preprocess.edge_energy`) is below this fraction of the least textured
# known material's (`Predictor.texture`).
NO_TEXTURE = 0.2


@dataclasses.dataclass(frozen=True)
class PropertyModel:
  """One reference's properties and every member's probe for them.

  Attributes:
    values: (M, P) the dataset's materials' values, in `units`.
    probes: one per member, predicting in fit space.
    transforms: P fit spaces (`vtl.properties.Transform`): a probe's
      prediction y estimates ``transforms[p].inverse(y)``.
    known_low, known_high: (E, P) per member, the range of the values of the
      known materials its probe was fitted on.
  """
  name: str
  property_names: tuple[str, ...]
  units: Mapping[str, str]
  values: np.ndarray
  probes: tuple[metrics.Probe, ...]
  transforms: tuple[properties_lib.Transform, ...]
  known_low: np.ndarray
  known_high: np.ndarray


@dataclasses.dataclass(frozen=True)
class PropertyEstimate:
  """An estimated property: mean and std over the members, each member's.

  out_of_range: per member, whether its estimate lies outside the range of
  the known materials it was fitted on (`PropertyModel.known_low/high`,
  widened by `OUT_OF_RANGE_MARGIN`); `flagged` when any member's does.
  """
  mean: float
  std: float
  per_member: tuple[float, ...]
  unit: str
  out_of_range: tuple[bool, ...] = ()

  @property
  def flagged(self) -> bool:
    return any(self.out_of_range)


@dataclasses.dataclass(frozen=True)
class Neighbour:
  """A known material near an image in latent space.

  distance: mean over the members that trained on the material of the
  Euclidean distance between latents standardised by each member's known
  materials (in stds); members: how many members trained on it.
  """
  material_id: int
  name: str
  distance: float
  members: int


@dataclasses.dataclass(frozen=True)
class Estimate:
  """What the ensemble says of one image.

  Attributes:
    source: file name, or file#frame for a video, camera:INDEX#frame.
    latents: (E, U) each member's latent (mean over the image's crops).
    properties: {name: PropertyEstimate} in the reference's units.
    reference: which reference the properties estimate.
    nearest: the nearest known materials, nearest first.
    tactile: (E, L, taxels, channels) each member's decoded tactile target in
      sensor counts (the sequence's 3 axes, or its envelope's 6 channels:
      `tactile_channels`), or None.
    warnings: what was done to the image, and why an estimate is not to be
      trusted, in words (the flags below among them).
    time_s: the frame's time in a video or since a camera opened.
    novelty: per member (E,), the latent's distance to the nearest known
      material over the known materials' spread (`Predictor.novelty`).
    far_from_known: the median member's novelty exceeds `FAR_FROM_KNOWN`.
    edge_energy: the image's crops' mean `preprocess.edge_energy`.
    no_texture: it is below `NO_TEXTURE` times the least textured known
      material's.
    tactile_channels: the names of `tactile`'s channels.
  """
  source: str
  latents: np.ndarray
  properties: Mapping[str, PropertyEstimate]
  reference: str
  nearest: tuple[Neighbour, ...]
  tactile: np.ndarray | None = None
  warnings: tuple[str, ...] = ()
  time_s: float | None = None
  novelty: tuple[float, ...] = ()
  far_from_known: bool = False
  edge_energy: float | None = None
  no_texture: bool = False
  tactile_channels: tuple[str, ...] = preprocess.AXIS_NAMES

  @property
  def out_of_range(self) -> tuple[str, ...]:
    """The properties whose estimate is flagged out of the known range."""
    return tuple(n for n, p in self.properties.items() if p.flagged)

  @property
  def latent_mean(self) -> np.ndarray:
    return self.latents.mean(axis=0)

  @property
  def latent_std(self) -> np.ndarray:
    return _std(self.latents)

  def to_json(self) -> dict:
    out = {"source": self.source, "reference": self.reference,
           "latent": {"mean": self.latent_mean.tolist(),
                      "std": self.latent_std.tolist(),
                      "per_member": self.latents.tolist()},
           "properties": {name: dataclasses.asdict(p)
                          for name, p in self.properties.items()},
           "nearest_known": [dataclasses.asdict(n) for n in self.nearest],
           "flags": {"out_of_range": list(self.out_of_range),
                     "far_from_known": self.far_from_known,
                     "no_texture": self.no_texture},
           "novelty": list(self.novelty), "edge_energy": self.edge_energy,
           "warnings": list(self.warnings)}
    if self.time_s is not None:
      out["time_s"] = self.time_s
    if self.tactile is not None:
      out["tactile"] = {"unit": "counts",
                        "channels": list(self.tactile_channels),
                        "mean": self.tactile.mean(axis=0).tolist(),
                        "std": _std(self.tactile).tolist()}
    return out

  def csv_row(self) -> dict:
    row = {"source": self.source, "time_s": self.time_s, "reference": self.reference}
    for u, (m, s) in enumerate(zip(self.latent_mean, self.latent_std)):
      row[f"z{u + 1}"], row[f"z{u + 1}_std"] = m, s
    for name, p in self.properties.items():
      row[name], row[f"{name}_std"] = p.mean, p.std
      row[f"{name}_out_of_range"] = p.flagged
    for k, n in enumerate(self.nearest):
      row[f"nearest_{k + 1}"] = f"{n.material_id} {n.name}"
      row[f"nearest_{k + 1}_distance"] = n.distance
    row["far_from_known"] = self.far_from_known
    row["novelty"] = float(np.median(self.novelty)) if self.novelty else None
    row["no_texture"] = self.no_texture
    row["edge_energy"] = self.edge_energy
    row["warnings"] = "; ".join(self.warnings)
    return row


def _std(x: np.ndarray) -> np.ndarray:
  """Std over the members (axis 0), ddof 1; 0 for a single member."""
  return x.std(axis=0, ddof=1) if len(x) > 1 else np.zeros(x.shape[1:])


# ----------------------------------------------------------------------------
# Images and frames.


def read_image(path: str | pathlib.Path) -> np.ndarray:
  """An image file (PNG, JPEG, BMP; colour or grey) -> (H, W, 3) uint8 RGB,
  decoded as the datasets decode theirs.

  Raises:
    vtl.data.files.DataError: the file is missing or not a readable image.
  """
  return files.read_image(path)


# ----------------------------------------------------------------------------
# The predictor.


@dataclasses.dataclass
class Predictor:
  """A finished run's ensemble, ready for new images (`Predictor.load`).

  Attributes:
    workdir: the run's directory.
    config: its config.
    members: who each member is (seed, split, tactile scale, known materials).
    ensemble: the jitted network over the members.
    params, batch_stats: every member's best parameters.
    material_ids, material_names: the dataset's M materials.
    latents: (E, M, U) the materials' latents, per member.
    known: (E, M) bool, the materials each member trained on.
    references: {name: PropertyModel}; `headline` is the default.
    epochs_done: epochs of the checkpoint.
    edge_energy: (M,) each material's mean crop edge energy.
  """
  workdir: pathlib.Path
  config: ml_collections.ConfigDict
  members: list[rundir.MemberRecord]
  ensemble: Ensemble
  params: object
  batch_stats: object
  material_ids: np.ndarray
  material_names: tuple[str, ...]
  latents: np.ndarray
  known: np.ndarray
  references: Mapping[str, PropertyModel]
  headline: str
  epochs_done: int
  edge_energy: np.ndarray

  @classmethod
  def load(cls, workdir: str | pathlib.Path) -> Predictor:
    """Reads a finished, evaluated run from `workdir`; writes nothing.

    Raises:
      vtl.rundir.RunNotFoundError: no run or no checkpoint there.
      PredictorNotFoundError: the run cannot predict (not a visuo-tactile
        run; no predictor.json; probes from another checkpoint).
    """
    runtime.apply_xla_flags()
    run_dir = rundir.RunDir(workdir)
    workdir = run_dir.path
    config = run_dir.read_config()
    configuration.validate(config)
    if config.model.name != "visuo_tactile":
      raise PredictorNotFoundError(
          f"{workdir} trains {config.model.name}, which needs tactile input; "
          "prediction from images needs a visuo_tactile run")
    member_records = run_dir.read_members()
    record = run_dir.read_predictor()
    ensemble = ensemble_lib.from_config(config)
    # Reads only: a damaged latest checkpoint stays where it is.
    state, damaged = run_dir.restore_state(
        ensemble, Member.placeholders(len(member_records)))
    epochs_done = int(distributed.to_host(state.epoch)[0])
    fitted_on = [d for d in damaged if d.step == record["epochs_done"]]
    if fitted_on:
      raise PredictorNotFoundError(
          f"{run_dir.path / rundir.PREDICTOR_FILE}'s probes belong to the "
          f"checkpoint of epoch {fitted_on[0].step}, which is damaged "
          f"({fitted_on[0].file}: {fitted_on[0].error}); re-run python -m "
          f"vtl.evaluate --workdir {workdir} to set it aside and refit them "
          f"on the intact checkpoint of epoch {epochs_done}")
    if epochs_done != record["epochs_done"]:
      raise PredictorNotFoundError(
          f"{run_dir.path / rundir.PREDICTOR_FILE} was fitted on the "
          f"checkpoint of epoch {record['epochs_done']}, but the run's latest "
          f"checkpoint is of epoch {epochs_done}; refit it with python -m "
          f"vtl.evaluate --workdir {workdir}")
    known = np.asarray(record["known"], bool)
    references = {}
    for name, ref in record["references"].items():
      values = np.asarray(ref["values"], np.float64)
      references[name] = PropertyModel(
          name, tuple(ref["properties"]), dict(ref["units"]), values,
          tuple(rundir.predictor_probes(record, name)),
          rundir.predictor_transforms(record, name),
          np.stack([values[k].min(axis=0) for k in known]),
          np.stack([values[k].max(axis=0) for k in known]))
    return cls(workdir, config, member_records, ensemble, state.best_params,
               state.best_batch_stats,
               np.asarray(record["materials"]["ids"], np.int64),
               tuple(record["materials"]["names"]),
               np.asarray(record["latents"], np.float64), known, references,
               record["headline_reference"], epochs_done,
               np.asarray(record["edge_energy"], np.float64))

  # -- preprocessing ---------------------------------------------------------

  @property
  def num_crops(self) -> int:
    """Crops per image by default: as many as a training trial has."""
    return int(self.config.data.crops.num_crops)

  def edge_map(self, image: np.ndarray) -> np.ndarray:
    """The run's edge operators on a `prepare`d image: (H, W, C) in [-1, 1],
    a channel per operator (`preprocess.edge_maps`)."""
    return preprocess.edge_maps(image, **dict(self.config.data.edges))

  def min_image_side(self, num_crops: int | None = None) -> int:
    """The smallest image side that takes `num_crops` crops without upscaling."""
    crops = self.config.data.crops
    num_crops = self.num_crops if num_crops is None else num_crops
    return preprocess.min_image_side(
        crops.size, 0.0 if num_crops == 1 else crops.max_rotation)

  def prepare(self, image: np.ndarray, num_crops: int | None = None,
              source: str = "image") -> tuple[np.ndarray, tuple[str, ...]]:
    """The image the edges are computed on: RGB without alpha, upscaled if
    smaller than `num_crops` crops need; and a note if it was."""
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[-1] == 4:
      image = image[..., :3]  # a PNG's alpha channel carries no texture
    need = self.min_image_side(num_crops)
    if image.ndim < 2 or not 0 < min(image.shape[:2]) < need:
      return image, ()
    note = (f"{source}: {image.shape[0]}x{image.shape[1]} pixels is smaller "
            f"than the {need}x{need} that its crops of "
            f"{self.config.data.crops.size} px need; upscaled (edges of an "
            "upscaled image are softer than the training images')")
    return preprocess.upscale(image, need), (note,)

  def crops(self, image: np.ndarray, num_crops: int | None = None,
            source: str = "image", seed: Sequence[int] | None = None
            ) -> tuple[np.ndarray, tuple[str, ...]]:
    """An image's network inputs and any warnings: `prepare`, then the
    dataset's own `preprocess.edge_crops` with the run's settings.

    Args:
      image: (H, W, 3) RGB or (H, W) grey; uint8, uint16 or float in [0, 1].
      num_crops: 1 for one unrotated crop at the centre; more for crops
        rotated and placed as in training (the dataset's crop seed, so the
        same for every image of a size); None: `num_crops`.
      source: the image's name, for warnings.
      seed: the rotated crops' seed (default: the dataset's crop seed and a
        stream of its own; (crop seed, material id, trial) gives a dataset
        trial's own crops).

    Returns:
      ((n, S, S, C) float32 edge crops in [-1, 1], warnings).
    """
    num_crops = self.num_crops if num_crops is None else int(num_crops)
    if num_crops < 1:
      raise errors.UsageError(f"num_crops must be >= 1, got {num_crops}")
    image, notes = self.prepare(image, num_crops, source)
    for note in notes:
      warnings.warn(note, stacklevel=3)
    crops = self.config.data.crops
    out = preprocess.edge_crops(
        image, seed if seed is not None else (crops.seed, _CROP_STREAM),
        num_crops, crops.size, crops.max_rotation, crops.resize,
        centre=num_crops == 1, **dict(self.config.data.edges))
    # Stored as the dataset stores its crops (8 bits), so inputs match.
    return preprocess.decode_edges(preprocess.encode_edges(out)), notes

  # -- the ensemble ----------------------------------------------------------

  def encode(self, crops: np.ndarray) -> np.ndarray:
    """(E, n, U) every member's latents of edge crops (n, S, S, C)."""
    return self.ensemble.encode(self.params, self.batch_stats, crops)

  @property
  def tactile_target(self) -> str:
    """What the decoder reconstructs (`preprocess.tactile_target`)."""
    return self.ensemble.task.target

  def decode(self, latents: np.ndarray) -> np.ndarray:
    """Tactile targets in sensor counts, (E, n, L, taxels, channels): each
    member decodes its own latents (E, n, U) (or the same (n, U) / (U,) for
    all) and de-normalises with its own tactile scale."""
    z = np.asarray(latents, np.float32)
    if z.ndim == 1:
      z = z[None]
    if z.ndim == 2:
      z = np.broadcast_to(z, (len(self.members), *z.shape))
    if z.shape[0] != len(self.members) or z.shape[-1] != self.latent_dim:
      raise ValueError(f"latents must be (E={len(self.members)}, n, "
                       f"U={self.latent_dim}), (n, U) or (U,), got shape "
                       f"{np.shape(latents)}")
    normalised = self.ensemble.decode(self.params, self.batch_stats, z)
    return np.stack([preprocess.target_to_counts(n, m.scale,
                                                 self.tactile_target)
                     for n, m in zip(normalised, self.members)])

  @property
  def latent_dim(self) -> int:
    return int(self.latents.shape[-1])

  def estimate(self, latents: np.ndarray, reference: str | None = None,
               neighbours: int = 3) -> tuple[dict[str, PropertyEstimate],
                                             tuple[Neighbour, ...]]:
    """Properties and nearest known materials of one input's latents (E, U).

    Each member's probe predicts in the properties' fit spaces; the inverse
    transforms bring the predictions back to the reference's units (so a
    log-space hardness is > 0 whatever the latent), and the mean and std are
    over the members in those units. A member's estimate is out of range
    when it lies outside the range of the known materials it was fitted on,
    widened by `OUT_OF_RANGE_MARGIN` of its width (in fit space).
    """
    reference = self._reference(reference)
    z = np.asarray(latents, np.float64)
    fitted = np.stack([probe.predict(z[e:e + 1])[0]
                       for e, probe in enumerate(reference.probes)])
    values = properties_lib.from_fit_space(reference.transforms, fitted)
    low = properties_lib.to_fit_space(reference.transforms, reference.known_low)
    high = properties_lib.to_fit_space(reference.transforms,
                                       reference.known_high)
    margin = OUT_OF_RANGE_MARGIN * (high - low)
    outside = (fitted < low - margin) | (fitted > high + margin)
    properties = {
        name: PropertyEstimate(float(values[:, j].mean()),
                               float(_std(values[:, j])),
                               tuple(float(v) for v in values[:, j]),
                               reference.units.get(name, ""),
                               tuple(bool(o) for o in outside[:, j]))
        for j, name in enumerate(reference.property_names)}
    return properties, self.nearest_known(z, neighbours)

  def _known_distances(self, latents: np.ndarray) -> np.ndarray:
    """(E, M) per member, the distance of latents (E, U) to every material's
    latent, standardised by the member's known materials' latents (its
    probes' input scale), in stds."""
    z = np.asarray(latents, np.float64)
    if z.shape != (len(self.members), self.latent_dim):
      raise ValueError(f"latents must be (E={len(self.members)}, "
                       f"U={self.latent_dim}), got shape {z.shape}")
    probes = self.references[self.headline].probes
    return np.stack([
        np.linalg.norm((self.latents[e] - z[e]) / probes[e].std, axis=-1)
        for e in range(len(z))])

  @functools.cached_property
  def known_spread(self) -> np.ndarray:
    """(E,) per member, the largest of its known materials' distances to
    their nearest other known material (standardised as `nearest_known`):
    how far apart the materials it knows lie."""
    out = []
    for e, known in enumerate(self.known):
      probes = self.references[self.headline].probes
      z = self.latents[e, known] / probes[e].std
      d = np.linalg.norm(z[:, None] - z[None], axis=-1)
      np.fill_diagonal(d, np.inf)
      out.append(float(d.min(axis=1).max()) if len(z) > 1 else 1.0)
    return np.maximum(np.array(out), 1e-12)

  def novelty(self, latents: np.ndarray) -> np.ndarray:
    """(E,) per member, how far latents (E, U) lie from every material it
    knows: the distance to the nearest known material's latent over
    `known_spread`. Around 1 or below for a material like those it knows;
    `FAR_FROM_KNOWN` and above is far."""
    distance = np.where(self.known, self._known_distances(latents), np.inf)
    return distance.min(axis=1) / self.known_spread

  def texture(self, edge_energy: float) -> bool:
    """Whether an image of crops' mean `edge_energy` has texture: at least
    `NO_TEXTURE` times the least textured known material's energy."""
    floor = float(self.edge_energy[self.known.any(axis=0)].min())
    return bool(edge_energy >= NO_TEXTURE * floor)

  def nearest_known(self, latents: np.ndarray, count: int = 3
                    ) -> tuple[Neighbour, ...]:
    """The `count` known materials nearest to latents (E, U): per member the
    distance to each material it trained on, standardised by its known
    materials' latents, averaged over the members that trained on it."""
    distance = self._known_distances(latents)  # (E, M)
    members = self.known.sum(axis=0)
    mean = np.where(members > 0,
                    (distance * self.known).sum(axis=0) / np.maximum(members, 1),
                    np.inf)
    order = [m for m in np.argsort(mean, kind="stable") if members[m]][:count]
    return tuple(Neighbour(int(self.material_ids[m]), self.material_names[m],
                           float(mean[m]), int(members[m])) for m in order)

  def _reference(self, name: str | None) -> PropertyModel:
    name = self.headline if name is None else name
    if name not in self.references:
      raise errors.UsageError(f"unknown reference {name!r}; this run has "
                       f"{sorted(self.references)}")
    return self.references[name]

  def predict(self, images: Sequence[np.ndarray],
              sources: Sequence[str] | None = None, *,
              num_crops: int | None = None, tactile: bool = False,
              reference: str | None = None, neighbours: int = 3,
              times: Sequence[float | None] | None = None) -> list[Estimate]:
    """Estimates for a batch of images (any sizes), one network call.

    Args:
      images: RGB or grey arrays, see `crops`.
      sources: a name per image (default: image 0, 1, ...).
      num_crops: see `crops`.
      tactile: also decode each member's tactile sequence.
      reference: the properties' reference (default `headline`).
      neighbours: how many nearest known materials.
      times: a time per image (video frames), or None.
    """
    images = list(images)
    sources = (list(sources) if sources is not None
               else [f"image {i}" for i in range(len(images))])
    if len(sources) != len(images):
      raise ValueError(f"{len(sources)} sources for {len(images)} images")
    times = list(times) if times is not None else [None] * len(images)
    if not images:
      return []
    prepared = [self.crops(image, num_crops, source)
                for image, source in zip(images, sources)]
    counts = [len(c) for c, _ in prepared]
    z = self.encode(np.concatenate([c for c, _ in prepared]))
    bounds = np.cumsum([0, *counts])
    per_image = np.stack([z[:, a:b].mean(axis=1)
                          for a, b in zip(bounds[:-1], bounds[1:])], axis=1)
    sequences = self.decode(per_image) if tactile else None
    name = self._reference(reference).name
    out = []
    for i, source in enumerate(sources):
      z = per_image[:, i].astype(np.float64)
      properties, nearest = self.estimate(z, name, neighbours)
      novelty = self.novelty(z)
      energy = float(preprocess.edge_energy(
          prepared[i][0], self.config.data.edges.operator).mean())
      estimate = Estimate(
          source, z, properties, name, nearest,
          None if sequences is None else sequences[:, i], prepared[i][1],
          times[i], tuple(float(v) for v in novelty),
          bool(np.median(novelty) > FAR_FROM_KNOWN), energy,
          not self.texture(energy),
          preprocess.TARGET_CHANNELS[self.tactile_target])
      out.append(dataclasses.replace(
          estimate, warnings=estimate.warnings + flag_warnings(estimate)))
    return out


def flag_warnings(estimate: Estimate) -> tuple[str, ...]:
  """The estimate's flags in words, for its `warnings`."""
  out = []
  if estimate.no_texture:
    out.append(f"{estimate.source}: no texture (edge energy "
               f"{estimate.edge_energy:.3g}, below {NO_TEXTURE:g} times the "
               "least textured known material's): nothing to estimate from")
  if estimate.far_from_known:
    out.append(f"{estimate.source}: far from every known material (latent "
               f"distance {np.median(estimate.novelty):.2g} times the known "
               f"materials' spread, above {FAR_FROM_KNOWN:g}): the estimates "
               "extrapolate")
  for name, p in estimate.properties.items():
    if p.flagged:
      out.append(f"{estimate.source}: {name} {p.mean:.3g} is outside the "
                 f"known materials' range for {sum(p.out_of_range)} of "
                 f"{len(p.out_of_range)} members")
  return tuple(out)


# ----------------------------------------------------------------------------
# Output.


class Writer:
  """Estimates to a stream as JSON lines or CSV, one line as each arrives."""

  def __init__(self, stream, fmt: str = "jsonl"):
    if fmt not in FORMATS:
      raise ValueError(f"format must be one of {list(FORMATS)}, got {fmt!r}")
    self.stream, self.format, self._csv = stream, fmt, None

  def write(self, estimate: Estimate) -> None:
    if self.format == "jsonl":
      self.stream.write(json.dumps(estimate.to_json()) + "\n")
    else:
      row = estimate.csv_row()
      if self._csv is None:
        self._csv = csv.DictWriter(self.stream, fieldnames=list(row))
        self._csv.writeheader()
      self._csv.writerow(row)
    self.stream.flush()


def plot_estimate(predictor: Predictor, image: np.ndarray, estimate: Estimate,
                  path: str | pathlib.Path | None = None,
                  num_crops: int | None = None):
  """The image (as `Predictor.prepare` gave it to the crops), its edge map,
  the estimated properties with the members' spread, and (if decoded) the
  predicted tactile sequence; a PNG at `path`, or the figure if None."""
  from vtl import plots  # noqa: PLC0415  matplotlib only when plotting
  image, _ = predictor.prepare(image, num_crops)
  reference = predictor.references[estimate.reference]
  known = predictor.known.any(axis=0)
  return plots.prediction(image, predictor.edge_map(image), estimate,
                          reference.values[known], path)


# ----------------------------------------------------------------------------
# Benchmark.


def benchmark(predictor: Predictor, batch: int = 16, repeats: int = 5,
              shape: tuple[int, int] = (480, 640), seed: int = 0,
              num_crops: int | None = None) -> dict:
  """Images/s on a batch and one image's latency, medians of `repeats`.

  Random-texture RGB images of `shape` (a camera's VGA frame); the first
  call compiles and is not timed. Returns seconds and rates by phase.
  """
  rng = np.random.default_rng(seed)
  images = [rng.integers(0, 256, (*shape, 3), dtype=np.uint8)
            for _ in range(batch)]
  run = functools.partial(predictor.predict, num_crops=num_crops)
  run(images[:1])
  run(images)
  batch_s, single_s, prep_s = [], [], []
  for _ in range(repeats):
    tick = time.perf_counter()
    run(images)
    batch_s.append(time.perf_counter() - tick)
    tick = time.perf_counter()
    run(images[:1])
    single_s.append(time.perf_counter() - tick)
    tick = time.perf_counter()
    predictor.crops(images[0], num_crops)
    prep_s.append(time.perf_counter() - tick)
  median = lambda x: float(np.median(x))  # noqa: E731
  return {"batch": batch, "shape": list(shape),
          "crops": num_crops or predictor.num_crops,
          "members": len(predictor.members), "repeats": repeats,
          "batch_s": median(batch_s), "images_per_s": batch / median(batch_s),
          "latency_s": median(single_s), "preprocess_s": median(prep_s),
          "devices": [str(d) for d in jax.devices()]}


# ----------------------------------------------------------------------------
# Command line.


def _frames(args) -> Iterator[tuple[str, float | None, np.ndarray]]:
  """(source, time, RGB) of every input the command line names."""
  if args.video:
    for t, frame in files.video_frames(args.video, args.fps, args.frames):
      yield f"{args.video}#t={t:.3f}", t, frame
  elif args.camera is not None:
    for t, frame in files.camera_frames(args.camera, args.fps, args.frames):
      yield f"camera:{args.camera}#t={t:.3f}", t, frame


def main(argv: Sequence[str] | None = None) -> None:
  import argparse  # noqa: PLC0415
  parser = argparse.ArgumentParser(
      prog="python -m vtl.predict",
      description="Estimate how surfaces feel from images, with a trained run.")
  parser.add_argument("--workdir", required=True,
                      help="a finished run's directory (python -m vtl.main)")
  parser.add_argument("images", nargs="*", help="image files (PNG, JPEG, ...)")
  source = parser.add_mutually_exclusive_group()
  source.add_argument("--video", help="a video file")
  source.add_argument("--camera", type=int, help="an OpenCV camera index")
  parser.add_argument("--fps", type=float, default=1.0,
                      help="video/camera frames estimated per second")
  parser.add_argument("--frames", type=int, default=0,
                      help="stop after this many frames (0: all / forever)")
  parser.add_argument("--crops", type=int, default=None,
                      help="crops per image; 1: the centre crop (default: as "
                      "in training)")
  parser.add_argument("--reference", default=None,
                      help="ground_truth or proxies (default: the run's headline)")
  parser.add_argument("--neighbours", type=int, default=3,
                      help="nearest known materials to list")
  parser.add_argument("--tactile", action="store_true",
                      help="include the predicted tactile sequence")
  parser.add_argument("--format", choices=FORMATS, default="jsonl")
  parser.add_argument("--output", help="file to write (default: stdout)")
  parser.add_argument("--plot", help="folder for a PNG per image")
  parser.add_argument("--batch", type=int, default=16,
                      help="images per network call")
  parser.add_argument("--benchmark", action="store_true",
                      help="print images/s and latency on this machine")
  parser.add_argument("--debug", action="store_true",
                      help="show the traceback of a user error too")
  args = parser.parse_args(argv)
  if not (args.images or args.video or args.camera is not None
          or args.benchmark):
    parser.error("give image files, --video, --camera or --benchmark")
  if args.images and (args.video or args.camera is not None):
    parser.error("give image files or --video / --camera, not both")
  runtime.setup()
  with errors.reported("vtl.predict", args.debug):
    _run(args)


def _run(args) -> None:
  images = [(path, read_image(path)) for path in args.images]  # all, first
  predictor = Predictor.load(args.workdir)
  if args.benchmark:
    result = benchmark(predictor, args.batch, num_crops=args.crops)
    print(f"{result['members']} members, {result['crops']} crops/image, "
          f"{result['shape'][0]}x{result['shape'][1]} images, median of "
          f"{result['repeats']}:")
    print(f"  batch of {result['batch']}: {result['images_per_s']:.2f} images/s "
          f"({result['batch_s']:.3f} s)")
    print(f"  one image: {result['latency_s'] * 1e3:.0f} ms latency "
          f"(preprocessing {result['preprocess_s'] * 1e3:.0f} ms)")
    print(json.dumps(result))
    return
  plot_dir = pathlib.Path(args.plot) if args.plot else None
  if plot_dir is not None:
    plot_dir.mkdir(parents=True, exist_ok=True)
  stream = open(args.output, "w", newline="") if args.output else sys.stdout
  writer = Writer(stream, args.format)
  kwargs = dict(num_crops=args.crops, tactile=args.tactile or bool(plot_dir),
                reference=args.reference, neighbours=args.neighbours)
  try:
    if images:
      batches = [images[i:i + args.batch]
                 for i in range(0, len(images), max(args.batch, 1))]
      inputs = ((batch, None) for batch in batches)
    else:
      inputs = (([(s, f)], [t]) for s, t, f in _frames(args))
    count = 0
    for batch, times in inputs:
      estimates = predictor.predict([f for _, f in batch],
                                    [s for s, _ in batch], times=times, **kwargs)
      for (name, frame), estimate in zip(batch, estimates):
        if plot_dir is not None:
          plot_estimate(predictor, frame, estimate,
                        plot_dir / f"{count:05d}_{_file_name(name)}.png",
                        args.crops)
        if not args.tactile:  # decoded for the plot only
          estimate = dataclasses.replace(estimate, tactile=None)
        writer.write(estimate)
        count += 1
  finally:
    if stream is not sys.stdout:
      stream.close()


def _file_name(source: str) -> str:
  stem = pathlib.Path(source.split("#")[0]).stem or "frame"
  return "".join(c if c.isalnum() or c in "-_." else "_" for c in stem)


if __name__ == "__main__":
  main()

"""One loading function for every dataset: build if needed, read, preprocess, split.

`load` turns ``synthetic_vt``, ``pfn_vt`` or ``vt_folder`` into in-memory
arrays ready for training (`VisuoTactileData`):

- edge crops of every trial's image, stored compactly as uint8
  (`preprocess.encode_edges` / `decode_edges`), from seeded rotated crops;
- each trial's tactile sequence, calibrated and resampled but *not*
  normalised, because each held-out-material split has its own scale, fitted
  on its known materials' training trials (`Split.scale`);
- material and trial indices, trial roles, material properties where the
  dataset has them (NaN where not), and the material splits.

Builds are cached under the data directory (``$VTL_DATA_DIR``, else
``~/tensorflow_datasets``); ``synthetic_vt`` is built on first use,
``pfn_vt`` and ``vt_folder`` from their manual directory.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import os
import pathlib
from collections.abc import Mapping

import numpy as np
import tensorflow_datasets as tfds

from vtl import defaults
from vtl import preprocess
from vtl import properties
from vtl.data import files
from vtl.data import pfn_vt  # noqa: F401 -- registers the builder
from vtl.data import splits as splits_lib
from vtl.data import synthetic_vt  # noqa: F401 -- registers the builder
from vtl.data import vt_folder  # noqa: F401 -- registers the builder

DATASETS = ("synthetic_vt", "pfn_vt", "vt_folder")
SPLIT = "recordings"  # each builder's single split: every trial


def default_data_dir() -> pathlib.Path:
  """``$VTL_DATA_DIR`` if set, else ``~/tensorflow_datasets``."""
  return pathlib.Path(os.environ.get("VTL_DATA_DIR")
                      or pathlib.Path.home() / "tensorflow_datasets")


@dataclasses.dataclass(frozen=True)
class Split:
  """One held-out-material split.

  Attributes:
    name: e.g. "paper" or "random-2".
    known: (M,) bool, the materials trained on.
    scale: the tactile scale fitted on the known materials' training trials.
    unknown: (M,) bool, the held-out materials scored as unknown: every
      material not known, or a fixed held-out set (`split.num_unknown`;
      one of `split.held_out_sets`).
  """
  name: str
  known: np.ndarray
  scale: preprocess.TactileScale
  unknown: np.ndarray


@dataclasses.dataclass(frozen=True)
class VisuoTactileData:
  """A whole dataset in memory: N trials of M materials.

  Attributes:
    edges: (N, crops, S, S, C) uint8 edge crops, a channel per edge operator
      (`preprocess.edge_operators`; `preprocess.decode_edges` -> [-1, 1]);
      S is the crop size, or its resize.
    tactile: (N, L, taxels, 3) float32 calibrated, resampled counts (raw
      datasets) or values (already-normalised datasets), not normalised.
    noise: (N, taxels, 3) float32 noise std of each step of `tactile`, from
      the still calibration steps (for the paper's proxies, `vtl.properties`).
    material: (N,) int32 index into `material_ids`.
    trial: (N,) int32 trial index within its material.
    role: (N,) int8 `splits.TRAIN`, `VALIDATION` or `TEST`.
    material_ids: (M,) int32 material numbers.
    material_names: M names.
    properties: (M, P) float32 measured or ground-truth properties, NaN where
      unknown.
    property_names: P names.
    splits: the held-out-material splits.
    info: where it came from: dataset, version, config, tactile kind, ...
  """
  edges: np.ndarray
  tactile: np.ndarray
  noise: np.ndarray
  material: np.ndarray
  trial: np.ndarray
  role: np.ndarray
  material_ids: np.ndarray
  material_names: tuple[str, ...]
  properties: np.ndarray
  property_names: tuple[str, ...]
  splits: tuple[Split, ...]
  info: Mapping

  @property
  def num_trials(self) -> int:
    return len(self.material)

  @property
  def nbytes(self) -> int:
    """Bytes held by the arrays."""
    return sum(np.asarray(getattr(self, f.name)).nbytes
               for f in dataclasses.fields(self)
               if isinstance(getattr(self, f.name), np.ndarray))

  def indices(self, split: int | Split, part: str) -> np.ndarray:
    """Trial indices of one part of a split.

    Args:
      split: a `Split` or its position in `splits`.
      part: "train", "validation" or "test" (known materials' trials in that
        role), or "unknown" (every trial of the unknown materials).
    """
    split = self.splits[split] if isinstance(split, int) else split
    known = split.known[self.material]
    if part == "unknown":
      return np.flatnonzero(split.unknown[self.material])
    if part not in splits_lib.ROLE_NAMES:
      raise ValueError(f"part must be one of {list(splits_lib.ROLE_NAMES)} or "
                       f"'unknown', got {part!r}")
    return np.flatnonzero(known & (self.role == splits_lib.ROLE_NAMES.index(part)))


def _check_fields(config: Mapping) -> None:
  expected = set(defaults.data_config())
  unknown = sorted(set(config) - expected)
  if unknown:
    raise files.DataError(f"unknown data config field(s) {unknown}; the fields are "
                     f"{sorted(expected)}")


def builder(config: Mapping) -> tfds.core.DatasetBuilder:
  """The TFDS builder named by ``config.name`` (built or not)."""
  name = config["name"]
  if name.split("/")[0] not in DATASETS:
    raise files.DataError(f"unknown dataset {name!r}; choose one of {list(DATASETS)}"
                     " (synthetic_vt may name a config, e.g. synthetic_vt/small)")
  data_dir = config.get("data_dir") or default_data_dir()
  return tfds.builder(name, data_dir=str(data_dir), file_format="array_record")


def build(config: Mapping, overwrite: bool = False) -> tfds.core.DatasetBuilder:
  """Builds the dataset if its files are not there yet; returns its builder."""
  dataset = builder(config)
  manual_dir = config.get("manual_dir") or None
  if overwrite or not dataset.is_prepared():
    mode = (tfds.download.GenerateMode.FORCE_REDOWNLOAD if overwrite
            else tfds.download.GenerateMode.REUSE_DATASET_IF_EXISTS)
    try:
      dataset.download_and_prepare(download_config=tfds.download.DownloadConfig(
          manual_dir=manual_dir, download_mode=mode))
    except AssertionError as e:  # TFDS's check of the manual directory
      if "Manual directory" in str(e):
        raise files.MissingDataError(str(e)) from None
      raise
  _check_source(dataset, manual_dir)
  return dataset


def material_images(config: Mapping, trial: int = 0) -> dict[int, np.ndarray]:
  """{material id: (H, W, 3) uint8 RGB photo of its trial `trial`} of a
  built dataset (the photos themselves; `load` keeps edge crops only)."""
  config = config.to_dict() if hasattr(config, "to_dict") else dict(config)
  source = builder(config).as_data_source(SPLIT)
  images = {}
  for i in range(len(source)):
    example = source[i]
    if int(example["trial"]) == trial:
      m = int(example["material_id"])
      images[m] = files.decode_image(example["image"], f"material {m}")
  return dict(sorted(images.items()))


def _check_source(dataset: tfds.core.DatasetBuilder,
                  manual_dir: str | None) -> None:
  """Refuses a manual build whose source folder has changed since it was built."""
  metadata = dataset.info.metadata or {}
  source = metadata.get("source")
  if not source:
    return
  source_path = pathlib.Path(source)
  if manual_dir and pathlib.Path(manual_dir).resolve() not in (
      source_path.resolve(), source_path.resolve().parent):
    raise files.DataError(f"{dataset.name} in {dataset.data_dir} was built from "
                     f"{source}, not {manual_dir}; rebuild it with "
                     f"`python -m vtl.data build {dataset.name} --manual_dir "
                     f"{manual_dir} --overwrite` or use another data_dir")
  if source_path.exists() and files.fingerprint(source_path) != metadata.get(
      "source_fingerprint"):
    raise files.DataError(f"{source} has changed since {dataset.name} was built in "
                     f"{dataset.data_dir}; rebuild it with `python -m vtl.data "
                     f"build {dataset.name} --manual_dir {source} --overwrite`")


def trial_crops(image: np.ndarray, config: Mapping, material_id: int,
                trial: int) -> np.ndarray:
  """The network's inputs from one trial's photo, as `load` makes them:
  (crops, side, side, C) float32 edge crops, seeded by the data config's
  crop seed, the material and the trial."""
  crops = config["crops"]
  return preprocess.edge_crops(
      image, seed=(crops["seed"], material_id, trial),
      num_crops=crops["num_crops"], crop_size=crops["size"],
      max_rotation=crops["max_rotation"], resize=crops["resize"],
      **dict(config["edges"]))


def _prepare_trial(example: Mapping, kind: str, config: Mapping,
                   num_taxels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """(encoded edge crops, prepared tactile, noise) of one example."""
  name = (f"material {int(example['material_id'])} trial "
          f"{int(example['trial'])}")
  image = files.decode_image(example["image"], name)
  try:
    edge_crops = trial_crops(image, config, int(example["material_id"]),
                             int(example["trial"]))
  except ValueError as e:
    raise files.DataError(f"{name}: {e}") from None
  tactile = np.asarray(example["tactile"])
  if tactile.ndim != 3 or tactile.shape[1] != num_taxels:
    raise files.DataError(
        f"{name}: the recording has shape {tactile.shape}, but the model's "
        f"taxel layout has {num_taxels} taxels; configure a layout with "
        f"{tactile.shape[1] if tactile.ndim == 3 else '?'} taxels")
  steps, length = config["tactile"]["calibration_steps"], config["tactile"]["length"]
  try:
    if kind == "raw":
      sequence = preprocess.prepare_tactile(tactile, steps, length, num_taxels)
      noise = properties.sequence_noise(tactile, steps, length, num_taxels)
    else:  # already calibrated and normalised: resample only
      sequence = preprocess.resample_tactile(tactile, length)
      # No still calibration window: the noise from successive differences.
      noise = (np.median(np.abs(np.diff(tactile, axis=0)), axis=0)
               / (0.6745 * np.sqrt(2)) / np.sqrt(max(len(tactile) / length, 1)))
  except ValueError as e:
    raise files.DataError(f"{name}: {e}") from None
  return preprocess.encode_edges(edge_crops), sequence, noise.astype(np.float32)


def make_splits(material_ids: np.ndarray, material: np.ndarray,
                role: np.ndarray, tactile: np.ndarray,
                split_config: Mapping) -> tuple[Split, ...]:
  """The splits a data config's `split` fields define over M materials
  (`material_ids`, each trial's `material` index and `role`), each with its
  tactile scale fitted on its known materials' training trials only."""
  material_splits = splits_lib.material_splits(
      material_ids, split_config["kind"], split_config["count"],
      split_config["num_known"], split_config["seed"],
      split_config["num_unknown"], split_config["unknown_ids"],
      split_config.get("held_out_sets", 1))
  splits = []
  for s in material_splits:
    known = np.isin(material_ids, s.known)
    train = known[material] & (role == splits_lib.TRAIN)
    splits.append(Split(s.name, known,
                        preprocess.fit_tactile_scale(tactile[train]),
                        np.isin(material_ids, s.unknown)))
  return tuple(splits)


def resplit(data: VisuoTactileData, **split_fields) -> VisuoTactileData:
  """`data` with the splits of its data config's `split` fields changed by
  `split_fields` (e.g. seed=1: another fixed held-out set and known sets),
  exactly as `load` would make them; the arrays are shared, not copied."""
  split_config = defaults.data_config().split.to_dict()
  unknown = sorted(set(split_fields) - set(split_config))
  if unknown:
    raise ValueError(f"unknown split fields {unknown}; the fields are "
                     f"{sorted(split_config)}")
  split_config.update(data.info.get("split", {}), **split_fields)
  return dataclasses.replace(
      data, splits=make_splits(data.material_ids, data.material, data.role,
                               data.tactile, split_config),
      info={**data.info, "split": split_config})


def load(config: Mapping | None = None, num_taxels: int = 16,
         overwrite: bool = False) -> VisuoTactileData:
  """Builds (if needed), reads and preprocesses a dataset, and defines its splits.

  Args:
    config: the data config (`data_config` and overrides); None for defaults.
    num_taxels: taxels the model expects (16 for a 4x4 layout).
    overwrite: rebuild the dataset even if it is cached.

  Returns:
    The dataset in memory.
  """
  config = defaults.data_config() if config is None else config
  config = config.to_dict() if hasattr(config, "to_dict") else dict(config)
  _check_fields(config)
  dataset = build(config, overwrite)
  metadata = dict(dataset.info.metadata or {})
  kind = metadata.get("tactile_kind", "raw")
  source = dataset.as_data_source(SPLIT)
  examples = sorted((source[i] for i in range(len(source))),
                    key=lambda e: (int(e["material_id"]), int(e["trial"])))
  if not examples:
    raise files.DataError(f"{dataset.name} in {dataset.data_dir} has no trials")

  with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
    prepared = list(pool.map(
        lambda e: _prepare_trial(e, kind, config, num_taxels), examples))
  edges = np.stack([p[0] for p in prepared])
  tactile = np.stack([p[1] for p in prepared]).astype(np.float32)
  noise = np.stack([p[2] for p in prepared])

  ids = np.array([int(e["material_id"]) for e in examples], np.int32)
  material_ids, material = np.unique(ids, return_inverse=True)
  names = {int(e["material_id"]): e["material_name"] for e in examples}
  names = tuple((n.decode() if isinstance(n, bytes) else str(n))
                for n in (names[int(i)] for i in material_ids))
  trial = np.array([int(e["trial"]) for e in examples], np.int32)
  role = splits_lib.trial_roles(material, trial, config["validation_trials"],
                                config["test_trials"])

  property_names = tuple(metadata.get("property_names", ()))
  values = np.full((len(material_ids), len(property_names)), np.nan,
                   np.float32)
  if property_names:
    for e, m in zip(examples, material):
      values[m] = np.asarray(e["properties"], np.float32)

  splits = make_splits(material_ids, material, role, tactile, config["split"])
  info = dict(dataset=dataset.name, config=dataset.builder_config.name
              if dataset.builder_config else None,
              version=str(dataset.version), data_dir=str(dataset.data_dir),
              tactile_kind=kind,
              property_units=metadata.get("property_units", {}),
              split=dict(config["split"]))
  return VisuoTactileData(
      edges=edges, tactile=tactile, noise=noise,
      material=material.astype(np.int32), trial=trial, role=role,
      material_ids=material_ids.astype(np.int32), material_names=names,
      properties=values, property_names=property_names,
      splits=tuple(splits), info=info)

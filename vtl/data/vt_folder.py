"""`vt_folder`: bring your own visuo-tactile data, as a TFDS builder.

Lay a folder out like this and pass it as the manual directory
(``python -m vtl.data build vt_folder --manual_dir DIR``)::

    DIR/
      materials.csv        a header row, then one row per material:
                           id,name[,property,...]
                           id: an integer; name: any text; optional numeric
                           columns are measured properties (e.g. roughness,
                           hardness, friction), empty where unknown
      <id>/                one folder per material, named by its id
        <trial>.png        one image per trial (.png, .jpg, .jpeg or .bmp),
        <trial>.npy        and one tactile recording with the same stem:
                           (T, taxels, 3) raw counts (or values already
                           normalised to about [-1, 1]); any T, resampled
                           when loaded

Every material in ``materials.csv`` needs a folder with at least one trial,
and every folder a row. Trials are taken in the sorted order of their stems.
The sensor may have any number of taxels; training then needs a model taxel
layout with as many (e.g. ``taxel_layout=(1, 8)``).
"""

from __future__ import annotations

import csv
import math
import pathlib

import numpy as np
import tensorflow_datasets as tfds

from vtl.data import files
from vtl.data import synthetic_vt

MATERIALS_CSV = "materials.csv"


def read_materials_csv(path: pathlib.Path) -> tuple[list[dict], list[str]]:
  """Rows of `materials.csv` as {id, name, properties} and the property names."""
  if not path.is_file():
    raise files.DataError(f"{path} is missing: a vt_folder needs a "
                          f"{MATERIALS_CSV} with a header 'id,name[,property,"
                          "...]' and one row per material")
  with open(path, newline="") as f:
    reader = csv.reader(f)
    try:
      header = [h.strip() for h in next(reader)]
    except StopIteration:
      raise files.DataError(f"{path} is empty") from None
    if header[:2] != ["id", "name"]:
      raise files.DataError(f"{path}: the header must start with 'id,name', got "
                            f"{','.join(header)!r}")
    properties = header[2:]
    rows = []
    for line, cells in enumerate(reader, start=2):
      if not any(c.strip() for c in cells):
        continue
      if len(cells) != len(header):
        raise files.DataError(f"{path}, line {line}: {len(cells)} cells for "
                              f"{len(header)} columns")
      try:
        id_ = int(cells[0])
        values = [float(c) if c.strip() else math.nan for c in cells[2:]]
      except ValueError as e:
        raise files.DataError(f"{path}, line {line}: {e}; ids must be integers "
                              "and properties numbers (or empty)") from None
      rows.append({"id": id_, "name": cells[1].strip(),
                   "properties": values})
  ids = [r["id"] for r in rows]
  if len(set(ids)) != len(ids):
    raise files.DataError(f"{path}: material ids repeat: {sorted(ids)}")
  if not rows:
    raise files.DataError(f"{path} lists no materials")
  return rows, properties


def discover_trials(root: pathlib.Path,
                    rows: list[dict]) -> dict[int, list[tuple[str, str]]]:
  """{material id: [(image path, array path), ...]} relative to `root`."""
  folders = {p.name: p for p in root.iterdir() if p.is_dir()
             and not p.name.startswith(".")}
  by_id = {}
  for row in rows:
    matches = [p for name, p in folders.items()
               if name.isdigit() and int(name) == row["id"]]
    if not matches:
      raise files.DataError(f"{root}: material {row['id']} ({row['name']}) in "
                            f"{MATERIALS_CSV} has no folder named {row['id']}")
    folder = matches[0]
    stems: dict[str, dict[str, str]] = {}
    for p in sorted(folder.iterdir()):
      suffix = p.suffix.lower()
      if p.name.startswith(".") or not p.is_file():
        continue
      if suffix in files.IMAGE_SUFFIXES or suffix == files.ARRAY_SUFFIX:
        kind = "tactile" if suffix == files.ARRAY_SUFFIX else "image"
        if kind in stems.setdefault(p.stem, {}):
          raise files.DataError(f"{folder}: trial {p.stem!r} has two {kind} "
                                "files; keep one")
        stems[p.stem][kind] = str(p.relative_to(root))
    lonely = [k for k, v in stems.items() if len(v) != 2]
    if lonely:
      raise files.DataError(f"{folder}: trial(s) {lonely} lack an image or a "
                            ".npy recording with the same name")
    if not stems:
      raise files.DataError(f"{folder}: no trials (pairs of <trial>.png and "
                            "<trial>.npy)")
    by_id[row["id"]] = [(v["image"], v["tactile"]) for _, v in
                        sorted(stems.items())]
  known = {str(r["id"]) for r in rows}
  extra = [n for n in folders if n.isdigit() and str(int(n)) not in known]
  if extra:
    raise files.DataError(f"{root}: folder(s) {extra} have no row in "
                          f"{MATERIALS_CSV}")
  return by_id


class VtFolder(tfds.core.GeneratorBasedBuilder):
  """A user's own visuo-tactile recordings, in the documented folder layout."""

  VERSION = tfds.core.Version("1.0.0")
  RELEASE_NOTES = {"1.0.0": "First release."}
  MANUAL_DOWNLOAD_INSTRUCTIONS = __doc__

  def _info(self) -> tfds.core.DatasetInfo:
    return tfds.core.DatasetInfo(
        builder=self,
        description=__doc__,
        features=tfds.features.FeaturesDict({
            "image": tfds.features.Tensor(shape=(), dtype=np.object_),
            "tactile": tfds.features.Tensor(shape=(None, None, 3),
                                            dtype=np.float32,
                                            encoding="zlib"),
            "material_id": tfds.features.Scalar(dtype=np.int32),
            "material_name": tfds.features.Text(),
            "trial": tfds.features.Scalar(dtype=np.int32),
            "properties": tfds.features.Tensor(shape=(None,), dtype=np.float32),
            "source": tfds.features.Text(),
        }),
        metadata=tfds.core.MetadataDict(),
    )

  def _split_generators(self, dl_manager):
    root = pathlib.Path(dl_manager.manual_dir)
    rows, property_names = read_materials_csv(root / MATERIALS_CSV)
    trials = discover_trials(root, rows)
    kinds, taxels = set(), set()
    for pairs in trials.values():
      for _, tactile in pairs:
        array = files.decode_tactile((root / tactile).read_bytes(),
                                     str(root / tactile), num_taxels=None)
        kinds.add(files.tactile_kind(array, str(root / tactile)))
        taxels.add(array.shape[1])
    if len(kinds) > 1 or len(taxels) > 1:
      raise files.DataError(f"{root}: every recording must be of one kind (raw "
                            f"or normalised) and taxel count; found {kinds} "
                            f"and {sorted(taxels)} taxels")
    self.info.metadata.update(
        source=str(root), source_fingerprint=files.fingerprint(root),
        tactile_kind=kinds.pop(), num_taxels=taxels.pop(),
        property_names=property_names,
        materials=[{"id": r["id"], "name": r["name"]} for r in rows])
    return {"recordings": self._generate_examples(root, rows, trials)}

  def _generate_examples(self, root, rows, trials):
    for row in rows:
      for index, (image, tactile) in enumerate(trials[row["id"]]):
        rgb = files.read_image(root / image)
        array = files.decode_tactile((root / tactile).read_bytes(),
                                     str(root / tactile), num_taxels=None)
        yield f"{row['id']}-{index:03d}", {
            "image": synthetic_vt.encode_png(rgb),
            "tactile": array.astype(np.float32),
            "material_id": row["id"],
            "material_name": row["name"],
            "trial": index,
            "properties": np.asarray(row["properties"], np.float32),
            "source": f"{image} + {tactile}",
        }


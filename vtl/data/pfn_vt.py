"""`pfn_vt`: the real PFN-VT archive (Takahashi & Tan, ICRA 2019), a TFDS builder.

The archive cannot be downloaded by vtl. Get
``PFN_visuo-tactile_dataset4ICRA2019.zip`` through the link in the README of
https://github.com/pfnet-research/Deep_visuo-tactile_learning_ICRA2019 and put
the zip, or the folder it extracts to, in the manual directory
(``<data_dir>/downloads/manual/``, or pass ``--manual_dir``).

The archive's inner layout is not documented, so `discover_layout` reads it
from the file names: every image and ``.npy`` file must sit under a folder, or
carry a file name, that gives its material (a number 1-25, 0-24, or a name
such as ``carpet #2``) and, after that, its trial (the last number). Images and
arrays pair by (material, trial). The tactile arrays, shaped (T, 16, 3), are
checked to be either raw uSkin counts or already-normalised values
(``tactile_kind`` in the metadata). Anything else fails with a message that
says what was found and what was expected.

Each example holds the image as PNG bytes, the tactile array as float32, the
material's number and name, the trial index and the file names it came from.
"""

from __future__ import annotations

import collections
import dataclasses
import pathlib
import re

import numpy as np
import tensorflow_datasets as tfds

from vtl.data import files
from vtl.data import synthetic_vt
from vtl.data.materials import CATALOGUE

NUM_MATERIALS = 25
# The simulated catalogue carries the real dataset's numbers and names.
MATERIAL_NAMES = {m.id: m.name for m in CATALOGUE}
ARCHIVE_NAME = "PFN_visuo-tactile_dataset4ICRA2019.zip"
_INSTRUCTIONS = f"""\
Download {ARCHIVE_NAME} through the link in the README of
https://github.com/pfnet-research/Deep_visuo-tactile_learning_ICRA2019 and put
the zip, or the folder it extracts to, into the manual directory: by default
<data_dir>/downloads/manual/, or the folder given as --manual_dir."""


def _normalize(text: str) -> str:
  return re.sub(r"[^a-z0-9]", "", text.lower())


_NAME_TO_ID = {_normalize(name): id_ for id_, name in MATERIAL_NAMES.items()}
_NAME_TO_ID[_normalize("carper #4")] = 24  # as the paper's figure spells it
_NUMBERED = re.compile(r"^(?:material|mat|m|no|id|sample)?[_\-\s]*0*(\d+)(?!\d)")


@dataclasses.dataclass(frozen=True)
class TrialFiles:
  """The files of one trial."""
  material: int  # 1-25
  trial: int
  image: str
  tactile: str


def _parse(name: str) -> tuple[int | None, bool, int | None]:
  """(material key, key is a number, trial number) from a relative path."""
  parts = name.split("/")
  stem = parts[-1].rsplit(".", 1)[0]
  components = parts[:-1] + [stem]
  for depth, component in enumerate(components):
    lowered = component.lower()
    key, numeric, rest = None, False, ""
    normalized = _normalize(component)
    stripped = re.sub(r"^\d+", "", normalized)
    names = [n for n in _NAME_TO_ID if stripped.startswith(n)]
    if names:
      best = max(names, key=len)
      key = _NAME_TO_ID[best]
      rest = stripped[len(best):]
    else:
      match = _NUMBERED.match(lowered)
      if match:
        key, numeric, rest = int(match.group(1)), True, lowered[match.end():]
    if key is None:
      continue
    later = [rest] * (depth == len(components) - 1) + components[depth + 1:]
    numbers = [int(n) for part in later for n in re.findall(r"\d+", part)]
    return key, numeric, (numbers[-1] if numbers else None)
  return None, False, None


def discover_layout(names: list[str]) -> tuple[list[TrialFiles], str]:
  """Pairs images with tactile arrays by material and trial.

  Args:
    names: relative paths of the archive's image and ``.npy`` files.

  Returns:
    (trials sorted by material and trial, a one-line description of the layout).

  Raises:
    files.DataError: when the names do not give 25 materials with paired
      images and arrays; the message lists what was found.
  """
  found: dict[tuple[int, int], dict[str, list[str]]] = collections.defaultdict(
      lambda: {"image": [], "tactile": []})
  unrecognised, no_trial = [], []
  numeric_keys = set()
  for name in names:
    key, numeric, trial = _parse(name)
    if key is None:
      unrecognised.append(name)
      continue
    if trial is None:
      no_trial.append(name)
      continue
    if numeric:
      numeric_keys.add(key)
    kind = "tactile" if name.lower().endswith(files.ARRAY_SUFFIX) else "image"
    found[(key, trial)][kind].append(name)
  # Folders numbered 0-24 rather than 1-25.
  shift = 1 if numeric_keys and min(numeric_keys) == 0 else 0
  trials, unpaired, duplicates = [], [], []
  for (key, trial), kinds in sorted(found.items()):
    if len(kinds["image"]) > 1 or len(kinds["tactile"]) > 1:
      duplicates.append(kinds["image"] + kinds["tactile"])
    elif not kinds["image"] or not kinds["tactile"]:
      unpaired.extend(kinds["image"] + kinds["tactile"])
    else:
      material = key + shift if key in numeric_keys else key
      trials.append(TrialFiles(material, trial, kinds["image"][0],
                               kinds["tactile"][0]))
  materials = sorted({t.material for t in trials})
  expected = list(range(1, NUM_MATERIALS + 1))
  if materials != expected or unrecognised or duplicates:
    images = sum(not n.lower().endswith(files.ARRAY_SUFFIX) for n in names)
    lines = [
        f"could not read the PFN-VT layout: found {images} image(s) and "
        f"{len(names) - images} .npy array(s).",
        "Expected: one image and one (T, 16, 3) .npy array per trial, for "
        f"{NUM_MATERIALS} materials, each under a folder or file name that "
        "starts with the material's number (1-25 or 0-24) or name (e.g. "
        "'10_carpet_2/3.npy', 'carpet #2/image_3.png'), the trial being the "
        "last number after it.",
        f"Materials recognised with paired files: {materials or 'none'}.",
    ]
    if unrecognised:
      lines.append(f"{len(unrecognised)} file(s) name no material, e.g. "
                   f"{unrecognised[:3]}.")
    if no_trial:
      lines.append(f"{len(no_trial)} file(s) name no trial number, e.g. "
                   f"{no_trial[:3]}.")
    if unpaired:
      lines.append(f"{len(unpaired)} file(s) have no partner image or array, "
                   f"e.g. {unpaired[:3]}.")
    if duplicates:
      lines.append(f"{len(duplicates)} trial(s) have several files of a kind, "
                   f"e.g. {duplicates[0][:4]}.")
    raise files.DataError("\n".join(lines))
  per_material = collections.Counter(t.material for t in trials)
  description = (f"{len(trials)} trials of {len(materials)} materials "
                 f"({min(per_material.values())}-{max(per_material.values())} "
                 f"each), e.g. {trials[0].image} + {trials[0].tactile}")
  return trials, description


def find_archive(manual_dir: pathlib.Path) -> pathlib.Path:
  """The zip in `manual_dir`, or the folder itself when it holds the extracted files."""
  if not manual_dir.exists() or not any(manual_dir.iterdir()):
    raise FileNotFoundError(f"the PFN-VT manual directory {manual_dir} does "
                            f"not exist or is empty.\n{_INSTRUCTIONS}")
  zips = sorted(manual_dir.glob("*.zip"))
  if len(zips) > 1:
    named = [z for z in zips if z.name == ARCHIVE_NAME]
    if len(named) != 1:
      raise files.DataError(f"{manual_dir} holds several zips "
                            f"{[z.name for z in zips]}; keep only {ARCHIVE_NAME}")
    zips = named
  return zips[0] if zips else manual_dir


class PfnVt(tfds.core.GeneratorBasedBuilder):
  """The real PFN-VT dataset, read from the archive placed by hand."""

  VERSION = tfds.core.Version("1.0.0")
  RELEASE_NOTES = {"1.0.0": "First release."}
  MANUAL_DOWNLOAD_INSTRUCTIONS = _INSTRUCTIONS

  def _info(self) -> tfds.core.DatasetInfo:
    return tfds.core.DatasetInfo(
        builder=self,
        description=__doc__,
        features=tfds.features.FeaturesDict({
            "image": tfds.features.Tensor(shape=(), dtype=np.object_),
            "tactile": tfds.features.Tensor(shape=(None, 16, 3),
                                            dtype=np.float32),
            "material_id": tfds.features.Scalar(dtype=np.int32),
            "material_name": tfds.features.Text(),
            "trial": tfds.features.Scalar(dtype=np.int32),
            "source": tfds.features.Text(),
        }),
        metadata=tfds.core.MetadataDict(),
        homepage="https://github.com/pfnet-research/"
                 "Deep_visuo-tactile_learning_ICRA2019",
    )

  def _split_generators(self, dl_manager):
    archive = find_archive(pathlib.Path(dl_manager.manual_dir))
    source = files.Source(archive)
    trials, description = discover_layout(list(source.data_files()))
    kinds = set()
    arrays = {}
    for t in trials:  # read every array first: the kind must be uniform
      name = source.describe(t.tactile)
      array = files.decode_tactile(source.read(t.tactile), name)
      kinds.add(files.tactile_kind(array, name))
      arrays[t.tactile] = array
    if len(kinds) > 1:
      raise files.DataError(f"{archive}: some tactile arrays are raw counts and "
                            "others normalised; they must all be one kind")
    self.info.metadata.update(
        source=str(archive), source_fingerprint=files.fingerprint(archive),
        layout=description, tactile_kind=kinds.pop(),
        tactile_format="(time, taxel, x/y/z) as in the archive, float32",
        material_names={str(k): v for k, v in MATERIAL_NAMES.items()})
    return {"recordings": self._generate_examples(source, trials, arrays)}

  def _generate_examples(self, source, trials, arrays):
    per_material = collections.defaultdict(int)
    for t in trials:
      index = per_material[t.material]  # trials renumbered 0, 1, ... in order
      per_material[t.material] += 1
      image = files.decode_image(source.read(t.image), source.describe(t.image))
      yield f"{t.material:03d}-{index:02d}", {
          "image": synthetic_vt.encode_png(image),
          "tactile": arrays[t.tactile].astype(np.float32),
          "material_id": t.material,
          "material_name": MATERIAL_NAMES[t.material],
          "trial": index,
          "source": f"{t.image} + {t.tactile}",
      }

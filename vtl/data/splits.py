"""Which trials train, validate and test, and which materials are held out.

Two independent choices, as in the paper:

- *trial roles*, per material: the last `test_trials` trials test, the
  `validation_trials` before them validate, the rest train (PFN-VT: 8/1/1 of
  10, in recording order);
- *material splits*: the known materials are trained on, the unknown ones
  are never used for fitting anything, tactile scale included. ``paper`` is
  the paper's split (1-15 known, 16-25 unknown); ``random`` draws `count`
  seeded partitions with `num_known` known materials each. With
  `num_unknown` > 0, a random split's unknown materials are instead one
  fixed held-out set of that many, the same for every split, `num_known` and
  `count` (so the points of a study over `num_known` score the same
  materials): the materials listed in `unknown_ids` (e.g. the paper's
  unknown 16-25, to score the catalogue on its own) and a seeded draw from
  the others; the known ones are drawn from the rest, and materials in
  neither are not used at all.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from vtl import errors

TRAIN, VALIDATION, TEST = 0, 1, 2
ROLE_NAMES = ("train", "validation", "test")
SPLIT_KINDS = ("paper", "random")
PAPER_KNOWN = tuple(range(1, 16))
PAPER_UNKNOWN = tuple(range(16, 26))


def trial_roles(material: np.ndarray, trial: np.ndarray,
                validation_trials: int = 1, test_trials: int = 1) -> np.ndarray:
  """Role of every trial: TRAIN, VALIDATION or TEST.

  Args:
    material: (N,) material index of each trial.
    trial: (N,) trial index within its material.
    validation_trials, test_trials: trials per material in each role, taken
      from the end of the material's trials in index order.

  Returns:
    (N,) int8 roles.

  Raises:
    ValueError: if a material has too few trials to train on.
  """
  roles = np.full(len(material), TRAIN, np.int8)
  for m in np.unique(material):
    rows = np.flatnonzero(material == m)
    ordered = rows[np.argsort(trial[rows], kind="stable")]
    held = validation_trials + test_trials
    if len(ordered) <= held:
      raise errors.ConfigError(f"material index {m} has {len(ordered)} trial(s), too "
                       f"few for {validation_trials} validation and "
                       f"{test_trials} test trial(s) plus one to train on")
    if test_trials:
      roles[ordered[-test_trials:]] = TEST
    if validation_trials:
      roles[ordered[len(ordered) - held:len(ordered) - test_trials]] = VALIDATION
  return roles


@dataclasses.dataclass(frozen=True)
class MaterialSplit:
  """Known and unknown materials, by material id; a material in neither is
  not used (only with a fixed held-out set)."""
  name: str
  known: tuple[int, ...]
  unknown: tuple[int, ...]


def material_splits(material_ids: Sequence[int], kind: str = "paper",
                    count: int = 1, num_known: int = 15, seed: int = 0,
                    num_unknown: int = 0, unknown_ids: Sequence[int] = (),
                    held_out_sets: int = 1) -> tuple[MaterialSplit, ...]:
  """The held-out-material splits of a dataset.

  Args:
    material_ids: ids of the dataset's materials.
    kind: "paper" (1-15 known, 16-25 unknown; needs those ids) or "random".
    count: number of random splits (must be 1 for "paper").
    num_known: known materials per random split.
    seed: seed of the random splits; split k uses (seed, k).
    num_unknown: random splits only: 0, every material not known is unknown;
      else the size of the fixed held-out set, drawn with `seed` alone.
    unknown_ids: with `num_unknown`, materials always in the held-out set
      (counted in `num_unknown`).
    held_out_sets: with `num_unknown`, how many fixed held-out sets the
      splits share out: split k holds out set k mod `held_out_sets`, set h
      being the one split seed `seed` + h draws (1: every split the same,
      the one of `seed`). The same split index holds out the same set, and
      its known sets nest, whatever `num_known` is.
  """
  ids = sorted(int(i) for i in material_ids)
  if kind == "paper":
    if count != 1:
      raise errors.ConfigError("there is one paper split; use kind='random' for "
                       f"count={count}")
    if num_unknown or unknown_ids:
      raise errors.ConfigError("the paper split holds out 16-25; num_unknown and "
                       "unknown_ids are for kind='random', got num_unknown="
                       f"{num_unknown}, unknown_ids={list(unknown_ids)}")
    if ids != list(PAPER_KNOWN + PAPER_UNKNOWN):
      raise errors.ConfigError("the paper split needs materials numbered 1-25 (PFN-VT "
                       f"or synthetic_vt's default); this dataset has {ids}. "
                       "Use kind='random'")
    return (MaterialSplit("paper", PAPER_KNOWN, PAPER_UNKNOWN),)
  if kind != "random":
    raise errors.ConfigError(f"unknown split kind {kind!r}; choose one of "
                     f"{list(SPLIT_KINDS)}")
  if count < 1:
    raise errors.ConfigError(f"count must be >= 1, got {count}")
  if num_unknown < 0:
    raise errors.ConfigError(
        f"data.split.num_unknown={num_unknown}: must be >= 0")
  listed = sorted(int(i) for i in unknown_ids)
  missing = sorted(set(listed) - set(ids))
  if missing:
    raise errors.ConfigError(
        f"data.split.unknown_ids {missing} are not materials of this dataset "
        f"(ids {ids[0]}-{ids[-1]})")
  if listed and not len(listed) <= num_unknown:
    raise errors.ConfigError(
        f"data.split.num_unknown={num_unknown} must count the {len(listed)} "
        f"unknown_ids; set it to at least {len(listed)}")
  if not 1 <= held_out_sets <= count or (held_out_sets > 1
                                         and not num_unknown):
    raise errors.ConfigError(
        f"data.split.held_out_sets={held_out_sets}: must be between 1 and "
        f"data.split.count ({count})"
        + ("" if num_unknown else ", and above 1 only with a fixed held-out "
           "set (data.split.num_unknown > 0)"))
  held_out = [()]
  if num_unknown:
    if num_unknown > len(ids) - 1:
      raise errors.ConfigError(
          f"data.split.num_unknown={num_unknown}: must be at most "
          f"{len(ids) - 1} for the {len(ids)} materials of this dataset")
    others = [i for i in ids if i not in listed]
    held_out = []
    for h in range(held_out_sets):
      drawn = np.random.default_rng(seed + h).permutation(others)
      held_out.append(tuple(sorted(
          listed + [int(i) for i in drawn[:num_unknown - len(listed)]])))
  most = len(ids) - (num_unknown or 1)
  if not 1 <= num_known <= most:
    raise errors.ConfigError(
        f"data.split.num_known={num_known}: must be between 1 and {most} for "
        f"the {len(ids)} materials of this dataset"
        + (f" with {num_unknown} held out" if num_unknown else ""))
  splits = []
  for k in range(count):
    unknown = held_out[k % len(held_out)]
    pool = [i for i in ids if i not in unknown]
    order = np.random.default_rng((seed, k)).permutation(pool)
    known = tuple(sorted(int(i) for i in order[:num_known]))
    unknown = unknown or tuple(sorted(int(i) for i in order[num_known:]))
    splits.append(MaterialSplit(f"random-{k}", known, unknown))
  return tuple(splits)

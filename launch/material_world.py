"""Compares the simulator's random materials with the 25-material catalogue.

    python launch/material_world.py --count 1000 --seed 0 \\
        --figure docs/figures/random_materials.png --json docs/worlds/random_materials.json

Draws `count` materials with `vtl.data.materials.random_material` (the ones
synthetic_vt's larger worlds add after the catalogue), and writes a figure of
their appearance-feel links and relief beside the catalogue's, and the
statistics of both (`world_statistics`: links, parameter ranges per family,
shapes, fraction of deceptive materials) as JSON with the commit.
"""

import argparse
import json
import pathlib

import numpy as np

from vtl import plots
from vtl import provenance
from vtl.data import materials


def _arrays(world) -> dict[str, np.ndarray]:
  keys = ("gloss", "friction_static", "fibres", "stiffness", "period",
          "amplitude")
  rows = [materials._parameters(m) for m in world]  # noqa: SLF001
  return {k: np.array([r[k] for r in rows], np.float64) for k in keys}


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--count", type=int, default=1000)
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--figure", type=pathlib.Path, required=True)
  parser.add_argument("--json", type=pathlib.Path, required=True)
  args = parser.parse_args()
  first = len(materials.CATALOGUE) + 1
  drawn = [materials.random_material(i, (args.seed, i))
           for i in range(first, first + args.count)]
  git = provenance.git_state()
  commit = (git["commit"] or "unknown")[:7]
  record = dict(**git, count=args.count, seed=args.seed,
                catalogue=materials.world_statistics(materials.CATALOGUE),
                random=materials.world_statistics(drawn))
  provenance.write_record(args.json, record)
  args.figure.parent.mkdir(parents=True, exist_ok=True)
  plots.material_world({"catalogue": _arrays(materials.CATALOGUE),
                        "random_material": _arrays(drawn)}, args.figure,
                       title=f"synthetic_vt materials at {commit}")
  for name in ("catalogue", "random"):
    print(name, json.dumps(record[name]["links"]),
          "deceptive", record[name]["deceptive"])


if __name__ == "__main__":
  main()

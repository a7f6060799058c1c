"""How much of each property a perfect reader of a material's looks could
know: an upper bound no image model, labelled or not, can pass.

    python launch/look_bound.py --count 20000 --json docs/worlds/look_bound.json

`vtl.data.materials.random_material` (the materials a synthetic_vt world adds
after the catalogue) draws a material's feel and its looks so that its
static friction shows only in its gloss, and its stiffness only in its
family (its kind too: transparent and printed materials are drawn apart);
every other look (colour, mottle, fibres, period, amplitude, shape...) is
drawn within its family's ranges whatever the feel. The best estimate of a
property from everything the material looks like is then its mean over the
materials of the same kind, family and gloss (`LOOKS`, gloss in
`--gloss_bins` quantile bins). This draws `--count` random materials from
the world's generator (`--seed`, ids after the catalogue's; world300's 275
are the first), fits those means on half of them and scores the other
half: the Spearman rho of the estimate against the property over random
sets of `--held_out` materials (the study's held-out set's size), and over
the world's own random materials (`--world`), estimated from draws that
exclude them. `--sets_of RECORD` also scores the held-out sets a
`launch/compare_runs.py` record's members held out (catalogue materials
included, estimated from the random materials' means), to set beside the
models' scores on the same materials. Also each look alone (the kind and family without the gloss,
the gloss alone). Roughness is not bounded here: it is measured on the
relief, which the images show.

Printed: each property's bound, mean and 5-95% of the held-out sets. The
JSON holds them, the arguments and the commit.
"""

import argparse
import json
import pathlib
import shlex
import sys

import numpy as np

from vtl import metrics
from vtl import provenance
from vtl.data import materials as materials_lib

# The property (as the evaluation names it) -> the material's parameter, and
# whether it is ranked in log space (rank is the same either way; the means
# the estimate takes are not).
PROPERTIES = {"friction": ("friction_static", False),
              "hardness": ("stiffness", True)}
# What the estimate conditions on: every look the generator ties to a feel.
LOOKS = ("kind", "family", "gloss")
READERS = {"looks": LOOKS, "kind and family": ("kind", "family"),
           "gloss": ("gloss",)}


def kind(material: materials_lib.Material) -> str:
  """How a material was drawn: ``transparent``, ``printed`` or ``plain``."""
  look = material.appearance
  return ("transparent" if look.transparency > 0 else
          "printed" if look.print else "plain")


def look_columns(world, gloss_edges: np.ndarray) -> dict[str, np.ndarray]:
  """Each of `LOOKS` of every material, as integer codes (gloss: its bin)."""
  kinds = ("plain", "transparent", "printed")
  return {
      "kind": np.array([kinds.index(kind(m)) for m in world]),
      "family": np.array([materials_lib.FAMILIES.index(m.relief.family)
                          for m in world]),
      "gloss": np.digitize([m.appearance.gloss for m in world],
                           gloss_edges[1:-1]),
  }


def cell_estimate(cells_fit: np.ndarray, values_fit: np.ndarray,
                  cells: np.ndarray) -> np.ndarray:
  """Each of `cells`' mean of `values_fit` over the fitted materials of the
  same cell; the fitted materials' overall mean for a cell none has."""
  fitted = {}
  for cell in np.unique(cells_fit, axis=0):
    fitted[tuple(cell)] = values_fit[np.all(cells_fit == cell, axis=1)].mean()
  fallback = values_fit.mean()
  return np.array([fitted.get(tuple(c), fallback) for c in cells])


def property_values(world, name: str) -> np.ndarray:
  """`PROPERTIES[name]` of each material, in log space where it is ranked
  there."""
  parameter, log = PROPERTIES[name]
  values = np.array([getattr(m, parameter) for m in world], np.float64)
  return np.log(values) if log else values


def bound(fit, scored, reader, gloss_edges: np.ndarray) -> dict[str, np.ndarray]:
  """{property: (len(scored),) the estimate of each scored material from
  the `reader`'s looks, its means fitted on `fit`}."""
  columns_fit = look_columns(fit, gloss_edges)
  columns = look_columns(scored, gloss_edges)
  cells_fit = np.stack([columns_fit[k] for k in reader], axis=1)
  cells = np.stack([columns[k] for k in reader], axis=1)
  return {name: cell_estimate(cells_fit, property_values(fit, name), cells)
          for name in PROPERTIES}


def held_out_rhos(estimate: np.ndarray, truth: np.ndarray, size: int,
                  sets: int, seed: int) -> np.ndarray:
  """Spearman rho of `estimate` against `truth` over `sets` random sets of
  `size` of the materials."""
  rng = np.random.default_rng(seed)
  out = []
  for _ in range(sets):
    chosen = rng.choice(len(truth), size, replace=False)
    out.append(metrics.spearman(estimate[chosen], truth[chosen]))
  return np.array(out)


def sets_of(path: str, seed: int) -> list[list[materials_lib.Material]]:
  """The distinct held-out sets of a `launch/compare_runs.py` record, in
  its sets' order, as the materials of the world of seed `seed`."""
  recorded = json.loads(pathlib.Path(path).read_text())
  if "held_out" not in recorded or "sets" not in recorded:
    raise ValueError(f"{path} lists no members' held-out materials; it must "
                     "be a record of launch/compare_runs.py")
  first = {}
  for member, k in enumerate(recorded["sets"]):
    first.setdefault(k, recorded["held_out"][member])
  world = materials_lib.materials(max(max(ids) for ids in first.values()),
                                  seed)
  return [[world[i - 1] for i in first[k]] for k in sorted(first)]


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--count", type=int, default=20000,
                      help="random materials drawn (default 20000)")
  parser.add_argument("--seed", type=int, default=0,
                      help="the world's seed (synthetic_vt's is 0)")
  parser.add_argument("--world", type=int, default=275,
                      help="the world's own random materials: world300's "
                           "275 (default)")
  parser.add_argument("--held_out", type=int, default=60)
  parser.add_argument("--sets", type=int, default=2000,
                      help="random held-out sets scored (default 2000)")
  parser.add_argument("--gloss_bins", type=int, default=20)
  parser.add_argument("--sets_of", metavar="RECORD",
                      help="a compare_runs.py record whose held-out sets to "
                           "score")
  parser.add_argument("--json")
  args = parser.parse_args()
  if args.count < 4 * args.held_out or args.world >= args.count // 2:
    parser.error(f"--count ({args.count}) must give >= 4 held-out sets' "
                 f"materials to each half and exceed twice --world "
                 f"({args.world})")
  first = len(materials_lib.CATALOGUE) + 1
  drawn = [materials_lib.random_material(i, (args.seed, i))
           for i in range(first, first + args.count)]
  own, rest = drawn[:args.world], drawn[args.world:]
  fit, scored = rest[0::2], rest[1::2]
  gloss_edges = np.quantile([m.appearance.gloss for m in fit],
                            np.linspace(0, 1, args.gloss_bins + 1))
  record = {}
  print(f"{args.count} random materials of seed {args.seed}; means fitted on "
        f"{len(fit)}, scored on {len(scored)} in {args.sets} sets of "
        f"{args.held_out}, and on the world's own {len(own)}:")
  for reader_name, reader in READERS.items():
    estimates = bound(fit, scored, reader, gloss_edges)
    on_own = bound(rest, own, reader, gloss_edges)
    for name, estimate in estimates.items():
      rhos = held_out_rhos(estimate, property_values(scored, name),
                           args.held_out, args.sets, args.seed)
      world_rho = metrics.spearman(on_own[name], property_values(own, name))
      row = {"all_scored": metrics.spearman(
                 estimate, property_values(scored, name)),
             "held_out_mean": float(rhos.mean()),
             "held_out_p05": float(np.percentile(rhos, 5)),
             "held_out_p95": float(np.percentile(rhos, 95)),
             "world": world_rho}
      record.setdefault(reader_name, {})[name] = row
      print(f"  {name:9s} from {reader_name:17s} {row['all_scored']:+.2f}; "
            f"sets of {args.held_out}: {row['held_out_mean']:+.2f} "
            f"[{row['held_out_p05']:+.2f}, {row['held_out_p95']:+.2f}]; "
            f"the world's {len(own)}: {world_rho:+.2f}")
  record_sets = sets_of(args.sets_of, args.seed) if args.sets_of else []
  for k, held_out in enumerate(record_sets):
    estimates = bound(rest, held_out, LOOKS, gloss_edges)
    row = {name: metrics.spearman(estimates[name],
                                  property_values(held_out, name))
           for name in PROPERTIES}
    record.setdefault("record_sets", []).append(
        {"ids": [m.id for m in held_out], **row})
    print(f"  {args.sets_of} held-out set {k} ({len(held_out)} materials): "
          + ", ".join(f"{n} {v:+.2f}" for n, v in row.items()))
  if args.json:
    provenance.write_record(args.json, {
        "what": __doc__.split("\n\n")[0], "looks": list(LOOKS),
        "bounds": record, **{k: v for k, v in vars(args).items()
                             if k != "json"},
        "command": shlex.join(["python", "launch/look_bound.py",
                               *sys.argv[1:]]),
        **provenance.git_state()})


if __name__ == "__main__":
  main()

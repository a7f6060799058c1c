"""Edge operator x rotation augmentation: what the image side should keep.

    python launch/sweep.py --config configs/sweep_edges.py --workdir runs/sweep_edges
    python launch/sweep.py --config configs/sweep_edges.py:smoke --workdir /tmp/sweep

Each point is configs/default.py with data.edges.operator in (sobel,
scharr, laplacian, canny, grey, sobel+grey) and crops rotated by up to 0
or 180 degrees (data.crops.max_rotation), 12 points; the summary plots the
best validation and unknown-material losses per point. Sobel and Scharr
keep edge strength and should score alike; Canny keeps only where edges
are, not how strong; grey extracts no edges (docs/results.md: it orders
roughness and hardness that the edges hide, and loses the catalogue's
friction); sobel+grey gives the encoder both, a channel each
(model.image_channels 2).
Arguments: smoke (each point is configs/smoke.py; sobel and laplacian at
180 degrees), epochs (0: the base config's).
"""

import itertools
import pathlib

from vtl import configuration
from vtl import defaults


def get_config(arg=None):
  arg = configuration.parse_arg(arg, smoke=False, epochs=0)
  base = pathlib.Path(__file__).resolve().parent / (
      "smoke.py" if arg.smoke else "default.py")
  operators = (("sobel", "laplacian") if arg.smoke
               else ("sobel", "scharr", "laplacian", "canny", "grey",
                     "sobel+grey"))
  rotations = (180.0,) if arg.smoke else (0.0, 180.0)
  # Smoke points skip the latent-space evaluation: they check the machinery.
  args = ",".join((["evaluate=False"] if arg.smoke else []) +
                  ([f"epochs={arg.epochs}"] if arg.epochs else []))
  # Every operator at every rotation, zipped so that the image channels
  # follow the operator (one per operator of a "+" stack).
  points = list(itertools.product(operators, rotations))
  return configuration.sweep_config(
      f"{base}:{args}" if args else str(base),
      {"data": {"edges": {"operator": tuple(o for o, _ in points)},
                "crops": {"max_rotation": tuple(r for _, r in points)}},
       "model": {"image_channels": tuple(
           len(defaults.edge_operators(o)) for o, _ in points)}},
      kind="zip")

"""Edge operator x rotation augmentation: what the image side should keep.

    python launch/sweep.py --config configs/sweep_edges.py --workdir runs/sweep_edges
    python launch/sweep.py --config configs/sweep_edges.py:smoke --workdir /tmp/sweep

Each point is configs/default.py with data.edges.operator in (sobel,
scharr, laplacian, canny, grey) and crops rotated by up to 0 or 180 degrees
(data.crops.max_rotation), 10 points; the summary plots the best validation
and unknown-material losses per point. Sobel and Scharr keep edge strength
and should score alike; Canny keeps only where edges are, not how strong;
grey extracts no edges (docs/results.md: it orders roughness and hardness
that the edges hide, and loses the catalogue's friction).
Arguments: smoke (each point is configs/smoke.py; sobel and laplacian at
180 degrees), epochs (0: the base config's).
"""

import pathlib

from vtl import configuration


def get_config(arg=None):
  arg = configuration.parse_arg(arg, smoke=False, epochs=0)
  base = pathlib.Path(__file__).resolve().parent / (
      "smoke.py" if arg.smoke else "default.py")
  operators = (("sobel", "laplacian") if arg.smoke
               else ("sobel", "scharr", "laplacian", "canny", "grey"))
  rotations = (180.0,) if arg.smoke else (0.0, 180.0)
  # Smoke points skip the latent-space evaluation: they check the machinery.
  args = ",".join((["evaluate=False"] if arg.smoke else []) +
                  ([f"epochs={arg.epochs}"] if arg.epochs else []))
  return configuration.sweep_config(
      f"{base}:{args}" if args else str(base),
      {"data": {"edges": {"operator": operators},
                "crops": {"max_rotation": rotations}}})

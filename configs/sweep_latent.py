"""Latent size: the paper's 4 latent units against 2 and 8, 3 default runs.

    python launch/sweep.py --config configs/sweep_latent.py --workdir runs/sweep_latent
    python launch/sweep.py --config configs/sweep_latent.py:smoke --workdir /tmp/sweep

Each point is configs/default.py (8 members on world100_t10, 50 held-out
materials) with model.latent_dim in (2, 4, 8); the summary plots the best
validation and unknown-material losses per size, +- their std over the 8
members. Expect
the losses of 4 and 8 units to lie within each other's spread, 2 higher.
Arguments: smoke (each point is configs/smoke.py, sizes 2 and 4), epochs
(0: the base config's).
"""

import pathlib

from vtl import configuration


def get_config(arg=None):
  arg = configuration.parse_arg(arg, smoke=False, epochs=0)
  base = pathlib.Path(__file__).resolve().parent / (
      "smoke.py" if arg.smoke else "default.py")
  sizes = (2, 4) if arg.smoke else (2, 4, 8)
  # Smoke points skip the latent-space evaluation: they check the machinery.
  args = ",".join((["evaluate=False"] if arg.smoke else []) +
                  ([f"epochs={arg.epochs}"] if arg.epochs else []))
  return configuration.sweep_config(
      f"{base}:{args}" if args else str(base),
      {"model": {"latent_dim": sizes}})

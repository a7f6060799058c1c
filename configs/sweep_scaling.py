"""The scaling study: 15, 30, 60 and 120 known materials, fixed held-out sets.

    python launch/sweep.py --config configs/sweep_scaling.py --workdir runs/scaling
    python launch/sweep.py --config configs/sweep_scaling.py:smoke --workdir /tmp/scaling

Each point is configs/scaling.py (synthetic_vt/world300, 60 fixed held-out
materials: the paper's unknown 16-25 and 50 random; 8 members) with
data.split.num_known and train.epochs zipped so that every point trains
about `steps` optimiser steps a member. scaling.png plots every model's
held-out probe rho of each property against num_known (all held-out
materials, then the catalogue's and the random ones apart) with 95%
intervals and the chance p95; sweep_scores.json holds every member's
scores with the commit and config. Runs are resumable: relaunch to finish what is missing.
Arguments: steps, size (crop pixels), held_out_sets (configs/scaling.py's:
1, the one set; 4, each split its own of 4 sets, so the intervals cover
held-out materials too), smoke (configs/smoke.py with 2 and 3 known
materials, 1 epoch: checks the machinery).
"""

import pathlib

from vtl import configuration

HERE = pathlib.Path(__file__).resolve().parent
scaling = configuration.sibling(__file__, "scaling")

KNOWN = (15, 30, 60, 120)


def get_config(arg=None):
  arg = configuration.parse_arg(arg, steps=4096, size=64, held_out_sets=1,
                                smoke=False)
  if arg.smoke:  # the machinery only: configs/smoke.py with 2 and 3 known
    base, known, epochs = f"{HERE / 'smoke.py'}:evaluate=False", (2, 3), (1, 1)
  else:
    base = f"{HERE / 'scaling.py'}:steps={arg.steps},size={arg.size}"
    if arg.held_out_sets != 1:
      base += f",held_out_sets={arg.held_out_sets}"
    known = KNOWN
    epochs = tuple(scaling.epochs_for(k, arg.steps) for k in known)
  return configuration.sweep_config(
      base, {"data": {"split": {"num_known": known}},
             "train": {"epochs": epochs,
                       "eval_every": tuple(map(scaling.eval_every_for,
                                               epochs))}},
      kind="zip", study_x="data.split.num_known", study_figure="scaling.png",
      headline=tuple(f"models/proposed/properties/unknown/ground_truth/{p}/"
                     "probe_rho" for p in ("roughness", "hardness",
                                           "friction")))

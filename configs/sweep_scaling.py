"""The scaling study: 15, 30, 60 and 120 known materials, one held-out set.

    python launch/sweep.py --config configs/sweep_scaling.py --workdir runs/scaling
    python launch/sweep.py --config configs/sweep_scaling.py:smoke --workdir /tmp/scaling

Each point is configs/scaling.py (synthetic_vt/world300, 60 fixed held-out
materials: the paper's unknown 16-25 and 50 random; 8 members) with
data.split.num_known and train.epochs zipped so that every point trains
about `steps` optimiser steps a member. The summary plots the unknown probe
rho of each property per point; summary.json of each run holds every
member's scores, the held-out catalogue and random materials apart, with
chance levels. Runs are resumable: relaunch to finish what is missing.
Arguments: steps, size (crop pixels), smoke (configs/smoke.py with 2 and 3
known materials, 1 epoch: checks the machinery).
"""

import pathlib

from vtl import configuration

HERE = pathlib.Path(__file__).resolve().parent
scaling = configuration.sibling(__file__, "scaling")

KNOWN = (15, 30, 60, 120)


def get_config(arg=None):
  arg = configuration.parse_arg(arg, steps=4096, size=64, smoke=False)
  if arg.smoke:  # the machinery only: configs/smoke.py with 2 and 3 known
    base, known, epochs = f"{HERE / 'smoke.py'}:evaluate=False", (2, 3), (1, 1)
  else:
    base = f"{HERE / 'scaling.py'}:steps={arg.steps},size={arg.size}"
    known = KNOWN
    epochs = tuple(scaling.epochs_for(k, arg.steps) for k in known)
  return configuration.sweep_config(
      base, {"data": {"split": {"num_known": known}},
             "train": {"epochs": epochs}},
      kind="zip",
      headline=tuple(f"models/proposed/properties/unknown/ground_truth/{p}/"
                     "probe_rho" for p in ("roughness", "hardness",
                                           "friction")))

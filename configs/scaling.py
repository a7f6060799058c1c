"""One point of the scaling study: how the number of known materials changes
what the latent space knows about held-out ones (issue: the paper's claim).

    python -m vtl.main --config configs/scaling.py:known=60 --workdir runs/scaling/k60
    python launch/sweep.py --config configs/sweep_scaling.py --workdir runs/scaling

synthetic_vt/world300 (the catalogue and 275 random materials, 4 trials
each); one fixed held-out set of 60 materials, the paper's unknown 16-25
and 50 random ones, the same at every point; `known` known materials drawn
from the other 240 (the known sets of one split index nest across points);
2 seeds x 4 splits = 8 members. Table I's network on edge crops resized to
`size` px (same field of view), Adam 1e-3, batch 15, the paper's MSE, for
about `steps` optimiser steps a member whatever `known` is (epochs =
steps / steps per epoch), evaluated about 16 times. Scored against the
untrained encoder, PCA, the texture features, the supervised ceiling and
the distilled encoder (the proposed target regressed directly, no labels).
Arguments: known, steps, size, seeds, splits, held_out_sets (1: the one
fixed set above; more: split k holds out set k mod held_out_sets, that of
split seed 0 + k mod held_out_sets, so the members' interval covers held-out
materials too; by `launch/held_out_sets.py`, the images of split seed 0's
60 show hardness the least of 21 such sets).
"""

from vtl import configuration
from vtl import defaults

default = configuration.sibling(__file__, "default")

WORLD = "synthetic_vt/world300"
TRIALS, HELD_OUT = 4, 60
CATALOGUE_UNKNOWN = tuple(range(16, 26))
SPLIT_SEED = 0  # the held-out set of docs/scaling/
BASELINES = ("pca", "texture", "untrained", "supervised", "distilled")
EVALUATIONS = 16
SUPERVISED_GRID = ("supervised_learning_rates", "supervised_weight_decays",
                   "supervised_folds")


def epochs_for(known: int, steps: int) -> int:
  """Epochs that give about `steps` optimiser steps to a member with `known`
  materials of TRIALS trials (1 validates, 1 tests)."""
  return defaults.epochs_for_steps(steps, known, TRIALS - 2)


def eval_every_for(epochs: int) -> int:
  """Epochs between evaluations, for about EVALUATIONS of them a run at every
  point: each scores every held-out crop, which a run of 15 known
  materials' 16-step epochs would otherwise spend most of its time on."""
  return defaults.eval_every_for(epochs, EVALUATIONS)


def get_config(arg=None):
  arg = configuration.parse_arg(arg, known=60, steps=4096, size=64, seeds=2,
                                splits=4, held_out_sets=1)
  config = default.get_config(f"seeds={arg.seeds},splits={arg.splits},"
                              f"epochs={epochs_for(arg.known, arg.steps)}")
  config.data.name = WORLD
  config.data.split.update(num_known=arg.known, num_unknown=HELD_OUT,
                           unknown_ids=CATALOGUE_UNKNOWN, seed=SPLIT_SEED,
                           held_out_sets=arg.held_out_sets)
  config.data.crops.resize = arg.size
  config.model.image_size = arg.size
  config.train.checkpoint_every = 5
  config.train.eval_every = eval_every_for(config.train.epochs)
  config.evaluation.baselines = tuple(
      b for b in BASELINES if b in defaults.BASELINES)
  # The ceiling's whole grid and folds (the default run's are cut to fit
  # its 10 minutes).
  grid = defaults.evaluation_config()
  config.evaluation.update({k: grid[k] for k in SUPERVISED_GRID})
  return config

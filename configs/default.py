"""The default run: the paper's network scored on 50 materials it never saw.

    python -m vtl.main --config configs/default.py --workdir runs/default

synthetic_vt/world100_t10 (the 25 catalogue materials and 75 random ones
drawn to resemble them, PFN-VT's 10 trials each: 8 train, 1 validates, 1
tests). One fixed held-out set of 50 materials: the paper's unknown 16-25,
bubble wrap (5, so both deceptive materials are held out) and 39 random
ones; each member knows 35 materials drawn from the other 50 (split seed 2:
no choice of this config was made on it). 2 seeds x 4 splits = 8 members
of Table I's network on edge crops resized to 64 px (the same field of
view), trained as in the paper (Adam 1e-3, batch 15, MSE) for about 768
steps (6 epochs, 894). Then the latent space against the untrained
encoder, PCA, texture features and the supervised ceiling, each score
beside its chance level (report.md). About 9 minutes on a 2-core laptop,
the 1.5-minute data build included (docs/results.md). Arguments: seeds,
splits, known, steps, size, epochs (0: from steps).
"""

from vtl import configuration
from vtl import defaults

paper = configuration.sibling(__file__, "paper")

WORLD = "synthetic_vt/world100_t10"
TRAIN_TRIALS = 8  # of its 10 trials a material
HELD_OUT = 50
# The paper's unknown materials and bubble wrap, the catalogue's other
# deceptive material, are held out in every member.
UNKNOWN_IDS = (5,) + tuple(range(16, 26))
BASELINES = ("pca", "texture", "untrained", "supervised")
EVALUATIONS = 4
# Split seeds 0 and 1 were tried while choosing this config (docs/results.md).
SPLIT_SEED = 2


def get_config(arg=None):
  arg = configuration.parse_arg(arg, seeds=2, splits=4, known=35, steps=768,
                                size=64, epochs=0)
  epochs = arg.epochs or defaults.epochs_for_steps(arg.steps, arg.known,
                                                   TRAIN_TRIALS)
  config = paper.get_config(f"dataset={WORLD},seeds={arg.seeds},"
                            f"epochs={epochs}")
  config.data.split.update(kind="random", count=arg.splits,
                           num_known=arg.known, num_unknown=HELD_OUT,
                           unknown_ids=UNKNOWN_IDS, seed=SPLIT_SEED)
  config.data.crops.resize = arg.size
  config.model.image_size = arg.size
  config.train.eval_every = defaults.eval_every_for(epochs, EVALUATIONS)
  config.train.checkpoint_every = config.train.eval_every
  config.evaluation.baselines = BASELINES
  # The ceiling within the 10 minutes: one learning rate and no weight
  # decay (what the cross-validations with 15 known materials chose,
  # docs/results.md), the epoch chosen by the out-of-fold rank correlation
  # of a 2-fold leave-materials-out cross-validation. The scaling study
  # tries the whole grid.
  config.evaluation.update(supervised_learning_rates=(1e-3,),
                           supervised_weight_decays=(0.0,),
                           supervised_folds=2)
  # The classification baseline, when asked for, at the proposed model's
  # batch: at the paper's 96 it takes too few steps an epoch to train.
  config.evaluation.classification_batch_size = 15
  return config

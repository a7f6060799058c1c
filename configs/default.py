"""The default run: the paper's network on simulated data, 2 seeds x 2 splits.

    python -m vtl.main --config configs/default.py --workdir runs/default

Table I's network itself (200x200 edge crops, 32 channels), trained as in
the paper (Adam 1e-3, batch 15, MSE) for 4 epochs, each evaluated; 4 members:
2 seeds x 2 seeded random 15/10 material splits. Then the evaluation of the
latent space against its baselines (report.md). Builds synthetic_vt on first
use. Arguments: seeds, splits, epochs. The README's results table and
docs/results.md give the measured time, losses and latent-space scores on a
2-core laptop.
"""

from vtl import configuration

paper = configuration.sibling(__file__, "paper")


def get_config(arg=None):
  arg = configuration.parse_arg(arg, seeds=2, splits=2, epochs=4)
  config = paper.get_config(f"dataset=synthetic_vt,seeds={arg.seeds},"
                            f"epochs={arg.epochs}")
  config.data.split.update(kind="random", count=arg.splits, num_known=15)
  config.train.checkpoint_every = 1
  # The classification baseline at the paper's batch of 96 takes 10 steps an
  # epoch: after 4 epochs its validation cross entropy is still 2.44 (chance:
  # ln 15 = 2.71). At the proposed model's batch it trains 64 steps an epoch.
  config.evaluation.classification_batch_size = 15
  return config

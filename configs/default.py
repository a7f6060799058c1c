"""The default run: simulated data, an ensemble of 1 seed x 2 random splits.

    python -m vtl.main --config configs/default.py --workdir runs/default

Table I's architecture at a size today's CPU trains in minutes: the 200x200
crops are area-resampled to 96x96 (same field of view, a 3x3 map after the
encoder) and every layer has 8 channels; 10 epochs, each evaluated.
2 members (1 seed x 2 seeded random 15/10 material splits); more seeds with
`:seeds=2`. Builds synthetic_vt on first use. The README's "Default run"
gives the measured time and losses on a 2-core laptop.
"""

from vtl import configuration

paper = configuration.sibling(__file__, "paper")


def get_config(arg=None):
  arg = configuration.parse_arg(arg, seeds=1, splits=2, epochs=10)
  config = paper.get_config(f"dataset=synthetic_vt,seeds={arg.seeds},"
                            f"epochs={arg.epochs}")
  config.data.split.update(kind="random", count=arg.splits, num_known=15)
  config.data.crops.resize = 96
  config.model.image_size = 96
  config.model.encoder_channels = (8, 8, 8, 8)
  config.model.decoder_channels = (8, 8, 8)
  config.train.checkpoint_every = 2
  return config

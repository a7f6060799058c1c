"""A run end to end in well under a minute, for tests and quick checks.

    python -m vtl.main --config configs/smoke.py --workdir /tmp/smoke
    python -m vtl.main --config configs/smoke.py:model=classification ...

synthetic_vt/small (6 materials x 4 trials), 2 random splits with 3 known
materials, one seed each; the network shrunk to 4 channels on 64x64 crops;
3 epochs. Losses fall but the model learns little: it checks the machinery.
Arguments: seeds, epochs, model (visuo_tactile or classification), evaluate
(False: skip the latent-space evaluation after training).
"""

from vtl import configuration
from vtl import defaults

paper = configuration.sibling(__file__, "paper")


def get_config(arg=None):
  arg = configuration.parse_arg(arg, seeds=1, epochs=3, model="visuo_tactile",
                                evaluate=True)
  if arg.model not in defaults.MODELS:
    raise ValueError(f"model must be one of {sorted(defaults.MODELS)}, got "
                     f"{arg.model!r}")
  config = paper.get_config(f"dataset=synthetic_vt/small,seeds={arg.seeds},"
                            f"epochs={arg.epochs}")
  config.data.split.update(kind="random", count=2, num_known=3)
  config.data.crops.update(num_crops=4, resize=64)
  if arg.model == "classification":
    config.model = defaults.model_config("classification")
    config.model.update(num_classes=3, tactile_channels=(4,) * 4,
                        feature_dim=4)
    config.evaluation.baselines = ()
  else:
    config.model.decoder_channels = (4, 4, 4)
    # Every baseline, the supervised ceiling included, so the tests' smoke
    # run covers them, but the distilled encoder: its 4 principal components
    # need more than 3 known materials (tests/test_baselines.py trains it).
    config.evaluation.baselines = tuple(b for b in defaults.BASELINES
                                        if b != "distilled")
  config.model.update(image_size=64, encoder_channels=(4,) * 4)
  config.train.update(batch_size=8, eval_every=1, checkpoint_every=1,
                      eval_chunk=16)
  config.evaluation.update(run=arg.evaluate, classification_batch_size=8)
  return config

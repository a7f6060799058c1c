"""The paper's comparison network (Table II) on the default run's data and members.

    python -m vtl.main --config configs/classification.py --workdir runs/classification

ClassificationNet (image + tactile -> the 15 known materials, a 4-unit tanh
latent), softmax cross entropy, batch 96 (paper), trained through the same
ensemble as configs/default.py: the same seeds, splits, crops and network
size, so every comparison is seed-for-seed and split-for-split. Reports
validation and test cross entropy and accuracy on the known materials.
"""

from vtl import configuration
from vtl import models

default = configuration.sibling(__file__, "default")


def get_config(arg=None):
  config = default.get_config(arg)
  proposed = config.model
  config.model = models.model_config("classification")
  config.model.update(image_size=proposed.image_size,
                      encoder_channels=proposed.encoder_channels,
                      tactile_channels=proposed.encoder_channels,
                      num_classes=config.data.split.num_known)
  config.train.batch_size = 96
  return config

"""The paper's comparison network (Table II) on the default run's data and members.

    python -m vtl.main --config configs/classification.py --workdir runs/classification

ClassificationNet (image + tactile -> the 15 known materials, a 4-unit tanh
latent), softmax cross entropy, batch 96 (paper), trained through the same
ensemble as configs/default.py: the same seeds, splits, crops and network
size, so every comparison is seed-for-seed and split-for-split. Reports
validation and test cross entropy and accuracy on the known materials, then
evaluates its latent space (report.md). It is the baseline that the default
run's evaluation trains itself (`vtl.defaults.classification_config`).
"""

from vtl import configuration
from vtl import defaults

default = configuration.sibling(__file__, "default")


def get_config(arg=None):
  return defaults.classification_config(default.get_config(arg))

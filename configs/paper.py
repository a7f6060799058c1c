"""The paper's settings exactly (Takahashi & Tan, ICRA 2019, Sec. IV-V).

    python -m vtl.main --config configs/paper.py --workdir runs/paper
    python -m vtl.main --config configs/paper.py:dataset=pfn_vt --workdir runs/pfn

Table I's network on 200x200 edge crops (8 per trial, rotated), batch norm,
MSE, Adam 1e-3, batch 15; 8/1/1 trials per material; materials 1-15 known,
16-25 unknown; one model. Arguments: dataset (synthetic_vt, pfn_vt or
vt_folder), seeds (models per split), epochs. The paper gives no epoch count
(about 1.5 h on a GPU); 100 epochs of 960 samples take about 40 minutes
per model on a 2-core laptop CPU (README, "Performance"). Expect a
validation MSE well below the 0.1-0.2 of predicting a constant.
"""

import ml_collections

from vtl import configuration
from vtl import data
from vtl import distributed
from vtl import evaluate
from vtl import models


def get_config(arg=None):
  arg = configuration.parse_arg(arg, dataset="synthetic_vt", seeds=1,
                                epochs=100)
  config = ml_collections.ConfigDict()
  # Base seed: member (seed s, split k) folds s and k into it.
  config.seed = 0
  # Models per held-out-material split; the ensemble is seeds x splits.
  config.seeds = arg.seeds
  config.model = models.model_config("visuo_tactile")
  config.data = data.data_config()
  config.data.name = arg.dataset
  config.train = ml_collections.ConfigDict(dict(
      epochs=arg.epochs,
      batch_size=15,
      learning_rate=1e-3,
      # Weight of a penalty on correlated latent units (`ensemble.decorrelation`);
      # 0 in the paper.
      latent_decorrelation=0.0,
      # Weight of the reconstruction's amplitude-spectrum error
      # (`ensemble.spectral_mse`); 0 in the paper.
      spectral_loss=0.0,
      # Evaluate (and keep each member's best) every this many epochs.
      eval_every=1,
      # Save the whole ensemble every this many epochs, and at the end.
      checkpoint_every=5,
      keep_checkpoints=3,
      # Samples per evaluation chunk, and members computed together (0: all);
      # both bound memory, neither changes results. The "xla" layers run
      # fastest one member at a time (vmapped, XLA's convolutions become
      # grouped ones, 2-3x slower per member).
      eval_chunk=15,
      member_group=1,
  ))
  # After training: the latent space against the baselines (vtl.evaluate).
  config.evaluation = evaluate.evaluation_config()
  # Where it runs: the processes of a multi-host run (vtl.distributed).
  config.distributed = distributed.distributed_config()
  return config

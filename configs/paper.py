"""The paper's settings exactly (Takahashi & Tan, ICRA 2019, Sec. IV-V).

    python -m vtl.main --config configs/paper.py --workdir runs/paper
    python -m vtl.main --config configs/paper.py:dataset=pfn_vt --workdir runs/pfn

Table I's network on 200x200 edge crops (8 per trial, rotated), batch norm,
MSE, Adam 1e-3, batch 15; 8/1/1 trials per material; materials 1-15 known,
16-25 unknown; one model. Arguments: dataset (synthetic_vt, pfn_vt or
vt_folder), seeds (models per split), epochs. The paper gives no epoch count
(about 1.5 h on a GPU); 100 epochs of 960 samples take about 40 minutes
per model on a 2-core laptop CPU (docs/performance.md). Expect a
validation MSE well below the 0.1-0.2 of predicting a constant.
"""

from vtl import configuration
from vtl import defaults


def get_config(arg=None):
  arg = configuration.parse_arg(arg, dataset="synthetic_vt", seeds=1,
                                epochs=100)
  config = defaults.run_config()
  config.seeds = arg.seeds
  config.data.name = arg.dataset
  config.train.epochs = arg.epochs
  return config

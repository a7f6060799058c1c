"""What each principal component of a run's distilled code carries, and how
well its distilled encoder predicts each from the images.

    python launch/code_components.py --workdir runs/k120 \\
        --json docs/ablations/distilled_code_k120.json

`--workdir` is a finished run whose evaluation trained the distilled baseline
(`baselines/distilled/`). For every split, on its held-out materials: the
Spearman rho of each component of the known materials' code
(`vtl.train.split_regression_targets` of the run's tactile target and
weighting) with each ground-truth property (hardness in log space), and of
each member's material-mean estimate of the component with the component
itself. Means over splits (members) are printed; the JSON holds every value,
the components' spreads on the known materials and the commit.
"""

import argparse

import numpy as np

from vtl import baselines
from vtl import metrics
from vtl import provenance
from vtl import rundir
from vtl import train

PROPERTIES = ("roughness", "hardness", "friction")


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--workdir", required=True)
  parser.add_argument("--json", help="write every value here")
  args = parser.parse_args()
  run_dir = rundir.RunDir(args.workdir)
  config = run_dir.read_config()
  data = train.load_data(config)
  distilled = train.load_run(run_dir.baseline("distilled").path, data)
  code = train.regression_code(distilled.config)
  target, components = code["target"], code["components"]
  estimates = baselines.ensemble_latents(
      distilled.ensemble, distilled.state.params, distilled.state.batch_stats,
      distilled.dataset, distilled.members, data, "prediction").material
  names = list(data.property_names)
  truth = {p: np.asarray(data.properties[:, names.index(p)], np.float64)
           for p in PROPERTIES}
  truth["hardness"] = np.log(truth["hardness"])
  out = {"target": target, "channel_weighting": code["channel_weighting"],
         "channels": list(code["channels"]),
         "components": components, "spread": [], "property_rho": {},
         "estimate_rho": []}
  for j, split in enumerate(data.splits):
    values = train.split_regression_targets(data, split, **code)
    held = split.unknown
    out["spread"].append(train.target_latents(
        data, split, target, components, code["channel_weighting"],
        code["channels"])[split.known].std(axis=0).tolist())
    for p, truth_values in truth.items():
      out["property_rho"].setdefault(p, []).append(
          [metrics.spearman(values[held, c], truth_values[held])
           for c in range(components)])
    for s in range(config.seeds):
      member = estimates[j * config.seeds + s]
      out["estimate_rho"].append([metrics.spearman(member[held, c],
                                                   values[held, c])
                                  for c in range(components)])
  print("spread of each component on the known materials:",
        np.round(np.mean(out["spread"], axis=0), 3))
  for p, rho in out["property_rho"].items():
    print(f"{p:9s} rho of each component, held out:",
          np.round(np.mean(rho, axis=0), 2))
  print("estimate of each component, held out:",
        np.round(np.mean(out["estimate_rho"], axis=0), 2))
  if args.json:
    out.update(workdir=str(args.workdir), **provenance.git_state())
    provenance.write_record(args.json, out)


if __name__ == "__main__":
  main()

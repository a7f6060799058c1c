"""How typical a run's fixed held-out set is: image-only scores of the held-out
sets of other split seeds, computed in seconds, with no training.

    python launch/held_out_sets.py \\
        --config configs/scaling.py:known=120,steps=1024 \\
        --set data.edges.operator=grey --set model.tactile_target=envelope \\
        --set train.channel_weighting=material \\
        --seeds 21 --json docs/ablations/held_out_sets_k120.json

A fixed held-out set (`data.split.num_unknown`) is drawn once, by
`data.split.seed`, and every member of a run shares it, so the intervals over
members cover seeds and known sets, never other held-out materials. This
draws the held-out and known sets of split seeds 0..`--seeds`-1 exactly as a
run with that seed would (`vtl.data.resplit`; the config's own seed among
them) and scores, for each split of each seed, three things that need no
training, each through the probe of `vtl.evaluate.member_metrics` (fitted on
the known materials, unknown probe rho per held-out part):

- ``texture``: the texture features of the crops (the texture baseline), a
  fixed image encoder: how much of each property the images show plainly;
- ``code``: the distilled encoder's code itself, the known materials' mean
  target reduced by PCA (`vtl.train.split_regression_targets`, what
  `vtl.targets` bounds): it reads the held-out materials' recordings;
- ``texture_code``: the code as a ridge regression from the texture
  features predicts it (fitted on the known materials, its penalty by
  leave-one-out), a linear stand-in for the distilled encoder: what of the
  images' hardness, say, survives being learnt through the tactile code.

`--trials N` averages each material's texture features over its first N
trials' photos only (the tactile code is unchanged): how the image-only
scores grow with the photos a material has.

Printed: each seed's mean over its splits, and where the config's own seed
falls among them (its rank, 1 = the lowest). The JSON holds every split's
scores, the config and the commit.
"""

import argparse

import numpy as np

from vtl import baselines
from vtl import configuration
from vtl import data as data_lib
from vtl import defaults
from vtl import evaluate
from vtl import metrics
from vtl import provenance
from vtl import train

SCORES = ("texture", "code", "texture_code")


def seed_scores(data: data_lib.VisuoTactileData, config, features: np.ndarray
                ) -> list[dict]:
  """Every split of `data`: {score: {part: (P,) unknown probe rho of the
  headline properties}} (the `SCORES`)."""
  reference = evaluate.references(data)["ground_truth"]
  headline = [i for i, n in enumerate(reference.property_names)
              if n in evaluate.HEADLINE]
  alphas = tuple(config.evaluation.probe_alphas)
  code_kwargs = train.regression_code(defaults.supervised_config(
      config, target=config.model.tactile_target))
  held_out = evaluate.split_held_out_parts(data, range(len(data.splits)))
  out = []
  for j, split in enumerate(data.splits):
    code = train.split_regression_targets(data, split, **code_kwargs)
    code = np.nan_to_num(code)  # rows of neither part: never fitted or scored
    latents = {"texture": features, "code": code,
               "texture_code": baselines.texture_code(features, code,
                                                      split.known, alphas)}
    scores = {}
    for name, values in latents.items():
      member = evaluate.member_metrics(
          values, split.known, reference, alphas,
          held_out={part: rows[j] for part, rows in held_out.items()})
      scores[name] = {part: member[part]["probe_rho"][headline].tolist()
                      for part in held_out}
    out.append(scores)
  return out


def photo_texture(data: data_lib.VisuoTactileData, highlights: bool,
                  trials: int = 0) -> np.ndarray:
  """(M, F) each material's mean texture features (`baselines.crop_texture`)
  over the crops of its first `trials` trials (0: all of them, the texture
  baseline's `baselines.material_texture`): how the image-only scores grow
  with the photos a material has."""
  if not 0 <= trials:
    raise ValueError(f"--trials must be >= 0, got {trials}")
  counts = np.bincount(data.material, minlength=len(data.material_ids))
  if trials > counts.min():
    raise ValueError(f"--trials {trials}: some materials have only "
                     f"{counts.min()} trial(s)")
  rows = data.trial < trials if trials else np.ones(len(data.trial), bool)
  # Trial indices from 0 in each material (`vtl.data.load`), so every
  # material keeps exactly `trials` of them.
  return baselines.material_latents(
      baselines.texture_latents(data, highlights)[rows], data.material[rows],
      len(data.material_ids))


def rank_of(values: np.ndarray, own: int) -> int:
  """1 + how many of `values` are below `values[own]` (1: the lowest)."""
  return 1 + int(np.sum(values < values[own]))


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--config", required=True)
  parser.add_argument("--set", action="append", default=[],
                      metavar="FIELD=VALUE")
  parser.add_argument("--seeds", type=int, default=21,
                      help="split seeds 0..SEEDS-1 (default 21)")
  parser.add_argument("--trials", type=int, default=0,
                      help="average each material's texture features over "
                           "its first TRIALS trials' photos only (default 0: "
                           "all of them)")
  parser.add_argument("--json", help="write every split's scores here")
  args = parser.parse_args()
  if args.trials < 0:
    parser.error(f"--trials must be >= 0 (0: every photo), got {args.trials}")
  config = configuration.apply_overrides(configuration.load_config(args.config),
                                         args.set)
  configuration.validate(config)
  own = int(config.data.split.seed)
  if not 0 <= own < args.seeds:
    parser.error(f"the config's data.split.seed ({own}) must be among the "
                 f"seeds 0..{args.seeds - 1}")
  data = train.load_data(config)
  try:
    features = photo_texture(data, config.evaluation.texture_highlights,
                             args.trials)
  except ValueError as e:  # more trials than a material has
    parser.error(str(e))
  names = [n for n in evaluate.references(data)["ground_truth"].property_names
           if n in evaluate.HEADLINE]
  per_seed = {}
  for seed in range(args.seeds):
    per_seed[seed] = seed_scores(data_lib.resplit(data, seed=seed), config,
                                 features)
    means = {s: {p: np.mean([split[s][p] for split in per_seed[seed]], axis=0)
                 for p in per_seed[seed][0][s]} for s in SCORES}
    print(f"seed {seed:2d}" + ("*" if seed == own else " ") + "  ".join(
        f" {s} " + " ".join(f"{v:+.2f}" for v in means[s]["unknown"])
        for s in SCORES), flush=True)
  parts = list(per_seed[own][0]["texture"])
  summary = {}
  for s in SCORES:
    for part in parts:
      means = np.array([np.mean([split[s][part] for split in per_seed[seed]],
                                axis=0) for seed in per_seed])  # (seeds, P)
      summary.setdefault(s, {})[part] = {
          name: {"own": float(means[own, i]),
                 "mean": float(means[:, i].mean()),
                 "sd": float(means[:, i].std(ddof=1)),
                 "own_rank": rank_of(means[:, i], own)}
          for i, name in enumerate(names)}
  print(f"seed {own} among {args.seeds} (rank 1 = the lowest):")
  for s in SCORES:
    for part in parts:
      print(f"  {s:12s} {part:18s} " + "  ".join(
          f"{n} {v['own']:+.2f} (mean {v['mean']:+.2f}, sd {v['sd']:.2f}, "
          f"rank {v['own_rank']})" for n, v in summary[s][part].items()))
  if args.json:
    out = {"what": __doc__.split("\n\n")[0], "own_seed": own,
           "trials": args.trials,
           "properties": names, "summary": summary,
           "per_seed": {str(k): v for k, v in per_seed.items()},
           "config": configuration.to_dict(config), **provenance.git_state()}
    provenance.write_record(args.json, out)


if __name__ == "__main__":
  main()

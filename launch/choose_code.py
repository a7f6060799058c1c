"""Choose the distilled encoder's code before any run, on the known materials
only: a linear stand-in of the distilled encoder, cross-validated.

    python launch/choose_code.py \\
        --config configs/scaling.py:known=120,steps=1024,held_out_sets=4 \\
        --set data.edges.operator=grey --set model.tactile_target=envelope \\
        --set train.channel_weighting=material \\
        --codes components proxies proxies+components --split_seeds 0 1 2 \\
        --json docs/ablations/choose_code_k120.json

A code is what the distilled encoder regresses from the images, no labels:
``components``, the first model.latent_dim principal components of the
known materials' mean tactile target (the run's target and weighting), or
``proxies``, the paper's tactile proxies (`vtl.train.split_regression_targets`
of `evaluation.distilled_target`), with the hardness proxy read off the
pad's mean force (``proxies_pad``), every recording of a material averaged
(``proxies_all_trials``) or both (``proxies_pad_all_trials``), and with
the fourth proxy the relief's z range (``proxies_range``,
``proxies_pad_all_trials_range``); ``A+B`` is two side by side.
``properties`` (the ground truth: the ceiling's stand-in, labels used) and
``texture`` (the texture features themselves, no code) are references.

For every split of each split seed (`vtl.data.resplit`; the config's splits
for its own seed), its known materials are dealt into
evaluation.supervised_folds folds as the ceiling's cross-validation deals
them (`vtl.baselines.cross_validation_data`). On each fold: the code fitted
on the other known materials only (principal axes, standardisation), a
ridge regression from the materials' texture features onto it
(`vtl.baselines.texture_code`: the stand-in for the distilled encoder),
and the evaluation's probe from the stand-in's codes to the ground truth
(`vtl.evaluate.member_metrics`, fitted on those materials); scored by the
probe's Spearman rho on the fold's materials. No held-out material of any
split is read: the choice can be made, and recorded, before any run.

Printed: each code's out-of-fold probe rho per property and their mean,
means over folds and splits, per split seed and over all; each code's mean
minus the best's, with its 95% interval over the splits (a code whose
interval includes 0 is tied with the best: the stand-in cannot tell them
apart). In a world beyond the catalogue also the catalogue's materials
that no split holds out, scored with each split's known materials beyond
the catalogue fitted (the choice stays the one made on every fold's
materials). `--code_itself` scores each code as it is, no stand-in: what
an encoder that reproduced it exactly would give, how much of each
property the code carries. The JSON holds every fold's scores, the config and the
commit.
"""

import argparse
import dataclasses

import numpy as np

from vtl import baselines
from vtl import configuration
from vtl import data as data_lib
from vtl import defaults
from vtl import evaluate
from vtl import metrics
from vtl import provenance
from vtl import train

# Codes with no regression of their own: the features themselves, and the
# ground truth (labels: the supervised ceiling's stand-in).
TEXTURE, PROPERTIES = "texture", "properties"
REFERENCES = (TEXTURE, PROPERTIES)
# What is scored apart where a world has more than the catalogue: the
# catalogue's materials no split holds out (`fold_scores`), named as a run's
# part of its held-out catalogue materials (`vtl.evaluate.WORLD_PARTS`).
CATALOGUE = evaluate.WORLD_PARTS[0]
# The label-free codes the distilled encoder can be given: the evaluation
# fields that make each.
_PROXIES = {"distilled_target": defaults.PROXIES}
CODES = {
    "components": {"distilled_target": ""},
    "proxies": _PROXIES,
    # The hardness proxy read off the pad's mean force, not each taxel's.
    "proxies_pad": {**_PROXIES, "distilled_proxy_hardness": "pad"},
    # Every recording of a material averaged, not its training trials only.
    "proxies_all_trials": {**_PROXIES, "distilled_proxy_trials": "all"},
    "proxies_pad_all_trials": {**_PROXIES, "distilled_proxy_hardness": "pad",
                               "distilled_proxy_trials": "all"},
    # The fourth proxy the relief's z range, not roughness x hardness.
    "proxies_range": {**_PROXIES, "distilled_proxy_relief": "range"},
    "proxies_pad_all_trials_range": {**_PROXIES,
                                     "distilled_proxy_hardness": "pad",
                                     "distilled_proxy_trials": "all",
                                     "distilled_proxy_relief": "range"},
}


def code_kwargs(config, name: str) -> dict:
  """`vtl.train.split_regression_targets`' arguments after `split` for the
  code `name` (of `CODES`, or PROPERTIES) of a run of `config`."""
  if name == PROPERTIES:
    return dict(train.GROUND_TRUTH_CODE)
  if name not in CODES:
    raise ValueError(f"unknown code {name!r}; choose from "
                     f"{sorted([*CODES, *REFERENCES])} or A+B of two codes")
  distilled = config.copy_and_resolve_references()
  distilled.evaluation.update(CODES[name])
  return train.regression_code(defaults.supervised_config(
      distilled, target=baselines.distilled_target(distilled)))


def check_codes(config, names) -> None:
  """Refuses an unknown code before any data is loaded."""
  for name in names:
    if name == TEXTURE:
      continue
    for part in name.split("+"):
      code_kwargs(config, part)


def fold_code(data: data_lib.VisuoTactileData, split, config,
              name: str) -> np.ndarray:
  """(M, K) the code `name` (``A+B``: both, side by side) of split `split`,
  fitted on its known materials; zero outside its known and unknown ones
  (rows never fitted nor scored)."""
  parts = [train.split_regression_targets(data, split,
                                          **code_kwargs(config, part))
           for part in name.split("+")]
  return np.nan_to_num(np.concatenate(parts, axis=1).astype(np.float64))


def fold_scores(data: data_lib.VisuoTactileData, config, features: np.ndarray,
                names, split_seed: int, stand_in: bool = True
                ) -> dict[str, dict[str, np.ndarray]]:
  """{part: {code: (splits x folds, P) out-of-fold probe rho of the
  headline properties}} of every split of `data` (drawn by `split_seed`),
  the stand-in of each code (`stand_in` False: the code itself, as an
  encoder that reproduced it exactly would give it), on the folds a run
  with that split seed deals. Parts: "unknown", each fold's materials
  (splits x folds rows); in a world beyond the catalogue also
  `CATALOGUE` (a row per split): each split's known materials beyond the
  catalogue fit, and the catalogue's materials no split holds out are
  scored (`vtl.evaluate.catalogue_materials`), as a run's known materials,
  mostly random ones, are scored on its held-out catalogue materials."""
  reference = evaluate.references(data)["ground_truth"]
  headline = [i for i, n in enumerate(reference.property_names)
              if n in evaluate.HEADLINE]
  alphas = tuple(config.evaluation.probe_alphas)
  cv_data = baselines.cross_validation_data(
      data, config.evaluation.supervised_folds, split_seed)
  folds = {"unknown": cv_data.splits}
  catalogue = evaluate.catalogue_materials(data)
  if catalogue is not None:
    held_out = np.any([split.unknown for split in data.splits], axis=0)
    folds[CATALOGUE] = [dataclasses.replace(
        split, name=f"{split.name}/{CATALOGUE}", known=split.known & ~catalogue,
        unknown=catalogue & ~held_out) for split in data.splits]
  out = {part: {name: [] for name in names} for part in folds}
  for part, splits in folds.items():
    for split in splits:
      for name in names:
        if name == TEXTURE:
          latents = features
        else:
          code = fold_code(data, split, config, name)
          latents = (baselines.texture_code(features, code, split.known,
                                            alphas) if stand_in else code)
        member = evaluate.member_metrics(latents, split.known, reference,
                                         alphas, held_out={"unknown":
                                                           split.unknown})
        out[part][name].append(member["unknown"]["probe_rho"][headline])
  return {part: {name: np.array(rows) for name, rows in scores.items()}
          for part, scores in out.items()}


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--config", required=True)
  parser.add_argument("--set", action="append", default=[],
                      metavar="FIELD=VALUE")
  parser.add_argument("--codes", nargs="+",
                      default=["components", "proxies"],
                      help="codes to compare (default: components proxies); "
                           "the references texture and properties are "
                           "always scored")
  parser.add_argument("--split_seeds", type=int, nargs="+",
                      help="split seeds whose known sets to use (default: "
                           "the config's data.split.seed)")
  parser.add_argument("--code_itself", action="store_true",
                      help="score each code itself, as an encoder that "
                           "reproduced it exactly would (no stand-in): how "
                           "much of each property the code carries")
  parser.add_argument("--json", help="write every fold's scores here")
  args = parser.parse_args()
  config = configuration.apply_overrides(configuration.load_config(args.config),
                                         args.set)
  configuration.validate(config)
  names = [*REFERENCES, *[c for c in args.codes if c not in REFERENCES]]
  try:
    check_codes(config, names)
  except ValueError as e:
    parser.error(str(e))
  seeds = args.split_seeds or [int(config.data.split.seed)]
  data = train.load_data(config)
  features = baselines.material_texture(
      data, config.evaluation.texture_highlights)
  properties = [n for n in evaluate.references(data)[
      "ground_truth"].property_names if n in evaluate.HEADLINE]
  per_seed = {}
  for seed in seeds:
    seed_data = (data if seed == int(config.data.split.seed)
                 else data_lib.resplit(data, seed=seed))
    per_seed[seed] = fold_scores(seed_data, config, features, names, seed,
                                 stand_in=not args.code_itself)
    print(f"split seed {seed}:", flush=True)
    for name in names:
      _print_scores(name, per_seed[seed]["unknown"][name].mean(axis=0))
  parts = list(per_seed[seeds[0]])  # every seed's: the same world's
  # Per split (its folds' mean): the splits are the units the intervals
  # count, folds of one split sharing its materials.
  per_split = {part: {name: np.concatenate([
      per_seed[s][part][name].reshape(len(data.splits), -1,
                                      len(properties)).mean(axis=1)
      for s in seeds]) for name in names} for part in parts}
  codes = [n for n in names if n not in REFERENCES]
  summary, best, tied = {}, None, []
  for part in parts:
    summary[part] = {}
    print(f"{part}, over split seeds {seeds} ({len(seeds)} x "
          f"{len(data.splits)} splits x {config.evaluation.supervised_folds} "
          "folds):")
    for name in names:
      mean = per_split[part][name].mean(axis=0)
      summary[part][name] = {"per_property": dict(zip(properties,
                                                      mean.tolist())),
                             "mean": float(mean.mean())}
      _print_scores(name, mean)
    # The choice is made on every fold's materials; the catalogue's part
    # is reported against the same code.
    if part == "unknown" and codes:
      best = max(codes, key=lambda n: summary[part][n]["mean"])
    for name in codes:
      if name == best:
        continue
      gap = metrics.interval(per_split[part][name].mean(axis=1)
                             - per_split[part][best].mean(axis=1))
      summary[part][name]["minus_best"] = {"mean": gap.mean,
                                           "ci95": [gap.low, gap.high]}
      if gap.high >= 0 and part == "unknown":
        tied.append(name)
      print(f"  {name} - {best}: {gap.mean:+.3f} [{gap.low:+.3f}, "
            f"{gap.high:+.3f}] over {len(per_split[part][name])} splits")
  if best:
    print(f"highest mean of the label-free codes: {best}"
          + (f"; tied with {', '.join(tied)} (their differences' intervals "
             "include 0)" if tied else ""))
  if args.json:
    out = {"what": __doc__.split("\n\n")[0], "properties": properties,
           "scored": "the codes themselves" if args.code_itself
                     else "the stand-in of each code",
           "split_seeds": seeds, "folds": int(config.evaluation.supervised_folds),
           "summary": summary["unknown"], "best": best, "tied": tied,
           "per_seed": {str(s): {n: v.tolist() for n, v in
                                 scores["unknown"].items()}
                        for s, scores in per_seed.items()},
           "config": configuration.to_dict(config), **provenance.git_state()}
    if CATALOGUE in parts:
      out[CATALOGUE] = {
          "what": "each split's known materials beyond the catalogue "
                  "fitted; the catalogue's materials no split holds out "
                  "scored",
          "summary": summary[CATALOGUE],
          "per_seed": {str(s): {n: a.tolist() for n, a in
                                scores[CATALOGUE].items()}
                       for s, scores in per_seed.items()}}
    provenance.write_record(args.json, out)


def _print_scores(name: str, mean: np.ndarray) -> None:
  print(f"  {name:28s} " + " / ".join(f"{v:+.2f}" for v in mean)
        + f"  (mean {mean.mean():+.3f})", flush=True)


if __name__ == "__main__":
  main()

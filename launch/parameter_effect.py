"""How far one material parameter moves what the network sees, against the
spread of a material's own trials: re-rendered, no training.

    python launch/parameter_effect.py \\
        --config configs/scaling.py:known=120,steps=1024 \\
        --set data.edges.operator=grey --parameter gloss --values 0 0.9 \\
        --figure docs/figures/gloss_effect.png --json docs/worlds/gloss_effect.json

A simulated world's materials (the config's synthetic_vt world, `--materials`
of them drawn by `--seed`) are photographed again with the parameter set to
each of the two `--values` (or scaled by them, `--relative`), everything else
kept: the tile, and each trial's view, light and camera noise, drawn from the
seeds the dataset's own images were (`vtl.data.simulation.render_trials`).
Each photo becomes the network's input crops as `vtl.data.load` makes them,
and each crop the texture baseline's features
(`vtl.baselines.crop_texture`), averaged over the trial's crops.

For each feature: each material's change between the two values (the mean
over its trials of the paired difference), in units of the trial-to-trial
standard deviation at the materials' own parameters (pooled over the
materials); beside it, in the same units, how far the materials themselves
differ in it (the standard deviation of their trial means). A change of
about 1 is about the spread of one material's trials; a model that sees the
parameter must tell it from that noise. Printed per feature; the JSON holds
every material's values, the config and the commit; the figure shows one
material (`--show`, its id) at both values and the changes of all.
"""

import argparse
import concurrent.futures
import shlex
import sys

import numpy as np

from vtl import baselines
from vtl import configuration
from vtl import plots
from vtl import preprocess
from vtl import provenance
from vtl.data import loading
from vtl.data import materials as materials_lib
from vtl.data import simulation
from vtl.data import synthetic_vt


def trial_features(material: materials_lib.Material, trials, seed: int,
                   data_config, highlights: bool = False
                   ) -> tuple[np.ndarray, list, list]:
  """(T, C * F) texture features of each trial's crops (their mean;
  `baselines.crop_texture`, with its highlights if `highlights`), the
  trials' photos and their crops, for `material` in world seed `seed`."""
  images = simulation.render_trials(material, trials, seed)
  crops = [preprocess.encode_edges(loading.trial_crops(
      image, data_config, material.id, trial))
           for image, trial in zip(images, trials)]
  return (np.stack([baselines.crop_texture(c, highlights).mean(axis=0)
                    for c in crops]),
          images, crops)


def parameter_effect(world, trials, seed: int, data_config, parameter: str,
                     values, relative: bool = False, threads: int = 2,
                     highlights: bool = False) -> dict:
  """Each material of `world`'s change of each texture feature between the
  two `values` of `parameter`, and the materials' own spread of it.

  Returns:
    ``effect`` (M, C * F): the mean over `trials` of the paired change, in
    ``within`` units, the (C * F,) trial standard deviation at the
    materials' own parameters (pooled over the materials); ``between``
    (C * F,): the standard deviation over the materials of their trial
    means, in the same units; ``first`` [low, high] of the first
    material: its trials' photos and crops.
  """
  if len(trials) < 2:
    raise ValueError(f"a trial standard deviation needs >= 2 trials, got "
                     f"{len(trials)}")
  if len(world) < 2:
    raise ValueError(f"a spread between materials needs >= 2 materials, got "
                     f"{len(world)}")
  def measure(material):  # the photos and crops of the first material only
    versions = [material] + [materials_lib.with_parameter(
        material, parameter, v, relative) for v in values]
    measured = [trial_features(m, trials, seed, data_config, highlights)
                for m in versions]
    return (measured if material is world[0]
            else [(features, None, None) for features, _, _ in measured])

  with concurrent.futures.ThreadPoolExecutor(max_workers=threads) as pool:
    measured = list(pool.map(measure, world))
  own, low, high = (np.stack([m[k][0] for m in measured]) for k in range(3))
  within = np.sqrt(own.var(axis=1, ddof=1).mean(axis=0))
  within = np.where(within > 0, within, np.nan)  # a feature no trial moves
  return dict(effect=(high - low).mean(axis=1) / within, within=within,
              between=own.mean(axis=1).std(axis=0, ddof=1) / within,
              first=[measured[0][k][1:] for k in (1, 2)])


def summary(effect: dict, names) -> dict:
  """{feature: median, 25th and 75th percentiles of the materials' changes,
  and the between-material spread}, in trial standard deviations."""
  quartiles = np.nanpercentile(effect["effect"], [50, 25, 75], axis=0)
  return {n: {"median": float(quartiles[0, i]), "q25": float(quartiles[1, i]),
              "q75": float(quartiles[2, i]),
              "between": float(effect["between"][i])}
          for i, n in enumerate(names)}


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--config", required=True)
  parser.add_argument("--set", action="append", default=[],
                      metavar="FIELD=VALUE")
  parser.add_argument("--parameter", required=True,
                      help="one of vtl.data.materials.PARAMETERS")
  parser.add_argument("--values", type=float, nargs=2, required=True,
                      metavar=("LOW", "HIGH"))
  parser.add_argument("--relative", action="store_true",
                      help="scale each material's own value by the values")
  parser.add_argument("--materials", type=int, default=40)
  parser.add_argument("--seed", type=int, default=0,
                      help="draws the materials from the world")
  parser.add_argument("--trials", type=int, default=0,
                      help="trials a material (default: the world's)")
  parser.add_argument("--show", type=int, help="the figure's material id "
                      "(default: the first drawn)")
  parser.add_argument("--figure")
  parser.add_argument("--json")
  args = parser.parse_args()
  config = configuration.apply_overrides(configuration.load_config(args.config),
                                         args.set)
  configuration.validate(config)
  builder = loading.builder(config.data)
  if not isinstance(builder, synthetic_vt.SyntheticVt):
    parser.error(f"only a synthetic_vt world can be photographed again; the "
                 f"config's data is {config.data.name!r}")
  try:
    materials_lib.parameter_part(args.parameter)
  except ValueError as e:
    parser.error(str(e))
  world, world_seed = builder.world(), builder.builder_config.seed
  if not 2 <= args.materials <= len(world):
    parser.error(f"--materials must be in 2..{len(world)} (the world's "
                 f"materials), got {args.materials}")
  drawn = np.sort(np.random.default_rng(args.seed).choice(
      len(world), args.materials, replace=False))
  chosen = [world[i] for i in drawn]
  if args.show is not None:
    shown = [m for m in chosen if m.id == args.show]
    if not shown:
      parser.error(f"--show {args.show} is not among the drawn materials "
                   f"{[m.id for m in chosen]}")
    chosen.remove(shown[0])
    chosen.insert(0, shown[0])
  trials = list(range(args.trials or builder.builder_config.num_trials))
  data_config = config.data.to_dict()
  effect = parameter_effect(chosen, trials, world_seed, data_config,
                            args.parameter, args.values, args.relative,
                            highlights=config.evaluation.texture_highlights)
  names = baselines.texture_feature_names(
      config.data.edges.operator, config.evaluation.texture_highlights)
  table = summary(effect, names)
  how = "x" if args.relative else ""
  print(f"{args.parameter} {how}{args.values[0]:g} -> {how}{args.values[1]:g}"
        f", {len(chosen)} materials x {len(trials)} trials; change in trial "
        "sds: median [IQR]; the materials' own spread")
  for name, row in sorted(table.items(), key=lambda kv: -abs(kv[1]["median"])):
    print(f"  {name:24s} {row['median']:+6.2f} [{row['q25']:+.2f}, "
          f"{row['q75']:+.2f}]   between {row['between']:.2f}")
  git = provenance.git_state()
  if args.figure:
    (low_images, low_crops), (high_images, high_crops) = effect["first"]
    labels = [f"{args.parameter} {how}{v:g}" for v in args.values]
    plots.parameter_effect(
        dict(features=names, effect=effect["effect"],
             between=effect["between"]),
        [low_images[0], high_images[0]],
        [preprocess.decode_edges(c[0][0, ..., 0])
         for c in (low_crops, high_crops)],
        labels, args.figure,
        title=f"{config.data.name}: {args.parameter} "
              f"{how}{args.values[0]:g} vs {how}{args.values[1]:g}, material "
              f"{chosen[0].id} ({chosen[0].name}); {len(chosen)} materials x "
              f"{len(trials)} trials, at {(git['commit'] or 'unknown')[:7]}")
  if args.json:
    provenance.write_record(args.json, {
        "what": __doc__.split("\n\n")[0], "parameter": args.parameter,
        "values": list(args.values), "relative": args.relative,
        "trials": len(trials), "feature_names": names, "summary": table,
        "materials": [{"id": m.id, "name": m.name, "effect": e.tolist()}
                      for m, e in zip(chosen, effect["effect"])],
        "within": effect["within"].tolist(),
        "between": effect["between"].tolist(),
        "config": configuration.to_dict(config),
        "command": shlex.join(["python", "launch/parameter_effect.py",
                              *sys.argv[1:]]), **git})


if __name__ == "__main__":
  main()

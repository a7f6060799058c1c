"""What a decoder target can teach the latent space, before any training.

    python -m vtl.targets --config configs/default.py --out targets.json \
        [--set data.split.seed=1 ...]

The proposed model's decoder minimises the MSE of its target given an image,
so the most it can learn from a material's images is the material's mean
target; a latent that encodes anything else has nothing in the loss to
reward it. The **target latents** (`vtl.train.target_latents`) are that
bound made concrete for each of `preprocess.TACTILE_TARGETS`: every
material's mean target over its training-role trials (the split's tactile
scale), reduced to the latent's size by PCA fitted on the known materials
(what the distilled baseline regresses from the images; the run's own target
of its evaluation.distilled_channels only). Scored exactly as a
model's latents (`vtl.evaluate.member_metrics`: probe and unit chosen and
fitted on the known materials, rho on the held-out ones), they say how well
a perfect encoder-decoder with that target could order held-out materials:
a target whose material means do not order a property cannot teach it,
however good the images or the training. They read the tactile recordings
of the held-out materials, which no model sees: a bound, not a baseline.
"""

from __future__ import annotations

from collections.abc import Sequence

import ml_collections
import numpy as np

from vtl import configuration
from vtl import data as data_lib
from vtl import defaults
from vtl import errors
from vtl import evaluate
from vtl import provenance
from vtl import train as train_lib


def target_scores(data: data_lib.VisuoTactileData,
                  config: ml_collections.ConfigDict,
                  targets: Sequence[str] = defaults.TACTILE_TARGETS) -> dict:
  """Each target's latents scored on every split of `data`, against the
  ground truth: {"targets": {target: {part: {property: {"mean",
  "per_split"}}}}, "components", "splits"} with the unknown probe rho of the
  held-out parts (`evaluate.held_out_parts`) and the known ones' in-sample."""
  refs = evaluate.references(data)
  if "ground_truth" not in refs:
    raise errors.UsageError(
        f"{data.info.get('dataset')} has no ground-truth properties for every "
        "material; the target latents are scored against them (use "
        "synthetic_vt)")
  reference = refs["ground_truth"]
  components = int(config.model.latent_dim)
  weighting = config.train.get("channel_weighting", "uniform")
  known = np.stack([s.known for s in data.splits])
  held_out = evaluate.split_held_out_parts(data, range(len(data.splits)))
  # The distilled encoder's channels (evaluation.distilled_channels) name
  # those of the run's own target.
  channels = {t: (tuple(config.evaluation.get("distilled_channels", ()))
                  if t == config.model.get("tactile_target") else ())
              for t in targets}
  out = {}
  for target in targets:
    per_split = []
    for j in range(len(data.splits)):
      metrics = evaluate.member_metrics(
          train_lib.target_latents(data, j, target, components, weighting,
                                   channels[target]),
          known[j],
          reference,
          config.evaluation.probe_alphas,
          held_out={part: rows[j] for part, rows in held_out.items()})
      per_split.append(metrics)
    parts = [p for p in per_split[0] if isinstance(per_split[0][p], dict)
             and "probe_rho" in per_split[0][p]]
    out[target] = {
        part: {name: {"mean": float(np.mean([m[part]["probe_rho"][i]
                                             for m in per_split])),
                      "per_split": [float(m[part]["probe_rho"][i])
                                    for m in per_split]}
               for i, name in enumerate(reference.property_names)
               if name in evaluate.HEADLINE}
        for part in parts}
  return {"score": "probe rho of the target latents (each material's mean "
                   "target, PCA to the latent's size), fitted on the known "
                   "materials; mean over splits",
          "components": components, "channel_weighting": weighting,
          "channels": {t: list(c) for t, c in channels.items() if c},
          "splits": [s.name for s in data.splits],
          "targets": out}


def format_scores(scores: dict) -> str:
  lines = [f"{scores['score']} ({len(scores['splits'])} splits, "
           f"{scores['components']} components)"]
  for target, parts in scores["targets"].items():
    for part, values in parts.items():
      lines.append(f"{target:9s} {part:18s} " + "  ".join(
          f"{name} {v['mean']:+.2f}" for name, v in values.items()))
  return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
  import argparse  # noqa: PLC0415
  parser = argparse.ArgumentParser(
      prog="python -m vtl.targets",
      description="How well each decoder target's material means order the "
                  "held-out materials' properties: what a perfect "
                  "encoder-decoder with that target could learn.")
  parser.add_argument("--config", required=True,
                      help="a run config, e.g. configs/default.py or "
                           "configs/default.py:known=15")
  parser.add_argument("--set", action="append", default=[],
                      metavar="FIELD=VALUE",
                      help="override a config field, e.g. "
                           "data.split.seed=1 (repeatable)")
  parser.add_argument("--out", help="write the scores as JSON here")
  parser.add_argument("--debug", action="store_true",
                      help="show the traceback of a user error too")
  args = parser.parse_args(argv)
  with errors.reported("vtl.targets", args.debug):
    config = configuration.apply_overrides(
        configuration.load_config(args.config), args.set)
    configuration.validate(config)
    data = train_lib.load_data(config)
    scores = target_scores(data, config)
    scores.update(config=configuration.to_dict(config),
                  **provenance.git_state())
    if args.out:
      provenance.write_record(args.out, scores)
  print(format_scores(scores))


if __name__ == "__main__":
  main()

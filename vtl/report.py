"""An evaluation's summary.json (its schema), report.md and plots.

`vtl.evaluate` computes the numbers; this module checks their shape against
`SUMMARY_SCHEMA`, writes them in words and draws them. summary.json, schema
version 3::

    run          workdir, dataset, model, epochs, epochs_done, permutations,
                 retrieval_k,
                 members: [{index, seed, split, known, unknown: [material
                           ids]}]
    headline     part ("unknown"), reference, properties, model: what the
                 headline table shows
    references   {name: {properties, units, material_ids, values (M x P)}}
    models       {model: {latent_dim, dead_units: STAT, effective_dim: STAT,
                          retrieval: {reference: STAT},
                          properties: {part: {reference: {property:
                              {probe_rho, probe_r2, unit_rho: STAT,
                               unit, sign, alpha: [per member],
                               chance: {score: CHANCE} (held-out parts)}}}}}}
    reconstruction  {part: {loss, mse_x, mse_y, mse_z: STAT}} (the proposed
                 model's best parameters; normalised units)
    comparisons  [{baseline, reference, property, metric, difference: STAT,
                   over_held_out_sets: SETS (where members share held-out
                   sets in groups), ahead, behind}]: the proposed model minus
                 a baseline, member by member; ahead (behind) when the 95%
                 interval that treats each held-out set as one draw (SETS
                 where there, else the members') lies above (below) 0
    deceptive    [{material_id, name, why, property, reference,
                   members_unknown, abs_error_std, median_other_abs_error_std:
                   STAT or null}]: the paper's failure cases, the probe's
                 |error| in units of the known materials' std

where STAT is {mean, std (ddof 1), ci95: [low, high] (Student's t), n,
per_member: [values]} over the ensemble's members, and CHANCE {mean, p95,
p_value} the member mean's null distribution with the unknown materials'
values permuted (the same permutation for every member; units and probes
stay as fitted on the known materials) and the observed mean's one-sided
p-value. SETS is a STAT over held-out sets instead of members (per_set:
each set's mean over the members that hold it out, `held_out_sets`).
Scores (`SCORES`): probe_rho and probe_r2, of a ridge probe fitted
on the known materials (its penalty by leave-one-out on them), and unit_rho,
the rho of the unit chosen (with its sign) on the known materials. Models: "proposed", and the
baselines of `vtl.baselines.BASELINES` ("classification", "pca",
"supervised", "texture", "untrained"). Parts: "unknown" (the member's
held-out materials, which it never trained on; the probe is fitted on the
known ones and scored here), in a synthetic world larger than the catalogue
also "unknown_catalogue" and "unknown_random" (the held-out materials of
each kind alone, each with its own chance levels), and "known" (in-sample).
Version 3 added the members' unknown materials and those parts.
"""

from __future__ import annotations

import json
import pathlib
from collections.abc import Mapping, Sequence

import numpy as np

from vtl import metrics
from vtl import plots

SCHEMA_VERSION = 3
HEADLINE = ("roughness", "hardness", "friction")
# The scores of a latent space, headline first, as report.md names them.
SCORES = {"probe_rho": "probe ρ", "probe_r2": "probe R²",
          "unit_rho": "unit ρ"}
MODEL_TITLES = {
    "proposed": "proposed (encoder-decoder)",
    "classification": "classification network",
    "distilled": "distilled encoder (tactile code, no labels)",
    "pca": "PCA of edge crops",
    "supervised": "supervised ceiling (labels used)",
    "texture": "texture features of edge crops",
    "untrained": "untrained encoder",
}

_NUMBER = {"type": "number"}
_STAT = {"type": "object", "required": ["mean", "std", "ci95", "n", "per_member"],
         "additionalProperties": False,
         "properties": {"mean": _NUMBER, "std": _NUMBER,
                        "ci95": {"type": "array", "items": _NUMBER,
                                 "minItems": 2, "maxItems": 2},
                        "n": {"type": "integer"},
                        "per_member": {"type": "array", "items": _NUMBER,
                                       "minItems": 1}}}
_STAT_REF = {"$ref": "#/$defs/stat"}
_SETS = {"type": "object", "required": ["mean", "std", "ci95", "n", "per_set"],
         "additionalProperties": False,
         "properties": {**{k: v for k, v in _STAT["properties"].items()
                           if k != "per_member"},
                        "per_set": _STAT["properties"]["per_member"]}}
_STAT_OR_NULL = {"type": ["object", "null"], "$ref": "#/$defs/stat"}
_STRINGS = {"type": "array", "items": {"type": "string"}}
_INTEGERS = {"type": "array", "items": {"type": "integer"}}
_NUMBERS = {"type": "array", "items": _NUMBER}
_CHANCE = {"type": "object", "required": ["mean", "p95", "p_value"],
           "additionalProperties": False,
           "properties": {"mean": _NUMBER, "p95": _NUMBER, "p_value": _NUMBER}}
SUMMARY_SCHEMA = {
    "$defs": {"stat": _STAT},
    "type": "object",
    "required": ["schema_version", "run", "headline", "references", "models",
                 "reconstruction", "comparisons", "deceptive"],
    "additionalProperties": False,
    "properties": {
        "schema_version": {"type": "integer", "enum": [SCHEMA_VERSION]},
        "run": {"type": "object",
                "required": ["workdir", "dataset", "model", "epochs",
                             "epochs_done", "permutations", "retrieval_k",
                             "members"],
                "properties": {
                    "workdir": {"type": "string"}, "dataset": {"type": "string"},
                    "model": {"type": "string"},
                    "epochs": {"type": "integer"},
                    "epochs_done": {"type": "integer"},
                    "permutations": {"type": "integer"},
                    "retrieval_k": {"type": "integer"},
                    "members": {"type": "array", "minItems": 1, "items": {
                        "type": "object",
                        "required": ["index", "seed", "split", "known",
                                     "unknown"],
                        "properties": {"index": {"type": "integer"},
                                       "seed": {"type": "integer"},
                                       "split": {"type": "string"},
                                       "known": _INTEGERS,
                                       "unknown": _INTEGERS}}}}},
        "headline": {"type": "object",
                     "required": ["part", "reference", "properties", "model"],
                     "properties": {"part": {"enum": ["unknown"]},
                                    "reference": {"type": "string"},
                                    "properties": _STRINGS,
                                    "model": {"type": "string"}}},
        "references": {"type": "object", "additionalProperties": {
            "type": "object",
            "required": ["properties", "units", "material_ids", "values"],
            "properties": {"properties": _STRINGS,
                           "units": {"type": "object",
                                     "additionalProperties": {"type": "string"}},
                           "material_ids": _INTEGERS,
                           "values": {"type": "array", "items": {
                               "type": "array", "items": _NUMBER}}}}},
        "models": {"type": "object", "minProperties": 1, "additionalProperties": {
            "type": "object",
            "required": ["latent_dim", "dead_units", "effective_dim",
                         "retrieval", "properties"],
            "additionalProperties": False,
            "properties": {
                "latent_dim": {"type": "integer"},
                "dead_units": _STAT_REF,
                "effective_dim": _STAT_REF,
                "retrieval": {"type": "object",
                              "additionalProperties": _STAT_REF},
                "properties": {
                    "type": "object", "required": ["unknown", "known"],
                    "additionalProperties": {  # part
                        "type": "object", "additionalProperties": {  # reference
                            "type": "object", "additionalProperties": {
                                "type": "object",
                                "required": ["probe_rho", "probe_r2",
                                             "unit_rho", "unit", "sign",
                                             "alpha"],
                                "additionalProperties": False,
                                "properties": {
                                    "probe_rho": _STAT_REF,
                                    "probe_r2": _STAT_REF,
                                    "unit_rho": _STAT_REF,
                                    "unit": _INTEGERS,
                                    "sign": _INTEGERS,
                                    "alpha": _NUMBERS,
                                    "chance": {
                                        "type": "object",
                                        "required": list(SCORES),
                                        "additionalProperties": False,
                                        "properties": {
                                            s: _CHANCE for s in SCORES}}}}}}}}}},
        "reconstruction": {"type": "object", "additionalProperties": {
            "type": "object", "additionalProperties": _STAT_REF}},
        "comparisons": {"type": "array", "items": {
            "type": "object",
            "required": ["baseline", "reference", "property", "metric",
                         "difference", "ahead", "behind"],
            "properties": {"baseline": {"type": "string"},
                           "reference": {"type": "string"},
                           "property": {"type": "string"},
                           "metric": {"enum": list(SCORES)},
                           "difference": _STAT_REF,
                           "over_held_out_sets": _SETS,
                           "ahead": {"type": "boolean"},
                           "behind": {"type": "boolean"}}}},
        "deceptive": {"type": "array", "items": {
            "type": "object",
            "required": ["material_id", "name", "why", "property", "reference",
                         "members_unknown", "abs_error_std",
                         "median_other_abs_error_std"],
            "properties": {"material_id": {"type": "integer"},
                           "name": {"type": "string"},
                           "why": {"type": "string"},
                           "property": {"type": "string"},
                           "reference": {"type": "string"},
                           "members_unknown": {"type": "integer"},
                           "abs_error_std": _STAT_OR_NULL,
                           "median_other_abs_error_std": _STAT_OR_NULL}}},
    },
}

_TYPES = {"object": dict, "array": list, "string": str, "boolean": bool,
          "null": type(None)}


def _type_ok(value, name: str) -> bool:
  if name == "integer":
    return isinstance(value, int) and not isinstance(value, bool)
  if name == "number":
    return (isinstance(value, (int, float)) and not isinstance(value, bool)
            and np.isfinite(value))
  return isinstance(value, _TYPES[name])


def schema_errors(value, schema: Mapping, root: Mapping | None = None,
                  path: str = "$") -> list[str]:
  """Where `value` breaks `schema` (the JSON Schema keywords used above:
  type, enum, required, properties, additionalProperties, minProperties,
  items, minItems, maxItems, $ref to #/$defs); [] when it conforms.

  Numbers must be finite: JSON has no NaN.
  """
  root = schema if root is None else root
  errors = []
  types = schema.get("type")
  if types is not None:
    types = [types] if isinstance(types, str) else types
    if not any(_type_ok(value, t) for t in types):
      return [f"{path}: expected {' or '.join(types)}, got {value!r:.60}"]
    if value is None:
      return []
  if "$ref" in schema:
    name = schema["$ref"].removeprefix("#/$defs/")
    errors += schema_errors(value, root["$defs"][name], root, path)
  if "enum" in schema and value not in schema["enum"]:
    errors.append(f"{path}: {value!r} is not one of {schema['enum']}")
  if isinstance(value, dict):
    for key in schema.get("required", ()):
      if key not in value:
        errors.append(f"{path}: missing {key!r}")
    if len(value) < schema.get("minProperties", 0):
      errors.append(f"{path}: needs at least {schema['minProperties']} entries")
    named = schema.get("properties", {})
    extra = schema.get("additionalProperties", True)
    for key, item in value.items():
      if key in named:
        errors += schema_errors(item, named[key], root, f"{path}.{key}")
      elif extra is False:
        errors.append(f"{path}: unexpected {key!r}")
      elif isinstance(extra, Mapping):
        errors += schema_errors(item, extra, root, f"{path}.{key}")
  if isinstance(value, list):
    if len(value) < schema.get("minItems", 0):
      errors.append(f"{path}: needs at least {schema['minItems']} items")
    if len(value) > schema.get("maxItems", len(value)):
      errors.append(f"{path}: at most {schema['maxItems']} items")
    if "items" in schema:
      for i, item in enumerate(value):
        errors += schema_errors(item, schema["items"], root, f"{path}[{i}]")
  return errors


def validate(summary: Mapping) -> None:
  """Raises ValueError listing where `summary` breaks `SUMMARY_SCHEMA`."""
  errors = schema_errors(json.loads(json.dumps(summary)), SUMMARY_SCHEMA)
  if errors:
    raise ValueError("summary does not match its schema:\n  " +
                     "\n  ".join(errors[:20]))


# ----------------------------------------------------------------------------
# Comparisons and tables.


def _interval(values: Sequence[float]) -> dict:
  i = metrics.interval(np.asarray(values, np.float64))
  return {"mean": i.mean, "std": i.std, "ci95": [i.low, i.high], "n": i.n}


def over_members(values: Sequence[float]) -> dict:
  """A metric over members: mean, std, 95% interval and the values (STAT)."""
  return {**_interval(values), "per_member": [float(v) for v in values]}


def held_out_sets(members: Sequence[Mapping]) -> list[int]:
  """Each member's held-out set, numbered 0, 1, ... in order of first
  appearance: members that hold out the same unknown materials share one."""
  index: dict[tuple, int] = {}
  return [index.setdefault(tuple(m["unknown"]), len(index)) for m in members]


def shared_in_groups(sets: Sequence[int]) -> bool:
  """Whether members holding out `sets` share several sets in groups: more
  than one set, fewer than members. Comparisons are then judged over the
  sets."""
  return 1 < len(set(sets)) < len(sets)


def over_sets(values: Sequence[float], sets: Sequence[int]) -> dict:
  """A per-member metric over held-out sets (SETS): each set's mean over its
  members, then their mean, std and 95% interval. Members that share a set
  are scored on the same materials, so they are not independent draws of
  what a held-out material does; the sets are."""
  values, sets = np.asarray(values, np.float64), np.asarray(sets)
  if values.shape != sets.shape:
    raise ValueError(f"{values.size} values for {sets.size} members' sets")
  per_set = [float(values[sets == s].mean()) for s in np.unique(sets)]
  return {**_interval(per_set), "per_set": per_set}


def comparisons(models: Mapping, proposed: str, reference: str,
                sets: Sequence[int] | None = None) -> list[dict]:
  """The proposed model minus each baseline on the unknown materials, member
  by member, for each headline property and score (`SCORES`).

  `sets`: each member's held-out set (`held_out_sets`). Where the members
  share several sets in groups (`shared_in_groups`), the
  difference is also given over the sets (`over_held_out_sets`), and the
  verdict comes from that interval: ahead (behind) where it lies above
  (below) 0. Otherwise from the members' interval, which covers their seeds
  and known sets, and other held-out materials only as far as each member
  holds out its own."""
  out = []
  if proposed not in models:
    return out
  grouped = sets is not None and shared_in_groups(sets)
  mine = models[proposed]["properties"]["unknown"][reference]
  for baseline, summary in models.items():
    if baseline == proposed:
      continue
    theirs = summary["properties"]["unknown"][reference]
    for prop in HEADLINE:
      for metric in SCORES:
        per_member = np.subtract(mine[prop][metric]["per_member"],
                                 theirs[prop][metric]["per_member"])
        entry = {"baseline": baseline, "reference": reference,
                 "property": prop, "metric": metric,
                 "difference": over_members(per_member)}
        if grouped:
          entry["over_held_out_sets"] = over_sets(per_member, sets)
        verdict = entry.get("over_held_out_sets", entry["difference"])
        # One member (or set) has no interval: no verdict.
        entry["ahead"] = bool(verdict["n"] > 1 and verdict["ci95"][0] > 0)
        entry["behind"] = bool(verdict["n"] > 1 and verdict["ci95"][1] < 0)
        out.append(entry)
  return out


def summary_chance(summary: Mapping, score: str, reference: str) -> dict:
  """{model: {part: {property: chance}}}: a run's summary's chance level of
  the member mean (mean, p95, p-value) of `score` against `reference`, for
  each held-out part ("unknown", "unknown_catalogue", ...) and headline
  property of every model that scores them."""
  out = {}
  for model, stats in summary["models"].items():
    parts = {part: refs[reference] for part, refs in
             stats.get("properties", {}).items()
             if part.startswith("unknown") and reference in refs}
    if parts:
      out[model] = {part: {prop: props[prop]["chance"][score]
                           for prop in HEADLINE}
                    for part, props in parts.items()}
  return out


def _summaries_variant(name: str, summaries: Sequence[Mapping], score: str,
                       reference: str) -> dict:
  """A variant of runs' summaries as `pooled` reads it: every member's held-out
  materials, and of each model all the runs score, each held-out part's and
  headline property's per-member scores and each run's chance level (the
  runs' members in order, `join_members`)."""
  if not summaries:
    raise ValueError(f"variant {name!r} has no runs")
  runs = []
  for summary in summaries:
    levels = summary_chance(summary, score, reference)
    runs.append({
        "held_out": [list(m["unknown"]) for m in summary["run"]["members"]],
        "scores": {model: {part: {prop: refs[reference][prop][score][
            "per_member"] for prop in HEADLINE}
                           for part, refs in stats["properties"].items()
                           if part.startswith("unknown")}
                   for model, stats in summary["models"].items()
                   if model in levels},
        "chance": {model: [{prop: {k: level["unknown"][prop][k]
                                   for k in ("p95", "p_value")}
                            for prop in HEADLINE}]
                   for model, level in levels.items()}})
  return join_members(name, runs)


def recorded_variant(record: Mapping, variant: str, score: str = "probe_rho",
                     reference: str = "ground_truth",
                     runs: Sequence[int] | None = None) -> dict:
  """Variant `variant` of an earlier `pooled` record (its JSON), as `pooled`
  reads a variant: its members' per-member scores, as recorded; `runs`
  (indices of the variant's recorded runs, None: all) keeps those runs'
  members only, in that order (a run's members are its seeds x
  data.split.count, the record's in the order of its runs). A record
  written before records held their members' held-out materials has none
  (``held_out`` None): only its held-out sets pair it, and the caller must
  check its runs are the same members (`launch/compare_runs.py` matches
  their configs).

  Raises:
    ValueError: a record of another score or reference, without the
      variant, or whose runs do not add up to its members.
  """
  for key, wanted in (("score", score), ("reference", reference)):
    if record.get(key) != wanted:
      raise ValueError(f"the record's {key} is {record.get(key)!r}, not "
                       f"{wanted!r}; pool it with --{key} {record.get(key)}")
  if variant not in record.get("models", {}):
    raise ValueError(f"the record has no variant {variant!r}, only "
                     f"{sorted(record.get('models', {}))}")
  members = list(range(record["members"]))
  chance = record["chance"][variant]
  if runs is not None:
    sizes = [int(r["config"]["seeds"]) * int(r["config"]["data"]["split"][
        "count"]) for r in record["runs"][variant]]
    if sum(sizes) != record["members"]:
      raise ValueError(f"the record's runs of {variant!r} hold {sum(sizes)} "
                       f"members by their configs, not its {record['members']}")
    starts = np.cumsum([0, *sizes])
    members = [i for r in runs for i in range(starts[r], starts[r + 1])]
    chance = {model: [levels[r] for r in runs]
              for model, levels in chance.items()}
  held_out = record.get("held_out")
  scores = {model: {part: {prop: [stats[prop]["members"]["per_member"][i]
                                  for i in members] for prop in HEADLINE}
                    for part, stats in parts.items()}
            for model, parts in record["models"][variant].items()}
  return {"held_out": (None if held_out is None
                       else [held_out[i] for i in members]),
          "sets": held_out_sets([{"unknown": [record["sets"][i]]}
                                 for i in members]),
          "scores": scores, "chance": chance}


def keep_members(variant: Mapping, members: Sequence[int]) -> dict:
  """A variant as `pooled` reads it (`recorded_variant`), of the members
  `members` alone (indices into its members, in their order): their held-out
  materials, held-out sets and per-member scores. The chance levels stay
  those of the whole runs."""
  out = dict(variant)
  for key in ("held_out", "sets"):
    if variant.get(key) is not None:
      out[key] = [variant[key][i] for i in members]
  out["scores"] = {model: {part: {prop: [values[i] for i in members]
                                  for prop, values in props.items()}
                           for part, props in parts.items()}
                   for model, parts in variant["scores"].items()}
  return out


def join_members(name: str, variants: Sequence[Mapping]) -> dict:
  """Variants as `pooled` reads them (`recorded_variant`), each of other
  members, as one variant of all their members in order: the models and
  held-out parts all of them score, each run's chance level.

  Raises:
    ValueError: a variant of a record that does not list its members'
      held-out materials (written before records did): its members could
      not be told from the others'.
  """
  if any(v["held_out"] is None for v in variants):
    raise ValueError(f"variant {name!r}: a record that does not list its "
                     "members' held-out materials cannot give it members; "
                     "write the record again with launch/compare_runs.py")
  common = set.intersection(*(set(v["scores"]) for v in variants))
  scores, chance = {}, {}
  for model in sorted(common):
    parts = [p for p in variants[0]["scores"][model]
             if all(p in v["scores"][model] for v in variants)]
    scores[model] = {part: {prop: [x for v in variants
                                   for x in v["scores"][model][part][prop]]
                            for prop in HEADLINE} for part in parts}
    chance[model] = [level for v in variants for level in v["chance"][model]]
  return {"held_out": [h for v in variants for h in v["held_out"]],
          "scores": scores, "chance": chance}


def pooled(variants: Mapping[str, Sequence[Mapping]],
           differences: Sequence[tuple[str, str, str, str]],
           score: str = "probe_rho", reference: str = "ground_truth",
           recorded: Mapping[str, Mapping] | None = None,
           members: Sequence[int] | None = None,
           earlier: Mapping[str, Sequence[Mapping]] | None = None) -> dict:
  """Runs pooled member by member and compared across variants.

  `variants` maps a name to the summaries (summary.json) of its runs, in
  order; each variant's members are its runs' members in that order, and
  every variant must hold out the same materials member by member (the same
  members, trained another way), so variants pair. `recorded` maps more
  names to variants of earlier records (`recorded_variant`), paired with
  the same members. `differences` are (model, variant, model, variant):
  the first minus the second, member by member. Every model, held-out part
  and headline property is given over the members and over their held-out
  sets (`over_sets`), with each run's chance level (p95 and p-value of its
  member mean) beside it; ``held_out`` is each member's held-out materials.
  `earlier` maps a name of `variants` to variants of earlier records whose
  members come before its runs' (`join_members`): runs that add members to
  a recorded study. `members`: those of the pooled members alone (indices
  in their order, the same in every variant; ``kept_members`` then lists
  them), e.g. the members of one run that hold out new materials; the
  chance levels stay the whole runs'.

  Raises:
    ValueError: variants whose members hold out other materials, a
      difference naming a model or variant that is not there, or `members`
      naming none or one the variants do not have.
  """
  if not variants:
    raise ValueError("pooling needs the runs of at least one variant")
  every = {name: _summaries_variant(name, summaries, score, reference)
           for name, summaries in variants.items()}
  for name, before in (earlier or {}).items():
    if name not in every:
      raise ValueError(f"members recorded for variant {name!r}, which has "
                       f"no runs; the variants are {sorted(every)}")
    every[name] = join_members(name, [*before, every[name]])
  names = list(every)
  first = every[names[0]]["held_out"]
  sets = held_out_sets([{"unknown": u} for u in first])
  for name in names[1:]:
    if every[name]["held_out"] != first:
      raise ValueError(
          f"variant {name!r} holds out other materials than {names[0]!r} "
          "member by member; pooled variants must be the same members "
          "(the same seeds and splits, in the same order of runs)")
  for name, variant in (recorded or {}).items():
    if name in every:
      raise ValueError(f"variant {name!r} is given twice")
    same = (variant["held_out"] == first if variant["held_out"] is not None
            else variant["sets"] == sets)
    if not same:
      raise ValueError(
          f"recorded variant {name!r} holds out other materials than "
          f"{names[0]!r} member by member (its held-out sets "
          f"{variant['sets']}, against {sets})")
    every[name] = variant
  if members is not None:
    wrong = sorted({int(i) for i in members if not 0 <= i < len(first)})
    if not members or wrong or len(set(members)) != len(members):
      raise ValueError(
          f"members {list(members)}: the variants have {len(first)} members "
          f"(0-{len(first) - 1}); keep each of them once, at least one"
          + (f"; {wrong} are not among them" if wrong else ""))
    every = {name: keep_members(variant, members)
             for name, variant in every.items()}
    first = [first[i] for i in members]
    sets = held_out_sets([{"unknown": u} for u in first])

  def stat(values):
    return {"members": over_members(values), "sets": over_sets(values, sets)}

  models = {name: {model: {part: {prop: stat(values[prop]) for prop in HEADLINE}
                           for part, values in parts.items()}
                   for model, parts in variant["scores"].items()}
            for name, variant in every.items()}
  chance = {name: variant["chance"] for name, variant in every.items()}
  out = {}
  for a, va, b, vb in differences:
    for model, name in ((a, va), (b, vb)):
      if name not in models or model not in models[name]:
        raise ValueError(f"difference {a}@{va} - {b}@{vb}: variant {name!r} "
                         f"has no model {model!r}")
    first_scores, second_scores = every[va]["scores"][a], every[vb]["scores"][b]
    out[f"{a} ({va}) - {b} ({vb})"] = {
        part: {prop: stat(np.subtract(first_scores[part][prop],
                                      second_scores[part][prop]))
               for prop in HEADLINE}
        for part in sorted(set(first_scores) & set(second_scores))}
  return {"score": score, "reference": reference, "members": len(first),
          "sets": sets, "held_out": first, "models": models, "chance": chance,
          "differences": out,
          **({} if members is None else {"kept_members": list(members)})}


def _mean_std(stat: Mapping | None, digits: int = 2) -> str:
  """A STAT as "mean ± std"; "-" for None."""
  if stat is None:
    return "-"
  return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def _difference(comparison: Mapping) -> str:
  low, high = comparison["difference"]["ci95"]
  verdict = (" ahead" if comparison["ahead"] else
             " behind" if comparison["behind"] else "")
  text = f"{comparison['difference']['mean']:+.2f} [{low:+.2f}, {high:+.2f}]"
  if "over_held_out_sets" in comparison:
    low, high = comparison["over_held_out_sets"]["ci95"]
    text += f", sets [{low:+.2f}, {high:+.2f}]"
  return text + verdict


def _title(model: str) -> str:
  return MODEL_TITLES.get(model, model)


def _with_chance(entry: Mapping, score: str) -> str:
  """"mean ± std (p)" of a score, with its p-value where it has a chance level."""
  text = _mean_std(entry[score])
  chance = entry.get("chance")
  return text if chance is None else f"{text} (p {chance[score]['p_value']:.3f})"


# What a part of the materials is, where its name does not say it.
PART_NOTES = {
    "known": " (the probe scored on the materials it was fitted on)",
    "unknown_catalogue": " (the held-out materials of the 25-material "
                         "catalogue alone; p from permuting them alone)",
    "unknown_random": " (the held-out random materials alone; p from "
                      "permuting them alone)",
}


def property_table(summary: Mapping, part: str, reference: str,
                   names: Sequence[str], scores: Sequence[str] = ("probe_rho",
                                                                   "probe_r2")
                   ) -> str:
  """A markdown table: models x (each score per property), with p-values on
  the held-out parts."""
  head = ("| model | " + " | ".join(f"{p} {SCORES[s]}" for s in scores
                                    for p in names) + " |")
  lines = [head, "|---" * (1 + len(scores) * len(names)) + "|"]
  for model, summary_of_model in summary["models"].items():
    values = summary_of_model["properties"][part].get(reference)
    if values is None:
      continue
    cells = [_with_chance(values[p], s) for s in scores for p in names]
    lines.append(f"| {_title(model)} | " + " | ".join(cells) + " |")
  return "\n".join(lines)


def chance_table(summary: Mapping) -> str:
  """The headline scores' chance levels per model: the mean and 95th
  percentile of the member mean under permuted unknown materials."""
  headline = summary["headline"]
  names, ref = headline["properties"], headline["reference"]
  lines = ["| model | " + " | ".join(f"{p} {SCORES[s]}" for s in SCORES
                                     for p in names) + " |",
           "|---" * (1 + len(SCORES) * len(names)) + "|"]
  for model, summary_of_model in summary["models"].items():
    values = summary_of_model["properties"]["unknown"].get(ref)
    if values is None:
      continue
    cells = [f"{values[p]['chance'][s]['mean']:.2f} / "
             f"{values[p]['chance'][s]['p95']:.2f}"
             for s in SCORES for p in names]
    lines.append(f"| {_title(model)} | " + " | ".join(cells) + " |")
  return "\n".join(lines)


def headline_table(summary: Mapping) -> str:
  headline = summary["headline"]
  return property_table(summary, headline["part"], headline["reference"],
                        headline["properties"])


def markdown(summary: Mapping) -> str:
  """report.md: the headline, the comparisons, then every other table."""
  run, headline = summary["run"], summary["headline"]
  members = run["members"]
  splits = sorted({m["split"] for m in members})
  ref = headline["reference"]
  sets = held_out_sets(members)
  count = len(set(sets))
  if count == 1:
    scored = f"all on the same {len(members[0]['unknown'])} unknown materials"
  else:
    scored = (f"each on its own unknown materials "
              f"({len(members[0]['unknown'])} per member, {count} sets)")
  if count == 1:
    interval = ("its 95% interval over the members (Student's t). Ahead or "
                "behind only where the interval excludes 0; it covers the "
                "members' seeds and known sets, not other held-out materials.")
  elif shared_in_groups(sets):
    interval = ("its 95% interval over the members (Student's t), then "
                f"(\"sets\") over the {count} held-out sets: each set's mean "
                "over the members that hold it out, as one draw of held-out "
                "materials. Members that share a set are scored on the same "
                "materials, so ahead or behind only where the interval over "
                "the sets excludes 0.")
  else:
    interval = ("its 95% interval over the members (Student's t), which "
                f"covers their seeds, known sets and {count} held-out sets. "
                "Ahead or behind only where the interval excludes 0.")
  out = [f"# Evaluation of `{run['workdir']}`", "",
         f"{run['model']} trained on {run['dataset']} for {run['epochs_done']} "
         f"of {run['epochs']} epochs; {len(members)} members "
         f"({len(members) // max(len(splits), 1)} seed(s) x {len(splits)} "
         f"split(s)), scored {scored}. Every number is the mean ± std over the "
         "members (summary.json adds 95% intervals and per-member values).",
         "", f"## Headline: unknown materials, against the {ref.replace('_', ' ')}",
         "",
         "How well each model's latent space orders materials it never saw by "
         "how they feel. A ridge probe is fitted on each member's known "
         "materials (its penalty chosen by leave-one-out on them) and "
         "predicts the unknown materials' property: **probe ρ** is the "
         "Spearman correlation of its predictions with the truth (1: "
         "perfect order, 0: none), **probe R²** their coefficient of "
         "determination in the property's fit space, where the probe is "
         "fitted (log hardness and friction, log1p roughness; "
         "vtl.properties.TRANSFORMS) (1: exact, 0: no better than the "
         "mean, < 0: worse). "
         f"**p**: the share of {run['permutations']:,} permutations of the "
         "unknown materials' "
         "values (the same for every member) under which the member mean "
         "scores at least as high; units, signs and probes stay fitted on "
         "the known materials.", "",
         headline_table(summary), "",
         "Chance levels (mean / 95th percentile of the member mean under the "
         "permutations); **unit ρ**: the correlation of the single unit "
         "chosen, with its sign, on the known materials:", "",
         chance_table(summary), "",
         property_table(summary, headline["part"], ref,
                        headline["properties"], ("unit_rho",)), ""]
  if summary["comparisons"]:
    out += ["## Does the proposed model beat the baselines?", "",
            "Proposed minus baseline, member by member: the mean difference "
            f"and {interval}", "",
            "| baseline | property | Δ probe ρ | Δ probe R² | Δ unit ρ |",
            "|---|---|---|---|---|"]
    rows = {}
    for c in summary["comparisons"]:
      rows.setdefault((c["baseline"], c["property"]), {})[c["metric"]] = c
    for (baseline, prop), c in rows.items():
      out.append(f"| {_title(baseline)} | {prop} | " + " | ".join(
          _difference(c[score]) for score in SCORES) + " |")
    out.append("")
  parts = list(next(iter(summary["models"].values()))["properties"])
  for name, reference in summary["references"].items():
    props = reference["properties"]
    for part in parts:
      if name == ref and part == "unknown":
        continue
      note = PART_NOTES.get(part, "")
      out += [f"## {part.replace('_', ' ').capitalize()} materials, against "
              f"the {name.replace('_', ' ')}{note}", "",
              property_table(summary, part, name, props), ""]
  out += ["## Retrieval, dead units, effective dimension", "",
          "Retrieval: the fraction of unknown materials whose nearest known "
          f"material in latent space is among their {run['retrieval_k']} "
          "nearest known materials in (roughness, hardness, friction) space; "
          f"chance is about {run['retrieval_k']} / known materials. Dead units: latent units constant over every "
          "input. Effective dimension: how many independent directions the "
          "materials' latents span (participation ratio of the units' "
          "correlation eigenvalues; 1: every unit a copy of one).", "",
          "| model | " + " | ".join(f"retrieval ({r.replace('_', ' ')})"
                                    for r in summary["references"])
          + " | dead units | effective dimension |",
          "|---" * (3 + len(summary["references"])) + "|"]
  for model, s in summary["models"].items():
    out.append(f"| {_title(model)} | " + " | ".join(
        _mean_std(s["retrieval"][r]) for r in summary["references"])
               + f" | {_mean_std(s['dead_units'], 1)} of {s['latent_dim']} | "
               f"{_mean_std(s['effective_dim'])} of {s['latent_dim']} |")
  out.append("")
  if summary["reconstruction"]:
    out += ["## Reconstruction (proposed model, best parameters)", "",
            "Mean squared error of the normalised tactile sequence (each "
            "axis scaled to [-1, 1] by the member's known materials).", "",
            "| part | all axes | x | y | z |", "|---|---|---|---|---|"]
    for part, losses in summary["reconstruction"].items():
      out.append(f"| {part} | " + " | ".join(
          _mean_std(losses.get(k), 4) for k in ("loss", "mse_x", "mse_y", "mse_z"))
                 + " |")
    out.append("")
  if summary["deceptive"]:
    out += ["## The paper's failure cases", "",
            "Materials whose looks mislead about their feel. For each member "
            "that did not train on one, the probe's error on it, in units of "
            "the known materials' spread, against the median error on the "
            "member's other unknown materials: a failure case shows up as an "
            "error well above the median.", "",
            "| material | why | property | members unknown | its error | "
            "median other |", "|---|---|---|---|---|---|"]
    for d in summary["deceptive"]:
      out.append(f"| {d['material_id']} {d['name']} | {d['why']} | "
                 f"{d['property']} | {d['members_unknown']} | "
                 f"{_mean_std(d['abs_error_std'])} | "
                 f"{_mean_std(d['median_other_abs_error_std'])} |")
    out.append("")
  out += ["## Definitions", "",
          "- Material latent: the mean of the latent z over all of a "
          "material's trials and crops, from each member's best parameters "
          "(lowest validation loss).",
          "- Proxies: the paper's, from each material's recordings "
          "(`vtl.properties`): roughness = z-axis oscillations per stroke, "
          "hardness = largest |z|, friction = largest |y|.",
          "- Baselines: the paper's classification network (image + tactile "
          "-> known material, trained on the same seeds and splits); PCA: "
          "the first principal components of the edge crops, fitted on the "
          "known materials' training crops; untrained: the members' initial "
          "weights; supervised (a ceiling, labels used): the same image "
          "encoder trained on the known materials' ground-truth properties, "
          "tuned by cross-validation on them, its estimates scored as "
          "latents; distilled (no labels): the same encoder and bottleneck "
          "trained, as the ceiling is, to regress the principal components "
          "of the known materials' mean tactile target.", ""]
  return "\n".join(out)


# ----------------------------------------------------------------------------
# Plots.


def _top_units(latents: np.ndarray, values: np.ndarray) -> tuple[int, int]:
  """The two units most correlated (|rho|) with `values`, by position."""
  if latents.shape[1] < 2:
    return 0, 0
  rho = np.abs(metrics.unit_correlations(latents, values))[:, 0]
  first, second = np.argsort(-rho, kind="stable")[:2]
  return tuple(sorted((int(first), int(second))))


def write_plots(out_dir: pathlib.Path, summary: Mapping, latents: Mapping,
                known: np.ndarray, refs: Mapping, data,
                model_key: str, tactile: tuple | None = None,
                records: Sequence[Mapping] = ()) -> list[pathlib.Path]:
  """Every figure of the evaluation into the folder `out_dir`; returns the paths.

  `tactile`: (sequences, labels) of true and reconstructed sequences
  (`vtl.evaluate.tactile_examples`), plotted when given; `records`: the run's
  metrics.jsonl records, for the training curves.
  """
  out_dir = pathlib.Path(out_dir)
  written = []
  ids = [int(m) for m in data.material_ids]
  lat = latents[model_key].material[0]
  member = summary["run"]["members"][0]
  who = f"member 0 (seed {member['seed']}, split {member['split']})"
  k0 = known[0]
  shading = [(summary["headline"]["reference"], p) for p in HEADLINE]
  if "roughness_x_hardness" in refs["proxies"].property_names:
    shading.append(("proxies", "roughness_x_hardness"))
  for ref_name, prop in shading:
    ref = refs[ref_name]
    values = ref.column(prop)
    # Units chosen on the known materials only, as a reader of the plot would.
    units = _top_units(lat[k0], values[k0])
    label = f"{prop.replace('_', ' ')} ({ref.units.get(prop, '')})".replace(
        " ()", "")
    written.append(plots.latent_scatter(
        lat, units, values, k0, ids, out_dir / f"fig7_{prop}.png", label,
        title=f"{_title(model_key)}, {who}: the materials in the plane of the "
        f"two units most correlated with {prop.replace('_', ' ')} on the known "
        f"materials; shading: {ref_name.replace('_', ' ')}"))
  written.append(plots.latent_pairs(
      lat, k0, ids, out_dir / "latent_pairs.png",
      title=f"{_title(model_key)}, {who}: every pair of latent units "
      "(red known, blue unknown)"))
  if tactile is not None:
    written.append(plots.plot_tactile(
        *tactile[:1], out_dir / "tactile_reconstruction.png", tactile[1],
        title=f"true vs reconstructed tactile sequences, {who}, crop 0 (16 "
        "taxels each)", ylim=None))
  if records:
    written.append(plots.training_curves(
        records, out_dir / "training_curves.png",
        keys=[k for k in ("train_loss", "validation_loss", "unknown_loss")
              if k in records[0]],
        title="training curves per member (best parameters: lowest "
        "validation loss)"))
  ref = summary["headline"]["reference"]
  panels, targets = {}, {}
  for metric in ("probe_rho", "probe_r2"):
    for prop in HEADLINE:
      title = f"{prop} {SCORES[metric]}"
      panels[title] = {_title(m).split(" (")[0]: s["properties"]["unknown"][ref]
                       [prop][metric]["per_member"]
                       for m, s in summary["models"].items()}
      proposed = summary["models"].get(summary["headline"]["model"])
      if proposed is not None:  # the 95th percentile of chance, for the mean
        targets[title] = proposed["properties"]["unknown"][ref][prop][
            "chance"][metric]["p95"]
  limits = {title: ((-1.0, 1.0) if "ρ" in title else (-2.0, 1.0))
            for title in panels}
  written.append(plots.metric_distributions(
      panels, out_dir / "headline_metrics.png", targets, limits,
      title=f"Unknown materials against the {ref.replace('_', ' ')}: each "
      "member (grey; triangles: beyond the axis), the mean with its 95% "
      "interval (black), and chance's 95th percentile for the proposed "
      "model's mean (dashed)"))
  return written

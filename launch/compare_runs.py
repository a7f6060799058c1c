"""Finished runs pooled member by member and compared across variants.

    python launch/compare_runs.py \\
        --runs "1 refit" runs/k120_s0 runs/k120_s1 \\
        --runs "4 refits" runs/k120_s0_r4 runs/k120_s1_r4 \\
        --difference distilled "4 refits" supervised "4 refits" \\
        --difference distilled "4 refits" distilled "1 refit" \\
        --json docs/ablations/refits_k120.json

A variant is one way of training the same members: its runs' members, in
the order given, must hold out the same materials as every other
variant's, so each difference pairs a member with itself. Runs of one
variant pool their members (e.g. the seed-0 and seed-1 runs of a study
point: 16 members). Every model the variant's runs all score is given
for each held-out part and headline property, over the members and over
their held-out sets (`vtl.report.pooled`); each difference (model,
variant, model, variant) is the first minus the second, member by member.

`--recorded NAME FILE VARIANT` pairs a variant of an earlier record of this
command (its JSON) with the runs, its scores read as recorded: runs
trained the same way need not be trained again to be compared. Its
members are those of its recorded runs with the world, splits and seeds
(`MEMBER_FIELDS`) of the first variant's runs, run for run (the seed-0
run of a two-run record pairs with a seed-0 run alone; a run on other
input channels pairs with its members on grey); a record that lists its
members' held-out materials is checked against them too.

Each variant of `--runs` is also tested as one ensemble: the chance level
of its member mean over all its runs' members, their held-out materials
permuted together (`pooled_chance`, from each run's latents.npz; a
variant of one run has its summary's), as `vtl.evaluate` tests one run's;
a p-value no run reaches alone can need the members of two.

`--join VARIANT FILE RECORDED` puts the members of variant RECORDED of an
earlier record first in VARIANT, their scores as recorded: a run that adds
members to a recorded study is pooled with them whose workdirs are gone (a
record keeps no latents, so such a variant has no pooled p-value).

`--members 20-23` keeps those of the pooled members alone (from 0, in the
order of the runs and of each run's members.json), in every variant, for
their scores, differences and pooled p-value: e.g. the members of a third
run that hold out materials the first two runs' members do not.

`--bootstrap 2000` gives each difference a second interval, over the
held-out materials: the members' interval covers their seeds and known
sets, never which materials were held out, and the catalogue's 10 are
held out by every member alike (`vtl.evaluate.material_bootstrap`, from
both variants' latents.npz; none for recorded or joined members).

Printed: each model's member means and the differences with their
intervals, and each variant's pooled p-value. The JSON holds every member's
scores, each run's chance level and each variant's pooled one
(``pooled_chance``), config and code (its run.json), and this command with
its commit.
"""

import argparse
import json
import pathlib
import shlex
import sys

import ml_collections
import numpy as np

from vtl import configuration
from vtl import errors
from vtl import provenance
from vtl import report
from vtl import rundir


def load(path: str) -> dict:
  """A finished run's summary, config and code.

  Raises:
    vtl.errors.UserError: where the run has not been evaluated.
  """
  run_dir = rundir.RunDir(pathlib.Path(path))
  summary = run_dir.path / "summary.json"
  if not summary.is_file():
    raise errors.UserError(
        f"{path} has no summary.json: it is not a finished, evaluated run. "
        f"Finish it (python -m vtl.main --workdir {path} ...) or evaluate it "
        f"(python -m vtl.evaluate --workdir {path})")
  run_json = run_dir.path / rundir.RUN_FILE
  return {"path": str(path), "summary": json.loads(summary.read_text()),
          "config": configuration.to_dict(run_dir.read_config()),
          "code": (json.loads(run_json.read_text()).get("code", [])
                   if run_json.is_file() else [])}


# The config fields that fix a run's members: its world, splits and seeds
# (`match_recorded_runs`). How the images and recordings are prepared
# (data.edges, data.crops, ...) makes another variant of the same members.
MEMBER_FIELDS = ("data.name", "data.split", "seed", "seeds")


def member_config(config: dict) -> dict:
  """A run's config dict reduced to its `MEMBER_FIELDS`."""
  out = {}
  for field in MEMBER_FIELDS:
    value = config
    for part in field.split("."):
      value = value.get(part) if isinstance(value, dict) else None
    out[field] = value
  return out


def match_recorded_runs(name: str, recorded: list[dict], runs: list[dict]
                        ) -> list[int]:
  """The recorded runs of `runs`' members, one for each of `runs` in order:
  the first not yet taken with the same `MEMBER_FIELDS` configs (`pooled`
  then checks the held-out materials of a record that lists them).

  Raises:
    vtl.errors.UserError: naming a run no recorded run matches.
  """
  out = []
  for run in runs:
    same = [i for i, old in enumerate(recorded) if i not in out
            and member_config(old["config"]) == member_config(run["config"])]
    if not same:
      raise errors.UserError(
          f"recorded variant {name!r}: none of its runs "
          f"({', '.join(r['path'] for r in recorded) or 'none'}) has the "
          f"world, splits and seeds ({', '.join(MEMBER_FIELDS)}) of "
          f"{run['path']}, so none is its members; pair it with runs of "
          "the same world, splits and seeds")
    out.append(same[0])
  return out


def recorded(name: str, path: str, variant: str, runs: list[dict] | None,
             score: str, reference: str, option: str = "--recorded"
             ) -> tuple[dict, list[dict]]:
  """The variant `variant` of the record at `path` (`report.recorded_variant`)
  paired with `runs`: of its runs, those with `runs`' members, in their
  order (by their configs, `match_recorded_runs`), and those runs; `runs`
  None: all its runs' members. `option` names the option in an error.

  Raises:
    vtl.errors.UserError: a missing or other record, or other members.
  """
  try:
    record = json.loads(pathlib.Path(path).read_text())
    old_runs = record.get("runs", {}).get(variant, [])
    chosen = (list(range(len(old_runs))) if runs is None
              else match_recorded_runs(name, old_runs, runs))
    out = report.recorded_variant(record, variant, score, reference,
                                  None if runs is None else chosen)
  except (OSError, json.JSONDecodeError) as e:
    raise errors.UserError(f"{option} {name}: cannot read the record "
                           f"{path}: {e}") from e
  except ValueError as e:
    raise errors.UserError(f"{option} {name}: {path}: {e}") from e
  return out, [{**old_runs[i], "recorded": path} for i in chosen]


# What a chance level depends on beyond the latents: the runs pooled must
# agree on them.
CHANCE_SETTINGS = ("permutations", "permutation_seed", "probe_alphas",
                   "retrieval_k")


def pooled_chance(runs: list[dict], score: str, reference: str,
                  permutations: int | None = None,
                  members: list[int] | None = None,
                  cache: dict | None = None) -> dict | str:
  """{model: {part: {property: chance}}}: the chance level of the member
  mean of every member of `runs` together (`vtl.evaluate.pooled_chance`),
  `score` against `reference`, for each model and held-out part all the
  runs scored; or why it cannot be computed (a run evaluated before vtl kept
  its latents, runs of other worlds or evaluation settings). One run's is
  its summary's, which pooling its members alone reproduces.
  `permutations`: that many draws instead of the runs' own (the first of
  them the runs' draws), the p-value resolved to 1 / (permutations + 1).
  `members`: of the runs' members (in order), these alone. `cache`: the
  latents already read (`cached_latents`)."""
  if len(runs) == 1 and permutations is None and members is None:
    return (report.summary_chance(runs[0]["summary"], score, reference)
            or f"the run has no reference {reference!r}")
  from vtl import evaluate  # noqa: PLC0415  JAX only when pooling
  kept = cached_latents(runs, reference, members, cache)
  if isinstance(kept, str):
    return kept
  evaluation = kept["evaluation"]
  if permutations is not None:
    evaluation.permutations = permutations
  out = {}
  for model, material in kept["material"].items():
    levels = evaluate.pooled_chance(material, kept["known"],
                                    {reference: kept["reference"]},
                                    evaluation, kept["held_out"])[reference]
    out[model] = {part: {prop: levels[part][prop][score]
                         for prop in report.HEADLINE}
                  for part in kept["held_out"]}
  return out


def pooled_latents(runs: list[dict], reference: str,
                   members: list[int] | None = None) -> dict | str:
  """The kept latents of every member of `runs` together (each run's
  latents.npz, `members` of them alone): {"material": {model: (E, M, U)}
  for the models all the runs scored, "known": (E, M), "held_out": {part:
  (E, M)} for the parts all scored, "reference": `reference`'s values,
  "evaluation": the runs' `CHANCE_SETTINGS`}; or why there are none (a run
  evaluated before vtl kept its latents, runs of other worlds or settings).
  """
  from vtl import evaluate  # noqa: PLC0415  JAX only when pooling
  kept = [rundir.RunDir(pathlib.Path(r["path"])).read_latents() for r in runs]
  missing = [r["path"] for r, k in zip(runs, kept) if k is None]
  if missing:
    return (f"{', '.join(missing)} kept no {rundir.LATENTS_FILE} (evaluated "
            "before vtl wrote it); python -m vtl.evaluate --workdir RUN "
            "writes it from the finished run")
  settings = [{k: r["config"]["evaluation"][k] for k in CHANCE_SETTINGS}
              for r in runs]
  if any(s != settings[0] for s in settings):
    return (f"the runs' evaluation settings ({', '.join(CHANCE_SETTINGS)}) "
            f"differ: {settings}")
  refs = [evaluate.recorded_references(r["summary"]) for r in runs]
  if reference not in refs[0]:
    return f"the runs have no reference {reference!r}"
  values = refs[0][reference].values
  if any(not np.array_equal(k["material_ids"], kept[0]["material_ids"])
         or not np.array_equal(r[reference].values, values)
         for k, r in zip(kept, refs)):
    return "the runs are of other worlds (other materials or values)"
  models = [m for m in kept[0]["material"]
            if all(m in k["material"] for k in kept)]
  parts = [p for p in kept[0]["held_out"] if all(p in k["held_out"]
                                                 for k in kept)]
  rows = (slice(None) if members is None else np.asarray(members))
  return {
      "material": {m: np.concatenate([k["material"][m] for k in kept])[rows]
                   for m in models},
      "known": np.concatenate([k["known"] for k in kept])[rows],
      "held_out": {p: np.concatenate([k["held_out"][p] for k in kept])[rows]
                   for p in parts},
      "reference": refs[0][reference],
      "evaluation": ml_collections.ConfigDict(settings[0])}


def cached_latents(runs: list[dict], reference: str,
                   members: list[int] | None = None,
                   cache: dict | None = None) -> dict | str:
  """`pooled_latents` of `runs`, read once per `cache` (a dict the caller
  keeps; None: read now): the pooled chance and the materials' intervals
  read the same files."""
  if cache is None:
    return pooled_latents(runs, reference, members)
  key = (tuple(r["path"] for r in runs), reference,
         None if members is None else tuple(members))
  if key not in cache:
    cache[key] = pooled_latents(runs, reference, members)
  return cache[key]


def material_intervals(runs: dict[str, list[dict]],
                       differences: list[tuple[str, str, str, str]],
                       reference: str, draws: int, seed: int,
                       members: list[int] | None = None,
                       cache: dict | None = None) -> dict:
  """{difference: {part: {property: interval} | reason} | reason}: each
  difference's interval over the held-out materials
  (`vtl.evaluate.material_bootstrap`, `draws` resamples from `seed`), from
  both variants' kept latents (`cache`: those already read); the reason
  where they have none (a recorded or joined variant, a run evaluated
  before vtl kept its latents), and for a part the two variants hold out
  differently or where a member holds out none of its materials."""
  from vtl import evaluate  # noqa: PLC0415  JAX only when pooling
  cache = {} if cache is None else cache  # each variant's, read once

  def of(variant):
    if any("recorded" in r for r in runs[variant]):
      return (f"variant {variant!r} holds recorded members, whose latents "
              "a record does not keep")
    return cached_latents(runs[variant], reference, members, cache)

  out = {}
  for a, va, b, vb in differences:
    key = f"{a} ({va}) - {b} ({vb})"
    kept = [of(va), of(vb)]
    reasons = [k for k in kept if isinstance(k, str)]
    if reasons:
      out[key] = reasons[0]
      continue
    first, second = kept
    out[key] = {}
    for part, rows in first["held_out"].items():
      if part not in second["held_out"]:
        continue  # a part only one variant scores: no difference to take
      empty = np.flatnonzero(~rows.any(axis=1))  # members holding none
      if not np.array_equal(rows, second["held_out"][part]):
        out[key][part] = "the two variants hold out other materials here"
      elif len(empty):
        out[key][part] = (f"member(s) {', '.join(map(str, empty))} hold out "
                          "none of these materials")
      else:
        out[key][part] = evaluate.material_bootstrap(
            first["material"][a], second["material"][b], first["known"],
            first["reference"], first["evaluation"], rows, draws, seed)
  return out


def parse_members(spec: str) -> list[int]:
  """Member indices from "4-7", "0,2" or "0,4-7" (ranges inclusive).

  Raises:
    vtl.errors.UserError: a spec that is not such a list.
  """
  out = []
  try:
    for part in spec.split(","):
      low, _, high = part.strip().partition("-")
      low, high = int(low), int(high or low)
      if high < low:
        raise ValueError(part)
      out.extend(range(low, high + 1))
  except ValueError:
    out = []
  if not out:
    raise errors.UserError(f"--members {spec!r}: give member indices, from "
                           "0, as a list of numbers and ranges: 4-7 or 0,4-7")
  return out


def _interval(stat: dict) -> str:
  low, high = stat["ci95"]
  return f"{stat['mean']:+.3f} [{low:+.3f}, {high:+.3f}]"


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(
      prog="python launch/compare_runs.py",
      description="Pool finished runs member by member; compare variants.")
  parser.add_argument("--runs", nargs="+", action="append", required=True,
                      metavar=("NAME", "WORKDIR"),
                      help="a variant's name and its runs' workdirs, in order")
  parser.add_argument("--recorded", nargs=3, action="append", default=[],
                      metavar=("NAME", "FILE", "VARIANT"),
                      help="a variant of an earlier record of this command, "
                           "named NAME here")
  parser.add_argument("--join", nargs=3, action="append", default=[],
                      metavar=("VARIANT", "FILE", "RECORDED"),
                      help="the members of variant RECORDED of an earlier "
                           "record, as recorded, before the runs' members "
                           "of VARIANT")
  parser.add_argument("--difference", nargs=4, action="append", default=[],
                      metavar=("MODEL", "VARIANT", "MODEL", "VARIANT"),
                      help="the first model of its variant minus the second")
  parser.add_argument("--score", default="probe_rho", choices=report.SCORES)
  parser.add_argument("--reference", default="ground_truth")
  parser.add_argument("--permutations", type=int,
                      help="draws of each variant's pooled chance level "
                           "(default: the runs' own, evaluation."
                           "permutations); a p-value is resolved to "
                           "1 / (draws + 1)")
  parser.add_argument("--bootstrap", type=int, default=0, metavar="DRAWS",
                      help="also each difference's interval over the "
                           "held-out materials: DRAWS resamples of them "
                           "(from the runs' evaluation.permutation_seed), "
                           "the members fixed; 0: none")
  parser.add_argument("--members",
                      help="of the pooled members (from 0, in the order of "
                           "the runs and of each run's members.json), these "
                           "alone, e.g. 20-23: a run's members that hold out "
                           "new materials")
  parser.add_argument("--json", help="write every number here")
  parser.add_argument("--debug", action="store_true",
                      help="show the traceback of a user error too")
  args = parser.parse_args(argv)
  with errors.reported("compare_runs", args.debug):
    if any(len(r) < 2 for r in args.runs):
      raise errors.UserError("--runs takes a variant's name and at least "
                             "one workdir")
    if args.bootstrap < 0:
      raise errors.UserError(f"--bootstrap {args.bootstrap}: must be 0 "
                             "(none) or a number of draws")
    if args.permutations is not None and args.permutations < 1:
      raise errors.UserError(f"--permutations {args.permutations}: must be "
                             "at least 1")
    members = None if args.members is None else parse_members(args.members)
    runs = {r[0]: [load(p) for p in r[1:]] for r in args.runs}
    first = runs[args.runs[0][0]]
    earlier = {}
    for name, path, variant in args.recorded:
      if name in runs:
        raise errors.UserError(f"variant {name!r} is given twice")
      earlier[name], runs[name] = recorded(name, path, variant, first,
                                           args.score, args.reference)
    before, joined = {}, {}
    for name, path, variant in args.join:
      if name not in {r[0] for r in args.runs}:
        raise errors.UserError(f"--join {name}: no --runs variant is named "
                               f"{name!r}; join a record to one of them")
      members_of, runs_of = recorded(name, path, variant, None, args.score,
                                     args.reference, "--join")
      before.setdefault(name, []).append(members_of)
      joined.setdefault(name, []).extend(runs_of)
    try:
      out = report.pooled({k: [r["summary"] for r in runs[k]]
                           for k in (r[0] for r in args.runs)},
                          [tuple(d) for d in args.difference], args.score,
                          args.reference, earlier, members, before)
    except ValueError as e:
      raise errors.UserError(str(e)) from e
    chance, cache = {}, {}  # the latents read, for the bootstrap too
    for name in (r[0] for r in args.runs):
      records = sorted({run["recorded"] for run in joined.get(name, [])})
      chance[name] = (
          f"it holds members of {', '.join(records)}, and a record keeps "
          "their scores, not their latents" if records else pooled_chance(
              runs[name], args.score, args.reference, args.permutations,
              out.get("kept_members"), cache))
    runs.update({name: [*old, *runs[name]] for name, old in joined.items()})
    out["pooled_chance"] = {k: v for k, v in chance.items()
                            if isinstance(v, dict)}
    if args.bootstrap:
      out["material_intervals"] = material_intervals(
          runs, [tuple(d) for d in args.difference], args.reference,
          args.bootstrap, int(first[0]["config"]["evaluation"][
              "permutation_seed"]), out.get("kept_members"), cache)
    print(f"{out['members']} members, {len(set(out['sets']))} held-out sets; "
          f"{args.score}, {' / '.join(report.HEADLINE)}")
    # A pooled p to the digits its draws resolve, 1 / (draws + 1).
    digits = {name: max(3, len(str(args.permutations or runs[name][0][
        "config"]["evaluation"]["permutations"])) - 1)
              for name in out["pooled_chance"]}
    for name, models in out["models"].items():
      for model, parts in models.items():
        pooled = out["pooled_chance"].get(name, {}).get(model)
        print(f"  {model} ({name}):", " | ".join(
            _interval(parts["unknown"][p]["members"]) for p in report.HEADLINE)
            + ("" if pooled is None else "; p of the member mean " + " / ".join(
                f"{pooled['unknown'][p]['p_value']:.{digits[name]}f}"
                for p in report.HEADLINE)))
    for name, reason in chance.items():
      if isinstance(reason, str):
        print(f"  {name}: no pooled chance level: {reason}")
    for key, parts in out["differences"].items():
      print(f"  {key}:", " | ".join(
          f"{_interval(parts['unknown'][p]['members'])}, sets "
          f"{_interval(parts['unknown'][p]['sets'])}"
          for p in report.HEADLINE))
      bootstrap = out.get("material_intervals", {}).get(key)
      if isinstance(bootstrap, str):
        print(f"    no interval over materials: {bootstrap}")
      for part, props in (bootstrap or {}).items() if isinstance(
          bootstrap, dict) else ():
        print(f"    over {part} materials:", f"none: {props}" if isinstance(
            props, str) else " | ".join(
                f"{props[p]['mean']:+.3f} [{props[p]['ci95'][0]:+.3f}, "
                f"{props[p]['ci95'][1]:+.3f}]" for p in report.HEADLINE))
    if args.json:
      record = {"command": shlex.join(
                    ["python", "launch/compare_runs.py",
                     *(sys.argv[1:] if argv is None else argv)]),
                "code": provenance.git_state(),
                "runs": {k: [{key: r[key] for key in
                              ("path", "config", "code", "recorded") if key in r}
                             for r in v] for k, v in runs.items()},
                **out}
      provenance.write_record(args.json, record)
      print(f"wrote {args.json}")


if __name__ == "__main__":
  main()

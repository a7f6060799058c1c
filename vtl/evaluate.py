"""Evaluation: what each member's latent space knows about materials it never saw.

    python -m vtl.evaluate --workdir runs/default

`python -m vtl.main` runs it after training (``config.evaluation.run``); this
command re-runs it on a finished run's workdir, writing:

- ``predictor.json``: every member's property probes and the materials'
  latents, what `vtl.predict` estimates new images with;
- ``summary.json``: every metric per model, mean, std and 95% interval over
  the members (`vtl.report.SUMMARY_SCHEMA` documents and checks it);
- ``latents.npz``: every model's material latents and the materials each
  member knew and held out, so several runs' members can be tested together
  (`pooled_chance`, ``launch/compare_runs.py``);
- ``report.md``: the same in tables a reader understands, headline first;
- ``plots/*.png``: the paper's Fig. 7 per property, all latent pairs, true vs
  reconstructed tactile sequences, training curves, and the headline metrics'
  spread over the ensemble, proposed against the baselines.

What is measured, per member (its own seed and split):

1. **Latents** of every trial and crop from the member's best parameters;
   a material's latent is the mean over its trials and crops.
2. **References** per material: the ground truth where the dataset has it
   (``ground_truth``) and the paper's proxies from the material's own
   recordings (``proxies``, `vtl.properties`). Computing them for the unknown
   materials is evaluation only: nothing is fitted on the unknown materials.
3. **Metrics** on the unknown materials (and in-sample on the known ones),
   everything chosen or fitted on the known materials only: a ridge probe
   in each property's fit space (`vtl.properties.TRANSFORMS`: log hardness,
   ...; its penalty by leave-one-out on them), scored by Spearman's rho (the
   headline) and R^2 in that space; the unit chosen, with its sign, on them (its rho);
   each score's chance level from permutations of the unknown materials'
   values (`chance_levels`); retrieval (is an unknown material's nearest known
   material in latent space among its 3 nearest in property space); dead
   units; the effective dimension of the materials' latents (1 when the
   units are copies of one another); reconstruction MSE per axis.
4. **Baselines** (`vtl.baselines`), scored by the same functions on the same
   members' splits: the paper's classification network (trained here on the
   same seeds and splits, in ``baselines/classification``), the supervised
   ceiling (the same image encoder trained on the known materials'
   properties, tuned by cross-validation on them, in
   ``baselines/supervised``), the first principal components of the edge
   crops, texture features and the untrained encoder.
"""

from __future__ import annotations

import dataclasses
import logging
import pathlib
import time
from collections.abc import Mapping, Sequence

import ml_collections
import numpy as np

from vtl import baselines as baselines_lib
from vtl import configuration
from vtl import data as data_lib
from vtl import distributed
from vtl import errors
from vtl import metrics
from vtl import preprocess
from vtl import properties as properties_lib
from vtl import report
from vtl import rundir
from vtl import runtime
from vtl import train as train_lib
from vtl.data import materials as materials_lib
from vtl.data import splits as splits_lib
from vtl.rundir import FinishedRun

log = logging.getLogger("vtl")

HEADLINE = report.HEADLINE
# A run's own model, by config.model.name, as the summary names it.
MODEL_KEYS = {"visuo_tactile": "proposed", "classification": "classification"}
# The materials every metric is scored on: the member's held-out ones
# ("unknown", which no member's training saw, and in a synthetic world larger
# than the catalogue also its catalogue and its random materials apart,
# `held_out_parts`) and, in-sample, its own known ones.
MATERIAL_SETS = ("unknown", "known")
WORLD_PARTS = ("unknown_catalogue", "unknown_random")
# A held-out part is scored only where every member holds out this many.
MIN_PART_MATERIALS = 4


def check_settings(evaluation: ml_collections.ConfigDict) -> None:
  """Refuses evaluation settings the evaluation cannot run (the numbers'
  ranges, the supervised ceiling's grid among them, are
  `configuration.validate`'s).

  Raises:
    ValueError: naming an unknown baseline.
  """
  unknown = set(evaluation.baselines) - set(baselines_lib.BASELINES)
  if unknown:
    raise ValueError(f"evaluation.baselines: unknown {sorted(unknown)}; choose "
                     f"from {list(baselines_lib.BASELINES)}")


# ----------------------------------------------------------------------------
# References: tactile properties per material.


@dataclasses.dataclass(frozen=True)
class Reference:
  """Tactile property values per material.

  Attributes:
    name: ``"ground_truth"`` or ``"proxies"``.
    property_names: P names.
    units: unit of each property.
    values: (M, P) float64, finite, in `units`.
    transforms: P fit spaces of the probes (default: the table,
      `vtl.properties.transform_for`).
    fit_values: (M, P) `values` in the fit spaces, what probes are fitted
      on and scored against.

  Raises:
    ValueError: a value outside its property's fit-space domain.
  """
  name: str
  property_names: tuple[str, ...]
  units: Mapping[str, str]
  values: np.ndarray
  transforms: tuple[properties_lib.Transform, ...] | None = None
  fit_values: np.ndarray = dataclasses.field(init=False, repr=False)

  def __post_init__(self):
    transforms = self.transforms
    if transforms is None:
      transforms = tuple(properties_lib.transform_for(self.name, p)
                         for p in self.property_names)
    object.__setattr__(self, "transforms", tuple(transforms))
    object.__setattr__(self, "fit_values", properties_lib.to_fit_space(
        self.transforms, self.values,
        [f"{self.name} {p}" for p in self.property_names]))

  def column(self, name: str) -> np.ndarray:
    return self.values[:, self.property_names.index(name)]

  def headline(self) -> np.ndarray:
    """(M, 3) roughness, hardness, friction."""
    return np.stack([self.column(p) for p in HEADLINE], axis=1)


def recorded_references(summary: Mapping) -> dict[str, Reference]:
  """The references a summary.json records (`run_summary`), as
  `references` made them."""
  return {name: Reference(name, tuple(ref["properties"]), dict(ref["units"]),
                          np.asarray(ref["values"], np.float64))
          for name, ref in summary["references"].items()}


def proxy_values(data: data_lib.VisuoTactileData) -> np.ndarray:
  """(M, 4) the paper's proxies (`vtl.properties`), mean over each material's trials."""
  return properties_lib.material_proxies(data.tactile, data.noise,
                                         data.material, len(data.material_ids))


def references(data: data_lib.VisuoTactileData) -> dict[str, Reference]:
  """The dataset's ground truth (its properties known for every material,
  if it has roughness, hardness and friction) and the paper's proxies."""
  out = {}
  values = np.asarray(data.properties, np.float64)
  complete = [i for i, name in enumerate(data.property_names)
              if values.size and np.all(np.isfinite(values[:, i]))]
  names = tuple(data.property_names[i] for i in complete)
  if set(HEADLINE) <= set(names):
    units = data.info.get("property_units", {})
    out["ground_truth"] = Reference("ground_truth", names,
                                    {n: units.get(n, "") for n in names},
                                    values[:, complete])
  out["proxies"] = Reference("proxies", properties_lib.PROXY_NAMES,
                             dict(properties_lib.PROXY_UNITS),
                             proxy_values(data))
  return out


# ----------------------------------------------------------------------------
# Metrics of one member's material latents.


# The scores of a latent space on a set of materials (`report.SCORES`): the
# probe fitted on the known materials, and the unit chosen on them.
SCORES = tuple(report.SCORES)


def member_metrics(latents: np.ndarray, known: np.ndarray, reference: Reference,
                   alphas: Sequence[float], k: int = 3,
                   held_out: Mapping[str, np.ndarray] | None = None) -> dict:
  """Every metric of one member against one reference.

  Everything that is chosen or fitted sees the known materials only: each
  property's unit and its sign (`metrics.choose_units`), the probe's ridge
  penalty (`metrics.choose_alpha` over `alphas`) and the probe itself.
  Probes are fitted, and R^2 scored, in each property's fit space
  (`reference.fit_values`: log hardness, ...); Spearman's rho does not
  depend on it, the transforms being increasing.

  Args:
    latents: (M, U) material latents.
    known: (M,) bool, the materials the member trained on.
    reference: property values of the same M materials.
    alphas: the probe's candidate penalties; k: retrieval neighbourhood.
    held_out: {part: (M,) bool} the materials scored as held out (never
      fitted on), "unknown" among them; default {"unknown": ~known}.

  Returns:
    {each held-out part / "known": {"unit_rho", "probe_r2", "probe_rho": (P,),
    "prediction": (rows, P) the probe's, in fit space, "unit_latents": (rows, P) each
    property's chosen unit times its sign}, "units", "signs", "alpha": (P,),
    "retrieval": fraction of unknown materials hit, "probe": the Probe}. On
    "known" the scores are in-sample.
  """
  latents = np.asarray(latents, np.float64)
  known = np.asarray(known, bool)
  held_out = _held_out_parts(known, held_out)
  values = reference.fit_values
  alpha = metrics.choose_alpha(latents[known], values[known], tuple(alphas))
  probe = metrics.fit_probe(latents[known], values[known], alpha)
  units, signs = metrics.choose_units(latents[known], values[known])
  out = {"probe": probe, "units": units, "signs": signs, "alpha": alpha}
  for part, rows in (*held_out.items(), ("known", known)):
    prediction = probe.predict(latents[rows])
    out[part] = {"unit_rho": metrics.signed_unit_rho(latents[rows], values[rows],
                                                     units, signs),
                 "probe_r2": metrics.r2_score(values[rows], prediction),
                 "probe_rho": np.array([
                     metrics.spearman(prediction[:, p], values[rows, p])
                     for p in range(values.shape[1])]),
                 "prediction": prediction,
                 "unit_latents": latents[rows][:, units] * signs}
  headline = reference.headline()
  unknown = held_out["unknown"]
  hits = metrics.retrieval_hits(latents[known], headline[known],
                                latents[unknown], headline[unknown],
                                min(k, int(known.sum())))
  out["retrieval"] = float(hits.mean())
  return out


def _held_out_parts(known: np.ndarray, held_out: Mapping | None) -> dict:
  """The held-out parts to score, checked: "unknown" first, none overlapping
  the known materials."""
  parts = {"unknown": ~known} if held_out is None else dict(held_out)
  if "unknown" not in parts:
    raise ValueError(f"held_out needs an 'unknown' part, got {list(parts)}")
  for part, rows in parts.items():
    if np.any(np.asarray(rows, bool) & known):
      raise ValueError(f"held-out part {part!r} includes known materials")
  return {"unknown": np.asarray(parts.pop("unknown"), bool),
          **{p: np.asarray(r, bool) for p, r in parts.items()}}


def unknown_permutations(known: np.ndarray, count: int, seed: int,
                         held_out: np.ndarray | None = None
                         ) -> list[np.ndarray]:
  """Per member, (count, its held-out materials) orders of its held-out
  materials (`held_out`, (E, M) bool; default every material not known):
  draw d ranks every material by one random key, so members that hold out
  the same materials get the same permutation (their scores are not
  independent, and their mean is tested as one statistic), and a subset of
  them is permuted as the whole set is."""
  held_out = ~np.asarray(known, bool) if held_out is None else held_out
  keys = np.random.default_rng(seed).random((count, held_out.shape[1]))
  return [np.argsort(keys[:, row], axis=1, kind="stable") for row in held_out]


def chance_levels(per_member: Sequence[Mapping], values: np.ndarray,
                  known: np.ndarray, permutations: Sequence[np.ndarray],
                  part: str = "unknown", held_out: np.ndarray | None = None
                  ) -> dict[str, list[dict]]:
  """{score: per property, the member-mean score's chance level}
  (`metrics.chance`) on held-out part `part`: its materials' values
  permuted, the units and probes left as fitted on the known materials.

  Args:
    per_member: each member's `member_metrics` against one reference.
    values: (M, P) that reference's values in fit space (`fit_values`).
    known: (E, M) bool.
    permutations: `unknown_permutations` of the same part.
    held_out: (E, M) bool, the part's materials; default every one not known.
  """
  held_out = ~np.asarray(known, bool) if held_out is None else held_out
  null = {score: [] for score in SCORES}
  for m, rows, orders in zip(per_member, held_out, permutations):
    truth = values[rows]
    probe = metrics.permutation_scores(m[part]["prediction"], truth, orders)
    unit = metrics.permutation_scores(m[part]["unit_latents"], truth, orders)
    null["probe_rho"].append(probe["rho"])
    null["probe_r2"].append(probe["r2"])
    null["unit_rho"].append(unit["rho"])
  out = {}
  for score, draws in null.items():
    mean_null = np.mean(draws, axis=0)  # (D, P): the member mean, per draw
    observed = np.mean([m[part][score] for m in per_member], axis=0)
    out[score] = [metrics.chance(mean_null[:, p], observed[p])
                  for p in range(values.shape[1])]
  return out


def probe_error(metrics_of_member: Mapping, known: np.ndarray,
                reference: Reference, material_ids: np.ndarray,
                material_id: int, property_name: str,
                unknown: np.ndarray | None = None
                ) -> tuple[float, float] | None:
  """The probe's |error| on `property_name` for one unknown material, in
  units of the known materials' std (both in the property's fit space), and
  the median of the member's other unknown materials' errors; None if the
  member did not hold it out. `unknown`: (M,) bool, default every material
  not known."""
  unknown = ~np.asarray(known, bool) if unknown is None else unknown
  unknown_ids = np.asarray(material_ids)[unknown]
  where = np.flatnonzero(unknown_ids == material_id)
  if not len(where):
    return None
  column = reference.property_names.index(property_name)
  truth = reference.fit_values[unknown, column]
  prediction = metrics_of_member["unknown"]["prediction"][:, column]
  scale = max(float(reference.fit_values[known, column].std()), 1e-12)
  errors = np.abs(prediction - truth) / scale
  others = np.delete(errors, where[0])
  return (float(errors[where[0]]),
          float(np.median(others)) if len(others) else 0.0)


def score_model(material: np.ndarray, sample: np.ndarray, known: np.ndarray,
                refs: Mapping[str, Reference],
                evaluation: ml_collections.ConfigDict,
                held_out: Mapping[str, np.ndarray] | None = None
                ) -> tuple[dict, list[dict]]:
  """Aggregated metrics of one model over its members, and the raw metrics
  per member.

  Args:
    material: (E, M, U) material latents; sample: (E, n, U) latents of every
      input (for dead units); known: (E, M) bool.
    evaluation: the config's evaluation section (probe penalties, retrieval
      neighbourhood, permutations and their seed).
    held_out: {part: (E, M) bool} the held-out parts scored, each with its
      chance levels (`held_out_parts`); default {"unknown": ~known}.
  """
  held_out = ({"unknown": ~np.asarray(known, bool)} if held_out is None
              else dict(held_out))
  per_member = _members_metrics(material, known, refs, evaluation, held_out)
  levels = _model_chance(per_member, known, refs, evaluation, held_out)
  parts = (*held_out, "known")
  dead = [int(metrics.dead_units(sample[e]).sum()) for e in range(len(sample))]
  spread = [metrics.effective_dimension(m) for m in material]
  summary = {"latent_dim": int(material.shape[-1]),
             "dead_units": report.over_members(dead),
             "effective_dim": report.over_members(spread),
             "retrieval": {}, "properties": {p: {} for p in parts}}
  for name, ref in refs.items():
    of_ref = [m[name] for m in per_member]
    summary["retrieval"][name] = report.over_members(
        [m["retrieval"] for m in of_ref])
    for part in parts:
      summary["properties"][part][name] = {}
      for j, prop in enumerate(ref.property_names):
        entry = {score: report.over_members([m[part][score][j] for m in of_ref])
                 for score in SCORES}
        entry.update(unit=[int(m["units"][j]) for m in of_ref],
                     sign=[int(m["signs"][j]) for m in of_ref],
                     alpha=[float(m["alpha"][j]) for m in of_ref])
        if part in held_out:
          entry["chance"] = levels[name][part][prop]
        summary["properties"][part][name][prop] = entry
  return summary, per_member


def pooled_chance(material: np.ndarray, known: np.ndarray,
                  refs: Mapping[str, Reference],
                  evaluation: ml_collections.ConfigDict,
                  held_out: Mapping[str, np.ndarray]) -> dict:
  """{reference: {part: {property: {score: chance}}}}: the chance level of
  the member mean of every member given, scored as `score_model` scores one
  run's (the same probes, units and permutations), for members pooled from
  several runs of one world (``launch/compare_runs.py``). A member's
  permutations depend only on the materials it holds out and the
  evaluation's seed, so members of different runs holding out the same
  materials are permuted alike, as members of one run are.

  Args:
    material: (E, M, U) the pooled members' material latents; known: (E, M).
    evaluation: the runs' evaluation settings (probe penalties, retrieval
      neighbourhood, permutations and their seed), the same for every run.
    held_out: {part: (E, M) bool}, "unknown" among them.
  """
  per_member = _members_metrics(material, known, refs, evaluation, held_out)
  return _model_chance(per_member, known, refs, evaluation, held_out)


def material_bootstrap(first: np.ndarray, second: np.ndarray,
                       known: np.ndarray, reference: Reference,
                       evaluation: ml_collections.ConfigDict,
                       held_out: np.ndarray, draws: int, seed: int
                       ) -> dict[str, dict]:
  """{property: {"mean", "ci95", "draws"}}: the member-mean probe rho of
  one model minus another's on the materials `held_out`, and its interval
  over those materials, which the members' interval never covers (the
  catalogue's 10 are held out by every member alike).

  Every draw resamples, with replacement, the materials any member holds
  out there (rng `seed`); each member is scored on the draw's copies of its
  own (`metrics.weighted_spearman`), the same draw for both models and
  every member, its probes left as fitted on its known materials. "ci95" is
  the draws' 2.5th and 97.5th percentiles; "mean" the difference on the
  materials as they are.

  Args:
    first, second: (E, M, U) the two models' material latents, the same
      members (their `known` (E, M) and `held_out` (E, M) bool).
    evaluation: the probe's penalties (`probe_alphas`).

  Raises:
    ValueError: members that hold out nothing there, or draws < 1.
  """
  held_out = np.asarray(held_out, bool)
  if draws < 1 or not held_out.any(axis=1).all():
    raise ValueError(f"material_bootstrap: {draws} draws over members "
                     f"holding out {held_out.sum(axis=1).tolist()} materials")
  pool = np.flatnonzero(held_out.any(axis=0))
  picks = np.random.default_rng(seed).integers(len(pool),
                                               size=(draws, len(pool)))
  counts = np.zeros((draws, held_out.shape[1]))
  np.add.at(counts, (np.arange(draws)[:, None], pool[picks]), 1)
  values = reference.fit_values
  observed = np.zeros(values.shape[1])
  resampled = np.zeros((draws, values.shape[1]))
  for e, rows in enumerate(held_out):
    truth = values[rows]
    for sign, latents in ((1, first), (-1, second)):
      prediction = member_metrics(
          latents[e], known[e], reference, evaluation.probe_alphas,
          evaluation.retrieval_k, {"unknown": rows})["unknown"]["prediction"]
      for p in range(values.shape[1]):
        observed[p] += sign * metrics.spearman(prediction[:, p], truth[:, p])
        resampled[:, p] += sign * metrics.weighted_spearman(
            prediction[:, p], truth[:, p], counts[:, rows])
  members = len(held_out)
  return {name: {"mean": float(observed[p] / members),
                 "ci95": [float(q) for q in np.percentile(
                     resampled[:, p] / members, [2.5, 97.5])],
                 "draws": int(draws)}
          for p, name in enumerate(reference.property_names)}


def _members_metrics(material: np.ndarray, known: np.ndarray,
                     refs: Mapping[str, Reference],
                     evaluation: ml_collections.ConfigDict,
                     held_out: Mapping[str, np.ndarray]) -> list[dict]:
  """Each member's {reference: `member_metrics`}."""
  return [{name: member_metrics(
      material[e], known[e], ref, evaluation.probe_alphas,
      evaluation.retrieval_k, {p: rows[e] for p, rows in held_out.items()})
           for name, ref in refs.items()} for e in range(len(material))]


def _model_chance(per_member: Sequence[Mapping], known: np.ndarray,
                  refs: Mapping[str, Reference],
                  evaluation: ml_collections.ConfigDict,
                  held_out: Mapping[str, np.ndarray]) -> dict:
  """{reference: {part: {property: {score: chance}}}} of the member mean,
  every held-out part permuted by `unknown_permutations`."""
  permutations = {part: unknown_permutations(
      known, evaluation.permutations, evaluation.permutation_seed, rows)
                  for part, rows in held_out.items()}
  out = {}
  for name, ref in refs.items():
    of_ref = [m[name] for m in per_member]
    out[name] = {}
    for part, rows in held_out.items():
      levels = chance_levels(of_ref, ref.fit_values, known,
                             permutations[part], part, rows)
      out[name][part] = {prop: {score: levels[score][j] for score in SCORES}
                         for j, prop in enumerate(ref.property_names)}
  return out


# ----------------------------------------------------------------------------
# A run end to end.


def known_materials(data: data_lib.VisuoTactileData,
                    member_records: Sequence[rundir.MemberRecord]) -> np.ndarray:
  """(E, M) bool: the materials each member trained on."""
  return np.stack([np.isin(data.material_ids, m.known) for m in member_records])


def material_edge_energy(data: data_lib.VisuoTactileData,
                         operator: str) -> np.ndarray:
  """(M,) each material's mean `preprocess.edge_energy` over its trials'
  stored crops, made by edge `operator`: how much texture the network's
  inputs of it hold."""
  per_trial = np.array([preprocess.edge_energy(
      preprocess.decode_edges(edges), operator).mean() for edges in data.edges])
  return np.array([per_trial[data.material == m].mean()
                   for m in range(len(data.material_ids))])


def held_out_parts(data: data_lib.VisuoTactileData,
                   member_records: Sequence[rundir.MemberRecord]
                   ) -> dict[str, np.ndarray]:
  """{part: (E, M) bool} the materials each member holds out: "unknown"
  (its split's unknown materials: every one it did not train on, or the
  split's fixed held-out set) and, in a synthetic_vt world with random
  materials beyond the catalogue, "unknown_catalogue" and "unknown_random",
  each where every member holds out at least `MIN_PART_MATERIALS`."""
  return split_held_out_parts(data, [baselines_lib.split_index(data, m.split)
                                     for m in member_records])


def split_held_out_parts(data: data_lib.VisuoTactileData,
                         splits: Sequence[int]) -> dict[str, np.ndarray]:
  """`held_out_parts` of members on the splits `splits` (indices into
  ``data.splits``), one row each."""
  unknown = np.stack([data.splits[j].unknown for j in splits])
  parts = {"unknown": unknown}
  catalogue = catalogue_materials(data)
  if catalogue is not None:
    for part, rows in zip(WORLD_PARTS, (unknown & catalogue,
                                        unknown & ~catalogue)):
      if rows.sum(axis=1).min() >= MIN_PART_MATERIALS:
        parts[part] = rows
  return parts


def catalogue_materials(data: data_lib.VisuoTactileData) -> np.ndarray | None:
  """(M,) bool which of a synthetic_vt world's materials are the catalogue's,
  in a world with other materials besides; None in any other dataset."""
  catalogue = np.isin(data.material_ids,
                      [m.id for m in materials_lib.CATALOGUE])
  if (data.info.get("dataset") == "synthetic_vt" and catalogue.any()
      and not catalogue.all()):
    return catalogue
  return None


def tactile_examples(data: data_lib.VisuoTactileData, run: FinishedRun
                     ) -> tuple[list[np.ndarray], list[str]]:
  """True and reconstructed targets ((L, taxels, channels), scaled as the
  decoder reconstructs them: `preprocess.tactile_target`) of member 0's first
  test trial of a known material and first trial of an unknown one, crop 0,
  with a label each."""
  member = run.member_records[0]
  split = baselines_lib.split_index(data, member.split)
  test = data.indices(split, "test")
  trials = [int(test[0]) if len(test) else int(data.indices(split, "train")[0]),
            int(data.indices(split, "unknown")[0])]
  predicted = run.ensemble.infer(run.state.best_params,
                                 run.state.best_batch_stats, run.dataset,
                                 run.members,
                                 np.array(trials) * data.edges.shape[1],
                                 "prediction")[0]
  sequences, labels = [], []
  for k, (trial, kind) in enumerate(zip(trials, ("known", "unknown"))):
    material = int(data.material[trial])
    title = (f"{kind} {data.material_ids[material]} "
             f"{data.material_names[material]}")
    sequences += [np.asarray(preprocess.tactile_target(
        data.tactile[trial], member.scale, run.ensemble.task.target)),
                  predicted[k]]
    labels += [f"{title}, true", f"{title}, reconstructed"]
  return sequences, labels


def evaluate_run(workdir: str | pathlib.Path,
                 data: data_lib.VisuoTactileData | None = None,
                 run: FinishedRun | None = None,
                 reconstruction: Mapping | None = None,
                 progress: bool = True) -> dict:
  """Evaluates the run in `workdir`; writes summary.json, report.md, plots,
  predictor.json (`vtl.rundir`).

  Args:
    workdir: a run's directory (`vtl.main`).
    data: its dataset, if already loaded.
    run: the run, if already in memory (the main job passes it).
    reconstruction: {part: {loss: (E,)}} of the best parameters, if already
      computed (the main job's best_losses.json).
    progress: show the classification baseline's progress bar.

  Returns:
    The summary (as written to summary.json).
  """
  run_dir = rundir.RunDir(workdir)
  workdir = run_dir.path
  start = time.perf_counter()
  if run is None:
    config = run_dir.read_config()
    data = train_lib.load_data(config) if data is None else data
    run = train_lib.load_run(workdir, data, config)
  config = run.config
  data = train_lib.load_data(config) if data is None else data
  evaluation = config.evaluation
  check_settings(evaluation)
  if run.epochs_done < config.train.epochs:
    log.warning("%s has trained %d of %d epochs; evaluating its best "
                "parameters so far", workdir, run.epochs_done,
                config.train.epochs)
  model_key = MODEL_KEYS[config.model.name]
  records, state = run.member_records, run.state
  known = known_materials(data, records)
  held_out = held_out_parts(data, records)
  latents = {model_key: baselines_lib.ensemble_latents(
      run.ensemble, state.best_params, state.best_batch_stats, run.dataset,
      run.members, data)}
  timings = {}
  baselines = evaluation.baselines if model_key == "proposed" else ()
  if len(baselines) < len(evaluation.baselines):
    log.info("baselines are scored beside the proposed model only; this run "
             "trains %s", config.model.name)
  for baseline in baselines:
    tick = time.perf_counter()
    latents[baseline] = baselines_lib.BASELINES[baseline](run_dir, data, run,
                                                         progress)
    timings[f"{baseline}_s"] = time.perf_counter() - tick
  refs = references(data)
  models_summary, per_member = {}, {}
  for name, lat in latents.items():
    flat = lat.sample.reshape(lat.sample.shape[0], -1, lat.sample.shape[-1])
    models_summary[name], per_member[name] = score_model(
        lat.material, flat, known, refs, evaluation, held_out)
  if model_key != "proposed":
    reconstruction = None  # a classifier reconstructs nothing
  elif reconstruction is None:
    reconstruction = run.ensemble.evaluate(
        state.best_params, state.best_batch_stats, run.dataset,
        run.members, run.evalsets)
  headline_ref = "ground_truth" if "ground_truth" in refs else "proxies"
  summary = run_summary(
      workdir, data, run, model_key, headline_ref, refs, models_summary,
      reconstruction,
      _deceptive(per_member.get(model_key), known, held_out["unknown"],
                 refs[headline_ref], data))
  report.validate(summary)
  tactile = (tactile_examples(data, run)
             if evaluation.plots and model_key == "proposed" else None)
  if not distributed.is_main_process():
    return summary  # every process computes; process 0 writes
  run_dir.write_summary(summary, report.markdown(summary))
  run_dir.write_latents({name: lat.material for name, lat in latents.items()},
                        data.material_ids, known, held_out)
  if model_key == "proposed":  # what `vtl.predict` needs of the evaluation
    run_dir.write_predictor(rundir.predictor_record(
        epochs_done=run.epochs_done, material_ids=data.material_ids,
        material_names=data.material_names,
        latents=latents[model_key].material, known=known, references=refs,
        probes=[{name: m[name]["probe"] for name in refs}
                for m in per_member[model_key]], headline=headline_ref,
        edge_energy=material_edge_energy(
            data, run.config.data.edges.operator)))
  if evaluation.plots:
    run_dir.plots_dir.mkdir(exist_ok=True)
    report.write_plots(run_dir.plots_dir, summary, latents, known, refs, data,
                       model_key, tactile, run_dir.read_metrics())
  timings["total_s"] = time.perf_counter() - start
  run_dir.write_evaluation_timings(timings)
  log.info("evaluation written to %s (%.0f s)", workdir, timings["total_s"])
  return summary


def run_summary(workdir: pathlib.Path, data: data_lib.VisuoTactileData,
                run: FinishedRun, model_key: str, headline_ref: str,
                refs: Mapping[str, Reference], models_summary: Mapping,
                reconstruction: Mapping | None, deceptive: list) -> dict:
  """summary.json's content (`vtl.report.SUMMARY_SCHEMA`)."""
  config = run.config
  members = [{"index": m.index, "seed": m.seed, "split": m.split,
              "known": list(m.known),
              "unknown": data.material_ids[data.splits[
                  baselines_lib.split_index(data, m.split)].unknown].tolist()}
             for m in run.member_records]
  return {
      "schema_version": report.SCHEMA_VERSION,
      "run": {"workdir": str(workdir), "dataset": data.info["dataset"],
              "model": config.model.name, "epochs": int(config.train.epochs),
              "epochs_done": run.epochs_done,
              "permutations": int(config.evaluation.permutations),
              "retrieval_k": int(config.evaluation.retrieval_k),
              "members": members},
      "headline": {"part": "unknown", "reference": headline_ref,
                   "properties": list(HEADLINE), "model": model_key},
      "references": {name: {"properties": list(ref.property_names),
                            "units": dict(ref.units),
                            "material_ids": [int(m) for m in data.material_ids],
                            "values": ref.values.tolist()}
                     for name, ref in refs.items()},
      "models": dict(models_summary),
      "reconstruction": ({part: {loss: report.over_members(v) for loss, v in values.items()}
                          for part, values in reconstruction.items()}
                         if reconstruction is not None else {}),
      "comparisons": report.comparisons(
          models_summary, model_key, headline_ref,
          report.held_out_sets(members)),
      "deceptive": deceptive,
  }


def _deceptive(per_member: Sequence[Mapping] | None, known: np.ndarray,
               unknown: np.ndarray, reference: Reference,
               data: data_lib.VisuoTactileData) -> list:
  """The paper's failure cases, where the dataset has them by name."""
  out = []
  if per_member is None:
    return out
  names = dict(zip(data.material_ids.tolist(), data.material_names))
  for material_id, (name, prop, why) in materials_lib.DECEPTIVE.items():
    if names.get(material_id) != name:
      continue
    errors = [probe_error(r[reference.name], known[e], reference,
                          data.material_ids, material_id, prop, unknown[e])
              for e, r in enumerate(per_member)]
    errors = [x for x in errors if x is not None]
    out.append({"material_id": material_id, "name": name, "why": why,
                "property": prop, "reference": reference.name,
                "members_unknown": len(errors),
                "abs_error_std": report.over_members([x[0] for x in errors]) if errors else None,
                "median_other_abs_error_std": (report.over_members([x[1] for x in errors])
                                               if errors else None)})
  return out


def main(argv: Sequence[str] | None = None) -> None:
  import argparse  # noqa: PLC0415
  parser = argparse.ArgumentParser(
      prog="python -m vtl.evaluate",
      description="Evaluate a finished vtl run: summary.json, report.md, plots.")
  parser.add_argument("--workdir", required=True, help="the run's directory")
  parser.add_argument("--no_plots", action="store_true",
                      help="skip plots/*.png")
  parser.add_argument("--debug", action="store_true",
                      help="show the traceback of a user error too")
  args = parser.parse_args(argv)
  with errors.reported("vtl.evaluate", args.debug):
    runtime.setup()
    workdir = pathlib.Path(args.workdir)
    run_dir = rundir.RunDir(workdir)
    config = run_dir.read_config()
    configuration.validate(config)
    if args.no_plots:
      config.evaluation.plots = False
    with run_dir.lock():  # it writes the evaluation's files and baselines
      data = train_lib.load_data(config)
      run = train_lib.load_run(workdir, data, config, set_aside_damaged=True)
      summary = evaluate_run(workdir, data, run)
  print(report.headline_table(summary))


if __name__ == "__main__":
  main()

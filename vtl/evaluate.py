"""Evaluation: what each member's latent space knows about materials it never saw.

    python -m vtl.evaluate --workdir runs/default

`python -m vtl.main` runs it after training (``config.evaluation.run``); this
command re-runs it on a finished run's workdir, writing:

- ``predictor.json``: every member's property probes and the materials'
  latents, what `vtl.predict` estimates new images with;
- ``summary.json``: every metric per model, mean, std and 95% interval over
  the members (`vtl.report.SUMMARY_SCHEMA` documents and checks it);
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
3. **Metrics** on the unknown materials (and on the known ones): Spearman's
   rho of every unit with every property and the best unit's |rho|; a ridge
   probe fitted on the known materials' latents and scored on the unknown
   ones (R^2, Spearman); retrieval (is an unknown material's nearest known
   material in latent space among its 3 nearest in property space); dead
   units; the effective dimension of the materials' latents (1 when the
   units are copies of one another); reconstruction MSE per axis.
4. **Baselines**, scored by the same functions on the same members' splits:
   the paper's classification network (image + tactile -> known material,
   trained here on the same seeds and splits, in ``baselines/classification``),
   the first principal components of the edge crops (fitted on the known
   materials' training crops), and the untrained encoder (the members'
   initial weights).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import pathlib
import time
from collections.abc import Mapping, Sequence

import ml_collections
import numpy as np

from vtl import configuration
from vtl import data as data_lib
from vtl import distributed
from vtl import metrics
from vtl import models
from vtl import predict
from vtl import preprocess
from vtl import properties as properties_lib
from vtl import report
from vtl import runtime
from vtl import train as train_lib
from vtl.data import materials as materials_lib

log = logging.getLogger("vtl")

HEADLINE = report.HEADLINE
BASELINES = ("classification", "pca", "untrained")
# A run's own model, by config.model.name, as the summary names it.
MODEL_KEYS = {"visuo_tactile": "proposed", "classification": "classification"}
PARTS = ("unknown", "known")


def evaluation_config() -> ml_collections.ConfigDict:
  """The ``config.evaluation`` fields, each read by `evaluate_run`."""
  return ml_collections.ConfigDict(dict(
      # Evaluate after training in the main job.
      run=True,
      # Baselines scored beside the run's model, a subset of `BASELINES`.
      baselines=BASELINES,
      # Epochs of the classification baseline; 0: the run's train.epochs.
      classification_epochs=0,
      # Its batch size (the paper's: 96).
      classification_batch_size=96,
      # L2 penalty of the ridge probe on standardised latents.
      probe_alpha=1.0,
      # Retrieval: hit if the nearest known material in latent space is among
      # this many nearest in property space.
      retrieval_k=3,
      # Write plots/*.png.
      plots=True,
  ))


def evaluation_settings(config: ml_collections.ConfigDict
                        ) -> ml_collections.ConfigDict:
  """`config.evaluation` over the defaults (runs from before it existed have
  none), checked.

  Raises:
    ValueError: naming an unknown baseline.
  """
  evaluation = evaluation_config()
  evaluation.update(configuration.to_dict(config.get("evaluation", {})))
  unknown = set(evaluation.baselines) - set(BASELINES)
  if unknown:
    raise ValueError(f"evaluation.baselines: unknown {sorted(unknown)}; choose "
                     f"from {list(BASELINES)}")
  return evaluation


def classification_config(config: ml_collections.ConfigDict
                          ) -> ml_collections.ConfigDict:
  """The paper's classification network trained on `config`'s data and members.

  The same seeds, splits, crops and encoder size, so every comparison is
  seed-for-seed and split-for-split; batch 96 as in the paper. It evaluates
  its own latent space without baselines.
  """
  config = ml_collections.ConfigDict(configuration.to_dict(config))
  proposed = config.model
  config.model = models.model_config("classification")
  config.model.update(image_size=proposed.image_size,
                      encoder_channels=proposed.encoder_channels,
                      tactile_channels=proposed.encoder_channels,
                      taxel_layout=proposed.taxel_layout,
                      compute_dtype=proposed.compute_dtype,
                      num_classes=config.data.split.num_known)
  parent = evaluation_settings(config)
  config.train.batch_size = parent.classification_batch_size
  if parent.classification_epochs:
    config.train.epochs = parent.classification_epochs
  # Its own evaluation: defaults, so the parent's evaluation settings (which
  # do not change this training) never make its workdir refuse a resume.
  config.evaluation = evaluation_config()
  config.evaluation.baselines = ()
  return config


# ----------------------------------------------------------------------------
# References: tactile properties per material.


@dataclasses.dataclass(frozen=True)
class Reference:
  """Tactile property values per material.

  Attributes:
    name: ``"ground_truth"`` or ``"proxies"``.
    property_names: P names.
    units: unit of each property.
    values: (M, P) float64, finite.
  """
  name: str
  property_names: tuple[str, ...]
  units: Mapping[str, str]
  values: np.ndarray

  def column(self, name: str) -> np.ndarray:
    return self.values[:, self.property_names.index(name)]

  def headline(self) -> np.ndarray:
    """(M, 3) roughness, hardness, friction."""
    return np.stack([self.column(p) for p in HEADLINE], axis=1)


def proxy_values(data: data_lib.VisuoTactileData) -> np.ndarray:
  """(M, 4) the paper's proxies (`vtl.properties`), mean over each material's trials."""
  per_trial = np.stack([properties_lib.paper_proxies(s, n)
                        for s, n in zip(data.tactile, data.noise)])
  return np.stack([per_trial[data.material == m].mean(axis=0)
                   for m in range(len(data.material_ids))])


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
# Latents.


def material_latents(sample_latents: np.ndarray, material: np.ndarray,
                     num_materials: int) -> np.ndarray:
  """(..., N, crops, U) latents of every trial's crops -> (..., M, U) means
  over each material's trials and crops."""
  per_trial = np.asarray(sample_latents, np.float64).mean(axis=-2)
  return np.stack([per_trial[..., material == m, :].mean(axis=-2)
                   for m in range(num_materials)], axis=-2)


def fit_pca(x: np.ndarray, components: int) -> tuple[np.ndarray, np.ndarray]:
  """Principal components of the rows of `x` (n, D): mean (D,), (k, D) axes.

  Each axis' sign is fixed so its largest-magnitude entry is positive.
  """
  x = np.asarray(x, np.float64)
  mean = x.mean(axis=0)
  centred = x - mean
  # The n x n Gram matrix: n (hundreds of crops) is far below D (pixels).
  eigenvalues, vectors = np.linalg.eigh(centred @ centred.T)
  order = np.argsort(eigenvalues)[::-1][:components]
  axes = vectors[:, order].T @ centred
  axes /= np.maximum(np.linalg.norm(axes, axis=1, keepdims=True), 1e-12)
  signs = np.sign(axes[np.arange(len(axes)), np.argmax(np.abs(axes), axis=1)])
  return mean, axes * signs[:, None]


def pca_latents(data: data_lib.VisuoTactileData, split: int, components: int,
                chunk: int = 256) -> np.ndarray:
  """(N, crops, components) PCA projections of every crop, the axes fitted on
  the known materials' training crops of split `split` only."""
  train = data.indices(split, "train")
  flat = lambda e: data_lib.decode_edges(e).reshape(len(e), -1)  # noqa: E731
  mean, axes = fit_pca(flat(data.edges[train].reshape(-1, *data.edges.shape[2:])),
                       components)
  crops = data.edges.reshape(-1, *data.edges.shape[2:])
  out = np.concatenate([(flat(crops[i:i + chunk]) - mean) @ axes.T
                        for i in range(0, len(crops), chunk)])
  return out.reshape(*data.edges.shape[:2], components)


# ----------------------------------------------------------------------------
# Metrics of one member's material latents.


def member_metrics(latents: np.ndarray, known: np.ndarray, reference: Reference,
                   alpha: float = 1.0, k: int = 3) -> dict:
  """Every metric of one member against one reference.

  Args:
    latents: (M, U) material latents.
    known: (M,) bool, the materials the member trained on.
    reference: property values of the same M materials.
    alpha: ridge penalty of the probe; k: retrieval neighbourhood.

  Returns:
    {"unknown" / "known": {"rho": (U, P), "best_unit": (P,), "best_abs_rho":
    (P,), "probe_r2": (P,), "probe_rho": (P,), "prediction": (rows, P)},
    "retrieval": fraction of unknown materials hit, "probe": the Probe}. The
    probe is fitted on the known materials only; on "known" its scores are
    in-sample.
  """
  latents = np.asarray(latents, np.float64)
  known = np.asarray(known, bool)
  values = reference.values
  probe = metrics.fit_probe(latents[known], values[known], alpha)
  out = {"probe": probe}
  for part, rows in (("unknown", ~known), ("known", known)):
    rho = metrics.unit_correlations(latents[rows], values[rows])
    units, best = metrics.best_unit(rho)
    prediction = probe.predict(latents[rows])
    out[part] = {"rho": rho, "best_unit": units, "best_abs_rho": best,
                 "probe_r2": metrics.r2_score(values[rows], prediction),
                 "probe_rho": np.array([
                     metrics.spearman(prediction[:, p], values[rows, p])
                     for p in range(values.shape[1])]),
                 "prediction": prediction}
  headline = reference.headline()
  hits = metrics.retrieval_hits(latents[known], headline[known],
                                latents[~known], headline[~known],
                                min(k, int(known.sum())))
  out["retrieval"] = float(hits.mean())
  return out


def probe_error(metrics_of_member: Mapping, known: np.ndarray,
                reference: Reference, material_ids: np.ndarray,
                material_id: int, property_name: str
                ) -> tuple[float, float] | None:
  """The probe's |error| on `property_name` for one unknown material, in
  units of the known materials' std, and the median of the member's other
  unknown materials' errors; None if the member trained on it."""
  unknown_ids = np.asarray(material_ids)[~known]
  where = np.flatnonzero(unknown_ids == material_id)
  if not len(where):
    return None
  column = reference.property_names.index(property_name)
  truth = reference.values[~known, column]
  prediction = metrics_of_member["unknown"]["prediction"][:, column]
  scale = max(float(reference.values[known, column].std()), 1e-12)
  errors = np.abs(prediction - truth) / scale
  others = np.delete(errors, where[0])
  return (float(errors[where[0]]),
          float(np.median(others)) if len(others) else 0.0)


def score_model(material: np.ndarray, sample: np.ndarray, known: np.ndarray,
                refs: Mapping[str, Reference], alpha: float,
                k: int) -> tuple[dict, list[dict]]:
  """Aggregated metrics of one model over its members, and the raw per member.

  Args:
    material: (E, M, U) material latents; sample: (E, n, U) latents of every
      input (for dead units); known: (E, M) bool.
  """
  raw = [{name: member_metrics(material[e], known[e], ref, alpha, k)
          for name, ref in refs.items()} for e in range(len(material))]
  dead = [int(metrics.dead_units(sample[e]).sum()) for e in range(len(sample))]
  spread = [metrics.effective_dimension(m) for m in material]
  summary = {"latent_dim": int(material.shape[-1]), "dead_units": report.stat(dead),
             "effective_dim": report.stat(spread),
             "retrieval": {}, "properties": {p: {} for p in PARTS}}
  for name, ref in refs.items():
    summary["retrieval"][name] = report.stat([r[name]["retrieval"] for r in raw])
    for part in PARTS:
      summary["properties"][part][name] = {
          prop: {"best_abs_rho": report.stat([r[name][part]["best_abs_rho"][j]
                                       for r in raw]),
                 "probe_r2": report.stat([r[name][part]["probe_r2"][j] for r in raw]),
                 "probe_rho": report.stat([r[name][part]["probe_rho"][j] for r in raw]),
                 "best_unit": [int(r[name][part]["best_unit"][j]) for r in raw]}
          for j, prop in enumerate(ref.property_names)}
  return summary, raw


# ----------------------------------------------------------------------------
# A run end to end.


@dataclasses.dataclass
class ModelLatents:
  """One model's latents over the ensemble: (E, N, crops, U) and (E, M, U)."""
  sample: np.ndarray
  material: np.ndarray


def _latents(ensemble, params, batch_stats, dataset, members,
             data: data_lib.VisuoTactileData) -> ModelLatents:
  ids = np.arange(data.edges.shape[0] * data.edges.shape[1])
  z = ensemble.infer(params, batch_stats, dataset, members, ids, "latent")
  sample = z.reshape(z.shape[0], *data.edges.shape[:2], z.shape[-1])
  return ModelLatents(sample, material_latents(sample, data.material,
                                               len(data.material_ids)))


def _known(data: data_lib.VisuoTactileData,
           infos: Sequence[train_lib.MemberInfo]) -> np.ndarray:
  return np.stack([np.isin(data.material_ids, info.known) for info in infos])


def _split_index(data: data_lib.VisuoTactileData, name: str) -> int:
  return [s.name for s in data.splits].index(name)


def tactile_examples(data: data_lib.VisuoTactileData,
                     run: train_lib.FinishedRun
                     ) -> tuple[list[np.ndarray], list[str]]:
  """True and reconstructed sequences (normalised, (L, taxels, 3)) of member
  0's first test trial of a known material and first trial of an unknown
  one, crop 0, with a label each."""
  split = _split_index(data, run.members[0].split)
  test = data.indices(split, "test")
  trials = [int(test[0]) if len(test) else int(data.indices(split, "train")[0]),
            int(data.indices(split, "unknown")[0])]
  predicted = run.ensemble.infer(run.state.best_params,
                                 run.state.best_batch_stats, run.dataset,
                                 run.member_data,
                                 np.array(trials) * data.edges.shape[1],
                                 "prediction")[0]
  scale = preprocess.TactileScale(
      distributed.to_host(run.member_data.center)[0],
      distributed.to_host(run.member_data.half_range)[0])
  sequences, labels = [], []
  for k, (trial, kind) in enumerate(zip(trials, ("known", "unknown"))):
    material = int(data.material[trial])
    title = (f"{kind} {data.material_ids[material]} "
             f"{data.material_names[material]}")
    sequences += [preprocess.normalize_tactile(data.tactile[trial], scale),
                  predicted[k]]
    labels += [f"{title}, true", f"{title}, reconstructed"]
  return sequences, labels


def baseline_latents(name: str, workdir: pathlib.Path,
                     data: data_lib.VisuoTactileData,
                     run: train_lib.FinishedRun,
                     progress: bool = True) -> ModelLatents:
  """One baseline's latents for the members of `run` (see `BASELINES`)."""
  if name == "untrained":
    initial = run.ensemble.init(run.member_data)
    return _latents(run.ensemble, initial.params, initial.batch_stats,
                    run.dataset, run.member_data, data)
  if name == "pca":
    per_split = {info.split: pca_latents(data, _split_index(data, info.split),
                                         run.config.model.latent_dim)
                 for info in run.members}
    sample = np.stack([per_split[info.split] for info in run.members])
    return ModelLatents(sample, material_latents(sample, data.material,
                                                 len(data.material_ids)))
  if name == "classification":
    # A normal run of its own: resumable, and reused when already finished.
    result = train_lib.train(classification_config(run.config),
                             workdir / "baselines" / name, data,
                             progress=progress)
    return _latents(result.ensemble, result.state.best_params,
                    result.state.best_batch_stats, result.dataset,
                    result.member_data, data)
  raise ValueError(f"unknown baseline {name!r}; choose from {list(BASELINES)}")


def evaluate_run(workdir: str | pathlib.Path,
                 data: data_lib.VisuoTactileData | None = None,
                 run: train_lib.FinishedRun | None = None,
                 reconstruction: Mapping | None = None,
                 progress: bool = True) -> dict:
  """Evaluates the run in `workdir`; writes summary.json, report.md, plots.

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
  workdir = pathlib.Path(workdir)
  start = time.perf_counter()
  if run is None:
    config = train_lib.read_config(workdir)
    data = train_lib.load_data(config) if data is None else data
    run = train_lib.load_run(workdir, data, config)
  config = run.config
  data = train_lib.load_data(config) if data is None else data
  evaluation = evaluation_settings(config)
  if run.epochs_done < config.train.epochs:
    log.warning("%s has trained %d of %d epochs; evaluating its best "
                "parameters so far", workdir, run.epochs_done,
                config.train.epochs)
  model_key = MODEL_KEYS[config.model.name]
  infos, state = run.members, run.state
  known = _known(data, infos)
  latents = {model_key: _latents(run.ensemble, state.best_params,
                                 state.best_batch_stats, run.dataset,
                                 run.member_data, data)}
  timings = {}
  baselines = evaluation.baselines if model_key == "proposed" else ()
  if len(baselines) < len(evaluation.baselines):
    log.info("baselines are scored beside the proposed model only; this run "
             "trains %s", config.model.name)
  for baseline in baselines:
    tick = time.perf_counter()
    latents[baseline] = baseline_latents(baseline, workdir, data, run, progress)
    timings[f"{baseline}_s"] = time.perf_counter() - tick
  refs = references(data)
  models_summary, raw = {}, {}
  for name, lat in latents.items():
    flat = lat.sample.reshape(lat.sample.shape[0], -1, lat.sample.shape[-1])
    models_summary[name], raw[name] = score_model(
        lat.material, flat, known, refs, evaluation.probe_alpha,
        evaluation.retrieval_k)
  if model_key != "proposed":
    reconstruction = None  # a classifier reconstructs nothing
  elif reconstruction is None:
    reconstruction = run.ensemble.evaluate(
        state.best_params, state.best_batch_stats, run.dataset,
        run.member_data, run.evalsets)
  headline_ref = "ground_truth" if "ground_truth" in refs else "proxies"
  summary = {
      "schema_version": report.SCHEMA_VERSION,
      "run": {"workdir": str(workdir), "dataset": data.info["dataset"],
              "model": config.model.name, "epochs": int(config.train.epochs),
              "epochs_done": run.epochs_done,
              "members": [{"index": i.index, "seed": i.seed, "split": i.split,
                           "known": list(i.known)} for i in infos]},
      "headline": {"part": "unknown", "reference": headline_ref,
                   "properties": list(HEADLINE), "model": model_key},
      "references": {name: {"properties": list(ref.property_names),
                            "units": dict(ref.units),
                            "material_ids": [int(m) for m in data.material_ids],
                            "values": ref.values.tolist()}
                     for name, ref in refs.items()},
      "models": models_summary,
      "reconstruction": ({part: {loss: report.stat(v) for loss, v in values.items()}
                          for part, values in reconstruction.items()}
                         if reconstruction is not None else {}),
      "comparisons": report.comparisons(models_summary, model_key,
                                        headline_ref),
      "deceptive": _deceptive(raw.get(model_key), known, refs[headline_ref],
                              data),
  }
  report.validate(summary)
  tactile = (tactile_examples(data, run)
             if evaluation.plots and model_key == "proposed" else None)
  if not distributed.is_main_process():
    return summary  # every process computes; process 0 writes
  (workdir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
  if model_key == "proposed":  # what `vtl.predict` needs of the evaluation
    record = predict.predictor_record(
        epochs_done=run.epochs_done, material_ids=data.material_ids,
        material_names=data.material_names,
        latents=latents[model_key].material, known=known, references=refs,
        probes=[{name: r[name]["probe"] for name in refs}
                for r in raw[model_key]], headline=headline_ref)
    (workdir / predict.PREDICTOR_FILE).write_text(json.dumps(record) + "\n")
  (workdir / "report.md").write_text(report.markdown(summary))
  if evaluation.plots:
    report.write_plots(workdir, summary, latents, known, refs, data,
                       model_key, tactile)
  timings["total_s"] = time.perf_counter() - start
  (workdir / "evaluation_timings.json").write_text(
      json.dumps(timings, indent=2) + "\n")
  log.info("evaluation written to %s (%.0f s)", workdir / "report.md",
           timings["total_s"])
  return summary


def _deceptive(raw: Sequence[Mapping] | None, known: np.ndarray,
               reference: Reference, data: data_lib.VisuoTactileData) -> list:
  """The paper's failure cases, where the dataset has them by name."""
  out = []
  if raw is None:
    return out
  names = dict(zip(data.material_ids.tolist(), data.material_names))
  for material_id, (name, prop, why) in materials_lib.DECEPTIVE.items():
    if names.get(material_id) != name:
      continue
    errors = [probe_error(r[reference.name], known[e], reference,
                          data.material_ids, material_id, prop)
              for e, r in enumerate(raw)]
    errors = [x for x in errors if x is not None]
    out.append({"material_id": material_id, "name": name, "why": why,
                "property": prop, "reference": reference.name,
                "members_unknown": len(errors),
                "abs_error_std": report.stat([x[0] for x in errors]) if errors else None,
                "median_other_abs_error_std": (report.stat([x[1] for x in errors])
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
  args = parser.parse_args(argv)
  runtime.configure_logging()
  runtime.enable_compilation_cache()
  workdir = pathlib.Path(args.workdir)
  config = train_lib.read_config(workdir)
  if args.no_plots:
    config.evaluation = evaluation_settings(config)
    config.evaluation.plots = False
  data = train_lib.load_data(config)
  run = train_lib.load_run(workdir, data, config)
  summary = evaluate_run(workdir, data, run)
  print(report.headline_table(summary))


if __name__ == "__main__":
  main()

"""The models a run's latent space is scored beside, by name, and their latents.

Each baseline gives latents for the same members (seeds and splits) as the
run it is compared with, so every comparison is member by member:

- ``classification``: the paper's classification network (image + tactile ->
  known material, Table II), trained as a run of its own on the same seeds
  and splits, in ``baselines/classification`` of the run directory;
- ``pca``: the first principal components of the edge crops, fitted on the
  known materials' training crops of each member's split;
- ``supervised``: the ceiling, the same image encoder with a head trained
  on the known materials' ground-truth properties (`supervised`): labels
  used, an upper bound on what the images say about unseen materials;
- ``distilled``: the same image encoder and bottleneck trained, with the
  ceiling's recipe and no labels, to regress the principal components of
  the known materials' mean tactile target (`distilled`): the most the
  proposed decoder could teach, regressed directly;
- ``untrained``: the encoder at the members' initial weights;
- ``texture``: hand-crafted texture statistics of the edge crops
  (`preprocess.texture_features`: radial power spectrum and orientation
  statistics; with ``evaluation.texture_highlights`` also each channel's
  `preprocess.highlight_features`), no learning; the probe sees all of them.

`BASELINES` maps each name to the function that computes its latents; a new
baseline is one more entry (and its name in `vtl.defaults.BASELINES`).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence

import ml_collections
import numpy as np

from vtl import data as data_lib
from vtl import defaults
from vtl import metrics
from vtl import preprocess
from vtl import properties as properties_lib
from vtl import rundir
from vtl import train as train_lib
from vtl.data import splits as splits_lib
from vtl.ensemble import Dataset
from vtl.ensemble import Ensemble
from vtl.ensemble import Member


@dataclasses.dataclass
class ModelLatents:
  """One model's latents over the ensemble.

  Attributes:
    sample: (E, N, crops, U) of every trial's crops.
    material: (E, M, U) of every material, the mean over its trials and crops.
  """
  sample: np.ndarray
  material: np.ndarray


def material_latents(sample_latents: np.ndarray, material: np.ndarray,
                     num_materials: int) -> np.ndarray:
  """(..., N, crops, U) latents of every trial's crops -> (..., M, U) means
  over each material's trials and crops."""
  per_trial = np.asarray(sample_latents, np.float64).mean(axis=-2)
  return np.stack([per_trial[..., material == m, :].mean(axis=-2)
                   for m in range(num_materials)], axis=-2)


def _model_latents(sample: np.ndarray,
                   data: data_lib.VisuoTactileData) -> ModelLatents:
  return ModelLatents(sample, material_latents(sample, data.material,
                                               len(data.material_ids)))


def ensemble_latents(ensemble: Ensemble, params, batch_stats, dataset: Dataset,
                     members: Member, data: data_lib.VisuoTactileData,
                     output: str = "latent") -> ModelLatents:
  """Every member's latents of every crop of `data`, with parameters
  `params` and `batch_stats` (E stacked): z, or with `output`
  ``"prediction"`` the model's first output (`Ensemble.infer`)."""
  ids = np.arange(data.edges.shape[0] * data.edges.shape[1])
  z = ensemble.infer(params, batch_stats, dataset, members, ids, output)
  return _model_latents(
      z.reshape(z.shape[0], *data.edges.shape[:2], z.shape[-1]), data)


def split_index(data: data_lib.VisuoTactileData, name: str) -> int:
  """The index in ``data.splits`` of the split called `name`."""
  return [s.name for s in data.splits].index(name)


def pca_latents(data: data_lib.VisuoTactileData, split: int, components: int,
                chunk: int = 256) -> np.ndarray:
  """(N, crops, components) PCA projections of every crop, the axes fitted on
  the known materials' training crops of split `split` only."""
  train = data.indices(split, "train")
  flat = lambda e: preprocess.decode_edges(e).reshape(len(e), -1)  # noqa: E731
  mean, axes = metrics.fit_pca(
      flat(data.edges[train].reshape(-1, *data.edges.shape[2:])), components)
  crops = data.edges.reshape(-1, *data.edges.shape[2:])
  out = np.concatenate([(flat(crops[i:i + chunk]) - mean) @ axes.T
                        for i in range(0, len(crops), chunk)])
  return out.reshape(*data.edges.shape[:2], components)


def texture_latents(data: data_lib.VisuoTactileData, highlights: bool = False,
                    chunk: int = 256) -> np.ndarray:
  """(N, crops, C * F) `crop_texture` features of every crop of `data`."""
  crops = data.edges.reshape(-1, *data.edges.shape[2:])  # (N crops, S, S, C)
  out = np.concatenate([crop_texture(crops[i:i + chunk], highlights)
                        for i in range(0, len(crops), chunk)])
  return out.reshape(*data.edges.shape[:2], out.shape[-1])


def material_texture(data: data_lib.VisuoTactileData,
                     highlights: bool = False) -> np.ndarray:
  """(M, C * F) each material's mean `texture_latents` over its crops."""
  return material_latents(texture_latents(data, highlights), data.material,
                          len(data.material_ids))


def crop_texture(encoded: np.ndarray, highlights: bool = False) -> np.ndarray:
  """(n, C * F) texture features of (n, S, S, C) encoded edge crops
  (`preprocess.encode_edges`), each of its C channels' F features in turn:
  the texture baseline's latents of each crop. F: the
  `preprocess.texture_features`, then, if `highlights`, the
  `preprocess.highlight_features` (`texture_feature_names`)."""
  per_channel = np.moveaxis(preprocess.decode_edges(encoded), -1, 1)
  features = [preprocess.texture_features(per_channel)]
  if highlights:
    features.append(preprocess.highlight_features(per_channel))
  return np.concatenate(features, axis=-1).reshape(len(encoded), -1)


def texture_feature_names(operator: str, highlights: bool = False
                          ) -> list[str]:
  """`crop_texture`'s column names for crops of edge `operator`:
  ``channel:feature``."""
  features = preprocess.TEXTURE_FEATURES + (
      preprocess.HIGHLIGHT_FEATURES if highlights else ())
  return [f"{channel}:{feature}"
          for channel in preprocess.edge_operators(operator)
          for feature in features]


def texture_code(features: np.ndarray, code: np.ndarray, known: np.ndarray,
                 alphas: Sequence[float]) -> np.ndarray:
  """(M, K) the code of every material as a ridge regression from its (M, F)
  texture `features` predicts it, fitted on the `known` rows only (its
  penalty of `alphas` by leave-one-out, each code unit its own): a linear
  stand-in for an image encoder trained to regress the code."""
  alpha = metrics.choose_alpha(features[known], code[known], tuple(alphas))
  return metrics.fit_probe(features[known], code[known], alpha).predict(
      features)


# A baseline: (the run's directory, its data, the run in memory, whether to
# show progress) -> its latents for the run's members.
Baseline = Callable[[rundir.RunDir, data_lib.VisuoTactileData,
                     rundir.FinishedRun, bool], ModelLatents]


def untrained(run_dir: rundir.RunDir, data: data_lib.VisuoTactileData,
              run: rundir.FinishedRun, progress: bool = True) -> ModelLatents:
  """The run's encoder at its members' initial weights."""
  del run_dir, progress
  initial = run.ensemble.init(run.members)
  return ensemble_latents(run.ensemble, initial.params, initial.batch_stats,
                          run.dataset, run.members, data)


def pca(run_dir: rundir.RunDir, data: data_lib.VisuoTactileData,
        run: rundir.FinishedRun, progress: bool = True) -> ModelLatents:
  """As many principal components of the edge crops as the run has latent
  units, fitted per member's split."""
  del run_dir, progress
  per_split = {m.split: pca_latents(data, split_index(data, m.split),
                                    run.config.model.latent_dim)
               for m in run.member_records}
  return _model_latents(
      np.stack([per_split[m.split] for m in run.member_records]), data)


def texture(run_dir: rundir.RunDir, data: data_lib.VisuoTactileData,
            run: rundir.FinishedRun, progress: bool = True) -> ModelLatents:
  """Hand-crafted texture features of the edge crops (`crop_texture`, its
  highlights if ``evaluation.texture_highlights``), the same for every
  member (only the probe, fitted on each member's known materials, differs)."""
  del run_dir, progress
  features = texture_latents(  # runs from before the option: without
      data, bool(run.config.evaluation.get("texture_highlights", False)))
  return _model_latents(
      np.broadcast_to(features, (len(run.member_records), *features.shape)),
      data)


def classification(run_dir: rundir.RunDir, data: data_lib.VisuoTactileData,
                   run: rundir.FinishedRun,
                   progress: bool = True) -> ModelLatents:
  """The paper's classification network, trained on the run's members: a
  normal run of its own, resumable, and reused when already finished."""
  result = train_lib.train(defaults.classification_config(run.config),
                           run_dir.baseline("classification").path, data,
                           progress=progress)
  trained = result.run
  return ensemble_latents(trained.ensemble, trained.state.best_params,
                          trained.state.best_batch_stats, trained.dataset,
                          trained.members, data)


def known_folds(known: np.ndarray, folds: int, seed: int) -> np.ndarray:
  """(folds, M) bool: the known materials (M,) bool dealt at random (seeded)
  into `folds` disjoint folds of equal size, len(known) // folds each.

  The remainder (len % folds materials) is held out of no fold and trains
  in every one, so every fold trains on as many materials as the others:
  the folds train as members of one ensemble, which must
  (`vtl.train.check_equal_training_sets`).
  """
  ids = np.flatnonzero(known)
  if not 2 <= folds <= len(ids):
    raise ValueError(f"evaluation.supervised_folds={folds}: a cross-validation "
                     f"over {len(ids)} known materials needs 2 to {len(ids)} "
                     "folds")
  order = np.random.default_rng(seed).permutation(ids)
  size = len(ids) // folds
  out = np.zeros((folds, len(known)), bool)
  for k in range(folds):
    out[k, order[k * size:(k + 1) * size]] = True
  return out


def cross_validation_data(data: data_lib.VisuoTactileData, folds: int,
                          seed: int) -> data_lib.VisuoTactileData:
  """`data` with each split replaced by `folds` splits of its known
  materials only: fold k trains on the others (its ``known``) and holds
  fold k out (its ``unknown``); split j's fold k is split ``j * folds + k``,
  named ``<split>/fold<k>``. The held-out materials are in none of them."""
  splits = []
  for j, split in enumerate(data.splits):
    for k, fold in enumerate(known_folds(split.known, folds, seed + j)):
      splits.append(dataclasses.replace(
          split, name=f"{split.name}/fold{k}", known=split.known & ~fold,
          unknown=fold))
  return dataclasses.replace(data, splits=tuple(splits))


# What the supervised ceiling's cross-validation chooses its setting and
# epoch by (`evaluation.supervised_criterion`, `defaults.SUPERVISED_CRITERIA`),
# and what the score is.
SUPERVISED_CRITERIA = {
    "r2": "out-of-fold R^2 of the standardised targets against the fold's "
          "training materials' mean, per epoch, mean over members and folds",
    "rho": "out-of-fold Spearman rho of the material-mean estimates against "
           "the ground truth, mean over targets, per epoch, mean over "
           "members and folds",
}


def _fold_table(per_member: np.ndarray, folds: int, seeds: int,
                candidates: int) -> np.ndarray:
  """(cross-validation members, epochs, ...) scores -> (C, epochs, E,
  folds, ...), any trailing axes (e.g. targets) kept.

  Member ``((j * folds + k) * seeds + s) * C + c`` (`train.with_candidates`
  over `cross_validation_data`'s splits) is candidate c on fold k of member
  ``j * seeds + s``.
  """
  epochs, rest = per_member.shape[1], per_member.shape[2:]
  table = per_member.reshape(-1, folds, seeds, candidates, epochs, *rest)
  trailing = tuple(range(5, 5 + len(rest)))
  return table.transpose(3, 4, 0, 2, 1, *trailing).reshape(
      candidates, epochs, -1, folds, *rest)


def _split_of(member: int, seeds: int, candidates: int) -> int:
  """The cross-validation split (``j * folds + k``) a member trains on."""
  return member // (seeds * candidates)


def fold_scores(cv_data: data_lib.VisuoTactileData, folds: int, seeds: int,
                candidates: int, metrics: Sequence[dict],
                regression: dict | None = None) -> np.ndarray:
  """(C, epochs, E, folds) out-of-fold R^2 of a cross-validation run
  (members numbered as `_fold_table` says) whose members fit
  `train.split_regression_targets(**regression)` (None: the ground truth;
  `train.regression_code` of its config).

  A member's score at an epoch is 1 - its fold MSE (the "unknown" loss, on
  standardised targets) / the fold's mean squared target: > 0 where it
  estimates the held-out known materials better than their training
  materials' mean does, 1 if exactly.
  """
  records = [r for r in metrics if "unknown_loss" in r]
  epochs = max(r["epoch"] for r in records)
  loss = np.full((len(cv_data.splits) * seeds * candidates, epochs), np.nan)
  for r in records:
    loss[r["member"], r["epoch"] - 1] = r["unknown_loss"]
  regression = regression or train_lib.GROUND_TRUTH_CODE
  scale = np.empty(len(cv_data.splits))
  for i, split in enumerate(cv_data.splits):
    targets = train_lib.split_regression_targets(cv_data, split, **regression)
    trials = cv_data.material[cv_data.indices(split, "unknown")]
    scale[i] = np.mean(targets[trials] ** 2)
  splits = [_split_of(m, seeds, candidates) for m in range(len(loss))]
  return _fold_table(1 - loss / scale[splits, None], folds, seeds, candidates)


def fold_rank_scores(cv_data: data_lib.VisuoTactileData, folds: int,
                     seeds: int, candidates: int,
                     estimates: np.ndarray) -> np.ndarray:
  """(C, epochs, E, folds, T) out-of-fold Spearman rho of a cross-validation
  run, per target, the score the ceiling is judged by on the held-out
  materials (its criterion is their mean over targets).

  `estimates` is (epochs, members, M, T): each cross-validation member's
  material-mean estimates of `defaults.SUPERVISED_TARGETS` after each
  epoch (members numbered as `_fold_table` says). A member's score at an
  epoch is the rank correlation of each target's estimates with its ground
  truth on its fold's held-out materials (a standardised or logged target
  ranks as the raw one does).
  """
  estimates = np.asarray(estimates, np.float64)
  columns = [list(cv_data.property_names).index(n)
             for n in defaults.SUPERVISED_TARGETS]
  truth = np.asarray(cv_data.properties, np.float64)[:, columns]
  per_member = np.empty((*estimates.shape[1::-1], truth.shape[1]))
  for member in range(len(per_member)):
    split = cv_data.splits[_split_of(member, seeds, candidates)]
    rows = np.flatnonzero(split.unknown)
    for e in range(len(estimates)):
      per_member[member, e] = [
          metrics.spearman(estimates[e, member, rows, t], truth[rows, t])
          for t in range(truth.shape[1])]
  return _fold_table(per_member, folds, seeds, candidates)


def fold_probe_scores(cv_data: data_lib.VisuoTactileData, folds: int,
                      seeds: int, candidates: int, estimates: np.ndarray,
                      alpha: float = 1.0) -> np.ndarray:
  """(C, epochs, E, folds, T) out-of-fold Spearman rho of a ridge probe
  from a cross-validation member's estimates to each of the T properties,
  for heads whose outputs are not the properties (the distilled code).

  `estimates` as `fold_rank_scores` takes them. At each epoch a member's
  probe (`metrics.fit_probe`, penalty `alpha`) is fitted on its training
  materials' estimates (those of them other folds hold out, whose
  estimates `cross_validation_estimates` computes) against their
  `train.regression_targets`, and scored by each target's rank
  correlation on its fold's held-out materials: labels of known materials
  only, as the evaluation's probe reads them.
  """
  estimates = np.asarray(estimates, np.float64)
  per_member = np.empty((*estimates.shape[1::-1],
                         len(defaults.SUPERVISED_TARGETS)))
  for member in range(len(per_member)):
    split = cv_data.splits[_split_of(member, seeds, candidates)]
    truth = train_lib.regression_targets(cv_data.properties,
                                         cv_data.property_names, split.known,
                                         split.unknown)
    fit = split.known & np.all(np.isfinite(estimates[0, member]), axis=1)
    scored = np.flatnonzero(split.unknown)
    for e in range(len(estimates)):
      probe = metrics.fit_probe(estimates[e, member, fit], truth[fit], alpha)
      guess = probe.predict(estimates[e, member, scored])
      per_member[member, e] = [
          metrics.spearman(guess[:, t], truth[scored, t])
          for t in range(truth.shape[1])]
  return _fold_table(per_member, folds, seeds, candidates)


def cross_validation_estimates(cv_dir: rundir.RunDir, run: rundir.FinishedRun,
                               data: data_lib.VisuoTactileData) -> np.ndarray:
  """(epochs, members, M, T) every cross-validation member's material-mean
  estimates (the T outputs its latents are, `regression_output`: its
  head's, or its units for a wider head) after each epoch, from the checkpoints
  the run kept of every epoch, of the materials of its own fold's split
  (the ones it trains on and the ones it is scored on); NaN elsewhere (not
  computed). `data` is the cross-validation's (`cross_validation_data`):
  its splits are the folds, members numbered as `_fold_table` says.

  A material's estimate is the mean over the crops of its validation and
  test trials (2 of PFN-VT's 10), which no fold trains on either way: a
  fifth of the inference of all its trials, enough to rank materials; all
  its trials where it has none in those roles.
  """
  steps = cv_dir.checkpoint_steps()
  if steps != list(range(1, run.config.train.epochs + 1)):
    raise RuntimeError(
        f"the cross-validation in {cv_dir.path} kept the checkpoints of "
        f"epochs {steps}, not of every epoch 1-{run.config.train.epochs}; "
        "delete it to run it again")
  members = len(run.member_records)
  if members % len(data.splits):
    raise ValueError(f"{members} cross-validation members do not share "
                     f"{len(data.splits)} folds evenly")
  per_split = members // len(data.splits)
  scored = data.role != splits_lib.TRAIN
  # A material with no trial in those roles is estimated from all of its.
  every_trial = ~np.isin(np.arange(len(data.material_ids)),
                         data.material[scored])[data.material]
  trials = []  # each member's trials: its materials' scored ones
  for m in range(members):
    split = data.splits[m // per_split]
    materials = (split.known | split.unknown)[data.material]
    trials.append(np.flatnonzero(materials & (scored | every_trial)))
  # Each member's materials, and each of its trials' place among them.
  own_materials = [np.unique(data.material[t], return_inverse=True)
                   for t in trials]
  count = max(len(t) for t in trials)
  padded = np.stack([np.resize(t, count) for t in trials])  # (E, count)
  crops = data.edges.shape[1]
  ids = (padded[..., None] * crops + np.arange(crops)).reshape(members, -1)
  model = run.config.model
  output = regression_output(run.config)
  out = np.full((len(steps), members, len(data.material_ids),
                 model.num_targets if output == "prediction"
                 else model.latent_dim), np.nan)
  for e, step in enumerate(steps):
    state = cv_dir.restore_step(run.ensemble, run.members, step)
    per_crop = run.ensemble.infer(state.params, state.batch_stats,
                                  run.dataset, run.members, ids, output)
    per_crop = per_crop.reshape(members, count, crops, -1)
    for m, (ids_m, position) in enumerate(own_materials):
      out[e, m, ids_m] = material_latents(per_crop[m, :len(position)],
                                          position, len(ids_m))
  return out


def _estimates(cv_dir: rundir.RunDir, run: rundir.FinishedRun,
               data: data_lib.VisuoTactileData) -> np.ndarray:
  """`cross_validation_estimates` of a finished cross-validation, inferred
  once and kept in its directory (`rundir.ESTIMATES_FILE`): an evaluation
  run again reads them. Kept estimates of another shape (other epochs,
  members or materials) are inferred again."""
  shape = (run.config.train.epochs, len(run.member_records),
           len(data.material_ids))
  kept = cv_dir.read_estimates()
  if kept is not None and kept.shape[:3] == shape:
    return kept
  estimates = cross_validation_estimates(cv_dir, run, data)
  cv_dir.write_estimates(estimates)
  return estimates


def supervised(run_dir: rundir.RunDir, data: data_lib.VisuoTactileData,
               run: rundir.FinishedRun, progress: bool = True) -> ModelLatents:
  """The supervised ceiling: the proposed model's image encoder with a head
  onto the known materials' standardised ground truth
  (`defaults.supervised_config`), its latents the head's estimates.

  Its learning rate, weight decay and epochs are chosen by cross-validation
  over folds of each member's known materials (`regression_baseline`, by
  `evaluation.supervised_criterion`), in ``baselines/supervised_cv``, then
  it is refitted on all known materials for the chosen epochs in
  ``baselines/supervised``.
  """
  return regression_baseline(run_dir, data, run, "supervised", "properties",
                             run.config.evaluation.supervised_criterion,
                             progress)


def distilled(run_dir: rundir.RunDir, data: data_lib.VisuoTactileData,
              run: rundir.FinishedRun, progress: bool = True) -> ModelLatents:
  """The distilled encoder: the proposed model's image encoder and 4-unit
  bottleneck trained, with the ceiling's recipe and no labels, to regress
  the first principal components of its known materials' mean tactile
  target (the proposed model's model.tactile_target, weighted by its
  train.channel_weighting; `train.split_regression_targets`). That code is
  the most the proposed model's decoder can learn from a material's images
  (`vtl.targets`); regressed directly, it says whether the decoder or the
  target keeps the proposed latent from it. Its learning rate, weight decay
  and epochs are chosen as the ceiling's (`regression_baseline`), by
  `evaluation.distilled_criterion`: the out-of-fold R^2 of the code ("r2",
  no labels at all) or the out-of-fold rho of a probe from it onto the
  known materials' properties ("rho": labels choose when to stop, as the
  ceiling's do; none reach the fit); in ``baselines/distilled_cv`` and
  ``baselines/distilled``.
  """
  return regression_baseline(
      run_dir, data, run, "distilled", distilled_target(run.config),
      run.config.evaluation.get("distilled_criterion", "r2"), progress)


def distilled_target(config: ml_collections.ConfigDict) -> str:
  """What the distilled encoder of a run of `config` regresses
  (`train.regression_target`): evaluation.distilled_target, or where that
  is empty (or a run written before it) the principal components of the
  run's model.tactile_target."""
  return (config.evaluation.get("distilled_target", "")
          or config.model.tactile_target)


def regression_baseline(run_dir: rundir.RunDir,
                        data: data_lib.VisuoTactileData,
                        run: rundir.FinishedRun, name: str, target: str,
                        criterion: str, progress: bool = True
                        ) -> ModelLatents:
  """A regression of the proposed model's image encoder onto `target`
  (`defaults.supervised_config`), its latents the head's estimates.

  Its learning rate, weight decay and epochs (the grid of
  ``evaluation.supervised_*``) are chosen by cross-validation over folds of
  each member's known materials (every candidate on every fold one member
  of a single ensemble, in ``baselines/<name>_cv``; the setting with the
  best mean fold score by `criterion`: "rho", the held-out materials' own
  score, `fold_rank_scores` of the estimates for `target` "properties",
  else `fold_probe_scores` of a probe on them; or "r2", `fold_scores`),
  then it is refitted on all known materials for the chosen epochs in
  ``baselines/<name>``, whose ``cross_validation.json`` holds the table;
  its parameters after those epochs are the baseline's (the
  cross-validation chose when to stop). Both runs resume and are
  reused when finished.
  """
  evaluation = run.config.evaluation
  grid = {"learning_rates": tuple(evaluation.supervised_learning_rates),
          "weight_decays": tuple(evaluation.supervised_weight_decays)}
  settings = train_lib.candidate_settings(grid)
  cv_config = defaults.supervised_config(run.config, target=target)
  cv_config.train.candidates = grid
  if criterion == "rho":  # scored after training, from every epoch's checkpoint
    cv_config.train.update(checkpoint_every=1,
                           keep_checkpoints=cv_config.train.epochs)
  cv_data = cross_validation_data(data, evaluation.supervised_folds,
                                  run.config.data.split.seed)
  cv_dir = run_dir.baseline(f"{name}_cv")
  tick = time.perf_counter()
  cv = train_lib.train(cv_config, cv_dir.path, cv_data, progress=progress)
  r2 = fold_scores(cv_data, evaluation.supervised_folds, run.config.seeds,
                   len(settings), cv_dir.read_metrics(),
                   train_lib.regression_code(cv_config))
  scores, per_target = r2, None
  if criterion == "rho":
    rank = fold_rank_scores if target == "properties" else fold_probe_scores
    per_target = rank(cv_data, evaluation.supervised_folds, run.config.seeds,
                      len(settings), _estimates(cv_dir, cv.run, cv_data))
    scores = per_target.mean(axis=-1)
  cv_seconds = time.perf_counter() - tick
  mean = scores.mean(axis=(2, 3))  # (C, epochs)
  c, epoch = np.unravel_index(np.argmax(mean), mean.shape)
  chosen = dict(settings[c], epochs=int(epoch) + 1)
  del cv
  tick = time.perf_counter()
  latents, refit_config = refit(run_dir, data, run.config, name, target,
                                chosen,
                                int(evaluation.get("supervised_refits", 1)),
                                progress)
  refit_dir = run_dir.baseline(name)
  refit_dir.write_cross_validation({
      "criterion": criterion,
      "score": SUPERVISED_CRITERIA[criterion],
      "targets": target_names(cv_config),
      "log_targets": (list(defaults.SUPERVISED_LOG_TARGETS)
                      if target == "properties" else []),
      "folds": [{"split": s.name,
                 "known": [int(m) for m in data.material_ids[s.known]],
                 "held_out": [int(m) for m in data.material_ids[s.unknown]]}
                for s in cv_data.splits],
      "candidates": [dict(setting, mean=[float(v) for v in mean[i]],
                          fold_scores=scores[i].tolist(),
                          r2_mean=[float(v) for v in r2[i].mean(axis=(1, 2))],
                          **_property_means(per_target, i))
                     for i, setting in enumerate(settings)],
      "chosen": dict(chosen, mean=float(mean[c, epoch])),
      # The same batch as the proposed model's, so the same steps per epoch
      # on all known materials; epochs up to at least its.
      "epochs": {"proposed": int(run.config.train.epochs),
                 "tried": int(cv_config.train.epochs)},
      "steps_per_epoch": {
          "cross_validation": _steps(cv_config, cv_data),
          "refit": _steps(refit_config, data)},
      "refits": int(evaluation.get("supervised_refits", 1)),
      "wall_s": {"cross_validation": cv_seconds,
                 "refit": time.perf_counter() - tick}})
  return latents


def _property_means(per_target: np.ndarray | None, candidate: int) -> dict:
  """Candidate `candidate`'s ``property_mean`` in a cross-validation table:
  for each property (`defaults.SUPERVISED_TARGETS`), per epoch, the mean
  over members and folds of its out-of-fold rho, of which the "rho"
  criterion's score is the mean, so that a property the others hide
  shows. `per_target` is `fold_rank_scores`' (C, epochs, E, folds, T)
  table, or None (the "r2" criterion, which scores no property: no field).
  """
  if per_target is None:
    return {}
  means = per_target[candidate].mean(axis=(1, 2))  # (epochs, T)
  return {"property_mean": {name: [float(v) for v in means[:, t]]
                            for t, name in
                            enumerate(defaults.SUPERVISED_TARGETS)}}


def refit_dir_name(name: str, refit: int) -> str:
  """The baseline directory of regression baseline `name`'s refit `refit`
  (0: ``<name>``, whose ``cross_validation.json`` holds the table)."""
  return name if refit == 0 else f"{name}_refit{refit}"


def refit(run_dir: rundir.RunDir, data: data_lib.VisuoTactileData,
          config: ml_collections.ConfigDict, name: str, target: str,
          chosen: dict, refits: int = 1, progress: bool = True
          ) -> tuple[ModelLatents, ml_collections.ConfigDict]:
  """Regression baseline `name` of the run of `config` trained on all known
  materials at the `chosen` setting (learning_rate, weight_decay, epochs),
  `refits` times (`evaluation.supervised_refits`), refit r on its own keys
  (`train.key_stream` r: another initialisation and batch order, all else
  the same) in ``baselines/`` `refit_dir_name` (name, r); each resumes and
  is reused when finished.

  Returns the latents, the mean over the refits of their estimates (each
  output is the same property or code component in every refit, so the
  mean is a seed ensemble's estimate, which varies less with where
  training started than one refit's), and refit 0's config. A distilled
  code wider than its units, whose latents are the units, has no such
  mean (`configuration.validate` refuses more than one refit of it).
  """
  sample, material, configs = [], [], []
  for r in range(refits):
    refit_config = defaults.supervised_config(
        config, chosen["learning_rate"], chosen["weight_decay"],
        chosen["epochs"], target)
    refit_config.train.key_stream = r
    result = train_lib.train(refit_config, run_dir.baseline(
        refit_dir_name(name, r)).path, data, progress=progress)
    latents = regression_latents(result.run, data)
    sample.append(latents.sample)
    material.append(latents.material)
    configs.append(refit_config)
    del result
  return (ModelLatents(np.mean(sample, axis=0), np.mean(material, axis=0)),
          configs[0])


def target_names(config: ml_collections.ConfigDict) -> list[str]:
  """What a regression baseline trained with `config` regresses, a name
  per output of its head: the properties, the proxies it keeps, or the
  principal components of a tactile target."""
  code = train_lib.regression_code(config)
  if code["target"] == "properties":
    return list(defaults.SUPERVISED_TARGETS)
  if code["target"] == defaults.PROXIES:
    return [f"log1p proxy {n}"
            for n in code["channels"]
            or defaults.proxy_names(code["proxy_relief"])]
  return [f"{code['target']} principal component {i + 1}"
          for i in range(config.model.num_targets)]


def regression_output(config: ml_collections.ConfigDict) -> str:
  """What the latents of a regression baseline trained with `config` are
  (`Ensemble.infer`'s output): its head's estimates ("prediction") for the
  ceiling (the properties, however many units) and for a code of no more
  components than units (one a unit), so the unit score reads each
  directly and the probe's linear map of them spans the head's; else (a
  head decoding the units onto a wider code) the units themselves, z
  ("latent"), as the proposed model's are. Its evaluation and its
  cross-validation's probe read the same."""
  model = config.model
  wide = (config.train.get("regression_target", "properties") != "properties"
          and model.num_targets > model.latent_dim)
  return "latent" if wide else "prediction"


def regression_latents(trained: rundir.FinishedRun,
                       data: data_lib.VisuoTactileData) -> ModelLatents:
  """A trained regression baseline's latents (`regression_output`)."""
  return ensemble_latents(trained.ensemble, trained.state.params,
                          trained.state.batch_stats, trained.dataset,
                          trained.members, data,
                          regression_output(trained.config))


def _steps(config, data: data_lib.VisuoTactileData) -> list[int]:
  """Each split's optimiser steps per epoch under `config`."""
  return [len(data.indices(s, "train")) * data.edges.shape[1]
          // config.train.batch_size for s in data.splits]


BASELINES: dict[str, Baseline] = {
    "classification": classification,
    "distilled": distilled,
    "pca": pca,
    "supervised": supervised,
    "texture": texture,
    "untrained": untrained,
}

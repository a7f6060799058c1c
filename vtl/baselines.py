"""The models a run's latent space is scored beside, by name, and their latents.

Each baseline gives latents for the same members (seeds and splits) as the
run it is compared with, so every comparison is member by member:

- ``classification``: the paper's classification network (image + tactile ->
  known material, Table II), trained as a run of its own on the same seeds
  and splits, in ``baselines/classification`` of the run directory;
- ``pca``: the first principal components of the edge crops, fitted on the
  known materials' training crops of each member's split;
- ``untrained``: the encoder at the members' initial weights;
- ``texture``: hand-crafted texture statistics of the edge crops
  (`preprocess.texture_features`: radial power spectrum and orientation
  statistics), no learning; the probe sees all of them.

`BASELINES` maps each name to the function that computes its latents; a new
baseline is one more entry (and its name in `vtl.defaults.BASELINES`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from vtl import data as data_lib
from vtl import defaults
from vtl import preprocess
from vtl import rundir
from vtl import train as train_lib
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
                     members: Member,
                     data: data_lib.VisuoTactileData) -> ModelLatents:
  """Every member's latents of every crop of `data`, with parameters
  `params` and `batch_stats` (E stacked)."""
  ids = np.arange(data.edges.shape[0] * data.edges.shape[1])
  z = ensemble.infer(params, batch_stats, dataset, members, ids, "latent")
  return _model_latents(
      z.reshape(z.shape[0], *data.edges.shape[:2], z.shape[-1]), data)


def split_index(data: data_lib.VisuoTactileData, name: str) -> int:
  """The index in ``data.splits`` of the split called `name`."""
  return [s.name for s in data.splits].index(name)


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
  flat = lambda e: preprocess.decode_edges(e).reshape(len(e), -1)  # noqa: E731
  mean, axes = fit_pca(flat(data.edges[train].reshape(-1, *data.edges.shape[2:])),
                       components)
  crops = data.edges.reshape(-1, *data.edges.shape[2:])
  out = np.concatenate([(flat(crops[i:i + chunk]) - mean) @ axes.T
                        for i in range(0, len(crops), chunk)])
  return out.reshape(*data.edges.shape[:2], components)


def texture_latents(data: data_lib.VisuoTactileData,
                    chunk: int = 256) -> np.ndarray:
  """(N, crops, F) `preprocess.texture_features` of every crop of `data`."""
  crops = data.edges.reshape(-1, *data.edges.shape[2:])
  out = np.concatenate([
      preprocess.texture_features(preprocess.decode_edges(crops[i:i + chunk]))
      for i in range(0, len(crops), chunk)])
  return out.reshape(*data.edges.shape[:2], out.shape[-1])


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
  """Hand-crafted texture features of the edge crops, the same for every
  member (only the probe, fitted on each member's known materials, differs)."""
  del run_dir, progress
  features = texture_latents(data)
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


BASELINES: dict[str, Baseline] = {
    "classification": classification,
    "pca": pca,
    "texture": texture,
    "untrained": untrained,
}

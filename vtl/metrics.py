"""What a latent space knows about tactile properties: pure metric functions.

Arrays in, numbers out, no I/O. Rows are materials (or any items), columns
latent units or properties:

- `unit_correlations`: Spearman's rho of every latent unit with every
  property; `best_unit` picks, per property, the unit with the largest |rho|,
  and `choose_units` picks it (and its sign) on one set of materials to be
  scored on another (`signed_unit_rho`);
- `fit_probe` / `probe_scores`: a ridge regression from latents to a property,
  fitted on one set of materials (the known ones) and scored on another (the
  unknown ones) by R^2 and Spearman's rho; the fit sees only what it is given;
  `choose_alpha` sets its penalty by leave-one-out cross-validation on the
  fitting materials alone;
- `permutation_scores`: the same scores against permuted truths, the null
  distribution a score's chance level and p-value come from;
  `weighted_spearman`: rho of items drawn with multiplicities, a bootstrap
  resample's, without expanding them;
- `retrieval_hits`: whether each query's nearest neighbour in latent space is
  among its nearest in property space;
- `dead_units`: latent units that do not vary over the inputs;
- `effective_dimension`: how many independent directions the units span;
- `interval`: mean, std and a 95% interval of a metric over ensemble members;
- `fit_pca`: principal axes of a set of rows (the PCA baseline's, and the
  code of a tactile target's material means, `vtl.train.target_latents`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import stats


def _as_2d(x: np.ndarray, what: str) -> np.ndarray:
  x = np.asarray(x, np.float64)
  if x.ndim == 1:
    x = x[:, None]
  if x.ndim != 2:
    raise ValueError(f"{what} must be (items, columns), got shape {x.shape}")
  if not np.all(np.isfinite(x)):
    raise ValueError(f"{what} holds NaN or infinite values; metrics need "
                     "finite inputs")
  return x


def _check_rows(a: np.ndarray, b: np.ndarray, what: str) -> None:
  if a.shape[0] != b.shape[0]:
    raise ValueError(f"{what}: {a.shape[0]} rows against {b.shape[0]}; they "
                     "must describe the same items")
  if a.shape[0] < 3:
    raise ValueError(f"{what}: at least 3 items are needed, got {a.shape[0]}")


def spearman(a: np.ndarray, b: np.ndarray) -> float:
  """Spearman's rank correlation of two 1D arrays; 0 when either is constant."""
  a, b = np.ravel(a), np.ravel(b)
  if np.ptp(a) == 0 or np.ptp(b) == 0:
    return 0.0
  return float(stats.spearmanr(a, b).statistic)


def unit_correlations(latents: np.ndarray, properties: np.ndarray) -> np.ndarray:
  """Spearman's rho of each latent unit with each property, (units, properties).

  A constant (dead) unit correlates 0 with everything.
  """
  latents = _as_2d(latents, "latents")
  properties = _as_2d(properties, "properties")
  _check_rows(latents, properties, "unit_correlations")
  return np.array([[spearman(latents[:, u], properties[:, p])
                    for p in range(properties.shape[1])]
                   for u in range(latents.shape[1])])


def best_unit(rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Per property (column of `rho`): the unit with the largest |rho|, and |rho|."""
  magnitude = np.abs(np.asarray(rho))
  units = np.argmax(magnitude, axis=0)
  return units, magnitude[units, np.arange(magnitude.shape[1])]


def choose_units(latents: np.ndarray, properties: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
  """Per property: the unit with the largest |rho| on these rows, and the
  sign of its rho (+1 where it is 0), (properties,) each.

  Choose on the known materials and score with `signed_unit_rho` on the
  unknown ones: a unit picked on the rows it is scored on flatters (the best
  of 4 random units on 10 materials averages |rho| 0.48).
  """
  rho = unit_correlations(latents, properties)
  units, _ = best_unit(rho)
  signs = np.sign(rho[units, np.arange(rho.shape[1])])
  return units, np.where(signs == 0, 1.0, signs)


def signed_unit_rho(latents: np.ndarray, properties: np.ndarray,
                    units: np.ndarray, signs: np.ndarray) -> np.ndarray:
  """(properties,) Spearman's rho of each property with its chosen unit,
  times the sign chosen with it: negative when the unit orders these rows
  the other way round than where it was chosen."""
  latents = _as_2d(latents, "latents")
  properties = _as_2d(properties, "properties")
  _check_rows(latents, properties, "signed_unit_rho")
  return np.array([signs[p] * spearman(latents[:, units[p]], properties[:, p])
                   for p in range(properties.shape[1])])


@dataclasses.dataclass(frozen=True)
class Probe:
  """A ridge regression on standardised inputs: ``y = ((x - mean) / std) @ coef + intercept``."""
  mean: np.ndarray  # (units,)
  std: np.ndarray  # (units,), 1 where a unit is constant
  coef: np.ndarray  # (units, properties)
  intercept: np.ndarray  # (properties,)

  def predict(self, latents: np.ndarray) -> np.ndarray:
    x = _as_2d(latents, "latents")
    if x.shape[1] != self.mean.shape[0]:
      raise ValueError(f"the probe was fitted on {self.mean.shape[0]} latent "
                       f"units, got {x.shape[1]}")
    return ((x - self.mean) / self.std) @ self.coef + self.intercept


def fit_probe(latents: np.ndarray, properties: np.ndarray,
              alpha: float | np.ndarray = 1.0) -> Probe:
  """Ridge regression from latents to properties, fitted on these rows only.

  Inputs are standardised with their own mean and std (constant units get
  std 1, so they contribute nothing); `alpha` is the L2 penalty on the
  standardised coefficients, one for every property or (properties,).
  """
  x = _as_2d(latents, "latents")
  y = _as_2d(properties, "properties")
  _check_rows(x, y, "fit_probe")
  return _ridge(x, y, alpha)


def _ridge(x: np.ndarray, y: np.ndarray, alpha: float | np.ndarray) -> Probe:
  alphas = np.broadcast_to(np.asarray(alpha, np.float64), (y.shape[1],))
  if not np.all(alphas >= 0):
    raise ValueError(f"alpha must be >= 0, got {alpha}")
  mean, std = x.mean(axis=0), x.std(axis=0)
  std = np.where(std > 0, std, 1.0)
  z = (x - mean) / std
  y_mean = y.mean(axis=0)
  eye = np.eye(z.shape[1])
  coef = np.stack([np.linalg.solve(z.T @ z + a * eye, z.T @ (y[:, p] - y_mean[p]))
                   for p, a in enumerate(alphas)], axis=1)
  return Probe(mean, std, coef, y_mean)


def choose_alpha(latents: np.ndarray, properties: np.ndarray,
                 alphas: tuple[float, ...]) -> np.ndarray:
  """(properties,) the penalty of `alphas` with the least leave-one-out
  squared error, each row (a material) predicted by a probe fitted on the
  others; of equal ones, the first in `alphas`.

  Fit it on the known materials only, so the penalty never sees the
  materials the probe is scored on.
  """
  x = _as_2d(latents, "latents")
  y = _as_2d(properties, "properties")
  _check_rows(x, y, "choose_alpha")
  errors = np.zeros((len(alphas), y.shape[1]))
  for held in range(len(x)):
    rest = np.arange(len(x)) != held
    for a, alpha in enumerate(alphas):
      prediction = _ridge(x[rest], y[rest], alpha).predict(x[held:held + 1])
      errors[a] += (prediction[0] - y[held])**2
  return np.asarray(alphas, np.float64)[np.argmin(errors, axis=0)]


def r2_score(truth: np.ndarray, prediction: np.ndarray) -> np.ndarray:
  """Coefficient of determination per column; 1 is perfect, 0 the mean, < 0 worse."""
  truth = _as_2d(truth, "truth")
  prediction = _as_2d(prediction, "prediction")
  residual = ((truth - prediction)**2).sum(axis=0)
  total = ((truth - truth.mean(axis=0))**2).sum(axis=0)
  with np.errstate(divide="ignore", invalid="ignore"):
    return np.where(total > 0, 1 - residual / np.where(total > 0, total, 1),
                    0.0)


def probe_scores(train_latents: np.ndarray, train_properties: np.ndarray,
                 test_latents: np.ndarray, test_properties: np.ndarray,
                 alpha: float = 1.0) -> dict[str, np.ndarray]:
  """Fits a probe on the train rows, scores it on the test rows.

  Returns {"r2": (properties,), "spearman": (properties,), "probe": Probe}.
  """
  probe = fit_probe(train_latents, train_properties, alpha)
  truth = _as_2d(test_properties, "test_properties")
  prediction = probe.predict(test_latents)
  _check_rows(prediction, truth, "probe_scores")
  return {"r2": r2_score(truth, prediction),
          "spearman": np.array([spearman(prediction[:, p], truth[:, p])
                                for p in range(truth.shape[1])]),
          "probe": probe}


def _ranks(x: np.ndarray) -> np.ndarray:
  """Average ranks along axis -2 (rows), centred and scaled to unit norm per
  column; zero for a constant column (its correlation is 0)."""
  ranks = stats.rankdata(x, axis=-2)
  ranks = ranks - ranks.mean(axis=-2, keepdims=True)
  norm = np.linalg.norm(ranks, axis=-2, keepdims=True)
  return np.where(norm > 0, ranks / np.where(norm > 0, norm, 1), 0.0)


def permutation_scores(prediction: np.ndarray, truth: np.ndarray,
                       permutations: np.ndarray) -> dict[str, np.ndarray]:
  """Spearman's rho and R^2 of `prediction` against row-permuted `truth`.

  Args:
    prediction: (n, P) fixed predictions (or signed unit latents) of n items.
    truth: (n, P) their true values.
    permutations: (D, n) row orders; row d scores against ``truth[perm[d]]``.

  Returns:
    {"rho": (D, P), "r2": (D, P)}: the scores had the truth been unrelated to
    the predictions, the null distribution of `spearman` and `r2_score`.
  """
  prediction = _as_2d(prediction, "prediction")
  truth = _as_2d(truth, "truth")
  _check_rows(prediction, truth, "permutation_scores")
  permuted = truth[np.asarray(permutations)]  # (D, n, P)
  rho = np.einsum("np,dnp->dp", _ranks(prediction), _ranks(permuted))
  total = ((truth - truth.mean(axis=0))**2).sum(axis=0)
  residual = ((permuted - prediction)**2).sum(axis=1)
  with np.errstate(divide="ignore", invalid="ignore"):
    r2 = np.where(total > 0, 1 - residual / np.where(total > 0, total, 1), 0.0)
  return {"rho": rho, "r2": r2}


def weighted_spearman(prediction: np.ndarray, truth: np.ndarray,
                      weights: np.ndarray) -> np.ndarray:
  """Spearman's rho of n items, each counted with a multiplicity per draw:
  what `spearman` gives of the items repeated that many times (ties take
  their average rank), e.g. a bootstrap resample's.

  Args:
    prediction, truth: (n,) the items' values.
    weights: (D, n) counts >= 0 of each item in draw d.

  Returns:
    (D,) rho per draw; 0 where either side is constant over the items drawn.
  """
  prediction = np.asarray(prediction, np.float64)
  truth = np.asarray(truth, np.float64)
  weights = np.asarray(weights, np.float64)
  if prediction.shape != truth.shape or weights.shape[-1:] != truth.shape:
    raise ValueError(f"weighted_spearman: {prediction.shape} predictions, "
                     f"{truth.shape} truths, {weights.shape} weights")

  def ranks(x):  # (D, n): items below, plus the middle of the tied block
    below = weights @ (x[None, :] < x[:, None]).T.astype(np.float64)
    tied = weights @ (x[None, :] == x[:, None]).T.astype(np.float64)
    return below + (tied + 1) / 2

  total = weights.sum(axis=1, keepdims=True)
  centred = [r - (weights * r).sum(axis=1, keepdims=True)
             / np.where(total > 0, total, 1) for r in (ranks(prediction),
                                                        ranks(truth))]
  cov = (weights * centred[0] * centred[1]).sum(axis=1)
  var = [(weights * c**2).sum(axis=1) for c in centred]
  scale = np.sqrt(var[0] * var[1])
  with np.errstate(divide="ignore", invalid="ignore"):
    return np.where(scale > 1e-12, cov / np.where(scale > 0, scale, 1), 0.0)


def chance(null: np.ndarray, observed: float) -> dict[str, float]:
  """A statistic's chance level from its null draws (D,): their mean and
  95th percentile, and the one-sided p-value of `observed` (the share of
  draws at least as high, counting the observation itself)."""
  null = np.asarray(null, np.float64)
  return {"mean": float(null.mean()), "p95": float(np.percentile(null, 95)),
          "p_value": float((1 + np.sum(null >= observed - 1e-12))
                           / (1 + null.size))}


def _standardise(reference: np.ndarray, *others: np.ndarray):
  mean, std = reference.mean(axis=0), reference.std(axis=0)
  std = np.where(std > 0, std, 1.0)
  return [(x - mean) / std for x in (reference, *others)]


def retrieval_hits(known_latents: np.ndarray, known_properties: np.ndarray,
                   query_latents: np.ndarray, query_properties: np.ndarray,
                   k: int = 3) -> np.ndarray:
  """For each query item: is its nearest known item in latent space among
  its `k` nearest known items in property space? (queries,) bool.

  Both spaces are standardised with the known items' mean and std, so no
  unit or property dominates by scale. Chance is about k / known items.
  """
  known_latents = _as_2d(known_latents, "known_latents")
  known_properties = _as_2d(known_properties, "known_properties")
  query_latents = _as_2d(query_latents, "query_latents")
  query_properties = _as_2d(query_properties, "query_properties")
  _check_rows(known_latents, known_properties, "retrieval_hits (known)")
  if not 1 <= k <= known_latents.shape[0]:
    raise ValueError(f"k must be between 1 and {known_latents.shape[0]} known "
                     f"items, got {k}")
  kl, ql = _standardise(known_latents, query_latents)
  kp, qp = _standardise(known_properties, query_properties)
  latent_distance = np.linalg.norm(ql[:, None] - kl[None], axis=-1)
  property_distance = np.linalg.norm(qp[:, None] - kp[None], axis=-1)
  nearest = np.argmin(latent_distance, axis=1)
  closest = np.argsort(property_distance, axis=1, kind="stable")[:, :k]
  return np.any(closest == nearest[:, None], axis=1)


def dead_units(latents: np.ndarray, tolerance: float = 1e-6) -> np.ndarray:
  """(units,) True where a unit's std over all rows is below `tolerance`
  times the largest unit's std (or exactly zero)."""
  latents = _as_2d(latents, "latents")
  std = latents.std(axis=0)
  return std <= tolerance * max(float(std.max()), np.finfo(np.float64).tiny)


def effective_dimension(latents: np.ndarray) -> float:
  """How many independent directions the units span: the participation
  ratio ``(sum l)^2 / sum l^2`` of the eigenvalues l of the units'
  correlation matrix over the rows. 1 when every unit is a linear function
  of one, the number of units when they are uncorrelated; dead units are
  left out (0 if all are dead)."""
  latents = _as_2d(latents, "latents")
  live = latents[:, ~dead_units(latents)]
  if live.shape[1] == 0:
    return 0.0
  if live.shape[1] == 1:
    return 1.0
  eigenvalues = np.clip(np.linalg.eigvalsh(np.corrcoef(live, rowvar=False)),
                        0, None)
  return float(eigenvalues.sum()**2 / np.sum(eigenvalues**2))


@dataclasses.dataclass(frozen=True)
class Interval:
  """A metric over ensemble members: mean, std (ddof 1) and a 95% interval
  of the mean (Student's t); n members."""
  mean: float
  std: float
  low: float
  high: float
  n: int


def interval(values: np.ndarray, confidence: float = 0.95) -> Interval:
  """Mean, std and `confidence` interval of the mean of per-member values."""
  values = np.ravel(np.asarray(values, np.float64))
  if values.size == 0 or not np.all(np.isfinite(values)):
    raise ValueError(f"interval needs finite values, got {values}")
  mean = float(values.mean())
  if values.size == 1:
    return Interval(mean, 0.0, mean, mean, 1)
  std = float(values.std(ddof=1))
  half = float(stats.t.ppf(0.5 + confidence / 2, values.size - 1)
               * std / np.sqrt(values.size))
  return Interval(mean, std, mean - half, mean + half, int(values.size))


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

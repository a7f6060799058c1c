"""Metric functions on constructed inputs with known answers."""

import numpy as np
import pytest

from vtl import metrics


def _properties(n=40, seed=0):
  return np.random.default_rng(seed).uniform(size=(n, 3))


def test_a_latent_equal_to_a_property_has_rho_one():
  props = _properties()
  latents = np.stack([props[:, 1], np.exp(props[:, 0]), -props[:, 2],
                      np.zeros(len(props))], axis=1)
  rho = metrics.unit_correlations(latents, props)
  assert rho.shape == (4, 3)
  np.testing.assert_allclose(rho[[1, 0, 2], [0, 1, 2]], [1, 1, -1])
  np.testing.assert_array_equal(rho[3], 0)  # a dead unit correlates with nothing
  units, best = metrics.best_unit(rho)
  np.testing.assert_array_equal(units, [1, 0, 2])
  np.testing.assert_allclose(best, 1)


def test_a_shuffled_latent_has_rho_near_zero():
  props = _properties(n=2000)
  shuffled = np.random.default_rng(1).permutation(props[:, 0])
  rho = metrics.unit_correlations(shuffled, props[:, :1])
  assert abs(rho[0, 0]) < 0.06  # ~ 1 / sqrt(2000) = 0.022


def test_a_probe_on_a_linear_relation_scores_r2_one():
  rng = np.random.default_rng(2)
  latents = rng.normal(size=(60, 4))
  props = latents @ rng.normal(size=(4, 3)) + [1.0, -2.0, 0.5]
  scores = metrics.probe_scores(latents[:40], props[:40], latents[40:],
                                props[40:], alpha=1e-6)
  np.testing.assert_allclose(scores["r2"], 1, atol=1e-6)
  np.testing.assert_allclose(scores["spearman"], 1)
  noise = metrics.probe_scores(latents[:40], rng.normal(size=(40, 3)),
                               latents[40:], props[40:])
  assert np.all(noise["r2"] < 0.3)


def test_the_probe_never_sees_the_rows_it_is_scored_on():
  rng = np.random.default_rng(3)
  latents = rng.normal(size=(30, 4))
  props = latents[:, :3] + 0.1 * rng.normal(size=(30, 3))
  a = metrics.probe_scores(latents[:20], props[:20], latents[20:], props[20:])
  b = metrics.probe_scores(latents[:20], props[:20], latents[20:] + 5.0,
                           props[20:] * -3.0)
  np.testing.assert_array_equal(a["probe"].coef, b["probe"].coef)
  np.testing.assert_array_equal(a["probe"].intercept, b["probe"].intercept)
  assert not np.allclose(a["r2"], b["r2"])


def test_r2_of_the_mean_is_zero_and_of_worse_is_negative():
  truth = np.arange(10.0)
  np.testing.assert_allclose(metrics.r2_score(truth, np.full(10, 4.5)), 0)
  assert metrics.r2_score(truth, truth[::-1])[0] < -1


def test_retrieval_in_identical_spaces_always_hits():
  props = _properties(n=25)
  hits = metrics.retrieval_hits(props[:15], props[:15], props[15:], props[15:],
                                k=1)
  assert hits.shape == (10,) and hits.all()
  rng = np.random.default_rng(4)
  random_hits = [metrics.retrieval_hits(rng.normal(size=(15, 4)), props[:15],
                                        rng.normal(size=(10, 4)), props[15:],
                                        k=3).mean() for _ in range(200)]
  assert abs(np.mean(random_hits) - 3 / 15) < 0.04  # chance: k / known


def test_dead_units_are_the_constant_ones():
  latents = np.random.default_rng(5).normal(size=(50, 4))
  latents[:, 2] = 0.7
  np.testing.assert_array_equal(metrics.dead_units(latents),
                                [False, False, True, False])
  assert metrics.dead_units(np.zeros((5, 2))).all()


def test_interval_of_known_values():
  result = metrics.interval([1.0, 2.0, 3.0, 4.0])
  assert result.mean == 2.5 and result.n == 4
  assert result.std == pytest.approx(np.std([1, 2, 3, 4], ddof=1))
  # t(0.975, 3) = 3.182
  assert result.high - result.mean == pytest.approx(3.182 * result.std / 2,
                                                    rel=1e-3)
  single = metrics.interval([0.3])
  assert (single.low, single.high, single.std) == (0.3, 0.3, 0.0)


@pytest.mark.parametrize("call,message", [
    (lambda: metrics.unit_correlations(np.zeros((5, 2)), np.zeros((4, 1))),
     "5 rows against 4"),
    (lambda: metrics.unit_correlations(np.full((5, 2), np.nan), np.zeros((5, 1))),
     "NaN or infinite"),
    (lambda: metrics.fit_probe(np.zeros((2, 2)), np.zeros((2, 1))),
     "at least 3 items"),
    (lambda: metrics.retrieval_hits(np.zeros((4, 2)), np.zeros((4, 1)),
                                    np.zeros((2, 2)), np.zeros((2, 1)), k=5),
     "k must be between 1 and 4"),
    (lambda: metrics.fit_probe(np.ones((5, 2)), np.ones((5, 1))).predict(
        np.ones((3, 3))), "fitted on 2 latent units, got 3"),
    (lambda: metrics.interval([]), "finite values"),
])
def test_bad_inputs_say_what_is_wrong(call, message):
  with pytest.raises(ValueError, match=message):
    call()


def test_effective_dimension_counts_independent_directions():
  rng = np.random.default_rng(3)
  one = rng.normal(size=(200, 1))
  copies = np.concatenate([one, 2 * one + 1, -one, 0.5 * one], axis=1)
  assert metrics.effective_dimension(copies) == pytest.approx(1.0)
  independent = rng.normal(size=(20000, 4))
  assert metrics.effective_dimension(independent) == pytest.approx(4.0, abs=0.02)
  with_dead = np.concatenate([independent[:, :2], np.ones((20000, 2))], axis=1)
  assert metrics.effective_dimension(with_dead) == pytest.approx(2.0, abs=0.02)


def test_the_unit_is_chosen_on_the_known_materials_and_kept():
  rng = np.random.default_rng(3)
  values = rng.normal(size=(20, 1))
  latents = rng.normal(size=(20, 3))
  known = np.arange(20) < 12
  # Unit 1 follows the property (inverted) on the known materials, unit 2
  # on the unknown ones only.
  latents[known, 1] = -values[known, 0]
  latents[~known, 2] = values[~known, 0]
  units, signs = metrics.choose_units(latents[known], values[known])
  assert units.tolist() == [1] and signs.tolist() == [-1.0]
  on_unknown, _ = metrics.best_unit(
      metrics.unit_correlations(latents[~known], values[~known]))
  assert on_unknown.tolist() == [2]  # what a flattering choice would take
  scored = metrics.signed_unit_rho(latents[~known], values[~known], units, signs)
  assert scored[0] == pytest.approx(
      -metrics.spearman(latents[~known, 1], values[~known, 0]))
  assert scored[0] < 0.9


def test_the_penalty_is_chosen_by_leave_one_out_on_the_given_rows():
  rng = np.random.default_rng(4)
  latents = rng.normal(size=(30, 4))
  clean = latents @ np.array([1.0, -2.0, 0.5, 0.0])
  noisy = rng.normal(size=30)  # unrelated to the latents: shrink it away
  alpha = metrics.choose_alpha(latents, np.stack([clean, noisy], axis=1),
                               (1e-3, 1.0, 1e3))
  assert alpha.tolist() == [1e-3, 1e3]
  probe = metrics.fit_probe(latents, np.stack([clean, noisy], axis=1), alpha)
  # Per property: each column equals a probe fitted with its own penalty.
  for p, a in enumerate(alpha):
    alone = metrics.fit_probe(latents, [clean, noisy][p], a)
    np.testing.assert_allclose(probe.coef[:, p], alone.coef[:, 0])
  with pytest.raises(ValueError, match="at least 3 items"):
    metrics.choose_alpha(latents[:2], clean[:2], (1.0,))


def test_a_weighted_rho_is_the_rho_of_the_items_repeated():
  rng = np.random.default_rng(3)
  prediction = rng.normal(size=12)
  truth = np.round(rng.normal(size=12))  # ties among distinct items
  weights = rng.integers(0, 3, size=(6, 12))
  weights[0] = 1
  weights[1] = 0
  weights[1, :2] = [3, 0]  # one item drawn 3 times: constant, rho 0
  got = metrics.weighted_spearman(prediction, truth, weights)
  assert got.shape == (6,)
  assert got[0] == pytest.approx(metrics.spearman(prediction, truth))
  assert got[1] == 0.0
  for w, rho in zip(weights[2:], got[2:]):
    assert rho == pytest.approx(metrics.spearman(np.repeat(prediction, w),
                                                 np.repeat(truth, w)))
  with pytest.raises(ValueError, match=r"\(12,\) predictions, \(11,\)"):
    metrics.weighted_spearman(prediction, truth[:11], weights)


def test_permutation_scores_are_the_scores_of_permuted_truths():
  rng = np.random.default_rng(5)
  prediction, truth = rng.normal(size=(10, 3)), rng.normal(size=(10, 3))
  truth[:, 2] = np.round(truth[:, 2])  # ties
  orders = np.stack([rng.permutation(10) for _ in range(6)])
  out = metrics.permutation_scores(prediction, truth, orders)
  for d, order in enumerate(orders):
    for p in range(3):
      assert out["rho"][d, p] == pytest.approx(
          metrics.spearman(prediction[:, p], truth[order, p]))
      assert out["r2"][d, p] == pytest.approx(
          metrics.r2_score(truth[order, p], prediction[:, p])[0])


def _known_unit_rho(latents, values, known):
  units, signs = metrics.choose_units(latents[known], values[known])
  return metrics.signed_unit_rho(latents[~known], values[~known], units, signs)


def test_the_chance_level_of_random_latents_is_what_simulation_gives():
  # 25 materials, 15 known, 4 latent units, one property. The statistic: the
  # rho on the 10 unknown materials of the unit chosen on the known ones.
  rng = np.random.default_rng(6)
  known = np.arange(25) < 15
  simulated = [_known_unit_rho(rng.normal(size=(25, 4)),
                               rng.normal(size=(25, 1)), known)[0]
               for _ in range(3000)]
  latents, values = rng.normal(size=(25, 4)), rng.normal(size=(25, 1))
  units, signs = metrics.choose_units(latents[known], values[known])
  observed = metrics.signed_unit_rho(latents[~known], values[~known], units,
                                     signs)
  orders = np.stack([rng.permutation(10) for _ in range(3000)])
  null = metrics.permutation_scores(
      latents[~known][:, units] * signs, values[~known], orders)["rho"][:, 0]
  level = metrics.chance(null, observed[0])
  assert abs(level["mean"] - np.mean(simulated)) < 0.03
  assert level["p95"] == pytest.approx(np.percentile(simulated, 95), abs=0.05)
  assert 0.5 < level["p95"] < 0.62  # Spearman's one-sided 5% point, n = 10
  # The best of 4 units picked on the unknown materials themselves sits far
  # above that chance level: the statistic the headline no longer uses.
  flattering = [metrics.best_unit(metrics.unit_correlations(
      rng.normal(size=(10, 4)), rng.normal(size=(10, 1))))[1][0]
                for _ in range(2000)]
  assert 0.44 < np.mean(flattering) < 0.52


def test_a_latent_equal_to_the_property_is_far_above_chance():
  rng = np.random.default_rng(7)
  values = rng.normal(size=(10, 1))
  orders = np.stack([rng.permutation(10) for _ in range(1000)])
  null = metrics.permutation_scores(values, values, orders)["rho"][:, 0]
  level = metrics.chance(null, 1.0)
  assert level["p_value"] == pytest.approx(1 / 1001, rel=0.5)
  assert level["p95"] < 0.65 and abs(level["mean"]) < 0.05
  assert metrics.chance(null, -1.0)["p_value"] == 1.0

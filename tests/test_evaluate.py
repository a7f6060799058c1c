"""Evaluation of a run's latent space: references, metrics, baselines, files."""

import dataclasses
import functools
import json
import pathlib
import shutil

import cv2
import jax
import numpy as np
import pytest

from vtl import baselines
from vtl import configuration
from vtl import defaults
from vtl import evaluate
from vtl import main as main_lib
from vtl import metrics
from vtl import properties
from vtl import report
from vtl import rundir
from vtl import train

import fakes

CONFIGS = pathlib.Path(__file__).resolve().parents[1] / "configs"
smoke = configuration.config_module(CONFIGS / "smoke.py")

PLOTS = ("fig7_roughness.png", "fig7_hardness.png", "fig7_friction.png",
         "fig7_roughness_x_hardness.png", "latent_pairs.png",
         "tactile_reconstruction.png", "training_curves.png",
         "headline_metrics.png")


def test_the_main_job_records_its_phase_timings(main_job):
  workdir, _, _ = main_job
  timings = json.loads((workdir / "timings.json").read_text())
  assert len(timings["epochs_s"]) == len(timings["evaluations_s"]) == 2
  parts = (timings["data_s"] + sum(timings["epochs_s"]) +
           sum(timings["evaluations_s"]) + timings["final_evaluation_s"] +
           timings["latent_evaluation_s"])
  assert 0 < parts <= timings["total_s"]
  best = json.loads((workdir / "best_losses.json").read_text())
  assert len(best["best_epoch"]) == 2


def test_the_summary_matches_its_schema_and_the_run(main_job):
  workdir, config, _ = main_job
  summary = json.loads((workdir / "summary.json").read_text())
  assert report.schema_errors(summary, report.SUMMARY_SCHEMA) == []
  assert set(summary["models"]) == {"proposed", "classification", "pca",
                                    "supervised", "texture", "untrained"}
  assert summary["headline"]["reference"] == "ground_truth"
  assert summary["run"]["epochs_done"] == config.train.epochs
  assert len(summary["run"]["members"]) == 2
  for model in summary["models"].values():
    entry = model["properties"]["unknown"]["ground_truth"]["roughness"]
    stat = entry["probe_rho"]
    assert stat["n"] == 2 and len(stat["per_member"]) == 2
    assert -1 <= stat["mean"] <= 1
    assert stat["ci95"][0] <= stat["mean"] <= stat["ci95"][1]
    for score, level in entry["chance"].items():
      assert 0 < level["p_value"] <= 1 and level["mean"] <= level["p95"], score
    assert "chance" not in model["properties"]["known"]["ground_truth"][
        "roughness"]
    assert len(entry["alpha"]) == 2 and set(entry["sign"]) <= {-1, 1}
  # 3 headline properties x 3 scores x 5 baselines.
  assert len(summary["comparisons"]) == 45


def _unknown_mse_z(model, params, batch_stats, data, split, scale):
  """Mean squared z error over every crop of a split's unknown materials'
  trials, in eval mode: the network applied directly, one member."""
  trials = np.flatnonzero(split.unknown[data.material])
  crops = data.edges[trials].reshape(-1, *data.edges.shape[2:])
  images = crops.astype(np.float32) / 127.5 - 1  # (n, S, S, 1)
  apply = jax.jit(functools.partial(model.apply, train=False))
  reconstruction, _ = apply({"params": params, "batch_stats": batch_stats},
                            images)
  target = np.repeat((data.tactile[trials] - np.asarray(scale.center))
                     / np.asarray(scale.half_range), data.edges.shape[1],
                     axis=0)
  return float(np.mean((np.asarray(reconstruction, np.float64)
                        - target)[..., 2]**2))


def test_the_summarys_reconstruction_losses_are_the_networks_errors(
    main_job, smoke_data):
  """Recomputed from the best parameters and the recordings, outside the
  ensemble's evaluation code."""
  workdir, _, result = main_job
  summary = json.loads((workdir / "summary.json").read_text())
  reported = summary["reconstruction"]["unknown"]["mse_z"]["per_member"]
  state, model = result.run.state, result.run.ensemble.model
  member = lambda tree, i: jax.tree_util.tree_map(  # noqa: E731
      lambda x: np.asarray(x)[i], tree)
  names = [s.name for s in smoke_data.splits]
  initial = result.run.ensemble.init(result.run.members)
  assert len(reported) == len(result.run.member_records) == 2
  for i, record in enumerate(result.run.member_records):
    split = smoke_data.splits[names.index(record.split)]
    want = _unknown_mse_z(model, member(state.best_params, i),
                          member(state.best_batch_stats, i), smoke_data,
                          split, split.scale)
    assert reported[i] == pytest.approx(want, rel=1e-4), i
    # Negative control: the untrained network's error fails the same
    # comparison (measured: 0.3% above the trained one's; smoke training
    # moves the z error little).
    untrained = _unknown_mse_z(model, member(initial.params, i),
                               member(initial.batch_stats, i), smoke_data,
                               split, split.scale)
    assert reported[i] != pytest.approx(untrained, rel=1e-4), i
  stat = summary["reconstruction"]["unknown"]["mse_z"]
  assert stat["mean"] == pytest.approx(np.mean(reported))


def test_the_schema_catches_what_is_wrong(main_job):
  summary = json.loads((main_job[0] / "summary.json").read_text())
  broken = json.loads(json.dumps(summary))
  del broken["models"]["pca"]["dead_units"]
  broken["models"]["proposed"]["latent_dim"] = "four"
  broken["run"]["members"][0]["known"] = [1.5]
  broken["extra"] = 1
  errors = report.schema_errors(broken, report.SUMMARY_SCHEMA)
  assert "$.models.pca: missing 'dead_units'" in errors
  assert any(e.startswith("$.models.proposed.latent_dim: expected integer")
             for e in errors)
  assert any(e.startswith("$.run.members[0].known[0]: expected integer")
             for e in errors)
  assert "$: unexpected 'extra'" in errors
  stat = broken["models"]["proposed"]["dead_units"]
  stat["mean"] = float("nan")
  with pytest.raises(ValueError, match=r"dead_units.mean: expected number"):
    report.validate(broken)


def test_every_plot_is_written_and_is_an_image(main_job):
  plots = main_job[0] / "plots"
  for name in PLOTS:
    image = cv2.imread(str(plots / name))
    assert image is not None, name
    assert image.shape[0] >= 300 and image.shape[1] >= 400, name
    # Not a blank canvas: a figure has many distinct colours.
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50, name


def test_the_report_leads_with_the_headline_table(main_job):
  text = (main_job[0] / "report.md").read_text()
  summary = json.loads((main_job[0] / "summary.json").read_text())
  headline = text[text.index("## Headline"):]
  # The first table after the heading, read from the text itself.
  row = next(line for line in headline.splitlines()
             if line.startswith("| proposed"))
  assert text.index("## Headline") < text.index(row)
  hardness = summary["models"]["proposed"]["properties"]["unknown"][
      "ground_truth"]["hardness"]
  per_member = hardness["probe_rho"]["per_member"]
  assert len(per_member) == 2
  # Mean and std over the members, from the members' own values.
  mean, std = np.mean(per_member), np.std(per_member, ddof=1)
  assert (f"{mean:.2f} ± {std:.2f} "
          f"(p {hardness['chance']['probe_rho']['p_value']:.3f})") in row
  assert "Goals" not in text and "chance" in text.lower()
  for model in ("proposed",) + tuple(main_job[1].evaluation.baselines):
    assert f"| {report.MODEL_TITLES[model]} |" in text
  assert "## Does the proposed model beat the baselines?" in text
  # Random splits of 6 materials, 3 known: each member its own 3 unknown.
  sets = len({tuple(m["unknown"]) for m in summary["run"]["members"]})
  assert sets > 1
  assert (f"scored each on its own unknown materials (3 per member, {sets} "
          "sets)") in text
  assert f"covers their seeds, known sets and {sets} held-out sets." in text


def test_the_report_judges_members_that_share_held_out_sets_by_the_sets(
    main_job):
  summary = json.loads((main_job[0] / "summary.json").read_text())
  # Four members, two to each of the run's two held-out sets.
  summary["run"]["members"] *= 2

  def doubled(node):
    if isinstance(node, dict):
      return {k: (v * 2 if k == "per_member" else doubled(v))
              for k, v in node.items()}
    return [doubled(v) for v in node] if isinstance(node, list) else node

  summary["models"] = doubled(summary["models"])
  sets = report.held_out_sets(summary["run"]["members"])
  assert sets == [0, 1, 0, 1]
  summary["comparisons"] = report.comparisons(summary["models"], "proposed",
                                              "ground_truth", sets)
  first = summary["comparisons"][0]
  assert first["over_held_out_sets"]["n"] == 2
  text = report.markdown(summary)
  assert "over the 2 held-out sets" in text
  low, high = first["over_held_out_sets"]["ci95"]
  assert f", sets [{low:+.2f}, {high:+.2f}]" in text


def test_the_report_says_when_every_member_scores_one_held_out_set(main_job):
  summary = json.loads((main_job[0] / "summary.json").read_text())
  members = summary["run"]["members"]
  assert members[0]["unknown"] != members[1]["unknown"]
  members[1]["unknown"] = members[0]["unknown"]
  text = report.markdown(summary)
  assert "scored all on the same 3 unknown materials" in text
  assert ("covers the members' seeds and known sets, not other held-out "
          "materials.") in text


def test_evaluate_cli_reproduces_the_main_jobs_summary(main_job, tmp_path,
                                                       capsys):
  workdir, _, _ = main_job
  copy = tmp_path / "run"
  shutil.copytree(workdir, copy)
  for name in ("summary.json", "predictor.json"):
    (copy / name).unlink()
  # One baseline is enough to check they are reproduced too (and quicker).
  config = json.loads((copy / "config.json").read_text())
  config["evaluation"]["baselines"] = ["pca"]
  (copy / "config.json").write_text(json.dumps(config))
  evaluate.main(["--workdir", str(copy), "--no_plots"])
  assert "| proposed (encoder-decoder) |" in capsys.readouterr().out
  again = json.loads((copy / "summary.json").read_text())
  first = json.loads((workdir / "summary.json").read_text())
  assert set(again["models"]) == {"proposed", "pca"}
  for model in again["models"]:
    assert again["models"][model] == first["models"][model], model
  assert (json.loads((copy / "predictor.json").read_text()) ==
          json.loads((workdir / "predictor.json").read_text()))
  for part, losses in first["reconstruction"].items():
    for name, stat in losses.items():
      assert again["reconstruction"][part][name]["per_member"] == pytest.approx(
          stat["per_member"], rel=1e-5), (part, name)


def test_evaluate_says_when_a_workdir_holds_no_run(main_job, smoke_data,
                                                   tmp_path, capsys):
  with pytest.raises(SystemExit) as exit_info:
    evaluate.main(["--workdir", str(tmp_path)])
  assert exit_info.value.code == 1
  error = capsys.readouterr().err
  assert error.startswith("vtl.evaluate: error: ") and "holds no vtl run" in error
  assert error.count("\n") == 1  # one line, no traceback
  with pytest.raises(rundir.RunNotFoundError, match="holds no vtl run"):
    evaluate.main(["--workdir", str(tmp_path), "--debug"])
  rundir.RunDir(tmp_path).start(main_job[1])  # a run that never trained
  with pytest.raises(rundir.RunNotFoundError, match="has no checkpoint"):
    train.load_run(tmp_path, smoke_data)


def test_every_default_baseline_is_in_the_registry():
  # The config's default list (vtl.defaults, light) names what the
  # registry (vtl.baselines) computes.
  assert tuple(baselines.BASELINES) == defaults.BASELINES
  evaluation = defaults.evaluation_config()
  evaluate.check_settings(evaluation)
  evaluation.baselines = ("pca", "knn")
  with pytest.raises(ValueError, match=r"unknown \['knn'\]; choose from"):
    evaluate.check_settings(evaluation)


def test_an_unknown_baseline_is_refused_before_training(small_data_dir,
                                                        tmp_path):
  config = smoke.get_config()
  config.data.data_dir = str(small_data_dir)
  config.evaluation.baselines = ("pca", "knn")
  with pytest.raises(ValueError, match=r"unknown \['knn'\]; choose from"):
    main_lib.train_and_evaluate(config, tmp_path)
  assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------
# Pure functions on constructed inputs.


def _reference(values, names=("roughness", "hardness", "friction")):
  """Values of any sign, fitted as they are (no fit-space transform)."""
  return evaluate.Reference("ground_truth", names, {n: "" for n in names},
                            np.asarray(values, np.float64),
                            (properties.IDENTITY,) * len(names))


def test_a_latent_that_is_the_property_scores_perfectly():
  rng = np.random.default_rng(0)
  props = rng.normal(size=(12, 3))
  latents = np.concatenate([props, rng.normal(size=(12, 1))], axis=1)
  known = np.arange(12) < 7
  out = evaluate.member_metrics(latents, known, _reference(props), (1e-6,))
  np.testing.assert_allclose(out["unknown"]["unit_rho"], 1.0)
  np.testing.assert_array_equal(out["units"], [0, 1, 2])
  np.testing.assert_allclose(out["unknown"]["probe_r2"], 1.0, atol=1e-6)
  assert out["retrieval"] == 1.0
  assert out["unknown"]["prediction"].shape == (5, 3)


def test_nothing_of_the_unknown_materials_enters_a_fit():
  rng = np.random.default_rng(1)
  props = rng.normal(size=(10, 3))
  latents = props @ rng.normal(size=(3, 4)) + 0.1 * rng.normal(size=(10, 4))
  known = np.arange(10) % 3 != 0
  perturbed = props.copy()
  perturbed[~known] = rng.normal(size=((~known).sum(), 3)) * 100
  alphas = (0.01, 1.0, 100.0)
  a = evaluate.member_metrics(latents, known, _reference(props), alphas)
  b = evaluate.member_metrics(latents, known, _reference(perturbed), alphas)
  for field in ("units", "signs", "alpha"):
    np.testing.assert_array_equal(a[field], b[field])
  for field in ("mean", "std", "coef", "intercept"):
    np.testing.assert_array_equal(getattr(a["probe"], field),
                                  getattr(b["probe"], field))
  np.testing.assert_array_equal(a["unknown"]["prediction"],
                                b["unknown"]["prediction"])
  assert not np.allclose(a["unknown"]["probe_r2"], b["unknown"]["probe_r2"])


def test_perturbing_unknown_recordings_leaves_every_fit_unchanged(
    main_job, smoke_data):
  """The whole pipeline: scale the unknown materials' tactile data and edges;
  the probes, the PCA axes and the known materials' references stay."""
  data = smoke_data
  info = json.loads((main_job[0] / "members.json").read_text())[0]
  known = np.isin(data.material_ids, info["known"])
  unknown_trials = ~known[data.material]
  tactile = data.tactile.copy()
  tactile[unknown_trials] *= 3.0
  edges = data.edges.copy()
  edges[unknown_trials] = 255 - edges[unknown_trials]
  changed = dataclasses.replace(data, tactile=tactile, edges=edges)
  split = [s.name for s in data.splits].index(info["split"])
  pca = baselines.pca_latents(data, split, 4)
  pca_changed = baselines.pca_latents(changed, split, 4)
  np.testing.assert_allclose(pca_changed[~unknown_trials],
                             pca[~unknown_trials], atol=1e-9)
  assert not np.allclose(pca_changed[unknown_trials], pca[unknown_trials])
  latents = baselines.material_latents(pca, data.material, len(known))
  probes = []
  for d in (data, changed):
    ref = evaluate.references(d)["proxies"]
    probes.append(evaluate.member_metrics(latents, known, ref,
                                          (0.1, 1.0, 10.0))["probe"])
    if d is data:
      original = ref.values
  np.testing.assert_array_equal(ref.values[known], original[known])
  assert not np.allclose(ref.values[~known], original[~known])
  np.testing.assert_array_equal(probes[0].coef, probes[1].coef)
  np.testing.assert_array_equal(probes[0].intercept, probes[1].intercept)


def test_pca_finds_the_directions_of_largest_variance():
  rng = np.random.default_rng(2)
  axes = np.linalg.qr(rng.normal(size=(50, 2)))[0].T  # orthonormal rows
  x = rng.normal(size=(200, 2)) * [10.0, 3.0] @ axes + 0.01 * rng.normal(
      size=(200, 50)) + 5.0
  mean, found = metrics.fit_pca(x, 2)
  np.testing.assert_allclose(mean, x.mean(axis=0))
  np.testing.assert_allclose(np.abs(np.sum(found * axes, axis=1)), 1.0,
                             atol=1e-3)
  assert np.all(found[np.arange(2), np.argmax(np.abs(found), axis=1)] > 0)


def test_material_latents_average_trials_and_crops():
  sample = np.arange(2 * 4 * 3 * 2, dtype=float).reshape(2, 4, 3, 2)
  material = np.array([1, 0, 1, 0])
  out = baselines.material_latents(sample, material, 2)
  assert out.shape == (2, 2, 2)
  np.testing.assert_allclose(out[0, 0], sample[0, [1, 3]].mean(axis=(0, 1)))
  np.testing.assert_allclose(out[1, 1], sample[1, [0, 2]].mean(axis=(0, 1)))


def test_comparisons_subtract_member_by_member_with_an_interval():
  def model(values):
    stat = report.over_members(values)
    return {"properties": {"unknown": {"ground_truth": {
        p: {s: stat for s in report.SCORES} for p in report.HEADLINE}}}}
  # Differences 0.2, 0.15, 0.25: mean 0.2, std 0.05, 95% interval (t, 2
  # degrees of freedom) 0.2 +- 4.303 * 0.05 / sqrt(3) = [0.076, 0.324].
  out = report.comparisons({"proposed": model([0.9, 0.75, 0.7]),
                            "pca": model([0.7, 0.6, 0.45])}, "proposed",
                           "ground_truth")
  assert len(out) == 9
  rho = out[0]
  assert rho["baseline"] == "pca" and rho["metric"] == "probe_rho"
  np.testing.assert_allclose(rho["difference"]["per_member"], [0.2, 0.15, 0.25])
  np.testing.assert_allclose(rho["difference"]["ci95"], [0.0758, 0.3242],
                             atol=1e-4)
  assert rho["ahead"] is True and rho["behind"] is False
  # A larger mean difference whose interval spans 0 is no result.
  out = report.comparisons({"proposed": model([0.9, 0.2]),
                            "pca": model([0.2, 0.3])}, "proposed",
                           "ground_truth")
  assert out[0]["difference"]["mean"] == pytest.approx(0.3)
  assert out[0]["ahead"] is False and out[0]["behind"] is False
  # One member (the paper's config) has no interval, so no verdict.
  out = report.comparisons({"proposed": model([0.9]), "pca": model([0.2])},
                           "proposed", "ground_truth")
  assert out[0]["difference"]["mean"] == pytest.approx(0.7)
  assert out[0]["ahead"] is False and out[0]["behind"] is False


def _pooled_summary(unknown, values, chance=(0.1, 0.01)):
  """A summary of members holding out `unknown`, whose every model's
  scores are `values[model]`."""
  def part(v):
    stat = report.over_members(v)
    return {p: {**{s: stat for s in report.SCORES},
                "chance": {s: {"mean": 0.0, "p95": chance[0],
                               "p_value": chance[1]} for s in report.SCORES}}
            for p in report.HEADLINE}
  return {"run": {"members": [{"unknown": u} for u in unknown]},
          "models": {m: {"properties": {"unknown": {"ground_truth": part(v)},
                                        "known": {"ground_truth": part(v)}}}
                     for m, v in values.items()}}


def test_runs_pool_member_by_member_and_variants_pair():
  sets = [[1, 2], [1, 2], [3, 4]]
  one = {"a": _pooled_summary(sets[:2], {"ceiling": [0.5, 0.6],
                                         "encoder": [0.3, 0.5]}),
         "b": _pooled_summary(sets[2:], {"ceiling": [0.7],
                                         "encoder": [0.4]})}
  four = {"a": _pooled_summary(sets[:2], {"ceiling": [0.6, 0.6],
                                          "encoder": [0.5, 0.6]}),
          "b": _pooled_summary(sets[2:], {"ceiling": [0.7], "encoder": [0.7],
                                          "pca": [0.0]})}
  out = report.pooled({"one": [one["a"], one["b"]],
                       "four": [four["a"], four["b"]]},
                      [("encoder", "four", "ceiling", "four"),
                       ("encoder", "four", "encoder", "one")])
  assert (out["members"], out["sets"]) == (3, [0, 0, 1])
  # A model only some runs of a variant score is not pooled.
  assert sorted(out["models"]["four"]) == ["ceiling", "encoder"]
  encoder = out["models"]["one"]["encoder"]["unknown"]["hardness"]
  assert encoder["members"]["per_member"] == [0.3, 0.5, 0.4]
  assert encoder["sets"]["per_set"] == pytest.approx([0.4, 0.4])
  gap = out["differences"]["encoder (four) - ceiling (four)"]
  np.testing.assert_allclose(gap["unknown"]["roughness"]["members"][
      "per_member"], [-0.1, 0.0, 0.0], atol=1e-12)
  gain = out["differences"]["encoder (four) - encoder (one)"]["unknown"]
  np.testing.assert_allclose(gain["friction"]["sets"]["per_set"], [0.15, 0.3])
  assert out["chance"]["one"]["ceiling"][1]["hardness"] == {
      "p95": 0.1, "p_value": 0.01}
  with pytest.raises(ValueError, match=r"variant 'other' holds out other "
                     r"materials than 'one' member by member"):
    report.pooled({"one": [one["a"], one["b"]], "other": [four["b"],
                                                           four["a"]]}, [])
  with pytest.raises(ValueError, match=r"variant 'one' has no model 'pca'"):
    report.pooled({"one": [one["a"], one["b"]]},
                  [("pca", "one", "ceiling", "one")])


def test_a_recorded_variant_pairs_as_its_runs_did():
  sets = [[1, 2], [3, 4]]
  one = [_pooled_summary(sets, {"ceiling": [0.5, 0.6], "encoder": [0.3, 0.5]})]
  four = [_pooled_summary(sets, {"ceiling": [0.6, 0.8]})]
  live = report.pooled({"one": one, "four": four},
                       [("encoder", "one", "ceiling", "four")])
  assert live["held_out"] == sets
  old = report.recorded_variant(json.loads(json.dumps(live)), "four")
  out = report.pooled({"one": one}, [("encoder", "one", "ceiling", "then")],
                      recorded={"then": old})
  assert (out["differences"]["encoder (one) - ceiling (then)"]
          == live["differences"]["encoder (one) - ceiling (four)"])
  assert out["chance"]["then"] == live["chance"]["four"]
  # Other members are refused: by their held-out materials, or (a record
  # that lists none) by their held-out sets.
  other = report.pooled({"x": [_pooled_summary(sets[::-1], {"ceiling": [0.1,
                                                                        0.2]})]},
                        [])
  with pytest.raises(ValueError, match=r"recorded variant 'then' holds out "
                     r"other materials than 'one'"):
    report.pooled({"one": one}, [], recorded={
        "then": report.recorded_variant(other, "x")})
  unlisted = dict(old, held_out=None, sets=[0, 0])
  with pytest.raises(ValueError, match=r"its held-out sets \[0, 0\], against "
                     r"\[0, 1\]"):
    report.pooled({"one": one}, [], recorded={"then": unlisted})
  with pytest.raises(ValueError, match=r"the record's score is 'probe_rho', "
                     r"not 'unit_rho'; pool it with --score probe_rho"):
    report.recorded_variant(live, "four", score="unit_rho")
  with pytest.raises(ValueError, match=r"no variant 'five', only \['four', "
                     r"'one'\]"):
    report.recorded_variant(live, "five")
  # Of a record's runs, some: their members, sets and chance levels only.
  config = {"seeds": 1, "data": {"split": {"count": 2}}}
  record = dict(live, runs={"four": [{"config": config}]})
  both = report.recorded_variant(record, "four", runs=[0])
  assert both["scores"] == old["scores"] and both["sets"] == [0, 1]
  config = {"seeds": 1, "data": {"split": {"count": 1}}}
  record = dict(live, runs={"four": [{"config": config}, {"config": config}]},
                chance=dict(live["chance"], four={"ceiling": ["first",
                                                              "second"]}))
  second = report.recorded_variant(record, "four", runs=[1])
  assert second["held_out"] == [[3, 4]] and second["sets"] == [0]
  assert second["scores"]["ceiling"]["unknown"]["roughness"] == [0.8]
  assert second["chance"] == {"ceiling": ["second"]}
  with pytest.raises(ValueError, match=r"the record's runs of 'four' hold 1 "
                     r"members by their configs, not its 2"):
    report.recorded_variant(dict(record, runs={"four": [{"config": config}]}),
                            "four", runs=[0])


def test_compare_runs_writes_each_variants_members_and_refuses_unfinished(
    tmp_path, capsys):
  compare_runs = fakes.launch_module("compare_runs")
  config = configuration.load_config(str(CONFIGS / "smoke.py"))
  for name, values in (("a", [0.5, 0.6]), ("b", [0.6, 0.9])):
    workdir = tmp_path / name
    rundir.RunDir(workdir).start(config)
    (workdir / "summary.json").write_text(json.dumps(_pooled_summary(
        [[1, 2], [3, 4]], {"ceiling": values})))
  out = tmp_path / "out.json"
  argv = ["--runs", "one refit", str(tmp_path / "a"), "--runs", "four",
          str(tmp_path / "b"), "--difference", "ceiling", "four", "ceiling",
          "one refit", "--json", str(out)]
  compare_runs.main(argv)
  assert "ceiling (four) - ceiling (one refit): +0.200" in capsys.readouterr().out
  record = json.loads(out.read_text())
  assert record["command"].startswith(
      "python launch/compare_runs.py --runs 'one refit' ")
  assert [r["path"] for r in record["runs"]["four"]] == [str(tmp_path / "b")]
  assert record["runs"]["four"][0]["config"]["seeds"] == config.seeds
  assert record["runs"]["four"][0]["code"][0]["machine"]["cpus"] >= 1
  with pytest.raises(SystemExit):
    compare_runs.main(["--runs", "x", str(tmp_path / "missing")])
  assert "has no summary.json: it is not a finished, evaluated run" in (
      capsys.readouterr().err)
  # The record's variant, paired with a run again, gives the same difference.
  again = ["--runs", "one refit", str(tmp_path / "a"), "--recorded", "then",
           str(out), "four", "--difference", "ceiling", "then", "ceiling",
           "one refit"]
  compare_runs.main(again)
  assert "ceiling (then) - ceiling (one refit): +0.200" in capsys.readouterr().out
  # A record that lists no members' held-out materials is checked by its
  # runs' configs: another input is the same members, another seed is not.
  record.pop("held_out")
  record["runs"]["four"][0]["config"]["data"]["edges"]["operator"] = "grey"
  out.write_text(json.dumps(record))
  compare_runs.main(again)
  assert "ceiling (then) - ceiling (one refit): +0.200" in capsys.readouterr().out
  record["runs"]["four"][0]["config"]["seed"] = 7
  out.write_text(json.dumps(record))
  with pytest.raises(SystemExit):
    compare_runs.main(again)
  assert (f"recorded variant 'then': none of its runs ({tmp_path / 'b'}) has "
          f"the world, splits and seeds (data.name, data.split, seed, seeds) "
          f"of {tmp_path / 'a'}") in capsys.readouterr().err


def test_compare_runs_tests_a_variants_runs_as_one_ensemble(main_job,
                                                            tmp_path, capsys):
  workdir, _, _ = main_job
  kept = rundir.RunDir(workdir).read_latents()
  summary = json.loads((workdir / "summary.json").read_text())
  members = rundir.RunDir(workdir).read_members()
  assert set(kept["material"]) == set(summary["models"])
  ids = summary["references"]["ground_truth"]["material_ids"]
  assert kept["material_ids"].tolist() == ids
  for model, latents in kept["material"].items():
    assert latents.shape == (len(members), len(ids),
                             summary["models"][model]["latent_dim"]), model
  np.testing.assert_array_equal(
      kept["known"], [np.isin(ids, m.known) for m in members])
  np.testing.assert_array_equal(kept["held_out"]["unknown"], [
      np.isin(ids, m["unknown"]) for m in summary["run"]["members"]])
  # The run pooled with itself is tested as the run was, model by model.
  compare_runs = fakes.launch_module("compare_runs")
  out = tmp_path / "out.json"
  compare_runs.main(["--runs", "twice", str(workdir), str(workdir),
                     "--json", str(out)])
  assert "proposed (twice):" in capsys.readouterr().out
  pooled = json.loads(out.read_text())["pooled_chance"]["twice"]
  assert set(pooled) == set(summary["models"])
  for model, parts in pooled.items():
    for prop in report.HEADLINE:
      assert parts["unknown"][prop] == pytest.approx(summary["models"][model][
          "properties"]["unknown"]["ground_truth"][prop]["chance"][
              "probe_rho"]), model
  # More draws resolve the p-value finer, the run's own draws first among
  # them: no fewer draws reach the observed value.
  own = json.loads((workdir / "config.json").read_text())[
      "evaluation"]["permutations"]
  compare_runs.main(["--runs", "more", str(workdir), "--permutations",
                     str(3 * own), "--json", str(out)])
  finer = json.loads(out.read_text())["pooled_chance"]["more"]
  assert set(finer) == set(summary["models"])
  for model, parts in finer.items():
    for prop in report.HEADLINE:
      hits = parts["unknown"][prop]["p_value"] * (3 * own + 1)
      assert hits == pytest.approx(round(hits)), (model, prop)
      assert round(hits) >= round(pooled[model]["unknown"][prop][
          "p_value"] * (own + 1)), (model, prop)
  with pytest.raises(SystemExit):
    compare_runs.main(["--runs", "more", str(workdir), "--permutations", "0"])
  assert "--permutations 0: must be at least 1" in capsys.readouterr().err
  # A run evaluated before vtl kept its latents has its own summary's
  # chance alone; pooled with another run, it is compared, not tested.
  old = tmp_path / "old"
  old.mkdir()
  for name in ("config.json", "summary.json", "run.json"):
    shutil.copy(workdir / name, old / name)
  compare_runs.main(["--runs", "old", str(old), "--json", str(out)])
  alone = json.loads(out.read_text())["pooled_chance"]["old"]
  assert set(alone) == set(pooled)
  for model, parts in alone.items():
    for prop in report.HEADLINE:
      assert parts["unknown"][prop] == pytest.approx(
          pooled[model]["unknown"][prop]), model
  compare_runs.main(["--runs", "old", str(old), str(workdir),
                     "--json", str(out)])
  assert (f"old: no pooled chance level: {old} kept no latents.npz"
          in capsys.readouterr().out)
  assert json.loads(out.read_text())["pooled_chance"] == {}
  # Some of the pooled members alone: the run's second copy is the run, its
  # scores and its chance level; its first member alone is that member.
  n = len(members)
  compare_runs.main(["--runs", "twice", str(workdir), str(workdir),
                     "--members", f"{n}-{2 * n - 1}", "--json", str(out)])
  second = json.loads(out.read_text())
  assert second["members"] == n
  assert second["kept_members"] == list(range(n, 2 * n))
  for model, parts in second["pooled_chance"]["twice"].items():
    for prop in report.HEADLINE:
      assert parts["unknown"][prop] == pytest.approx(pooled[model]["unknown"][
          prop]), model
  compare_runs.main(["--runs", "one", str(workdir), "--members", "0",
                     "--json", str(out)])
  first = json.loads(out.read_text())
  for model, stats in summary["models"].items():
    for prop in report.HEADLINE:
      kept = first["models"]["one"][model]["unknown"][prop]["members"]
      assert kept["per_member"] == [stats["properties"]["unknown"][
          "ground_truth"][prop]["probe_rho"]["per_member"][0]], model
  assert first["pooled_chance"]["one"] != pooled
  # A record's members before a run's: scored as recorded, then the run's;
  # the record keeps no latents, so the variant gets no pooled p.
  record = tmp_path / "first.json"
  shutil.copy(out, record)
  compare_runs.main(["--runs", "one", str(workdir), "--join", "one",
                     str(record), "one", "--json", str(out)])
  assert f"one: no pooled chance level: it holds members of {record}" in (
      capsys.readouterr().out)
  joined = json.loads(out.read_text())
  assert joined["members"] == n + 1 and joined["pooled_chance"] == {}
  assert [r.get("recorded") for r in joined["runs"]["one"]] == [
      str(record), None]
  for model, stats in summary["models"].items():
    for prop in report.HEADLINE:
      values = stats["properties"]["unknown"]["ground_truth"][prop][
          "probe_rho"]["per_member"]
      assert joined["models"]["one"][model]["unknown"][prop]["members"][
          "per_member"] == [values[0], *values], model
  # An interval over the held-out materials beside the members': from the
  # latents, the members' own difference as its point; none for a variant
  # holding recorded members.
  a, b = sorted(summary["models"])[:2]
  compare_runs.main(["--runs", "one", str(workdir), "--difference", a, "one",
                     b, "one", "--bootstrap", "200", "--json", str(out)])
  assert "over unknown materials:" in capsys.readouterr().out
  boot = json.loads(out.read_text())
  key = f"{a} (one) - {b} (one)"
  assert set(boot["material_intervals"][key]) >= {"unknown"}
  for prop in report.HEADLINE:
    interval = boot["material_intervals"][key]["unknown"][prop]
    assert interval["mean"] == pytest.approx(
        boot["differences"][key]["unknown"][prop]["members"]["mean"])
    assert interval["ci95"][0] <= interval["mean"] <= interval["ci95"][1]
    assert interval["draws"] == 200
  compare_runs.main(["--runs", "one", str(workdir), "--join", "one",
                     str(record), "one", "--difference", a, "one", b, "one",
                     "--bootstrap", "20", "--json", str(out)])
  assert ("no interval over materials: variant 'one' holds recorded members"
          in capsys.readouterr().out)
  with pytest.raises(SystemExit):
    compare_runs.main(["--runs", "one", str(workdir), "--bootstrap", "-1"])
  assert "--bootstrap -1: must be 0 (none)" in capsys.readouterr().err
  with pytest.raises(SystemExit):
    compare_runs.main(["--runs", "one", str(workdir), "--join", "one",
                       str(record), "other"])
  assert (f"--join one: {record}: the record has no variant 'other'"
          in capsys.readouterr().err)
  for spec, message in ((str(n), f"[{n}] are not among them"),
                        ("1-0", "give member indices, from 0")):
    with pytest.raises(SystemExit):
      compare_runs.main(["--runs", "one", str(workdir), "--members", spec])
    assert message in capsys.readouterr().err, spec


def test_material_intervals_say_why_a_part_has_none():
  """A part the two variants hold out differently, or where a member holds
  out none of its materials, gets its reason, not silence; each variant's
  latents are read once however many differences name it."""
  compare_runs = fakes.launch_module("compare_runs")
  rows = np.array([[True, True, False], [True, False, True]])
  none_in_one = np.array([[True, False, False], [False, False, False]])

  def kept(other):
    return {"material": {"m": np.zeros((2, 3, 4))}, "known": ~rows,
            "held_out": {"moved": other, "sparse": none_in_one},
            "reference": None, "evaluation": None}

  runs = {"A": [{"path": "a"}], "B": [{"path": "b"}]}
  cache = {(("a",), "ground_truth", None): kept(rows),
           (("b",), "ground_truth", None): kept(~rows)}
  out = compare_runs.material_intervals(
      runs, [("m", "A", "m", "B"), ("m", "B", "m", "A")], "ground_truth",
      draws=10, seed=0, cache=cache)
  assert out["m (A) - m (B)"] == {
      "moved": "the two variants hold out other materials here",
      "sparse": "member(s) 1 hold out none of these materials"}
  assert len(cache) == 2  # nothing read beyond what the cache held
  assert compare_runs.cached_latents([{"path": "a"}], "ground_truth",
                                     cache=cache) is cache[
                                         (("a",), "ground_truth", None)]


def test_members_that_share_held_out_sets_are_judged_over_the_sets():
  def model(values):
    stat = report.over_members(values)
    return {"properties": {"unknown": {"ground_truth": {
        p: {s: stat for s in report.SCORES} for p in report.HEADLINE}}}}
  # Differences 0.20, 0.21, 0.22 on one held-out set and 0.02, 0.03, 0.04
  # on another: over the 6 members [0.016, 0.224] excludes 0, over the 2
  # sets' means (0.21, 0.03; t, 1 degree of freedom) it does not.
  models = {"proposed": model([0.70, 0.52, 0.71, 0.53, 0.72, 0.54]),
            "pca": model([0.5] * 6)}
  sets = [0, 1, 0, 1, 0, 1]
  alone = report.comparisons(models, "proposed", "ground_truth")[0]
  assert "over_held_out_sets" not in alone
  np.testing.assert_allclose(alone["difference"]["ci95"], [0.0161, 0.2239],
                             atol=1e-4)
  assert alone["ahead"] is True
  grouped = report.comparisons(models, "proposed", "ground_truth", sets)[0]
  over = grouped["over_held_out_sets"]
  np.testing.assert_allclose(over["per_set"], [0.21, 0.03])
  assert over["n"] == 2 and over["ci95"][0] < 0 < over["ci95"][1]
  assert grouped["difference"] == alone["difference"]
  assert grouped["ahead"] is False and grouped["behind"] is False
  # One set, or a set per member: the members' interval is the sets'.
  for same in ([0] * 6, list(range(6))):
    out = report.comparisons(models, "proposed", "ground_truth", same)[0]
    assert "over_held_out_sets" not in out and out["ahead"] is True
  assert report.held_out_sets([{"unknown": [3, 4]}, {"unknown": [5, 6]},
                               {"unknown": [3, 4]}]) == [0, 1, 0]
  with pytest.raises(ValueError, match="3 values for 2 members' sets"):
    report.over_sets([0.1, 0.2, 0.3], [0, 1])



def test_members_holding_out_the_same_materials_share_permutations():
  known = np.array([[1, 1, 0, 0, 0, 1], [1, 1, 0, 0, 0, 1],
                    [0, 1, 1, 0, 1, 0]], bool)
  orders = evaluate.unknown_permutations(known, 50, seed=0)
  assert [o.shape for o in orders] == [(50, 3)] * 3
  np.testing.assert_array_equal(orders[0], orders[1])
  assert not np.array_equal(orders[0], orders[2])
  for row in orders[2]:
    assert sorted(row) == [0, 1, 2]
  np.testing.assert_array_equal(
      evaluate.unknown_permutations(known, 50, seed=0)[2], orders[2])


def test_the_member_mean_is_tested_against_one_shared_null():
  rng = np.random.default_rng(8)
  props = rng.normal(size=(14, 3))
  known = np.stack([np.arange(14) < 8, np.arange(14) >= 6])
  ref = _reference(props)
  good = [evaluate.member_metrics(
      np.concatenate([props, rng.normal(size=(14, 1))], axis=1), k, ref,
      (1e-3,)) for k in known]
  orders = evaluate.unknown_permutations(known, 999, seed=1)
  levels = evaluate.chance_levels(good, props, known, orders)
  for score in evaluate.SCORES:
    for level in levels[score]:
      assert level["p_value"] == pytest.approx(1 / 1000), score
  noise = [evaluate.member_metrics(rng.normal(size=(14, 4)), k, ref, (1.0,))
           for k in known]
  levels = evaluate.chance_levels(noise, props, known, orders)
  for level in levels["probe_rho"]:
    assert abs(level["mean"]) < 0.1 and 0.2 < level["p95"] < 0.8
    assert level["p_value"] > 0.001


def test_members_of_several_runs_are_tested_together_as_one_runs_are():
  rng = np.random.default_rng(9)
  props = rng.normal(size=(16, 3))
  known = np.stack([np.arange(16) < 10, np.arange(16) >= 6])
  refs = {"ground_truth": _reference(props)}
  evaluation = defaults.evaluation_config()
  evaluation.update(probe_alphas=(1e-3,), permutations=199)
  # A run of 2 members whose latents carry the properties weakly.
  run = 0.5 * props[None] + rng.normal(size=(2, 16, 3))
  summary, _ = evaluate.score_model(run, run, known, refs, evaluation)
  alone = evaluate.pooled_chance(run, known, refs, evaluation,
                                 {"unknown": ~known})["ground_truth"]
  for prop in report.HEADLINE:
    assert alone["unknown"][prop] == (
        summary["properties"]["unknown"]["ground_truth"][prop]["chance"])
  # The run pooled with itself is the same ensemble, tested alike: members
  # of two runs holding out the same materials are permuted together.
  twice = evaluate.pooled_chance(
      np.concatenate([run, run]), np.concatenate([known, known]), refs,
      evaluation, {"unknown": ~np.concatenate([known, known])})
  for prop, scores in twice["ground_truth"]["unknown"].items():
    for score, level in scores.items():
      assert level == pytest.approx(alone["unknown"][prop][score]), (prop,
                                                                     score)
  # Another run's members, pooled: the member mean over 4 is tested.
  other = 0.5 * props[None] + rng.normal(size=(2, 16, 3))
  both = np.concatenate([run, other])
  pooled = evaluate.pooled_chance(
      both, np.concatenate([known, known]), refs, evaluation,
      {"unknown": ~np.concatenate([known, known])})["ground_truth"]
  together, _ = evaluate.score_model(both, both, np.concatenate([known, known]),
                                     refs, evaluation)
  assert pooled["unknown"]["friction"] != alone["unknown"]["friction"]
  assert pooled["unknown"]["friction"] == (
      together["properties"]["unknown"]["ground_truth"]["friction"]["chance"])


def test_the_interval_over_materials_resamples_them_for_every_member_alike():
  rng = np.random.default_rng(5)
  props = rng.normal(size=(80, 3))
  known = np.stack([np.arange(80) < 40, np.arange(80) < 40])
  held_out = ~known
  ref = _reference(props)
  evaluation = defaults.evaluation_config()
  evaluation.update(probe_alphas=(1e-3,))
  good = np.repeat((props + 0.3 * rng.normal(size=(80, 3)))[None], 2, axis=0)
  noise = rng.normal(size=(2, 80, 3))
  out = evaluate.material_bootstrap(good, noise, known, ref, evaluation,
                                    held_out, 500, 0)
  assert set(out) == set(ref.property_names)
  for prop, j in zip(ref.property_names, range(3)):
    observed = np.mean([evaluate.member_metrics(
        latents[e], known[e], ref, (1e-3,))["unknown"]["probe_rho"][j]
        for latents in (good,) for e in range(2)]) - np.mean([
            evaluate.member_metrics(noise[e], known[e], ref, (1e-3,))[
                "unknown"]["probe_rho"][j] for e in range(2)])
    assert out[prop]["mean"] == pytest.approx(observed)
    low, high = out[prop]["ci95"]
    assert 0 < low < out[prop]["mean"] < high, prop  # excludes 0
    assert out[prop]["draws"] == 500
  # A model against itself: every draw's difference is 0.
  same = evaluate.material_bootstrap(good, good, known, ref, evaluation,
                                     held_out, 50, 0)
  assert all(v["ci95"] == [0.0, 0.0] for v in same.values())
  # Identical members resampled alike: the interval of one member alone.
  one = evaluate.material_bootstrap(good[:1], noise[:1], known[:1], ref,
                                    evaluation, held_out[:1], 500, 0)
  twin = evaluate.material_bootstrap(good[:1].repeat(2, 0),
                                     noise[:1].repeat(2, 0), known, ref,
                                     evaluation, held_out, 500, 0)
  for prop in ref.property_names:
    assert twin[prop]["ci95"] == pytest.approx(one[prop]["ci95"])
  # The same seed, the same draws; fewer materials, a wider interval.
  assert evaluate.material_bootstrap(good, noise, known, ref, evaluation,
                                     held_out, 500, 0) == out
  few = held_out & (np.arange(80) < 55)
  narrow = out["roughness"]["ci95"][1] - out["roughness"]["ci95"][0]
  wide = evaluate.material_bootstrap(good, noise, known, ref, evaluation,
                                     few, 500, 0)["roughness"]["ci95"]
  assert wide[1] - wide[0] > narrow
  with pytest.raises(ValueError, match="holding out \\[0, 40\\]"):
    evaluate.material_bootstrap(good, noise, known, ref, evaluation,
                                held_out & np.array([[False], [True]]), 5, 0)


def test_probes_are_fitted_and_scored_in_each_propertys_fit_space():
  # Hardness and friction exponential in the latent, roughness log1p-linear
  # with a flat (0) material: exact in fit space, not in the raw units.
  rng = np.random.default_rng(3)
  latents = rng.normal(size=(12, 4))
  fit = latents[:, :3] @ rng.normal(size=(3, 3)) * 0.5
  fit[:, 0] -= fit[:, 0].min()  # its least rough material is flat
  scale = properties.transform_for("ground_truth", "roughness").scale
  values = np.stack([scale * np.expm1(fit[:, 0]), np.exp(fit[:, 1]),
                     np.exp(fit[:, 2])], axis=1)
  ref = _reference(values)
  ref = evaluate.Reference("ground_truth", ref.property_names, ref.units,
                           values)
  assert [t.kind for t in ref.transforms] == ["log1p", "log", "log"]
  np.testing.assert_allclose(ref.fit_values, fit, atol=1e-12)
  known = np.arange(12) < 8
  out = evaluate.member_metrics(latents, known, ref, (1e-3,))
  # R^2 in fit space, computed here from a least-squares fit of its own.
  x = np.concatenate([latents[known], np.ones((8, 1))], axis=1)
  coef, *_ = np.linalg.lstsq(x, fit[known], rcond=None)
  predicted = np.concatenate([latents[~known], np.ones((4, 1))], axis=1) @ coef
  truth = fit[~known]
  r2 = 1 - ((truth - predicted)**2).sum(0) / (
      (truth - truth.mean(0))**2).sum(0)
  np.testing.assert_allclose(out["unknown"]["probe_r2"], r2, atol=1e-4)
  np.testing.assert_allclose(out["unknown"]["prediction"], predicted,
                             atol=1e-2)
  assert np.all(r2 > 0.999)  # exact in fit space
  # Spearman's rho is the same against the values in their own units.
  raw_rho = [metrics.spearman(out["unknown"]["prediction"][:, p],
                              values[~known, p]) for p in range(3)]
  np.testing.assert_allclose(out["unknown"]["probe_rho"], raw_rho)
  # A linear probe on the raw values scores less here: the spaces differ.
  linear = evaluate.member_metrics(latents, known, _reference(values), (1e-3,))
  assert np.all(linear["unknown"]["probe_r2"][1:] < out["unknown"]["probe_r2"][1:])


def test_each_held_out_part_is_scored_and_tested_on_its_own_materials():
  # 10 known, 6 held out in two parts of 3+3, 4 unused. The latent carries
  # the property on part "a" only: "a" scores perfectly and beats chance,
  # "b" does not, and the unused materials change nothing.
  rng = np.random.default_rng(3)
  props = rng.normal(size=(20, 3))
  latents = rng.normal(size=(20, 4))
  ids = np.arange(20)
  known = ids < 10
  a, b = (ids >= 10) & (ids < 15), (ids >= 15) & (ids < 20)
  unknown = a | b
  latents[known | a, :3] = props[known | a]
  ref = _reference(props)
  parts = {"unknown": unknown, "a": a, "b": b}
  evaluation = defaults.evaluation_config()
  evaluation.update(probe_alphas=(1e-6,), permutations=999)
  material = np.stack([latents, latents])
  sample = material.copy()
  summary, per_member = evaluate.score_model(
      material, sample, np.stack([known, known]), {"ground_truth": ref},
      evaluation, {p: np.stack([rows, rows]) for p, rows in parts.items()})
  assert set(summary["properties"]) == {"unknown", "a", "b", "known"}
  scores = {p: summary["properties"][p]["ground_truth"]["roughness"]
            for p in ("a", "b")}
  assert scores["a"]["probe_rho"]["mean"] == pytest.approx(1.0)
  assert scores["a"]["chance"]["probe_rho"]["p_value"] < 0.05
  assert scores["b"]["chance"]["probe_rho"]["p_value"] > 0.05
  assert per_member[0]["ground_truth"]["a"]["prediction"].shape == (5, 3)
  # The unused materials are in no part: changing them changes no score.
  moved = latents.copy()
  moved[~(known | unknown)] += 100
  again, _ = evaluate.score_model(
      np.stack([moved, moved]), sample, np.stack([known, known]),
      {"ground_truth": ref}, evaluation,
      {p: np.stack([rows, rows]) for p, rows in parts.items()})
  assert again["properties"] == summary["properties"]
  with pytest.raises(ValueError, match="includes known materials"):
    evaluate.member_metrics(latents, known, ref, (1.0,),
                            held_out={"unknown": ids >= 5})


def test_a_larger_world_scores_its_catalogue_and_random_materials_apart():
  from types import SimpleNamespace  # noqa: PLC0415
  ids = np.arange(1, 41)  # the catalogue's 25, then 15 random
  unknown = np.isin(ids, [16, 17, 18, 19, 20, 30, 31, 32, 33])
  split = SimpleNamespace(name="random-0", known=ids <= 10, unknown=unknown)
  data = SimpleNamespace(material_ids=ids, splits=(split,),
                         info={"dataset": "synthetic_vt"})
  record = rundir.MemberRecord(0, 0, "random-0", tuple(range(1, 11)), None)
  parts = evaluate.held_out_parts(data, [record])
  np.testing.assert_array_equal(parts["unknown"][0], unknown)
  np.testing.assert_array_equal(parts["unknown_catalogue"][0],
                                unknown & (ids <= 25))
  np.testing.assert_array_equal(parts["unknown_random"][0],
                                unknown & (ids > 25))
  # A part with too few is left out; not a synthetic world: only "unknown".
  split.unknown = np.isin(ids, [16, 17, 18, 19, 20, 30])
  assert list(evaluate.held_out_parts(data, [record])) == [
      "unknown", "unknown_catalogue"]
  data.info = {"dataset": "pfn_vt"}
  split.unknown = unknown
  assert list(evaluate.held_out_parts(data, [record])) == ["unknown"]

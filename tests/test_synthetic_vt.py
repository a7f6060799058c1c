"""The simulated dataset: its format, determinism, and that its physics holds up."""

import dataclasses
import hashlib
import json

import numpy as np
import pytest
from scipy import stats

from vtl import data as data_lib
from vtl import defaults
from vtl import preprocess as P
from vtl import properties
from vtl.data import files
from vtl.data import materials
from vtl.data import simulation
from vtl.data import synthetic_vt
import fakes
from fakes import rotate_hue


def _examples(builder):
  source = builder.as_data_source("recordings")
  return [source[i] for i in range(len(source))]


def test_small_build_has_the_documented_features(small_build):
  examples = _examples(small_build)
  assert len(examples) == 6 * 4
  keys = {(int(e["material_id"]), int(e["trial"])) for e in examples}
  assert keys == {(m, t) for m in range(1, 7) for t in range(4)}
  for e in examples[:3]:
    image = files.decode_image(e["image"], "test")
    assert image.shape == (480, 640, 3) and image.dtype == np.uint8
    assert e["tactile"].shape == (950, 16, 3)
    assert e["tactile"].dtype == np.uint16
    assert e["properties"].shape == (len(simulation.PROPERTY_NAMES),)
    assert np.all(np.isfinite(e["properties"]))
    name = e["material_name"]
    name = name.decode() if isinstance(name, bytes) else name
    assert name == materials.CATALOGUE[int(e["material_id"]) - 1].name
  metadata = small_build.info.metadata
  assert metadata["property_names"] == list(simulation.PROPERTY_NAMES)
  assert set(metadata["property_units"]) == set(simulation.PROPERTY_NAMES)
  assert [m["id"] for m in metadata["materials"]] == list(range(1, 7))
  assert metadata["tactile_kind"] == "raw"


def test_same_version_builds_identical_bytes(small_build, tmp_path):
  again = data_lib.build({"name": "synthetic_vt/small",
                          "data_dir": str(tmp_path)})

  def digests(builder):
    paths = sorted(builder.data_path.glob("*.array_record*"))
    assert paths
    return [hashlib.sha256(p.read_bytes()).hexdigest() for p in paths]

  assert digests(again) == digests(small_build)
  first, second = _examples(small_build), _examples(again)
  for a, b in zip(first, second):
    assert a["image"] == b["image"]
    np.testing.assert_array_equal(a["tactile"], b["tactile"])


def test_recordings_are_plausible(small_build):
  for e in _examples(small_build)[:6]:
    raw = e["tactile"]
    calibrated = P.calibrate_tactile(raw)
    stroke = P.resample_tactile(calibrated[50:])
    # The stick-slip peak of y shear comes early in the stroke, then settles.
    y = stroke[..., 1].mean(axis=1)
    assert 1 <= int(np.argmax(y)) <= 12
    assert y[-30:].mean() < y.max()
    # x is small next to y.
    assert np.abs(stroke[..., 0]).mean() < np.abs(stroke[..., 1]).mean()
    # Counts stay inside the sensor's range, away from clipping.
    assert 1000 < raw.min() and raw.max() < 64000


@pytest.fixture(scope="module")
def default_per_material(default_build):
  """Per material: mean paper proxies, mean edge energy, ground truth."""
  per = {}
  for e in _examples(default_build):
    image = files.decode_image(e["image"], "test")
    energy = float(((P.edge_image(image) + 1) / 2).mean())
    per.setdefault(int(e["material_id"]), []).append(
        (properties.recording_proxies(e["tactile"]), energy, e["properties"]))
  ids = sorted(per)
  proxies = np.array([np.mean([p[0] for p in per[m]], axis=0) for m in ids])
  energy = np.array([np.mean([p[1] for p in per[m]]) for m in ids])
  truth = np.array([per[m][0][2] for m in ids])
  return ids, proxies, energy, truth


@pytest.mark.parametrize("name", ["roughness", "hardness", "friction"])
def test_paper_proxies_rank_materials_like_the_ground_truth(
    default_per_material, name):
  ids, proxies, _, truth = default_per_material
  assert ids == list(range(1, 26))
  proxy = proxies[:, properties.PROXY_NAMES.index(name)]
  rho = stats.spearmanr(proxy, truth[:, simulation.PROPERTY_NAMES.index(name)])
  assert rho.statistic >= 0.8, (name, rho.statistic)


def test_deceptive_materials_mislead_like_the_papers(default_per_material):
  ids, proxies, energy, _ = default_per_material
  roughness = proxies[:, properties.PROXY_NAMES.index("roughness")]
  transparent, printed = ids.index(5), ids.index(16)  # bubble wrap, tatami
  assert energy[transparent] < 0.5 * np.median(energy)
  assert roughness[transparent] > np.median(roughness)
  assert energy[printed] > np.median(energy)
  assert roughness[printed] < np.median(roughness)


def test_hue_changes_do_not_change_edge_crops(small_build):
  example = next(e for e in _examples(small_build)
                 if int(e["material_id"]) == 1)  # the table cover is green
  image = files.decode_image(example["image"], "test")
  crops = P.edge_crops(image, seed=(0, 1, 2))
  for shift in (45, 90):
    recoloured = rotate_hue(image, shift)
    assert np.abs(recoloured.astype(int) - image).max() > 30
    np.testing.assert_allclose(P.edge_crops(recoloured, seed=(0, 1, 2)),
                               crops, atol=0.03)


def test_appearance_follows_physics_with_spread():
  catalogue = materials.CATALOGUE
  gloss = [m.appearance.gloss for m in catalogue]
  friction = [m.friction_static for m in catalogue]
  fibres = [m.relief.fibres for m in catalogue]
  stiffness = [m.stiffness for m in catalogue]
  assert stats.spearmanr(gloss, friction).statistic < -0.3
  assert stats.spearmanr(fibres, stiffness).statistic < -0.3
  # ... with spread: neither is a function of the other.
  assert stats.spearmanr(gloss, friction).statistic > -0.95
  assert stats.spearmanr(fibres, stiffness).statistic > -0.95


def test_more_materials_than_the_catalogue_are_seeded_random():
  extra = materials.materials(30, seed=3)
  assert [m.id for m in extra] == list(range(1, 31))
  assert extra[:25] == materials.CATALOGUE
  assert materials.materials(30, seed=3) == extra
  assert materials.materials(30, seed=4)[25:] != extra[25:]
  with pytest.raises(ValueError, match="num_materials must be >= 1"):
    materials.materials(0)


def test_random_materials_resemble_the_catalogue():
  drawn = [materials.random_material(i, (0, i)) for i in range(26, 626)]
  catalogue = materials.world_statistics(materials.CATALOGUE)
  world = materials.world_statistics(drawn)
  # Each family's parameters span at least the catalogue's (to 1% of the
  # parameter's whole range: a drawn fibre height is never exactly 0) ...
  for family, ranges in catalogue["ranges"].items():
    for name in ("period", "amplitude", "fibres", "stiffness"):
      low, high = ranges[name]
      slack = 0.01 * catalogue["ranges"]["all"][name][1]
      assert world["ranges"][family][name][0] <= low + slack, (family, name)
      assert world["ranges"][family][name][1] >= high - slack, (family, name)
    assert set(catalogue["shapes"].get(family, [])) <= set(
        world["shapes"].get(family, [])), family
  # ... the looks follow the feel no more tightly than there ...
  for link, rho in catalogue["links"].items():
    assert rho - 0.15 < world["links"][link] < -0.2, link
  # ... and deceptive materials come at its rate (2 of 25).
  assert 0.04 < world["deceptive"] < 0.13
  assert 0.01 < world["printed"] < 0.08


@pytest.mark.parametrize("material_id", [29, 40])  # 29: transparent
def test_larger_worlds_simulate_each_material_deterministically(material_id):
  # Per material rather than a whole world built twice: a world's material
  # depends only on (seed, id), and its trials only on (seed, material).
  world = materials.materials(300, seed=0)
  material = world[material_id - 1]
  assert material == materials.random_material(material_id, (0, material_id))
  assert material == materials.materials(material_id, seed=0)[-1]
  first, truth = simulation.simulate_material(material, 1, seed=0)
  again, truth_again = simulation.simulate_material(material, 1, seed=0)
  assert truth == truth_again
  np.testing.assert_array_equal(first[0].image, again[0].image)
  np.testing.assert_array_equal(first[0].tactile, again[0].tactile)
  other, _ = simulation.simulate_material(material, 1, seed=1)
  assert not np.array_equal(first[0].tactile, other[0].tactile)


def test_world_configs_state_their_size():
  configs = {c.name: c for c in synthetic_vt.SyntheticVt.BUILDER_CONFIGS}
  assert (configs["world100"].num_materials, configs["world100"].num_trials) \
      == (100, 5)
  assert (configs["world300"].num_materials, configs["world300"].num_trials) \
      == (300, 4)
  assert (configs["world100_t10"].num_materials,
          configs["world100_t10"].num_trials) == (100, 10)
  assert configs["world100_t10"].seed == configs["world100"].seed


def test_more_trials_of_a_material_extend_its_fewer():
  # world100_t10's first 5 trials of a material are world100's: a trial is
  # seeded by (seed, material, trial), not by how many there are.
  material = materials.materials(100, 0)[60]
  few, truth = simulation.simulate_material(material, 1, seed=0)
  more, truth_more = simulation.simulate_material(material, 2, seed=0)
  assert truth == truth_more
  np.testing.assert_array_equal(few[0].image, more[0].image)
  np.testing.assert_array_equal(few[0].tactile, more[0].tactile)
  assert not np.array_equal(more[0].tactile, more[1].tactile)


def test_ground_truth_roughness_counts_relief_peaks():
  # Ribs across the stroke: the peak count per cm is the rib frequency.
  rib = materials.Material(
      99, "ribs", materials.Relief("ribs", 4.0, 0.5), 5.0, 0.8, 0.6,
      materials.Appearance((0.0, 0.0, 0.5)))
  surface = simulation.make_surface(rib, 0)
  truth = simulation.ground_truth(surface, rib)
  period = simulation.TILE_MM / round(simulation.TILE_MM / 4.0)
  assert truth["roughness"] == pytest.approx(10 / period, rel=0.1)
  assert truth["relief_frequency"] == pytest.approx(1 / period, rel=0.1)
  flat = materials.Material(
      98, "flat", materials.Relief("smooth", 8.0, 0.001), 5.0, 0.8, 0.6,
      materials.Appearance((0.0, 0.0, 0.5)))
  assert simulation.ground_truth(simulation.make_surface(flat, 0),
                                 flat)["roughness"] == 0


def test_a_material_photographed_again_is_the_datasets_own(small_build):
  # The same tile, view, light and noise: the stored photos, exactly.
  world, seed = small_build.world(), small_build.builder_config.seed
  stored = {(int(e["material_id"]), int(e["trial"])): e["image"]
            for e in _examples(small_build)}
  for material in world[:2]:
    for trial, image in zip((1, 3), simulation.render_trials(
        material, (1, 3), seed)):
      np.testing.assert_array_equal(
          image, files.decode_image(stored[material.id, trial], "stored"))


def test_a_parameter_is_changed_alone_or_refused_by_name():
  material = materials.CATALOGUE[4]  # bubble wrap
  glossy = materials.with_parameter(material, "gloss", 0.7)
  assert glossy.appearance.gloss == 0.7
  assert glossy == dataclasses.replace(material, appearance=dataclasses.replace(
      material.appearance, gloss=0.7))
  taller = materials.with_parameter(material, "amplitude", 2.0, relative=True)
  assert taller.relief.amplitude == 2 * material.relief.amplitude
  assert taller.relief.period == material.relief.period
  assert materials.with_parameter(material, "stiffness", 3.0).stiffness == 3.0
  with pytest.raises(ValueError, match="unknown material parameter 'glos'; "
                     "choose one of period, .*gloss"):
    materials.with_parameter(material, "glos", 0.7)
  with pytest.raises(ValueError, match="gloss must be finite"):
    materials.with_parameter(material, "gloss", float("nan"))
  with pytest.raises(ValueError, match="kinetic <= static"):
    materials.with_parameter(material, "friction_static", 0.5, relative=True)


def test_the_input_moves_with_the_relief_and_not_with_the_feel():
  parameter_effect = fakes.launch_module("parameter_effect")
  config = defaults.data_config()
  config.crops.update(resize=64, num_crops=1)
  world = [materials.CATALOGUE[0], materials.CATALOGUE[20]]
  # Stiffness is felt, never seen: not one feature of one photo moves.
  unseen = parameter_effect.parameter_effect(
      world, (0, 1), 0, config.to_dict(), "stiffness", (0.5, 2.0),
      relative=True)
  assert unseen["effect"].shape == (2, len(P.TEXTURE_FEATURES))
  np.testing.assert_array_equal(unseen["effect"], 0.0)
  assert np.all(unseen["between"] > 0)
  # A relief 4 times as high: far more edge energy than a trial's spread.
  energy = P.TEXTURE_FEATURES.index("log_energy")
  relief = parameter_effect.parameter_effect(
      world, (0, 1), 0, config.to_dict(), "amplitude", (0.25, 1.0),
      relative=True)
  assert np.all(relief["effect"][:, energy] > 2), relief["effect"][:, energy]
  with pytest.raises(ValueError, match="needs >= 2 trials, got 1"):
    parameter_effect.parameter_effect(world, (0,), 0, config.to_dict(),
                                      "gloss", (0.0, 0.9))


def test_a_look_estimate_is_its_cells_mean():
  look_bound = fakes.launch_module("look_bound")
  cells_fit = np.array([[0, 1], [0, 1], [2, 0]])
  estimate = look_bound.cell_estimate(cells_fit, np.array([1.0, 3.0, 8.0]),
                                      np.array([[2, 0], [0, 1], [1, 1]]))
  np.testing.assert_allclose(estimate, [8.0, 2.0, 4.0])  # unseen: overall mean
  assert [look_bound.kind(materials.CATALOGUE[i]) for i in (0, 4, 15)] == [
      "plain", "transparent", "printed"]


def test_random_materials_show_friction_in_gloss_and_hardness_in_family():
  # What look_bound's estimate conditions on: friction shows in the gloss
  # (and the kind), stiffness in the family, and neither in the other.
  look_bound = fakes.launch_module("look_bound")
  drawn = [materials.random_material(i, (0, i)) for i in range(26, 3026)]
  fit, scored = drawn[0::2], drawn[1::2]
  edges = np.quantile([m.appearance.gloss for m in fit], np.linspace(0, 1, 11))
  rho = {}
  for reader, looks in look_bound.READERS.items():
    estimates = look_bound.bound(fit, scored, looks, edges)
    rho[reader] = {name: stats.spearmanr(
        estimate, look_bound.property_values(scored, name)).statistic
        for name, estimate in estimates.items()}
  assert rho["gloss"]["friction"] > 0.3 and abs(rho["gloss"]["hardness"]) < 0.2
  assert rho["kind and family"]["hardness"] > 0.4
  assert abs(rho["kind and family"]["friction"]) < 0.25
  # Even read perfectly, the looks leave each below the 0.7.
  assert rho["looks"]["friction"] < 0.6 and rho["looks"]["hardness"] < 0.65


def test_look_bound_scores_a_records_held_out_sets(tmp_path):
  look_bound = fakes.launch_module("look_bound")
  record = tmp_path / "compare.json"
  record.write_text(json.dumps({"sets": [0, 0, 1],
                                "held_out": [[1, 5, 30], [1, 5, 30],
                                             [2, 40, 41]]}))
  sets = look_bound.sets_of(str(record), seed=0)
  assert [[m.id for m in s] for s in sets] == [[1, 5, 30], [2, 40, 41]]
  assert sets[0][1] == materials.CATALOGUE[4]
  assert sets[1][2] == materials.random_material(41, (0, 41))
  record.write_text(json.dumps({"sets": [0]}))
  with pytest.raises(ValueError, match="lists no members' held-out "
                     "materials; it must be a record of launch/compare_runs"):
    look_bound.sets_of(str(record), seed=0)

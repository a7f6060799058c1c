"""vtl.predict: a finished run's ensemble applied to new images and videos."""

import csv
import json
import shutil

import cv2
import numpy as np
import pytest

from vtl import data as data_lib
from vtl import predict
from vtl import properties as properties_lib
from vtl import preprocess
from vtl import rundir
from vtl import train


@pytest.fixture(scope="module")
def predictor(main_job):
  return predict.Predictor.load(main_job[0])


@pytest.fixture(scope="module")
def smoke_data(main_job):
  return train.load_data(main_job[1])


@pytest.fixture(scope="module")
def photos(main_job):
  return data_lib.material_images(main_job[1].data)


def _write(path, rgb):
  image = rgb if rgb.ndim == 2 else cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
  assert cv2.imwrite(str(path), image)
  return path


def _lines(path):
  return [json.loads(line) for line in path.read_text().splitlines()]


def test_the_training_preprocessing_gives_the_datasets_own_crops(
    predictor, smoke_data, photos):
  crops = predictor.config.data.crops
  material_id = int(smoke_data.material_ids[0])
  trial = int(np.flatnonzero(smoke_data.material == 0)[0])
  assert smoke_data.trial[trial] == 0
  mine, notes = predictor.crops(photos[material_id], crops.num_crops,
                                seed=(crops.seed, material_id, 0))
  assert notes == ()
  np.testing.assert_array_equal(
      mine, preprocess.decode_edges(smoke_data.edges[trial]))


def test_the_dataset_crops_give_the_evaluations_material_latents(
    predictor, smoke_data):
  # Every trial's crops of material 2 through the loaded members: the
  # evaluation's latent of that material (mean over trials and crops).
  trials = np.flatnonzero(smoke_data.material == 2)
  crops = preprocess.decode_edges(smoke_data.edges[trials]).reshape(
      -1, *smoke_data.edges.shape[2:])
  z = predictor.encode(crops)
  assert z.shape == (2, len(crops), 4)
  np.testing.assert_allclose(z.mean(axis=1), predictor.latents[:, 2],
                             rtol=1e-4, atol=1e-5)


def test_decoding_an_encoding_is_the_networks_reconstruction(
    predictor, main_job, smoke_data):
  _, _, result = main_job
  ids = np.arange(3) * smoke_data.edges.shape[1]
  run = result.run
  reconstruction = run.ensemble.infer(
      run.state.best_params, run.state.best_batch_stats, run.dataset,
      run.members, ids, "prediction")
  crops = preprocess.decode_edges(smoke_data.edges[:3, 0])
  counts = predictor.decode(predictor.encode(crops))
  assert counts.shape == (2, 3, *smoke_data.tactile.shape[1:])
  members = json.loads((main_job[0] / "members.json").read_text())
  for e, member in enumerate(members):
    scale = preprocess.TactileScale(np.array(member["scale_center"]),
                                    np.array(member["scale_half_range"]))
    np.testing.assert_allclose(
        preprocess.normalize_tactile(counts[e], scale), reconstruction[e],
        rtol=1e-4, atol=1e-4)


def test_images_of_any_size_colour_and_format_are_estimated(
    main_job, predictor, photos, tmp_path):
  photo = photos[1]
  grey = cv2.cvtColor(photo, cv2.COLOR_RGB2GRAY)
  files = [
      _write(tmp_path / "rgb.png", photo),
      _write(tmp_path / "grey.jpg", grey),
      _write(tmp_path / "small.jpg", cv2.resize(photo, (90, 70))),
      _write(tmp_path / "large.png", cv2.resize(photo, None, fx=2.5, fy=2.5)),
  ]
  out = tmp_path / "out.jsonl"
  with pytest.warns(UserWarning, match="small.jpg: 70x90 pixels is smaller"):
    predict.main(["--workdir", str(main_job[0]), *map(str, files),
                  "--output", str(out), "--tactile"])
  lines = _lines(out)
  assert [line["source"] for line in lines] == list(map(str, files))
  reference = predictor.references["ground_truth"]
  known = {m for info in predictor.members for m in info.known}
  for line in lines:
    assert np.array(line["latent"]["per_member"]).shape == (2, 4)
    assert set(line["properties"]) == set(reference.property_names)
    for p in line["properties"].values():
      assert np.isfinite(p["mean"]) and p["std"] >= 0
      assert p["mean"] == pytest.approx(np.mean(p["per_member"]))
    assert len(line["nearest_known"]) == 3
    assert {n["material_id"] for n in line["nearest_known"]} <= known
    distances = [n["distance"] for n in line["nearest_known"]]
    assert distances == sorted(distances)
    assert np.array(line["tactile"]["mean"]).shape == (90, 16, 3)
  assert [any("upscaled" in w for w in line["warnings"])
          for line in lines] == [False, False, True, False]


def test_estimates_are_deterministic_and_independent_of_the_batch(
    predictor, photos):
  images = [photos[m] for m in list(photos)[:3]]
  first = predictor.predict(images)
  again = predictor.predict(images)
  alone = predictor.predict(images[1:2])
  for a, b in zip(first, again):
    assert a.to_json() == b.to_json()
  np.testing.assert_allclose(alone[0].latents, first[1].latents, rtol=1e-5,
                             atol=1e-6)
  centre = predictor.predict(images[:1], num_crops=1)[0]
  assert not np.allclose(centre.latents, first[0].latents)


def test_the_estimate_is_each_members_probe_on_its_latent(predictor):
  z = predictor.latents[:, 3]
  properties, nearest = predictor.estimate(z)
  probes = predictor.references["ground_truth"].probes
  fitted = np.stack([probes[e].predict(z[e][None])[0] for e in range(2)])
  roughness = predictor.references["ground_truth"].property_names.index(
      "roughness")
  # The probe predicts log1p(roughness / scale); back in peaks per cm:
  transform = properties_lib.transform_for("ground_truth", "roughness")
  assert transform.kind == "log1p"
  expected = transform.scale * np.expm1(np.maximum(fitted[:, roughness], 0))
  assert properties["roughness"].per_member == pytest.approx(tuple(expected))
  assert properties["roughness"].std == pytest.approx(
      np.std(expected, ddof=1))
  # Material 4 (index 3), known to both members, is its own nearest.
  assert predictor.known[:, 3].all()
  assert nearest[0].material_id == 4 and nearest[0].members == 2
  assert nearest[0].distance == pytest.approx(0.0, abs=1e-9)


def test_a_video_is_estimated_at_the_chosen_rate_as_csv(main_job, photos,
                                                         tmp_path):
  path = tmp_path / "clip.avi"
  frames = [cv2.resize(photos[m], (400, 300)) for m in list(photos)[:2]] * 5
  writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0,
                           (400, 300))
  for frame in frames:
    writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
  writer.release()
  out = tmp_path / "out.csv"
  predict.main(["--workdir", str(main_job[0]), "--video", str(path),
                "--fps", "5", "--format", "csv", "--output", str(out),
                "--plot", str(tmp_path / "plots")])
  rows = list(csv.DictReader(out.open()))
  # 10 frames at 10 frames/s, estimated at 5/s: frames 0, 2, 4, 6, 8.
  assert [float(r["time_s"]) for r in rows] == pytest.approx(
      [0.0, 0.2, 0.4, 0.6, 0.8])
  assert {"z1", "z4_std", "roughness", "roughness_std", "nearest_1"} <= set(
      rows[0])
  # Even frames all show the first photo.
  assert len({r["roughness"] for r in rows}) == 1
  figures = sorted((tmp_path / "plots").glob("*.png"))
  assert len(figures) == 5
  height, width = cv2.imread(str(figures[0])).shape[:2]
  assert height >= 600 and width >= 1000


def _fails(capsys, argv, message):
  with pytest.raises(SystemExit) as exit_info:
    predict.main(argv)
  assert exit_info.value.code == 1
  error = capsys.readouterr().err
  assert message in error, error


def test_bad_inputs_say_what_is_wrong(main_job, capsys, tmp_path):
  workdir = str(main_job[0])
  broken = tmp_path / "broken.png"
  broken.write_bytes(b"\x89PNG not really")
  _fails(capsys, ["--workdir", workdir, str(broken)], "not a readable image")
  _fails(capsys, ["--workdir", workdir, str(tmp_path / "missing.jpg")],
         "cannot read the image")
  good = _write(tmp_path / "good.png", np.full((300, 300, 3), 128, np.uint8))
  _fails(capsys, ["--workdir", str(tmp_path), str(good)], "holds no vtl run")
  (tmp_path / "clip.mp4").write_bytes(b"\x00" * 100)
  _fails(capsys, ["--workdir", workdir, "--video", str(tmp_path / "clip.mp4")],
         "cannot open it as a video")
  _fails(capsys, ["--workdir", workdir, "--video", str(tmp_path / "none.mp4")],
         "no such video file")
  _fails(capsys, ["--workdir", workdir, "--camera", "97", "--frames", "1"],
         "camera 97 cannot be opened")


def test_a_workdir_that_cannot_predict_says_why(main_job, photos, tmp_path):
  _write(tmp_path / "a.png", photos[1])
  with pytest.raises(rundir.RunNotFoundError, match="holds no vtl run"):
    predict.Predictor.load(tmp_path)
  copy = tmp_path / "run"
  shutil.copytree(main_job[0], copy)
  original = (copy / "predictor.json").read_text()
  record = json.loads(original)
  record["epochs_done"] = 1
  (copy / "predictor.json").write_text(json.dumps(record))
  with pytest.raises(predict.PredictorNotFoundError,
                     match="epoch 1, but the run's latest checkpoint is of "
                     "epoch 2; refit it with python -m vtl.evaluate"):
    predict.Predictor.load(copy)
  (copy / "predictor.json").unlink()
  with pytest.raises(predict.PredictorNotFoundError,
                     match="python -m vtl.evaluate --workdir"):
    predict.Predictor.load(copy)
  (copy / "predictor.json").write_text(original)
  shutil.rmtree(copy / "checkpoints")
  with pytest.raises(rundir.RunNotFoundError, match="has no checkpoint"):
    predict.Predictor.load(copy)
  with pytest.raises(predict.PredictorNotFoundError, match="needs tactile"):
    predict.Predictor.load(main_job[0] / "baselines" / "classification")


def test_upscaling_keeps_the_aspect_and_reaches_the_side():
  image = np.zeros((50, 80, 3), np.uint8)
  assert preprocess.upscale(image, 200).shape == (200, 320, 3)
  assert preprocess.upscale(image, 40).shape == (50, 80, 3)
  grey = np.linspace(0, 1, 30 * 20, dtype=np.float32).reshape(30, 20)
  big = preprocess.upscale(grey, 100)
  assert big.shape == (150, 100) and 0 <= big.min() and big.max() <= 1
  assert preprocess.min_image_side(200, 0) == 200
  assert preprocess.min_image_side(200, 45) == 283


def test_the_benchmark_reports_rates_consistent_with_its_times(predictor):
  result = predict.benchmark(predictor, batch=2, repeats=1, shape=(300, 320),
                             num_crops=1)
  assert (result["batch"], result["crops"], result["members"]) == (2, 1, 2)
  assert result["images_per_s"] == pytest.approx(2 / result["batch_s"])
  # Times only: how they compare is noise at one repeat.
  assert result["repeats"] == 1
  assert result["preprocess_s"] > 0 and result["latency_s"] > 0


def test_a_centre_crop_is_the_unrotated_middle_of_the_edge_map():
  image = np.random.default_rng(0).integers(0, 256, (240, 300, 3), np.uint8)
  [crop] = preprocess.edge_crops(image, seed=0, num_crops=1, crop_size=200,
                                 centre=True)
  np.testing.assert_allclose(crop[..., 0],
                             preprocess.edge_image(image)[20:220, 50:250],
                             atol=1e-5)
  with pytest.raises(ValueError, match="a centre crop is one crop"):
    preprocess.edge_crops(image, seed=0, num_crops=2, centre=True)


def _unlike_any_material():
  """A synthetic photo: a smooth gradient with two flat shapes."""
  y, x = np.mgrid[0:480, 0:640]
  image = np.stack([x / 640 * 200 + 30, y / 480 * 180 + 40,
                    np.full(x.shape, 120.0)], axis=-1).astype(np.uint8)
  cv2.circle(image, (200, 240), 120, (230, 60, 40), -1)
  cv2.rectangle(image, (380, 80), (600, 300), (30, 160, 230), -1)
  return image


def test_log_space_probes_stay_positive_far_outside_the_fitted_range(
    predictor):
  reference = predictor.references["ground_truth"]
  kinds = {n: t.kind for n, t in zip(reference.property_names,
                                     reference.transforms)}
  assert kinds["hardness"] == kinds["friction"] == "log"
  assert kinds["roughness"] == "log1p"
  z = predictor.latents[:, 3]
  for factor in (8.0, -8.0):  # latents far outside the known materials'
    properties, _ = predictor.estimate(z * factor)
    for name, p in properties.items():
      values = np.array(p.per_member)
      assert np.all(np.isfinite(values)), name
      assert np.all(values > 0 if kinds[name] == "log" else values >= 0), name
    # Each member's estimate is its probe's, brought back from log space.
    j = reference.property_names.index("hardness")
    fitted = [probe.predict(z[e:e + 1] * factor)[0, j]
              for e, probe in enumerate(reference.probes)]
    assert properties["hardness"].per_member == pytest.approx(
        tuple(np.exp(fitted)))
    assert any(p.flagged for p in properties.values())
  # A latent of a known material is inside its members' ranges.
  properties, _ = predictor.estimate(z)
  assert not any(p.flagged for p in properties.values())


def test_black_and_unlike_images_are_flagged_in_the_output(predictor,
                                                            tmp_path):
  black = np.zeros((480, 640, 3), np.uint8)
  flat, unlike = predictor.predict([black, _unlike_any_material()],
                                   ["black", "shapes"])
  assert flat.no_texture and flat.edge_energy == 0.0
  assert flat.far_from_known and flat.out_of_range
  assert not unlike.no_texture
  assert unlike.far_from_known and unlike.out_of_range
  assert np.median(unlike.novelty) > predict.FAR_FROM_KNOWN
  line = flat.to_json()
  assert line["flags"] == {"out_of_range": list(flat.out_of_range),
                           "far_from_known": True, "no_texture": True}
  assert any("no texture" in w for w in line["warnings"])
  assert any("far from every known material" in w for w in line["warnings"])
  name = flat.out_of_range[0]
  assert list(line["properties"][name]["out_of_range"]) == list(
      flat.properties[name].out_of_range)
  out = tmp_path / "flags.csv"
  with out.open("w", newline="") as stream:
    writer = predict.Writer(stream, "csv")
    writer.write(flat)
    writer.write(unlike)
  rows = list(csv.DictReader(out.open()))
  assert [r["no_texture"] for r in rows] == ["True", "False"]
  assert [r["far_from_known"] for r in rows] == ["True", "True"]
  assert rows[0][f"{name}_out_of_range"] == "True"


def test_held_out_materials_own_photos_are_not_flagged(world_job):
  # Each member's own flags on the photos of the materials it never saw
  # (25 materials, 15 known; the smoke run's 3 known are too few).
  world = predict.Predictor.load(world_job[0])
  ids = [int(m) for m in world.material_ids]
  flagged = []
  for trial in range(3):
    photos = data_lib.material_images(world_job[1].data, trial)
    for m, estimate in enumerate(world.predict([photos[i] for i in ids])):
      assert not estimate.no_texture
      for e in np.flatnonzero(~world.known[:, m]):
        flagged.append(
            estimate.novelty[e] > predict.FAR_FROM_KNOWN
            or any(p.out_of_range[e] for p in estimate.properties.values()))
  assert len(flagged) == 2 * 10 * 3
  assert np.mean(flagged) <= 0.1, np.mean(flagged)


def test_an_old_predictor_is_refused_in_one_line(main_job, tmp_path):
  copy = tmp_path / "run"
  shutil.copytree(main_job[0], copy)
  record = json.loads((copy / "predictor.json").read_text())
  assert record["version"] == rundir.PREDICTOR_VERSION == 2
  record["version"] = 1
  (copy / "predictor.json").write_text(json.dumps(record))
  with pytest.raises(predict.PredictorNotFoundError) as error:
    predict.Predictor.load(copy)
  message = str(error.value)
  assert "has version 1, this vtl reads 2; rewrite it with python -m " \
         f"vtl.evaluate --workdir {copy}" in message
  assert "\n" not in message

"""Loading: one function for all datasets, splits, and clear errors for bad data."""

import io
import pathlib
import zipfile

import cv2
import numpy as np
import pytest

from vtl import data as data_lib
from vtl import defaults
from vtl import preprocess as P
from vtl.data import __main__ as data_cli
from vtl.data import files
from vtl.data import loading
from vtl.data import pfn_vt
from vtl.data import splits
from fakes import raw_recording, texture, write_png, write_vt_folder


def small_config(directory, **overrides):
  config = defaults.data_config()
  config.name = "synthetic_vt/small"
  config.data_dir = str(directory)
  config.split.kind = "random"
  config.split.num_known = 4
  config.split.count = 2
  config.update_from_flattened_dict(overrides)
  return config


@pytest.fixture(scope="module")
def small_data(small_data_dir):
  return data_lib.load(small_config(small_data_dir))


# --- loading -------------------------------------------------------------------


def test_load_gives_compact_arrays_and_splits(small_data):
  data = small_data
  assert data.edges.shape == (24, 8, 200, 200, 1) and data.edges.dtype == np.uint8
  assert data.tactile.shape == (24, 90, 16, 3)
  assert data.tactile.dtype == np.float32
  assert data.noise.shape == (24, 16, 3) and np.all(data.noise > 0)
  assert list(data.material_ids) == [1, 2, 3, 4, 5, 6]
  assert data.material_names[0] == "table cover"
  np.testing.assert_array_equal(np.bincount(data.material), [4] * 6)
  assert data.properties.shape == (6, 6) and np.all(np.isfinite(data.properties))
  assert len(data.splits) == 2 and data.splits[0].name == "random-0"
  # Roles: with 4 trials, 2 train, the third validates, the last tests.
  for m in range(6):
    np.testing.assert_array_equal(data.role[data.material == m][np.argsort(
        data.trial[data.material == m])], [0, 0, 1, 2])
  edges = P.decode_edges(data.edges)
  assert edges.min() >= -1 and edges.max() <= 1


def test_split_parts_never_mix_known_and_unknown(small_data):
  data = small_data
  for s in data.splits:
    assert s.known.sum() == 4
    parts = {p: data.indices(s, p) for p in ("train", "validation", "test",
                                             "unknown")}
    known_trials = np.concatenate([parts["train"], parts["validation"],
                                   parts["test"]])
    assert np.all(s.known[data.material[known_trials]])
    assert not np.any(s.known[data.material[parts["unknown"]]])
    assert sorted(np.concatenate([known_trials, parts["unknown"]])) == list(
        range(data.num_trials))
    # The scale maps the known training trials onto [-1, 1].
    train = P.normalize_tactile(data.tactile[parts["train"]], s.scale)
    assert train.min() == pytest.approx(-1, abs=1e-5)
    assert train.max() == pytest.approx(1, abs=1e-5)
  assert not np.array_equal(data.splits[0].known, data.splits[1].known)


def test_resplit_makes_the_splits_load_would(small_data_dir, small_data):
  other = data_lib.load(small_config(small_data_dir, **{"split.seed": 3}))
  again = data_lib.resplit(small_data, seed=3)
  assert again.edges is small_data.edges  # shared, not copied
  assert [s.name for s in again.splits] == [s.name for s in other.splits]
  for a, b in zip(again.splits, other.splits):
    np.testing.assert_array_equal(a.known, b.known)
    np.testing.assert_array_equal(a.unknown, b.unknown)
    np.testing.assert_array_equal(a.scale.half_range, b.scale.half_range)
  assert not all(np.array_equal(a.known, b.known)
                 for a, b in zip(again.splits, small_data.splits))
  # Unchanged fields keep the loaded config's (kind, count, num_known).
  assert [int(s.known.sum()) for s in again.splits] == [4, 4]
  with pytest.raises(ValueError, match=r"unknown split fields \['sed'\]"):
    data_lib.resplit(small_data, sed=3)


def test_unknown_materials_are_not_fitted(tmp_path):
  # Two folders that differ only in the unknown materials' recordings.
  config = defaults.data_config()
  config.name = "vt_folder"
  config.split.update(kind="random", num_known=2, seed=5)
  split = splits.material_splits([1, 2, 3, 4], "random", 1, 2, 5)[0]
  scales = []
  for name, factor in (("plain", 1.0), ("louder", 7.0)):
    root = write_vt_folder(tmp_path / name,
                           scale_of={m: factor for m in split.unknown})
    config.data_dir = str(tmp_path / f"build_{name}")
    config.manual_dir = str(root)
    data = data_lib.load(config)
    scales.append(data.splits[0].scale)
    unknown = data.indices(0, "unknown")
    assert set(data.material_ids[data.material[unknown]]) == set(split.unknown)
  np.testing.assert_array_equal(scales[0].center, scales[1].center)
  np.testing.assert_array_equal(scales[0].half_range, scales[1].half_range)


def test_vt_folder_loads_with_properties_and_other_lengths(tmp_path):
  root = write_vt_folder(tmp_path / "mine", num_materials=3, num_trials=3,
                         steps=650)
  config = defaults.data_config()
  config.update(name="vt_folder", data_dir=str(tmp_path / "build"),
                manual_dir=str(root))
  config.split.update(kind="random", num_known=2)
  data = data_lib.load(config)
  assert data.tactile.shape == (9, 90, 16, 3)  # 600 stroke steps resampled
  assert data.property_names == ("roughness", "hardness")
  np.testing.assert_allclose(data.properties[:, 0], [0.5, 1.0, 1.5])
  assert np.isnan(data.properties[1, 1]) and data.properties[0, 1] == 9
  assert data.material_names == ("material 1", "material 2", "material 3")


def test_vt_folder_with_other_taxel_counts_needs_a_matching_layout(tmp_path):
  root = write_vt_folder(tmp_path / "eight", num_materials=3, num_trials=3,
                         taxels=8)
  config = defaults.data_config()
  config.update(name="vt_folder", data_dir=str(tmp_path / "build"),
                manual_dir=str(root))
  config.split.update(kind="random", num_known=2)
  with pytest.raises(files.DataError, match="layout has 16 taxels; configure a "
                     "layout with 8 taxels"):
    data_lib.load(config)
  assert data_lib.load(config, num_taxels=8).tactile.shape == (9, 90, 8, 3)


def test_changed_vt_folder_is_refused_until_rebuilt(tmp_path):
  root = write_vt_folder(tmp_path / "mine", num_materials=3, num_trials=3)
  config = defaults.data_config()
  config.update(name="vt_folder", data_dir=str(tmp_path / "build"),
                manual_dir=str(root))
  config.split.update(kind="random", num_known=2)
  data_lib.load(config)
  np.save(root / "1" / "00.npy", raw_recording(seed=42))
  with pytest.raises(ValueError, match="has changed since vt_folder was built"):
    data_lib.load(config)
  assert data_lib.load(config, overwrite=True).num_trials == 9


# --- PFN-VT ----------------------------------------------------------------------


def write_fake_pfn_zip(path, trials=2, layout="folders"):
  """A zip shaped as the real archive plausibly is, with small images."""
  with zipfile.ZipFile(path, "w") as archive:
    for m in range(1, 26):
      name = pfn_vt.MATERIAL_NAMES[m].replace(" ", "_").replace("#", "")
      for t in range(1, trials + 1):
        ok, png = cv2.imencode(".png", texture(seed=100 * m + t,
                                               shape=(300, 400)))
        assert ok
        buffer = io.BytesIO()
        np.save(buffer, raw_recording(seed=100 * m + t))
        if layout == "folders":
          base = f"PFN_visuo-tactile_dataset4ICRA2019/{m:02d}_{name}"
          archive.writestr(f"{base}/image/{t}.png", png.tobytes())
          archive.writestr(f"{base}/tactile/{t}.npy", buffer.getvalue())
        else:  # flat files named <material>_<trial>
          archive.writestr(f"data/{m}_{t}.png", png.tobytes())
          archive.writestr(f"data/{m}_{t}.npy", buffer.getvalue())
    archive.writestr("PFN_visuo-tactile_dataset4ICRA2019/README.txt", "readme")
  return path


@pytest.mark.parametrize("layout", ["folders", "flat"])
def test_fake_pfn_vt_zip_loads(tmp_path, layout):
  manual = tmp_path / "manual"
  manual.mkdir()
  write_fake_pfn_zip(manual / pfn_vt.ARCHIVE_NAME, layout=layout)
  config = defaults.data_config()
  config.update(name="pfn_vt", data_dir=str(tmp_path / "build"),
                manual_dir=str(manual))
  config.update_from_flattened_dict({"validation_trials": 0, "test_trials": 1})
  data = data_lib.load(config)
  assert list(data.material_ids) == list(range(1, 26))
  assert data.material_names[9] == "carpet #2"
  assert data.num_trials == 50 and data.properties.shape == (25, 0)
  assert data.info["tactile_kind"] == "raw"
  assert [s.name for s in data.splits] == ["paper"]


@pytest.mark.parametrize("names, expected", [
    # Numbered folders, 0-based, with the trial as the file name.
    ([f"root/{m}/{t}.{ext}" for m in range(25) for t in range(2)
      for ext in ("png", "npy")], {(1, 0), (25, 1)}),
    # Material names in folders, separate image and tactile trees.
    ([f"{kind}/{pfn_vt.MATERIAL_NAMES[m]}/{kind}_{t:03d}.{ext}"
      for m in range(1, 26) for t in range(3)
      for kind, ext in (("images", "jpg"), ("tactile", "npy"))],
     {(10, 2), (24, 0)}),
    # Material and trial in the file name.
    ([f"all/material_{m:02d}_trial_{t}.{ext}" for m in range(1, 26)
      for t in range(1, 3) for ext in ("bmp", "npy")], {(3, 1), (3, 2)}),
])
def test_discover_layout_reads_plausible_layouts(names, expected):
  trials, description = pfn_vt.discover_layout(names)
  found = {(t.material, t.trial) for t in trials}
  assert expected <= found
  assert {t.material for t in trials} == set(range(1, 26))
  assert "trials of 25 materials" in description
  for t in trials:
    assert t.image.rsplit(".", 1)[1] != "npy" and t.tactile.endswith(".npy")


def test_unrecognised_pfn_vt_layout_says_what_it_found(tmp_path):
  manual = tmp_path / "manual"
  manual.mkdir()
  with zipfile.ZipFile(manual / "other.zip", "w") as archive:
    archive.writestr("stuff/photo.png", b"x")
    archive.writestr("stuff/recording.npy", b"x")
  config = defaults.data_config()
  config.update(name="pfn_vt", data_dir=str(tmp_path / "build"),
                manual_dir=str(manual))
  with pytest.raises(files.DataError) as error:
    data_lib.load(config)
  message = str(error.value)
  assert "could not read the PFN-VT layout: found 1 image(s) and 1 .npy" in message
  assert "Expected: one image and one (T, 16, 3) .npy array per trial" in message
  assert "name no material, e.g. ['stuff/photo.png'" in message


def test_missing_manual_directory_says_where_to_get_the_archive(tmp_path):
  config = defaults.data_config()
  config.update(name="pfn_vt", data_dir=str(tmp_path / "build"),
                manual_dir=str(tmp_path / "nowhere"))
  with pytest.raises(FileNotFoundError, match="(?s)does not exist or is "
                     "empty.*PFN_visuo-tactile_dataset4ICRA2019.zip"):
    data_lib.load(config)


# --- bad files -------------------------------------------------------------------


def _vt_folder_config(tmp_path, root):
  config = defaults.data_config()
  config.update(name="vt_folder", data_dir=str(tmp_path / "build"),
                manual_dir=str(root))
  config.split.update(kind="random", num_known=2)
  return config


@pytest.mark.parametrize("damage, message", [
    (lambda root: (root / "2" / "01.png").write_bytes(b"not a png"),
     r"2/01\.png: not a readable image"),
    (lambda root: (root / "2" / "01.png").write_bytes(b""),
     r"2/01\.png: an empty file \(0 bytes\), not an image"),
    (lambda root: np.save(root / "3" / "00.npy", np.zeros((950, 16))),
     r"3/00\.npy: tactile array must have shape \(time, taxels, 3\), got "
     r"\(950, 16\)"),
    (lambda root: np.save(root / "1" / "02.npy",
                          np.where(np.arange(950)[:, None, None] == 60, np.nan,
                                   raw_recording().astype(float))),
     r"1/02\.npy: tactile array has 48 NaN or infinite value\(s\), the first "
     r"at \(step, taxel, axis\) \(60, 0, 0\)"),
    (lambda root: (root / "2" / "01.npy").unlink(),
     r"2: trial\(s\) \['01'\] lack an image or a \.npy"),
    (lambda root: (root / "materials.csv").write_text("id,label\n1,a\n"),
     "the header must start with 'id,name'"),
])
def test_bad_files_give_errors_naming_the_file(tmp_path, damage, message):
  root = write_vt_folder(tmp_path / "mine", num_materials=3, num_trials=3)
  damage(root)
  with pytest.raises(files.DataError, match=message):
    data_lib.load(_vt_folder_config(tmp_path, root))


def test_an_empty_image_file_is_a_one_line_error(tmp_path):
  path = tmp_path / "photo.png"
  path.write_bytes(b"")
  with pytest.raises(files.DataError, match=r"photo\.png: an empty file "
                     r"\(0 bytes\), not an image; replace or remove the file"):
    files.read_image(path)


def test_unknown_data_config_field_and_dataset_fail_loudly(tmp_path):
  with pytest.raises(ValueError, match=r"unknown data config field\(s\) "
                     r"\['crop'\]"):
    data_lib.load({**defaults.data_config().to_dict(), "crop": {}})
  with pytest.raises(ValueError, match="unknown dataset 'synthetic'"):
    data_lib.load({**defaults.data_config().to_dict(), "name": "synthetic",
                   "data_dir": str(tmp_path)})


# --- splits -----------------------------------------------------------------------


def test_trial_roles_are_eight_one_one():
  material = np.repeat(np.arange(3), 10)
  trial = np.tile(np.arange(10)[::-1], 3)  # any order of rows
  roles = splits.trial_roles(material, trial)
  for m in range(3):
    by_trial = roles[material == m][np.argsort(trial[material == m])]
    np.testing.assert_array_equal(by_trial, [0] * 8 + [1, 2])
  with pytest.raises(ValueError, match="has 2 trial\\(s\\), too few"):
    splits.trial_roles(np.zeros(2, int), np.arange(2))


def test_material_splits():
  (paper,) = splits.material_splits(range(1, 26))
  assert paper.known == tuple(range(1, 16))
  assert paper.unknown == tuple(range(16, 26))
  random = splits.material_splits(range(1, 26), "random", 3, 15, seed=1)
  assert len({s.known for s in random}) == 3
  assert all(len(s.known) == 15 and not set(s.known) & set(s.unknown)
             for s in random)
  assert random == splits.material_splits(range(1, 26), "random", 3, 15, 1)
  assert random != splits.material_splits(range(1, 26), "random", 3, 15, 2)
  with pytest.raises(ValueError, match="needs materials numbered 1-25"):
    splits.material_splits(range(1, 7))
  with pytest.raises(ValueError, match="unknown split kind 'half'"):
    splits.material_splits(range(1, 26), "half")


def test_a_fixed_held_out_set_is_shared_by_every_split_and_size():
  ids = range(1, 301)
  catalogue_unknown = range(16, 26)
  by_size = {n: splits.material_splits(ids, "random", 3, n, seed=4,
                                       num_unknown=60,
                                       unknown_ids=catalogue_unknown)
             for n in (15, 120)}
  held_out = by_size[15][0].unknown
  assert len(held_out) == 60 and set(catalogue_unknown) <= set(held_out)
  for n, group in by_size.items():
    for s in group:
      assert s.unknown == held_out and len(s.known) == n
      assert not set(s.known) & set(held_out)
  assert len({s.known for s in by_size[120]}) == 3
  # The same split index nests: 15 known are the first of its 120.
  assert set(by_size[15][1].known) <= set(by_size[120][1].known)
  # Without num_unknown, nothing changes: the rest are unknown.
  plain = splits.material_splits(ids, "random", 1, 120, seed=4)[0]
  assert len(plain.unknown) == 180
  with pytest.raises(ValueError, match="num_known=241: must be between 1 and 240"):
    splits.material_splits(ids, "random", 1, 241, num_unknown=60)
  with pytest.raises(ValueError, match=r"unknown_ids \[301\] are not"):
    splits.material_splits(ids, "random", 1, 15, num_unknown=60,
                           unknown_ids=[301])
  with pytest.raises(ValueError, match="must count the 10 unknown_ids"):
    splits.material_splits(ids, "random", 1, 15, num_unknown=5,
                           unknown_ids=catalogue_unknown)
  with pytest.raises(ValueError, match="for kind='random'"):
    splits.material_splits(range(1, 26), num_unknown=5)


def test_held_out_sets_are_shared_out_over_the_splits():
  ids, catalogue_unknown = range(1, 301), range(16, 26)
  draw = lambda count, n, sets, seed=4: splits.material_splits(  # noqa: E731
      ids, "random", count, n, seed, 60, catalogue_unknown, sets)
  spread = draw(4, 120, 2)
  # Set h is the one split seed 4 + h draws alone; split k holds out set k % 2.
  for k, s in enumerate(spread):
    assert s.unknown == draw(1, 120, 1, seed=4 + k % 2)[0].unknown
    assert len(s.known) == 120 and not set(s.known) & set(s.unknown)
    assert set(catalogue_unknown) <= set(s.unknown)
  assert spread[0].unknown != spread[1].unknown
  # One set is the shared set of before; the known sets nest across sizes.
  assert draw(4, 120, 1) == splits.material_splits(ids, "random", 4, 120, 4,
                                                   60, catalogue_unknown)
  assert spread[0].known == draw(4, 120, 1)[0].known
  for k, s in enumerate(draw(4, 15, 2)):
    assert s.unknown == spread[k].unknown and set(s.known) <= set(spread[k].known)
  with pytest.raises(ValueError, match=r"held_out_sets=5: must be between 1 "
                     r"and data.split.count \(4\)"):
    draw(4, 120, 5)
  with pytest.raises(ValueError, match=r"above 1 only with a fixed held-out"):
    splits.material_splits(ids, "random", 4, 120, 4, held_out_sets=2)


def test_materials_outside_a_fixed_held_out_set_are_neither_part(small_data_dir):
  config = defaults.data_config()
  config.update(name="synthetic_vt/small", data_dir=str(small_data_dir))
  config.split.update(kind="random", count=2, num_known=3, num_unknown=2,
                      unknown_ids=(6,))
  data = data_lib.load(config)
  for s in data.splits:
    assert s.known.sum() == 3 and s.unknown.sum() == 2 and s.unknown[5]
    assert not np.any(s.known & s.unknown)
    unknown = data.indices(s, "unknown")
    assert set(data.material[unknown]) == set(np.flatnonzero(s.unknown))
    unused = ~(s.known | s.unknown)
    assert unused.sum() == 1 and not np.isin(data.material[unknown],
                                             np.flatnonzero(unused)).any()
  assert np.array_equal(data.splits[0].unknown, data.splits[1].unknown)


# --- command line ---------------------------------------------------------------


def test_show_command_writes_the_figures(small_data_dir, tmp_path, capsys):
  data_cli.main(["show", "synthetic_vt/small", "--data_dir", str(small_data_dir),
                 "--split", "random", "--num_known", "4", "--out",
                 str(tmp_path), "--material", "2"])
  out = capsys.readouterr().out
  assert "24 trials of 6 materials" in out
  for name in ("contact_sheet.png", "edge_crops.png", "tactile_2.png"):
    path = pathlib.Path(tmp_path, name)
    assert path.stat().st_size > 10_000
    assert path.read_bytes()[:4] == b"\x89PNG"


def test_build_command_reports_a_missing_archive(tmp_path, capsys):
  with pytest.raises(SystemExit) as exit_:
    data_cli.main(["build", "pfn_vt", "--data_dir", str(tmp_path),
                   "--manual_dir", str(tmp_path / "nothing")])
  assert exit_.value.code == 1
  assert "does not exist or is empty" in capsys.readouterr().err


def test_images_can_be_written_and_read_back(tmp_path):
  image = texture(7, shape=(40, 50))
  write_png(tmp_path / "a.png", image)
  np.testing.assert_array_equal(files.read_image(tmp_path / "a.png"), image)


def test_a_photo_becomes_the_crops_load_keeps(small_data_dir, small_data):
  # One function makes a trial's inputs, for load and for re-rendered photos.
  config = small_config(small_data_dir)
  photos = data_lib.material_images(config, trial=2)
  for m in (0, 3):
    row = np.flatnonzero((small_data.material == m) & (small_data.trial == 2))
    material_id = int(small_data.material_ids[m])
    np.testing.assert_array_equal(
        P.encode_edges(loading.trial_crops(photos[material_id], config,
                                           material_id, 2)),
        small_data.edges[row[0]])

"""Small fake inputs shared by the tests: recordings, textures, folders of data,
and the launch/ scripts as modules."""

import importlib.util
import pathlib

import cv2
import numpy as np


def raw_recording(seed=0, steps=950, taxels=16):
  """A raw uSkin-like recording: per-taxel offsets, an oscillating stroke, noise."""
  rng = np.random.default_rng(seed)
  offsets = rng.uniform(20000, 40000, size=(1, taxels, 3))
  t = np.arange(steps)[:, None, None]
  stroke = (t >= 50) * 800 * np.sin(t / rng.uniform(5, 20)) * rng.uniform(
      0.5, 1.5, size=(1, taxels, 3))
  noise = rng.normal(0, 30, size=(steps, taxels, 3))
  return np.clip(offsets + stroke + noise, 0, 65535).astype(np.uint16)


def texture(seed=0, shape=(480, 640), blur=3.0, color=(200, 100, 50)):
  """A coloured random relief: smooth noise shaded into RGB uint8."""
  rng = np.random.default_rng(seed)
  height = cv2.GaussianBlur(rng.normal(size=shape).astype(np.float32), (0, 0),
                            blur)
  height = (height - height.min()) / np.ptp(height)
  rgb = np.stack([height * c + 30 for c in color], axis=-1)
  return np.clip(rgb, 0, 255).astype(np.uint8)


def stripes(shape=(480, 640), period=12):
  cols = np.arange(shape[1])
  row = 128 + 90 * np.sign(np.sin(2 * np.pi * cols / period))
  grey = np.broadcast_to(row, shape)
  return np.repeat(grey[..., None], 3, axis=-1).astype(np.uint8)


def rotate_hue(rgb, shift):
  """Shifts the hue of an RGB uint8 image by `shift` OpenCV hue units (0-179)."""
  hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
  hsv[..., 0] = (hsv[..., 0].astype(int) + shift) % 180
  return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def write_png(path, rgb):
  path = pathlib.Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def write_vt_folder(root, num_materials=4, num_trials=4, steps=950, taxels=16,
                    scale_of=None, image_shape=(300, 400)):
  """A vt_folder tree: materials.csv with two properties, PNGs and .npy files.

  `scale_of` maps a material id to a factor applied to its stroke (to check
  that some materials' recordings do not change what is fitted).
  """
  root = pathlib.Path(root)
  root.mkdir(parents=True, exist_ok=True)
  lines = ["id,name,roughness,hardness"]
  for m in range(1, num_materials + 1):
    lines.append(f"{m},material {m},{m * 0.5},{'' if m == 2 else 10 - m}")
    for t in range(num_trials):
      write_png(root / str(m) / f"{t:02d}.png",
                texture(seed=100 * m + t, shape=image_shape, blur=1 + m))
      raw = raw_recording(seed=100 * m + t, steps=steps, taxels=taxels)
      if scale_of and m in scale_of:
        base = raw[:50].mean(axis=0)
        raw = np.clip(base + (raw - base) * scale_of[m], 0, 65535).astype(
            np.uint16)
      np.save(root / str(m) / f"{t:02d}.npy", raw)
  (root / "materials.csv").write_text("\n".join(lines) + "\n")
  return root


def launch_module(name):
  """launch/`name`.py imported as a module (launch/ is not a package)."""
  path = pathlib.Path(__file__).resolve().parents[1] / "launch" / f"{name}.py"
  spec = importlib.util.spec_from_file_location(name, path)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  return module

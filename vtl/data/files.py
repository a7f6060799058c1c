"""Reading images, videos, camera frames and tactile arrays from disk or a
zip, with errors that name the file."""

from __future__ import annotations

import hashlib
import io
import os
import pathlib
import time
import zipfile
from collections.abc import Iterator

import cv2
import numpy as np

from vtl import errors

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")
ARRAY_SUFFIX = ".npy"


class DataError(errors.UserError, ValueError):
  """A data file or folder is not what vtl expects; the message says which and why."""


class MissingDataError(errors.UserError, FileNotFoundError):
  """A dataset's source files are not where the config says."""


def decode_image(data: bytes, name: str) -> np.ndarray:
  """Image file bytes -> (H, W, 3) uint8 RGB (grey images are repeated to RGB)."""
  if not data:
    raise DataError(f"{name}: an empty file (0 bytes), not an image; replace "
                    "or remove the file")
  try:
    array = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
  except cv2.error:
    array = None
  if array is None:
    raise DataError(f"{name}: not a readable image (corrupt, truncated, or "
                    "not PNG/JPEG/BMP); replace or remove the file")
  return cv2.cvtColor(array, cv2.COLOR_BGR2RGB)


def read_image(path: str | os.PathLike) -> np.ndarray:
  """An image file -> (H, W, 3) uint8 RGB."""
  try:
    data = pathlib.Path(path).read_bytes()
  except OSError as e:
    raise DataError(f"{path}: cannot read the image: {e}") from None
  return decode_image(data, str(path))


def decode_tactile(data: bytes, name: str,
                   num_taxels: int | None = 16) -> np.ndarray:
  """`.npy` bytes -> a (T, taxels, 3) array, checked for shape and NaN."""
  try:
    array = np.load(io.BytesIO(data), allow_pickle=False)
  except Exception as e:  # noqa: BLE001 -- numpy raises several kinds
    raise DataError(f"{name}: not a readable .npy array ({e})") from None
  taxels = "taxels" if num_taxels is None else str(num_taxels)
  if (array.ndim != 3 or array.shape[-1] != 3
      or (num_taxels is not None and array.shape[1] != num_taxels)):
    hint = ""
    if array.ndim == 3 and array.shape[-1] == 3 and num_taxels is not None:
      hint = (f"; this sensor has {array.shape[1]} taxels: configure a taxel "
              f"layout with {array.shape[1]} taxels to use it")
    raise DataError(f"{name}: tactile array must have shape (time, {taxels}, 3),"
                    f" got {array.shape}{hint}")
  if not (np.issubdtype(array.dtype, np.integer)
          or np.issubdtype(array.dtype, np.floating)):
    raise DataError(f"{name}: tactile array must be numeric, got dtype "
                    f"{array.dtype}")
  if np.issubdtype(array.dtype, np.floating) and not np.all(np.isfinite(array)):
    bad = np.argwhere(~np.isfinite(array))
    raise DataError(f"{name}: tactile array has {len(bad)} NaN or infinite "
                    f"value(s), the first at (step, taxel, axis) "
                    f"{tuple(int(i) for i in bad[0])}; fix or remove the "
                    "recording")
  return array


def tactile_kind(array: np.ndarray, name: str) -> str:
  """'raw' for uSkin counts, 'normalized' for values already in about [-1, 1]."""
  if np.issubdtype(array.dtype, np.integer):
    return "raw"
  low, high = float(array.min()), float(array.max())
  if low >= 0 and high > 2:
    return "raw"
  if max(abs(low), abs(high)) <= 1.5:
    return "normalized"
  raise DataError(f"{name}: tactile values in [{low:.3g}, {high:.3g}] are "
                  "neither raw uSkin counts (>= 0) nor normalised values "
                  "(within [-1.5, 1.5])")


class Source:
  """The files of a folder or a zip archive, by relative path."""

  def __init__(self, path: str | os.PathLike):
    self.path = pathlib.Path(path)
    if zipfile.is_zipfile(self.path):
      self._zip = zipfile.ZipFile(self.path)
      self.names = sorted(n for n in self._zip.namelist()
                          if not n.endswith("/"))
    elif self.path.is_dir():
      self._zip = None
      self.names = sorted(str(p.relative_to(self.path)).replace(os.sep, "/")
                          for p in self.path.rglob("*") if p.is_file())
    else:
      raise DataError(f"{self.path}: neither a folder nor a zip archive")

  def read(self, name: str) -> bytes:
    if self._zip is not None:
      return self._zip.read(name)
    return (self.path / name).read_bytes()

  def describe(self, name: str) -> str:
    return f"{self.path}{'!' if self._zip else os.sep}{name}"

  def data_files(self) -> Iterator[str]:
    """Image and .npy files, skipping hidden files and macOS metadata."""
    for name in self.names:
      parts = name.split("/")
      if any(p.startswith(".") or p == "__MACOSX" for p in parts):
        continue
      if name.lower().endswith(IMAGE_SUFFIXES + (ARRAY_SUFFIX,)):
        yield name


def fingerprint(path: str | os.PathLike) -> str:
  """A hash of a folder's or file's names, sizes and modification times."""
  path = pathlib.Path(path)
  digest = hashlib.sha256()
  files = [path] if path.is_file() else sorted(p for p in path.rglob("*")
                                               if p.is_file())
  for p in files:
    stat = p.stat()
    digest.update(f"{p.relative_to(path.parent)}|{stat.st_size}|"
                  f"{stat.st_mtime_ns}\n".encode())
  return digest.hexdigest()[:16]


def video_frames(path: str | pathlib.Path, fps: float,
                 max_frames: int = 0) -> Iterator[tuple[float, np.ndarray]]:
  """(time in s, RGB frame) of a video file, `fps` frames per second of video.

  Raises:
    DataError: the file cannot be opened as a video.
  """
  if not fps > 0:
    raise errors.UsageError(f"fps must be > 0, got {fps}")
  if not pathlib.Path(path).is_file():
    raise DataError(f"{path}: no such video file")
  capture = cv2.VideoCapture(str(path))
  if not capture.isOpened():
    raise DataError(f"{path}: OpenCV cannot open it as a video (corrupt, "
                          "or a codec this OpenCV build lacks); convert it to "
                          "MP4 (H.264) or MJPEG AVI")
  native = capture.get(cv2.CAP_PROP_FPS) or 0.0
  step = max(native / fps, 1.0) if native > 0 else 1.0
  index, emitted, next_index = 0, 0, 0.0
  try:
    while not max_frames or emitted < max_frames:
      ok, frame = capture.read()
      if not ok:
        break
      if index + 1e-9 >= next_index:
        yield (index / native if native > 0 else float(index),
               cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
        emitted += 1
        next_index += step
      index += 1
  finally:
    capture.release()
  if emitted == 0:
    raise DataError(f"{path}: the video has no readable frames")


def camera_frames(index: int, fps: float, max_frames: int = 0
                  ) -> Iterator[tuple[float, np.ndarray]]:
  """(seconds since opening, RGB frame) from camera `index`, at most `fps`
  frames per second, until `max_frames` (0: until interrupted).

  Raises:
    DataError: the camera cannot be opened or stops sending.
  """
  if not fps > 0:
    raise errors.UsageError(f"fps must be > 0, got {fps}")
  capture = cv2.VideoCapture(int(index))
  if not capture.isOpened():
    raise DataError(
        f"camera {index} cannot be opened: no such device, or another program "
        "holds it. On Linux the cameras are /dev/video*; try another --camera "
        "index, or check the user may read the device")
  start, emitted = time.perf_counter(), 0
  try:
    while not max_frames or emitted < max_frames:
      due = start + emitted / fps
      ok, frame = capture.read()
      if not ok:
        raise DataError(f"camera {index} stopped sending frames")
      now = time.perf_counter()
      if now + 1e-3 < due:
        continue  # read on to keep the camera's buffer fresh
      yield now - start, cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
      emitted += 1
  finally:
    capture.release()

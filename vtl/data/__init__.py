"""Datasets: the simulated `synthetic_vt`, the real `pfn_vt`, your own `vt_folder`.

Each is a TFDS builder (array_record files, built and read without
TensorFlow); `load` turns any of them into in-memory arrays with splits.
``python -m vtl.data build NAME`` builds one ahead of time.

The names below come from `vtl.data.loading`, which imports TFDS; they are
resolved on first use, so importing a light submodule (``vtl.data.materials``)
or the package itself does not import TFDS.
"""

import importlib

__all__ = ["DATASETS", "Split", "VisuoTactileData", "build", "default_data_dir",
           "load", "material_images", "resplit"]


def __getattr__(name: str):
  if name in __all__:
    return getattr(importlib.import_module("vtl.data.loading"), name)
  raise AttributeError(f"module 'vtl.data' has no attribute {name!r}")

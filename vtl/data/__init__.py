"""Datasets: the simulated `synthetic_vt`, the real `pfn_vt`, your own `vt_folder`.

Each is a TFDS builder (array_record files, built and read without
TensorFlow); `load` turns any of them into in-memory arrays with splits.
``python -m vtl.data build NAME`` builds one ahead of time.
"""

from vtl.data.loading import DATASETS
from vtl.data.loading import Split
from vtl.data.loading import VisuoTactileData
from vtl.data.loading import build
from vtl.data.loading import data_config
from vtl.data.loading import decode_edges
from vtl.data.loading import default_data_dir
from vtl.data.loading import encode_edges
from vtl.data.loading import load
from vtl.data.loading import material_images

__all__ = ["DATASETS", "Split", "VisuoTactileData", "build", "data_config",
           "decode_edges", "default_data_dir", "encode_edges", "load",
           "material_images"]

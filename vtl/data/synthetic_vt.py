"""`synthetic_vt`: the simulated PFN-VT, a TFDS builder (array_record, no TensorFlow).

Each example is one trial of one material: the 640x480 RGB image (PNG bytes),
the raw (950, 16, 3) uint16 tactile recording, the material's id, name and
trial index, and the material's ground-truth properties (`PROPERTY_NAMES`, in
`PROPERTY_UNITS`, measured by `simulation.ground_truth`). The dataset has a
single split, ``recordings``, holding every trial: which trials train,
validate and test, and which materials are held out, is decided when loading
(`vtl.data.splits`). The metadata documents the simulator, its units and every
material's parameters.

Configs: ``default`` (25 materials x 10 trials, as PFN-VT), ``small``
(6 materials x 4 trials, for tests), and the larger worlds ``world100`` and
``world300``: the catalogue then seeded random materials
(`materials.random_material`, drawn to resemble the catalogue), with fewer
trials each so that they build in minutes and load in a few GB;
``world100_t10`` is world100's materials with PFN-VT's 10 trials each. The same
version and config always builds the same bytes.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses

import cv2
import numpy as np
import tensorflow_datasets as tfds

from vtl.data import materials as materials_lib
from vtl.data import simulation

_DESCRIPTION = __doc__


@dataclasses.dataclass
class SyntheticVtConfig(tfds.core.BuilderConfig):
  """How many materials and trials, and the simulator's seed."""
  num_materials: int = 25
  num_trials: int = 10
  seed: int = 0


def encode_png(rgb: np.ndarray) -> bytes:
  """RGB uint8 image -> PNG bytes (OpenCV, no TensorFlow)."""
  ok, png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
  if not ok:
    raise ValueError("could not encode the image as PNG")
  return png.tobytes()


def material_metadata(material: materials_lib.Material) -> dict:
  """A material's parameters as plain JSON-able values."""
  record = dataclasses.asdict(material)
  record["appearance"]["color"] = list(material.appearance.color)
  return record


class SyntheticVt(tfds.core.GeneratorBasedBuilder):
  """Simulated visuo-tactile recordings of materials with known properties."""

  VERSION = tfds.core.Version("1.1.0")
  RELEASE_NOTES = {
      "1.0.0": "First release.",
      "1.1.0": "Worlds of 100 and 300 materials; random materials drawn "
               "within the catalogue's ranges per family, with its deceptive "
               "materials' rate (default and small are unchanged).",
  }
  BUILDER_CONFIGS = [
      SyntheticVtConfig(name="default", description="25 materials x 10 trials, "
                        "numbered and named as PFN-VT."),
      SyntheticVtConfig(name="small", num_materials=6, num_trials=4,
                        description="6 materials x 4 trials, for tests."),
      SyntheticVtConfig(name="world100", num_materials=100, num_trials=5,
                        description="The catalogue and 75 random materials, "
                        "5 trials each (3 train, 1 validate, 1 test)."),
      SyntheticVtConfig(name="world300", num_materials=300, num_trials=4,
                        description="The catalogue and 275 random materials, "
                        "4 trials each (2 train, 1 validate, 1 test)."),
      SyntheticVtConfig(name="world100_t10", num_materials=100, num_trials=10,
                        description="world100's materials with PFN-VT's 10 "
                        "trials each (8 train, 1 validate, 1 test)."),
  ]

  def world(self) -> tuple[materials_lib.Material, ...]:
    """The materials this config simulates, in id order."""
    return materials_lib.materials(self.builder_config.num_materials,
                                   self.builder_config.seed)

  def _info(self) -> tfds.core.DatasetInfo:
    config = self.builder_config
    rows, cols = simulation.IMAGE_SHAPE
    taxels = simulation.TAXEL_GRID[0] * simulation.TAXEL_GRID[1]
    return tfds.core.DatasetInfo(
        builder=self,
        description=_DESCRIPTION,
        features=tfds.features.FeaturesDict({
            "image": tfds.features.Tensor(shape=(), dtype=np.object_),
            "tactile": tfds.features.Tensor(
                shape=(simulation.RECORDING_STEPS, taxels, 3),
                dtype=np.uint16),
            "material_id": tfds.features.Scalar(dtype=np.int32),
            "material_name": tfds.features.Text(),
            "trial": tfds.features.Scalar(dtype=np.int32),
            "properties": tfds.features.Tensor(
                shape=(len(simulation.PROPERTY_NAMES),), dtype=np.float32),
        }),
        metadata=tfds.core.MetadataDict(
            image_format="PNG, RGB, %dx%d" % (cols, rows),
            image_mm_per_pixel=simulation.PIXEL_MM,
            tactile_format="raw uSkin counts, uint16, (time, taxel, x/y/z)",
            tactile_kind="raw",
            sample_rate_hz=simulation.SAMPLE_RATE_HZ,
            calibration_steps=simulation.CALIBRATION_STEPS,
            stroke_steps=simulation.STROKE_STEPS,
            stroke_speed_mm_s=simulation.STROKE_SPEED_MM_S,
            press_force_n=simulation.PRESS_FORCE_N,
            taxel_grid=list(simulation.TAXEL_GRID),
            taxel_pitch_mm=simulation.TAXEL_PITCH_MM,
            taxel_order="row-major over the 4x4 grid; rows along +y",
            property_names=list(simulation.PROPERTY_NAMES),
            property_units=dict(simulation.PROPERTY_UNITS),
            num_trials=config.num_trials,
            seed=config.seed,
            materials=[material_metadata(m) for m in self.world()],
        ),
        homepage="https://github.com/pfnet-research/"
                 "Deep_visuo-tactile_learning_ICRA2019",
    )

  def _split_generators(self, dl_manager):
    del dl_manager  # everything is simulated
    return {"recordings": self._generate_examples()}

  def _generate_examples(self):
    config = self.builder_config

    def simulate(material):
      return material, simulation.simulate_material(
          material, config.num_trials, config.seed)

    # Materials are independent and seeded apart, so they can run side by
    # side (numpy and OpenCV release the GIL); map keeps their order.
    with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
      for material, (trials, truth) in pool.map(simulate, self.world()):
        properties = np.array([truth[k] for k in simulation.PROPERTY_NAMES],
                              np.float32)
        for index, trial in enumerate(trials):
          yield f"{material.id:03d}-{index:02d}", {
              "image": encode_png(trial.image),
              "tactile": trial.tactile,
              "material_id": material.id,
              "material_name": material.name,
              "trial": index,
              "properties": properties,
          }

"""The simulated materials: texture families and a catalogue of 25 like PFN-VT's.

A `Material` is a physical description, not a label: a relief (the height
field the camera sees shaded and the sensor feels), a stiffness, friction
coefficients, and how it looks beyond its relief (gloss, fibres, colour,
print, transparency). `vtl.data.simulation` turns it into images and tactile
recordings, and measures its ground-truth properties from the relief.

The default catalogue follows the names and numbers of the real dataset
(``1 table cover`` ... ``25 sponge #2``), each given a family and parameters
that suit it. Appearance follows physics with spread: gloss tends to go with
low friction and fibres (fluffiness) with softness, as the paper observed,
but neither is a function of the other. Two materials are deceptive like the
paper's failure cases: ``5 bubble wrap`` is transparent (rough to the touch,
little visible texture) and ``16 printed tatami`` is a print (strong visible
texture, flat to the touch).

Units: lengths in mm, stiffness in N/mm, friction coefficients unitless,
appearance parameters in [0, 1].
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

# The paper's failure cases, by catalogue number: (name, the property the
# looks mislead about, why).
DECEPTIVE = {
    5: ("bubble wrap", "roughness",
        "transparent: rough to the touch, little visible texture"),
    16: ("printed tatami", "roughness",
         "a print: strong visible texture, flat to the touch"),
}

# Relief families, each a generator in `vtl.data.simulation`.
FAMILIES = (
    "loops",  # pile of yarn loops: carpets, towels, mops
    "fibres",  # free fibres on a clumpy base: fur, fleece, plush
    "weave",  # woven yarns over and under: mats, fine cloth
    "knit",  # rows of V-shaped stitches: knitted hats
    "dots",  # raised dots, domes or diamonds on a lattice: covers, gloves, foam
    "pores",  # open cells: sponges
    "ribs",  # parallel ridges: corduroy, rowed carpet
    "smooth",  # glossy plastic, at most a faint emboss
)


@dataclasses.dataclass(frozen=True)
class Relief:
  """The height field's structure.

  Attributes:
    family: one of `FAMILIES`.
    period: repeat of the family's structure, in mm (loop spacing, stitch
      width, dot spacing, pore size, rib spacing...).
    amplitude: height of that structure, in mm.
    fibres: height of free fibres on top, in mm (0 for none); fibres are
      thinner than the sensor can resolve, so they are seen, hardly felt.
    fibre_length: length of those fibres, in mm.
    curl: 0 for straight fibres along one direction, 1 for random directions.
    shape: family-specific variant ("round", "diamond", "hex" for dots).
    jitter: irregularity of the lattice, as a fraction of the period.
    orientation: angle of the structure to the stroke, in degrees (0: ribs
      run across the stroke).
  """
  family: str
  period: float
  amplitude: float
  fibres: float = 0.0
  fibre_length: float = 2.0
  curl: float = 0.5
  shape: str = "round"
  jitter: float = 0.2
  orientation: float = 0.0


@dataclasses.dataclass(frozen=True)
class Appearance:
  """How a material looks beyond its relief.

  Attributes:
    color: base colour as (hue in [0, 1), saturation, value).
    hue_variation: patches of other hues at the same brightness (a nuisance
      that edge extraction must remove).
    mottle: patches of brighter and darker yarn or foam.
    gloss: strength of specular highlights.
    transparency: how much of the plate behind shows through the relief.
    print: a printed pattern, "" for none or "tatami".
    print_color: hue of printed dots or lines, for materials with a print
      colour (the yellow dots of work gloves), or None.
  """
  color: tuple[float, float, float]
  hue_variation: float = 0.1
  mottle: float = 0.1
  gloss: float = 0.1
  transparency: float = 0.0
  print: str = ""
  print_color: float | None = None


@dataclasses.dataclass(frozen=True)
class Material:
  """A simulated material.

  Attributes:
    id: material number (1-25 in the default catalogue, as in PFN-VT).
    name: its name.
    relief: the height field's structure.
    stiffness: contact stiffness of the surface under the sensor pad, in N/mm;
      the 5 N press indents it by 5 / stiffness mm, and a soft surface smooths
      the relief the taxels feel.
    friction_static: static friction coefficient against the sensor's cover.
    friction_kinetic: kinetic friction coefficient (below the static one).
    appearance: gloss, colour, print, transparency.
  """
  id: int
  name: str
  relief: Relief
  stiffness: float
  friction_static: float
  friction_kinetic: float
  appearance: Appearance

  def __post_init__(self):
    if self.relief.family not in FAMILIES:
      raise ValueError(f"material {self.id} has unknown family "
                       f"{self.relief.family!r}; choose one of {FAMILIES}")
    if not 0 < self.friction_kinetic <= self.friction_static:
      raise ValueError(f"material {self.id}: need 0 < kinetic <= static "
                       "friction")
    if self.stiffness <= 0 or self.relief.period <= 0:
      raise ValueError(f"material {self.id}: stiffness and period must be > 0")


def _m(id_, name, relief, stiffness, mu_s, mu_k, appearance):
  return Material(id_, name, relief, stiffness, mu_s, mu_k, appearance)


R, A = Relief, Appearance

# The 25 materials of PFN-VT, by number. 1-15 are the paper's known materials,
# 16-25 its unknown ones.
CATALOGUE: tuple[Material, ...] = (
    _m(1, "table cover", R("dots", 6.0, 0.25, shape="diamond", jitter=0.0),
       25.0, 0.35, 0.26, A((0.42, 0.55, 0.55), gloss=0.85, mottle=0.03)),
    _m(2, "fur scarf", R("fibres", 4.0, 0.25, fibres=0.35, fibre_length=4.0,
                         curl=0.3, orientation=20), 0.45, 0.88, 0.70,
       A((0.6, 0.1, 0.2), gloss=0.25, mottle=0.15)),
    _m(3, "washing towel", R("loops", 1.8, 0.35, fibres=0.10), 1.2, 1.00, 0.80,
       A((0.35, 0.08, 0.7), mottle=0.08)),
    _m(4, "carpet #1", R("loops", 3.0, 0.80, fibres=0.15), 5.0, 1.05, 0.85,
       A((0.12, 0.15, 0.75), mottle=0.12)),
    _m(5, "bubble wrap", R("dots", 5.0, 1.20, shape="hex", jitter=0.0), 2.5,
       0.45, 0.34, A((0.55, 0.05, 0.85), gloss=0.9, transparency=0.9,
                     mottle=0.0, hue_variation=0.0)),
    _m(6, "fleece scarf", R("fibres", 3.0, 0.20, fibres=0.25, fibre_length=1.5,
                            curl=0.9), 0.7, 0.95, 0.76,
       A((0.62, 0.05, 0.45), mottle=0.1)),
    _m(7, "knit hat #1", R("knit", 3.5, 0.70, fibres=0.12), 1.5, 1.10, 0.88,
       A((0.6, 0.05, 0.5), mottle=0.12)),
    _m(8, "body towel #1", R("loops", 2.2, 0.50, fibres=0.08, shape="long"),
       1.0, 1.00, 0.78, A((0.3, 0.05, 0.55), mottle=0.1)),
    _m(9, "body towel #2", R("weave", 1.4, 0.15, fibres=0.05), 1.8, 0.80, 0.64,
       A((0.3, 0.05, 0.6), mottle=0.05)),
    _m(10, "carpet #2", R("loops", 4.5, 1.30, fibres=0.20), 7.0, 1.10, 0.90,
       A((0.1, 0.3, 0.65), mottle=0.18)),
    _m(11, "work gloves", R("dots", 5.0, 0.50, fibres=0.05, shape="round"),
       4.0, 0.90, 0.72, A((0.6, 0.05, 0.75), print_color=0.15, mottle=0.05)),
    _m(12, "knit hat #2", R("knit", 4.5, 0.90, fibres=0.25, curl=0.8), 1.2,
       1.00, 0.80, A((0.6, 0.03, 0.45), mottle=0.15)),
    _m(13, "toilet mat #1", R("fibres", 5.0, 0.12, fibres=0.18,
                              fibre_length=1.0, curl=0.7), 0.6, 0.85, 0.70,
       A((0.45, 0.1, 0.6), mottle=0.06)),
    _m(14, "floor mat", R("weave", 5.5, 0.60, shape="basket"), 12.0, 0.45,
       0.36, A((0.12, 0.25, 0.7), gloss=0.6, mottle=0.08)),
    _m(15, "sponge #1", R("pores", 0.9, 0.25), 0.40, 0.80, 0.65,
       A((0.5, 0.05, 0.55), mottle=0.05, gloss=0.05)),
    _m(16, "printed tatami", R("smooth", 8.0, 0.01), 20.0, 0.50, 0.40,
       A((0.2, 0.3, 0.7), gloss=0.3, print="tatami", mottle=0.0)),
    _m(17, "cushion #1", R("pores", 1.6, 0.20, fibres=0.12, fibre_length=0.8,
                           curl=1.0), 0.8, 0.85, 0.68,
       A((0.6, 0.05, 0.6), mottle=0.05)),
    _m(18, "mop", R("loops", 4.0, 0.90, fibres=0.20, shape="long",
                    jitter=0.35), 0.9, 1.00, 0.80,
       A((0.1, 0.05, 0.45), mottle=0.15)),
    _m(19, "toilet mat #2", R("fibres", 6.0, 0.45, fibres=0.50,
                              fibre_length=6.0, curl=0.2, orientation=-30),
       0.35, 0.90, 0.72, A((0.05, 0.35, 0.8), mottle=0.2, hue_variation=0.3)),
    _m(20, "fleece socks", R("fibres", 3.5, 0.25, fibres=0.22,
                             fibre_length=1.2, curl=0.9), 1.0, 0.95, 0.77,
       A((0.6, 0.05, 0.4), mottle=0.1)),
    _m(21, "cushion #2", R("dots", 2.5, 0.40, shape="hex", jitter=0.3), 0.6,
       0.70, 0.56, A((0.6, 0.02, 0.6), mottle=0.05)),
    _m(22, "carpet #3", R("ribs", 5.0, 0.90, fibres=0.18), 6.0, 1.00, 0.82,
       A((0.1, 0.2, 0.6), mottle=0.1)),
    _m(23, "fleece mat", R("fibres", 4.0, 0.35, fibres=0.30,
                           fibre_length=2.0, curl=0.8), 0.5, 0.90, 0.73,
       A((0.6, 0.03, 0.5), mottle=0.12)),
    _m(24, "carpet #4", R("loops", 3.8, 1.10, fibres=0.15), 6.5, 1.05, 0.86,
       A((0.6, 0.05, 0.25), mottle=0.1)),
    _m(25, "sponge #2", R("pores", 1.3, 0.35), 0.30, 0.75, 0.60,
       A((0.15, 0.45, 0.7), mottle=0.08, gloss=0.05)),
)


def random_material(id_: int, seed: int | Sequence[int]) -> Material:
  """A material of a random family with physically consistent parameters.

  Used beyond the 25 catalogue materials. Gloss falls with friction and
  fibres rise with softness, each with spread.
  """
  rng = np.random.default_rng(seed)
  family = str(rng.choice([f for f in FAMILIES]))
  log_stiffness = rng.uniform(np.log10(0.3), np.log10(25.0))
  stiffness = float(10 ** log_stiffness)
  softness = 1 - (log_stiffness - np.log10(0.3)) / (np.log10(25) - np.log10(0.3))
  period = {"pores": rng.uniform(0.8, 1.6), "smooth": rng.uniform(4, 10)}.get(
      family, rng.uniform(1.8, 5.5))
  amplitude = (rng.uniform(0.005, 0.1) if family == "smooth"
               else rng.uniform(0.15, 1.2))
  fibres = float(np.clip(0.4 * softness + rng.normal(0, 0.08), 0, 0.5))
  friction_static = float(rng.uniform(0.35, 1.1))
  gloss = float(np.clip(1.2 - friction_static + rng.normal(0, 0.15), 0, 0.9))
  relief = Relief(family, float(period), float(amplitude), fibres=fibres,
                  fibre_length=float(rng.uniform(0.8, 5.0)),
                  curl=float(rng.uniform(0, 1)),
                  shape=str(rng.choice(["round", "hex", "diamond"])),
                  jitter=float(rng.uniform(0, 0.35)),
                  orientation=float(rng.uniform(-45, 45)))
  appearance = Appearance(
      color=(float(rng.uniform()), float(rng.uniform(0, 0.6)),
             float(rng.uniform(0.25, 0.85))),
      hue_variation=float(rng.uniform(0, 0.3)),
      mottle=float(rng.uniform(0, 0.2)), gloss=gloss)
  return Material(id_, f"random #{id_}", relief, stiffness, friction_static,
                  friction_static * float(rng.uniform(0.7, 0.9)), appearance)


def materials(num_materials: int = 25, seed: int = 0) -> tuple[Material, ...]:
  """The first `num_materials` of the catalogue, then seeded random ones."""
  if num_materials < 1:
    raise ValueError(f"num_materials must be >= 1, got {num_materials}")
  extra = [random_material(i, (seed, i))
           for i in range(len(CATALOGUE) + 1, num_materials + 1)]
  return (CATALOGUE + tuple(extra))[:num_materials]

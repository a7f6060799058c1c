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

from vtl import metrics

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


# Random materials' parameters per family: period and amplitude (mm), free
# fibres (mm), stiffness (N/mm, drawn log-uniform) and relief shapes. Each
# range spans the catalogue's materials of that family with a margin, so a
# random world is no easier to see into than the catalogue.
FAMILY_RANGES = {
    "loops": dict(period=(1.5, 5.0), amplitude=(0.3, 1.4),
                  fibres=(0.05, 0.25), stiffness=(0.6, 10.0),
                  shapes=("round", "long")),
    "fibres": dict(period=(2.5, 7.0), amplitude=(0.1, 0.5),
                   fibres=(0.15, 0.55), stiffness=(0.3, 2.0),
                   shapes=("round",)),
    "weave": dict(period=(1.2, 6.0), amplitude=(0.12, 0.7), fibres=(0.0, 0.1),
                  stiffness=(0.8, 15.0), shapes=("round", "basket")),
    "knit": dict(period=(3.0, 5.0), amplitude=(0.5, 1.0), fibres=(0.05, 0.3),
                 stiffness=(0.8, 3.0), shapes=("round",)),
    "dots": dict(period=(2.0, 6.5), amplitude=(0.2, 1.3), fibres=(0.0, 0.08),
                 stiffness=(0.5, 30.0), shapes=("round", "hex", "diamond")),
    "pores": dict(period=(0.8, 1.8), amplitude=(0.15, 0.4), fibres=(0.0, 0.15),
                  stiffness=(0.25, 1.2), shapes=("round",)),
    "ribs": dict(period=(2.0, 6.0), amplitude=(0.3, 1.0), fibres=(0.05, 0.25),
                 stiffness=(1.0, 12.0), shapes=("round",)),
    "smooth": dict(period=(4.0, 10.0), amplitude=(0.005, 0.1),
                   fibres=(0.0, 0.0), stiffness=(3.0, 30.0),
                   shapes=("round",)),
}
# The catalogue's rate of deceptive materials (2 of 25), split between its
# two kinds; and of printed grip dots (1 of its 4 dotted materials).
TRANSPARENT_RATE = PRINTED_RATE = 0.04
PRINT_COLOR_RATE = 0.25
# Random materials whose stiffness is drawn regardless of their family.
ANY_STIFFNESS_RATE = 0.3


def _transparent(rng: np.random.Generator, id_: int) -> Material:
  """Like bubble wrap: raised clear domes, glossy, rough to the touch."""
  relief = Relief("dots", float(rng.uniform(3.0, 6.0)),
                  float(rng.uniform(0.6, 1.3)),
                  shape=str(rng.choice(["hex", "round"])), jitter=0.0,
                  orientation=float(rng.uniform(-45, 45)))
  mu = float(rng.uniform(0.35, 0.6))
  look = Appearance((float(rng.uniform()), float(rng.uniform(0, 0.1)),
                     float(rng.uniform(0.7, 0.9))), hue_variation=0.0,
                    mottle=0.0, gloss=float(rng.uniform(0.8, 0.9)),
                    transparency=float(rng.uniform(0.75, 0.95)))
  return Material(id_, f"random #{id_} (transparent)", relief,
                  float(np.exp(rng.uniform(np.log(1.5), np.log(5.0)))), mu,
                  mu * float(rng.uniform(0.7, 0.9)), look)


def _printed(rng: np.random.Generator, id_: int) -> Material:
  """Like printed tatami: a woven pattern printed on a flat, hard sheet."""
  relief = Relief("smooth", float(rng.uniform(6.0, 10.0)),
                  float(rng.uniform(0.005, 0.02)))
  mu = float(rng.uniform(0.4, 0.6))
  look = Appearance((float(rng.uniform(0.05, 0.25)),
                     float(rng.uniform(0.2, 0.45)),
                     float(rng.uniform(0.55, 0.8))), mottle=0.0,
                    gloss=float(rng.uniform(0.2, 0.4)), print="tatami")
  return Material(id_, f"random #{id_} (printed)", relief,
                  float(np.exp(rng.uniform(np.log(8.0), np.log(30.0)))), mu,
                  mu * float(rng.uniform(0.7, 0.9)), look)


def random_material(id_: int, seed: int | Sequence[int]) -> Material:
  """A seeded random material, drawn to resemble the catalogue.

  Used beyond the 25 catalogue materials. The family is uniform; each
  parameter is drawn within `FAMILY_RANGES` (which span the catalogue's), so
  the family's look carries about as much of the feel as in the catalogue.
  Gloss falls with friction and fibres come with soft families, each with
  the catalogue's spread (Spearman rho about -0.4 and -0.3; see
  `world_statistics` and docs/data.md). Transparent and printed materials,
  whose looks mislead about their relief, come at the catalogue's rate.
  """
  rng = np.random.default_rng(seed)
  kind = rng.uniform()
  if kind < TRANSPARENT_RATE:
    return _transparent(rng, id_)
  if kind < TRANSPARENT_RATE + PRINTED_RATE:
    return _printed(rng, id_)
  family = str(rng.choice(FAMILIES))
  ranges = FAMILY_RANGES[family]
  uniform = lambda bounds: float(rng.uniform(*bounds))  # noqa: E731
  # Some materials are stiffer or softer than their family suggests (a
  # knit over foam, a carpet on a rubber back), which keeps the family's look
  # from telling hardness more reliably than in the catalogue.
  stiffness_range = (ranges["stiffness"] if rng.uniform() >= ANY_STIFFNESS_RATE
                     else (0.25, 30.0))
  stiffness = float(np.exp(rng.uniform(*np.log(stiffness_range))))
  friction_static = uniform((0.3, 1.15))
  gloss = float(np.clip(0.75 - 0.5 * (friction_static - 0.3) / 0.85
                        + rng.normal(0, 0.3), 0.0, 0.9))
  relief = Relief(family, uniform(ranges["period"]),
                  uniform(ranges["amplitude"]),
                  fibres=uniform(ranges["fibres"]),
                  fibre_length=uniform((0.8, 6.5)), curl=uniform((0, 1)),
                  shape=str(rng.choice(ranges["shapes"])),
                  jitter=uniform((0, 0.35)),
                  orientation=uniform((-45, 45)))
  print_color = (uniform((0, 1)) if family == "dots"
                 and rng.uniform() < PRINT_COLOR_RATE else None)
  appearance = Appearance(
      color=(uniform((0, 1)), uniform((0, 0.5)), uniform((0.2, 0.85))),
      hue_variation=uniform((0, 0.3)), mottle=uniform((0, 0.2)), gloss=gloss,
      print_color=print_color)
  return Material(id_, f"random #{id_}", relief, stiffness, friction_static,
                  friction_static * uniform((0.7, 0.9)), appearance)


def materials(num_materials: int = 25, seed: int = 0) -> tuple[Material, ...]:
  """The first `num_materials` of the catalogue, then seeded random ones."""
  if num_materials < 1:
    raise ValueError(f"num_materials must be >= 1, got {num_materials}")
  extra = [random_material(i, (seed, i))
           for i in range(len(CATALOGUE) + 1, num_materials + 1)]
  return (CATALOGUE + tuple(extra))[:num_materials]


# The numeric fields `with_parameter` changes, by the part that holds them.
PARAMETERS = {
    "relief": ("period", "amplitude", "fibres", "fibre_length", "curl",
               "jitter", "orientation"),
    "appearance": ("hue_variation", "mottle", "gloss", "transparency"),
    "material": ("stiffness", "friction_static", "friction_kinetic"),
}


def parameter_part(name: str) -> str:
  """Which part of a material (`PARAMETERS`' key) holds parameter `name`.

  Raises:
    ValueError: `name` is none of `PARAMETERS`, naming them.
  """
  for part, names in PARAMETERS.items():
    if name in names:
      return part
  raise ValueError(f"unknown material parameter {name!r}; choose one of "
                   + ", ".join(n for names in PARAMETERS.values()
                               for n in names))


def with_parameter(material: Material, name: str, value: float,
                   relative: bool = False) -> Material:
  """`material` with one numeric parameter (`PARAMETERS`) set to `value`, or
  scaled by it (`relative`); everything else, its id included, kept.

  Raises:
    ValueError: an unknown parameter, a value that is not finite, or one
      the material refuses (a friction or stiffness that is not positive).
  """
  part = parameter_part(name)
  if not np.isfinite(value):
    raise ValueError(f"{name} must be finite, got {value}")
  holder = material if part == "material" else getattr(material, part)
  value = float(value) * (getattr(holder, name) if relative else 1.0)
  changed = dataclasses.replace(holder, **{name: value})
  return (changed if part == "material"
          else dataclasses.replace(material, **{part: changed}))


# Appearance-feel links `world_statistics` measures: (appearance parameter,
# property, whether the property is compared in log space).
LINKS = (("gloss", "friction_static", False), ("fibres", "stiffness", True))


def _parameters(material: Material) -> dict[str, float | str | bool]:
  relief, look = material.relief, material.appearance
  return dict(family=relief.family, period=relief.period,
              amplitude=relief.amplitude, fibres=relief.fibres,
              fibre_length=relief.fibre_length, stiffness=material.stiffness,
              friction_static=material.friction_static, gloss=look.gloss,
              transparency=look.transparency, shape=relief.shape,
              printed=bool(look.print), deceptive=bool(
                  look.print or look.transparency > 0.5))


def world_statistics(world: Sequence[Material]) -> dict:
  """How a set of materials' looks follow their feel, and what they span.

  Returns a JSON-able dict: ``links`` (Spearman rho of each of `LINKS`),
  ``ranges`` (min and max of each numeric parameter, per family and over
  all), ``shapes`` (per family), and the fraction of ``deceptive``
  (transparent or printed) materials.
  """
  rows = [_parameters(m) for m in world]
  column = lambda k, rs=rows: np.array([r[k] for r in rs], np.float64)  # noqa: E731
  links = {}
  for look, feel, log in LINKS:
    values = column(feel)
    links[f"{look}-{'log ' if log else ''}{feel}"] = round(
        metrics.spearman(column(look), np.log(values) if log else values), 3)
  numeric = ("period", "amplitude", "fibres", "fibre_length", "stiffness",
             "friction_static", "gloss", "transparency")
  ranges = {}
  for family in ("all",) + FAMILIES:
    chosen = [r for r in rows if family in ("all", r["family"])]
    if chosen:
      ranges[family] = {k: [round(float(column(k, chosen).min()), 3),
                            round(float(column(k, chosen).max()), 3)]
                        for k in numeric}
  shapes = {f: sorted({r["shape"] for r in rows if r["family"] == f})
            for f in FAMILIES if any(r["family"] == f for r in rows)}
  return dict(materials=len(rows), links=links, ranges=ranges, shapes=shapes,
              deceptive=round(float(column("deceptive").mean()), 3),
              printed=round(float(column("printed").mean()), 3))

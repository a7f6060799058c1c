"""Config helpers: big_vision style config arguments, config files, JSON
round trips, diffs, and sweep configs.

A config file's ``get_config(arg)`` receives the text after the colon of
``--config configs/paper.py:dataset=synthetic_vt,seeds=8``; `parse_arg`
turns it into typed values, rejecting names the file does not offer.
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import pathlib
import types
from collections.abc import Mapping, Sequence
from typing import Any

import ml_collections

from vtl import defaults
from vtl import errors


def parse_arg(arg: str | None, **defaults: Any) -> ml_collections.ConfigDict:
  """Parses ``"a=1,b=foo,flag"`` into the types of `defaults`.

  A bare name sets a boolean to True. Values take the type of their default
  (int, float, bool or str).

  Raises:
    ValueError: for a name not in `defaults` or a value of the wrong type.
  """
  values = dict(defaults)
  for item in filter(None, (arg or "").split(",")):
    name, sep, text = item.partition("=")
    name = name.strip()
    if name not in defaults:
      raise ValueError(f"unknown config argument {name!r}; this config takes "
                       f"{sorted(defaults)}")
    default = defaults[name]
    if not sep:
      if not isinstance(default, bool):
        raise ValueError(f"config argument {name!r} needs a value, e.g. "
                         f"{name}={default}")
      values[name] = True
      continue
    text = text.strip()
    try:
      if isinstance(default, bool):
        if text.lower() not in ("true", "false", "1", "0"):
          raise ValueError(text)
        values[name] = text.lower() in ("true", "1")
      elif isinstance(default, int):
        values[name] = int(text)
      elif isinstance(default, float):
        values[name] = float(text)
      else:
        values[name] = text
    except ValueError:
      raise ValueError(f"config argument {name}={text!r} must be a "
                       f"{type(default).__name__}") from None
  return ml_collections.ConfigDict(values)


def to_dict(config: ml_collections.ConfigDict | Mapping) -> dict:
  """A plain nested dict (tuples become lists, as in JSON)."""
  plain = config.to_dict() if hasattr(config, "to_dict") else dict(config)
  return json.loads(json.dumps(plain))


def to_json(config: ml_collections.ConfigDict | Mapping) -> str:
  return json.dumps(to_dict(config), indent=2, sort_keys=True)


def flatten(tree: Mapping, prefix: str = "") -> dict[str, Any]:
  """{"a": {"b": 1}} -> {"a.b": 1}."""
  flat = {}
  for key, value in tree.items():
    name = f"{prefix}{key}"
    if isinstance(value, Mapping):
      flat.update(flatten(value, name + "."))
    else:
      flat[name] = value
  return flat


def differences(old: Mapping, new: Mapping,
                ignore: Sequence[str] = ()) -> list[str]:
  """Dotted fields whose values differ, e.g. ``["train.epochs: 5 -> 8"]``,
  but those in `ignore`."""
  a, b = flatten(to_dict(old)), flatten(to_dict(new))
  missing = object()
  return [f"{k}: {a.get(k, '<absent>')!r} -> {b.get(k, '<absent>')!r}"
          for k in sorted(set(a) | set(b))
          if a.get(k, missing) != b.get(k, missing) and k not in ignore]


def added_at_default(old: Mapping, new: Mapping) -> list[str]:
  """Dotted fields of `new` that `old` lacks and whose value in `new` is
  their default (`defaults.run_config`, the model section of `new`'s
  model): a field added to vtl since `old` was written, which changes
  nothing about a run of `old`."""
  a, b = flatten(to_dict(old)), flatten(to_dict(new))
  reference = defaults.run_config()
  if b.get("model.name") in defaults.MODELS:
    reference.model = defaults.model_config(b["model.name"])
  reference = flatten(to_dict(reference))
  missing = object()
  return sorted(k for k in set(b) - set(a)
                if reference.get(k, missing) == b[k])


def config_module(path: str | os.PathLike) -> types.ModuleType:
  """Imports a config file by path (configs are files, not a package)."""
  path = pathlib.Path(path)
  if not path.is_file():
    raise FileNotFoundError(f"no config file {path}")
  if path.suffix != ".py":
    raise errors.ConfigError(
        f"{path} is not a config file: a config is a Python file with "
        "get_config(), e.g. configs/default.py")
  name = f"vtl_config_{path.stem}_{abs(hash(str(path.resolve())))}"
  spec = importlib.util.spec_from_file_location(name, path)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  return module


def sibling(file: str, name: str) -> types.ModuleType:
  """The config `name` next to `file`, so a config can derive from another."""
  return config_module(pathlib.Path(file).resolve().parent / f"{name}.py")


def load_config(spec: str) -> ml_collections.ConfigDict:
  """``"configs/default.py:seeds=3"`` -> that file's ``get_config("seeds=3")``.

  The same as ``--config`` of ``python -m vtl.main``, for notebooks and
  tests; or a run's resolved ``config.json`` (no argument), the config it
  was trained with.
  """
  path, _, arg = spec.partition(":")
  if path.endswith(".json") and not arg and pathlib.Path(path).is_file():
    return ml_collections.ConfigDict(json.loads(pathlib.Path(path).read_text()))
  return config_module(path).get_config(arg or None)


def apply_overrides(config: ml_collections.ConfigDict,
                    overrides: Sequence[str]) -> ml_collections.ConfigDict:
  """Sets each ``"dotted.field=value"`` of `overrides` on `config` (in place;
  returned), the value read as a Python literal where it is one (``3``,
  ``1e-3``, ``('pca',)``), else as a string: what ``--config.FIELD=VALUE``
  does for ``python -m vtl.main``, for commands that take a config spec.

  Raises:
    vtl.errors.ConfigError: an override without ``=``, a field the config
      does not have, or a value of the wrong type.
  """
  import ast  # noqa: PLC0415
  for override in overrides:
    field, sep, text = override.partition("=")
    if not sep or not field:
      raise errors.ConfigError(f"override {override!r} is not FIELD=VALUE, "
                               "e.g. data.split.seed=1")
    try:
      value = ast.literal_eval(text)
    except (ValueError, SyntaxError):
      value = text
    *parents, name = field.split(".")
    node = config
    try:
      for parent in parents:
        node = node[parent]
      if name not in node:
        raise KeyError(name)
      node[name] = value
    except (KeyError, TypeError, AttributeError) as error:
      raise errors.ConfigError(
          f"cannot set {field}={text}: {error!s}; the config's fields are "
          f"{sorted(flatten(to_dict(config)))}") from None
  return config


def sweep_config(base: str, axes: Mapping[str, Any], kind: str = "product",
                 headline: Sequence[str] = ("validation/loss", "unknown/loss"),
                 study_x: str = "", study_figure: str = "study.png"
                 ) -> ml_collections.ConfigDict:
  """A sweep config: what `vtl.sweep.expand` turns into runs.

  Args:
    base: a main-job config file with its arguments, e.g.
      ``"/path/configs/default.py:epochs=10"``.
    axes: the swept fields nested as in the config, each leaf a tuple of
      values, e.g. ``{"model": {"latent_dim": (2, 4, 8)}}``; they are taken
      in the order of their dotted names (a ConfigDict sorts its fields),
      the last varying fastest in a product.
    kind: "product" (every combination) or "zip" (the i-th values together).
    headline: summary paths plotted per point (each with "mean" and "std").
    study_x, study_figure: a swept field to plot the held-out scores of
      every model against, and the figure's name.
  """
  config = ml_collections.ConfigDict()
  # The main job's config file that every point starts from, with arguments.
  config.base = base
  # "product": every combination of the axes' values; "zip": i-th with i-th.
  config.kind = kind
  # The swept fields, nested as in the base config, each with its values.
  config.axes = ml_collections.ConfigDict(axes)
  # Summary paths drawn per point, e.g. "validation/loss" (its mean and std).
  config.headline = tuple(headline)
  # A numeric swept field to plot every model's held-out scores against
  # (`vtl.plots.study`), and the figure's file name; "" for none.
  config.study_x = study_x
  config.study_figure = study_figure
  return config


# Every numeric field a run's config must keep in range: (dotted field, kind,
# low, high), bounds inclusive, None for no bound; kind "int", "float"
# (finite) or "positive" (finite and > 0). `validate` checks them before anything runs.
FIELD_RANGES = (
    ("seed", "int", 0, None),
    ("seeds", "int", 1, None),
    ("data.validation_trials", "int", 0, None),
    ("data.test_trials", "int", 0, None),
    ("data.split.count", "int", 1, None),
    ("data.split.num_known", "int", 1, None),
    ("data.split.seed", "int", 0, None),
    ("data.split.num_unknown", "int", 0, None),
    ("data.split.held_out_sets", "int", 1, None),
    ("data.crops.num_crops", "int", 1, None),
    ("data.crops.size", "int", 8, None),
    ("data.crops.max_rotation", "float", 0.0, 180.0),
    ("data.crops.resize", "int", 0, None),
    ("data.crops.seed", "int", 0, None),
    ("data.edges.blur_sigma", "float", 0.0, None),
    ("data.tactile.calibration_steps", "int", 1, None),
    ("data.tactile.length", "int", 1, None),
    ("model.image_size", "int", 8, None),
    ("model.image_channels", "int", 1, 4),
    ("model.latent_dim", "int", 1, None),
    ("train.epochs", "int", 1, None),
    ("train.batch_size", "int", 1, None),
    ("train.learning_rate", "positive", None, 10.0),
    ("train.warmup_steps", "int", 0, None),
    ("train.latent_decorrelation", "float", 0.0, None),
    ("train.spectral_loss", "float", 0.0, None),
    ("train.eval_every", "int", 1, None),
    ("train.checkpoint_every", "int", 1, None),
    ("train.keep_checkpoints", "int", 1, None),
    ("train.eval_chunk", "int", 1, None),
    ("train.member_group", "int", 0, None),
    ("evaluation.classification_epochs", "int", 0, None),
    ("evaluation.classification_batch_size", "int", 1, None),
    ("evaluation.permutations", "int", 1, None),
    ("evaluation.permutation_seed", "int", 0, None),
    ("evaluation.retrieval_k", "int", 1, None),
    ("evaluation.supervised_folds", "int", 2, None),
    ("evaluation.supervised_epochs", "int", 0, None),
    ("evaluation.distilled_components", "int", 0, None),
    ("evaluation.supervised_refits", "int", 1, None),
    ("train.key_stream", "int", 0, None),
)

# Fields that take one of a few names.
FIELD_CHOICES = (
    ("train.lr_schedule", ("constant", "cosine")),
    ("train.augment", defaults.AUGMENTATIONS),
    ("evaluation.supervised_augment", defaults.AUGMENTATIONS),
    ("model.tactile_target", defaults.TACTILE_TARGETS),
    ("train.target_average", defaults.TARGET_AVERAGES),
    ("train.channel_weighting", defaults.CHANNEL_WEIGHTINGS),
    ("train.regression_target", defaults.REGRESSION_TARGETS),
    ("evaluation.supervised_criterion", defaults.SUPERVISED_CRITERIA),
    ("evaluation.distilled_criterion", defaults.SUPERVISED_CRITERIA),
    ("evaluation.distilled_target", defaults.DISTILLED_TARGETS),
    ("evaluation.distilled_proxy_hardness", defaults.PROXY_HARDNESS_READINGS),
    ("evaluation.distilled_proxy_trials", defaults.PROXY_TRIALS),
    ("train.regression_proxy_hardness", defaults.PROXY_HARDNESS_READINGS),
    ("train.regression_proxy_trials", defaults.PROXY_TRIALS),
    ("evaluation.distilled_proxy_relief", defaults.PROXY_RELIEF_READINGS),
    ("train.regression_proxy_relief", defaults.PROXY_RELIEF_READINGS),
    ("model.encoder_pooling", defaults.ENCODER_POOLINGS),
)


def _range_text(kind: str, low: float | None, high: float | None) -> str:
  what = "an integer" if kind == "int" else "a finite number"
  if kind == "positive":
    what, low = "a finite number > 0", None
    if high is not None:
      return f"{what} and <= {high}"
  if low is not None and high is not None:
    return f"{what} in [{low}, {high}]"
  if low is not None:
    return f"{what} >= {low}"
  return f"{what} <= {high}" if high is not None else what


def _out_of_range(value: Any, kind: str, low: float | None,
                  high: float | None) -> bool:
  if isinstance(value, bool) or not isinstance(value, (int, float)):
    return True
  if kind == "int" and not float(value).is_integer():
    return True
  if not math.isfinite(value) or (kind == "positive" and value <= 0):
    return True
  return (low is not None and value < low) or (high is not None
                                                and value > high)


def validate(config: ml_collections.ConfigDict | Mapping) -> None:
  """Refuses a run's config with a field out of its range (`FIELD_RANGES`),
  before anything trains, loads or writes. Every entry point calls it; the
  checks against the data follow in `vtl.train.check_config`.

  Raises:
    vtl.errors.ConfigError: naming each bad field, its value and its range.
  """
  flat = flatten(to_dict(config))
  bad = []
  for field, kind, low, high in FIELD_RANGES:
    if field not in flat:
      continue  # a section this config's model or dataset does not have
    value = flat[field]
    if _out_of_range(value, kind, low, high):
      bad.append(f"{field}={value!r}: must be {_range_text(kind, low, high)}")
  # Lists of candidates: the probe's penalties, the supervised ceiling's grid.
  # A run written before the ceiling existed has no grid: nothing to check.
  for field, kind, what, missing in (
      ("evaluation.probe_alphas", "positive", "numbers > 0", ()),
      ("evaluation.supervised_learning_rates", "positive", "numbers > 0",
       (1.0,)),
      ("evaluation.supervised_weight_decays", "float", "finite numbers >= 0",
       (0.0,))):
    values = flat.get(field, missing)
    if not values or any(_out_of_range(v, kind, 0.0, None) for v in values):
      bad.append(f"{field}={values!r}: must be a non-empty list of {what}")
  for field, choices in FIELD_CHOICES:
    if field in flat and flat[field] not in choices:
      bad.append(f"{field}={flat[field]!r}: must be one of "
                 + ", ".join(map(repr, choices)))
  if "data.edges.operator" in flat:
    try:
      operators = defaults.edge_operators(flat["data.edges.operator"])
    except ValueError as e:
      bad.append(f"data.edges.operator={flat['data.edges.operator']!r}: {e}")
    else:
      channels = flat.get("model.image_channels", 1)
      if channels != len(operators):
        bad.append(f"model.image_channels={channels!r}: must be "
                   f"{len(operators)}, a channel per operator of "
                   f"data.edges.operator={flat['data.edges.operator']!r}")
  # Channels of a tactile target the code is built from: its own names;
  # the proxies the proxies' code keeps: theirs.
  for field, target, relief in (
      ("evaluation.distilled_channels", flat.get("model.tactile_target"),
       None),
      ("evaluation.distilled_proxies", defaults.PROXIES,
       flat.get("evaluation.distilled_proxy_relief", "product")),
      ("train.regression_channels", flat.get("train.regression_target"),
       flat.get("train.regression_proxy_relief", "product"))):
    names = (defaults.proxy_names(relief)
             if target == defaults.PROXIES
             and relief in defaults.PROXY_RELIEF_READINGS
             else defaults.TARGET_CHANNELS.get(target))
    values = tuple(flat.get(field, ()))
    if names and any(v not in names for v in values):
      bad.append(f"{field}={values!r}: must name channels of the "
                 f"{target!r} target, of {list(names)}")
  # A weight per regression target: the distilled encoder's per kept proxy,
  # a regression model's per output.
  for field, size in (
      ("evaluation.distilled_proxy_weights",
       len(flat.get("evaluation.distilled_proxies", ()))
       or defaults.PROXY_CODE_SIZE),
      ("train.regression_weights",
       flat.get("model.num_targets")
       if flat.get("model.name") == "regression" else None)):
    values = tuple(flat.get(field, ()))
    if values and (any(_out_of_range(v, "positive", None, None)
                       for v in values)
                   or (size is not None and len(values) != size)):
      what = f"{size} " if size is not None else ""
      bad.append(f"{field}={values!r}: must be empty (all 1) or {what}"
                 "finite numbers > 0, one per target")
  # Refits are averaged output by output; a distilled code wider than its
  # units has the units as its latents, which refits do not share.
  refits = flat.get("evaluation.supervised_refits", 1)
  units = flat.get("model.latent_dim", 1)
  components = ((len(flat.get("evaluation.distilled_proxies", ()))
                 or defaults.PROXY_CODE_SIZE)
                if flat.get("evaluation.distilled_target") == defaults.PROXIES
                else flat.get("evaluation.distilled_components", 0) or units)
  if (all(isinstance(v, int) for v in (refits, units, components))
      and refits > 1 and components > units
      and "distilled" in tuple(flat.get("evaluation.baselines", ()))):
    bad.append(f"evaluation.supervised_refits={refits!r}: the distilled "
               f"encoder of evaluation.distilled_components={components} > "
               f"model.latent_dim={units} has its units as latents, which "
               "refits do not share, so they cannot be averaged: set "
               "supervised_refits=1, or distilled_components <= latent_dim")
  for field in ("model.encoder_channels", "model.decoder_channels",
                "model.tactile_channels", "model.taxel_layout"):
    values = flat.get(field, (1,))
    if not values or any(_out_of_range(c, "int", 1, None) for c in values):
      bad.append(f"{field}={values!r}: must be a non-empty list of integers "
                 ">= 1")
  if bad:
    raise errors.ConfigError(
        "config out of range: " + "; ".join(bad)
        + ". Fix these fields in the config file or its --config.FIELD "
        "overrides")

"""Config helpers: big_vision style config arguments, JSON round trips, diffs.

A config file's ``get_config(arg)`` receives the text after the colon of
``--config configs/paper.py:dataset=synthetic_vt,seeds=8``; `parse_arg`
turns it into typed values, rejecting names the file does not offer.
"""

from __future__ import annotations

import importlib.util
import json
import os
import pathlib
import types
from collections.abc import Mapping
from typing import Any

import ml_collections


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


# Fields added to the configs after runs were written without them, with the
# value those runs had in effect.
ADDED_FIELDS = {"train.latent_decorrelation": 0.0, "train.spectral_loss": 0.0}


def with_added_fields(saved: Mapping) -> dict:
  """A config saved by an older vtl (a run's config.json) with every
  `ADDED_FIELDS` entry it lacks set to the value it ran with."""
  tree = to_dict(saved)
  for name, value in ADDED_FIELDS.items():
    *parents, leaf = name.split(".")
    node = tree
    for key in parents:
      node = node.setdefault(key, {})
    node.setdefault(leaf, value)
  return tree


def differences(old: Mapping, new: Mapping) -> list[str]:
  """Dotted fields whose values differ, e.g. ``["train.epochs: 5 -> 8"]``."""
  a, b = flatten(to_dict(old)), flatten(to_dict(new))
  missing = object()
  return [f"{k}: {a.get(k, '<absent>')!r} -> {b.get(k, '<absent>')!r}"
          for k in sorted(set(a) | set(b))
          if a.get(k, missing) != b.get(k, missing)]


def config_module(path: str | os.PathLike) -> types.ModuleType:
  """Imports a config file by path (configs are files, not a package)."""
  path = pathlib.Path(path)
  if not path.is_file():
    raise FileNotFoundError(f"no config file {path}")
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
  tests.
  """
  path, _, arg = spec.partition(":")
  return config_module(path).get_config(arg or None)

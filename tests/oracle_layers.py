"""The tests' oracle for `vtl.layers`: the definitions as XLA states them.

`conv` and `conv_transpose` compute what `vtl.layers.conv` and
`vtl.layers.conv_transpose` compute, straight from `lax.conv_general_dilated`:
clear, and slow on CPU (XLA lowers strided, transposed and, under `jax.vmap`
over weights, grouped convolutions to generic loops), which is why the library
computes them otherwise. They are themselves checked against numpy loops in
test_layers.py. `definition_layers()` runs whole networks on them.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
from jax import lax

from vtl import layers


def _dimension_numbers(num_spatial: int) -> lax.ConvDimensionNumbers:
  spatial = "DHW"[3 - num_spatial:]
  return lax.conv_dimension_numbers(
      (1,) * (num_spatial + 2), (1,) * (num_spatial + 2),
      (f"N{spatial}C", f"{spatial}IO", f"N{spatial}C"))


def conv(x: jax.Array, kernel: jax.Array, strides: Sequence[int],
         padding: Sequence[int], dtype: str = "float32") -> jax.Array:
  """`layers.conv` by definition: (B, *S, C) x (*K, C, O) -> (B, *out, O)."""
  n = kernel.ndim - 2
  return lax.conv_general_dilated(
      x.astype(layers.DTYPES[dtype]), kernel.astype(layers.DTYPES[dtype]),
      window_strides=tuple(strides), padding=[(p, p) for p in padding],
      dimension_numbers=_dimension_numbers(n),
      preferred_element_type=jnp.float32)


def conv_transpose(x: jax.Array, kernel: jax.Array, strides: Sequence[int],
                   padding: Sequence[int], dtype: str = "float32") -> jax.Array:
  """`layers.conv_transpose` by definition: a convolution of the input
  dilated by ``s`` with the spatially flipped kernel and padding
  ``k - 1 - p`` (negative padding crops)."""
  n = kernel.ndim - 2
  flipped = jnp.flip(kernel, axis=tuple(range(n)))
  return lax.conv_general_dilated(
      x.astype(layers.DTYPES[dtype]), flipped.astype(layers.DTYPES[dtype]),
      window_strides=(1,) * n,
      padding=[(k - 1 - p, k - 1 - p)
               for k, p in zip(kernel.shape[:n], padding)],
      lhs_dilation=tuple(strides),
      dimension_numbers=_dimension_numbers(n),
      preferred_element_type=jnp.float32)


def definition_layers():
  """A context in which `vtl.layers` (and so every network) is traced with
  `conv` and `conv_transpose`; see `layers.replaced_convolutions` for which
  traces it reaches."""
  return layers.replaced_convolutions(conv, conv_transpose)

"""Convolution layers with the paper's framework semantics (Chainer/PyTorch).

The paper's Table I gives each layer as (kernel, stride, padding) in Chainer's
convention, which differs from Flax's for transposed convolutions. These layers
take the paper's numbers literally:

- `Conv`: ``out = floor((in + 2p - k) / s) + 1`` per spatial axis.
- `ConvTranspose`: the full transposed convolution (every input element adds
  its kernel-weighted copy at stride ``s``), then ``p`` cropped from each side:
  ``out = s * (in - 1) + k - 2p``.

Arrays are channels-last, ``(batch, *spatial, channels)``; kernels are
``(*kernel_size, in_channels, out_channels)``. Any number of spatial axes works
(2 for the image encoder, 3 for the tactile decoder).
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax import lax

Shape = tuple[int, ...]


def _dimension_numbers(num_spatial: int) -> lax.ConvDimensionNumbers:
  if not 1 <= num_spatial <= 3:
    raise ValueError(f"1 to 3 spatial axes are supported, got {num_spatial}")
  spatial = "DHW"[3 - num_spatial:]
  return lax.conv_dimension_numbers(
      (1,) * (num_spatial + 2), (1,) * (num_spatial + 2),
      (f"N{spatial}C", f"{spatial}IO", f"N{spatial}C"))


def conv_output_shape(in_shape: Sequence[int], kernel: Sequence[int],
                      strides: Sequence[int], padding: Sequence[int]) -> Shape:
  """Spatial output shape of `conv`: ``floor((in + 2p - k) / s) + 1``."""
  return tuple((i + 2 * p - k) // s + 1
               for i, k, s, p in zip(in_shape, kernel, strides, padding))


def conv_transpose_output_shape(in_shape: Sequence[int], kernel: Sequence[int],
                                strides: Sequence[int],
                                padding: Sequence[int]) -> Shape:
  """Spatial output shape of `conv_transpose`: ``s * (in - 1) + k - 2p``."""
  return tuple(s * (i - 1) + k - 2 * p
               for i, k, s, p in zip(in_shape, kernel, strides, padding))


def _check_layer_input(x: jax.Array, kernel: jax.Array, strides: Sequence[int],
                       padding: Sequence[int], what: str) -> int:
  num_spatial = kernel.ndim - 2
  if x.ndim != num_spatial + 2:
    raise ValueError(
        f"{what}: input must be (batch, {num_spatial} spatial axes, channels), "
        f"got shape {tuple(x.shape)}")
  if x.shape[-1] != kernel.shape[-2]:
    raise ValueError(
        f"{what}: input has {x.shape[-1]} channels but the kernel expects "
        f"{kernel.shape[-2]}")
  if len(strides) != num_spatial or len(padding) != num_spatial:
    raise ValueError(
        f"{what}: strides {tuple(strides)} and padding {tuple(padding)} need "
        f"{num_spatial} entries each, one per spatial axis")
  return num_spatial


def conv(x: jax.Array, kernel: jax.Array, strides: Sequence[int],
         padding: Sequence[int]) -> jax.Array:
  """Strided convolution with symmetric zero padding ``p`` per spatial axis.

  Args:
    x: (batch, *spatial, in_channels).
    kernel: (*kernel_size, in_channels, out_channels).
    strides: one stride per spatial axis.
    padding: zeros added to each side, one per spatial axis.

  Returns:
    (batch, *conv_output_shape(...), out_channels).
  """
  num_spatial = _check_layer_input(x, kernel, strides, padding, "conv")
  out = conv_output_shape(x.shape[1:-1], kernel.shape[:-2], strides, padding)
  if min(out) < 1:
    raise ValueError(
        f"conv: a {kernel.shape[:-2]} kernel with stride {tuple(strides)} does "
        f"not fit the spatial input {tuple(x.shape[1:-1])}; use a larger input")
  return lax.conv_general_dilated(
      x, kernel, window_strides=tuple(strides),
      padding=[(p, p) for p in padding],
      dimension_numbers=_dimension_numbers(num_spatial))


def conv_transpose(x: jax.Array, kernel: jax.Array, strides: Sequence[int],
                   padding: Sequence[int]) -> jax.Array:
  """Transposed convolution as Chainer's Deconvolution and PyTorch's ConvTranspose.

  By definition, ``full[s*i + j] += x[i] @ kernel[j]`` for every input position
  ``i`` and kernel offset ``j`` (per spatial axis), and the result is
  ``full[p : len(full) - p]``. Computed as a convolution of the input dilated by
  ``s`` with the spatially flipped kernel and padding ``k - 1 - p`` (negative
  padding crops).

  Args:
    x: (batch, *spatial, in_channels).
    kernel: (*kernel_size, in_channels, out_channels).
    strides: one stride per spatial axis.
    padding: elements cropped from each side of the full output, per axis.

  Returns:
    (batch, *conv_transpose_output_shape(...), out_channels).
  """
  num_spatial = _check_layer_input(x, kernel, strides, padding,
                                   "conv_transpose")
  kernel_size = kernel.shape[:-2]
  out = conv_transpose_output_shape(x.shape[1:-1], kernel_size, strides,
                                    padding)
  if min(out) < 1:
    raise ValueError(
        f"conv_transpose: cropping {tuple(padding)} from the full output of "
        f"input {tuple(x.shape[1:-1])} leaves {out}; reduce the padding")
  flipped = jnp.flip(kernel, axis=tuple(range(num_spatial)))
  return lax.conv_general_dilated(
      x, flipped, window_strides=(1,) * num_spatial,
      padding=[(k - 1 - p, k - 1 - p) for k, p in zip(kernel_size, padding)],
      lhs_dilation=tuple(strides),
      dimension_numbers=_dimension_numbers(num_spatial))


class _ConvBase(nn.Module):
  features: int
  kernel_size: Shape
  strides: Shape
  padding: Shape
  use_bias: bool = True
  kernel_init: nn.initializers.Initializer = nn.initializers.lecun_normal()
  bias_init: nn.initializers.Initializer = nn.initializers.zeros

  def _params(self, in_channels: int) -> tuple[jax.Array, jax.Array | None]:
    kernel = self.param("kernel", self.kernel_init,
                        (*self.kernel_size, in_channels, self.features))
    bias = (self.param("bias", self.bias_init, (self.features,))
            if self.use_bias else None)
    return kernel, bias


class Conv(_ConvBase):
  """`conv` as a Flax module: params ``kernel`` and ``bias``."""

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    kernel, bias = self._params(x.shape[-1])
    y = conv(x, kernel, self.strides, self.padding)
    return y if bias is None else y + bias


class ConvTranspose(_ConvBase):
  """`conv_transpose` as a Flax module: params ``kernel`` and ``bias``."""

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    kernel, bias = self._params(x.shape[-1])
    y = conv_transpose(x, kernel, self.strides, self.padding)
    return y if bias is None else y + bias

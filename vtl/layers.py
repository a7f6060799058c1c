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

XLA's CPU backend lowers strided and transposed convolutions (and, under
`jax.vmap` over an ensemble's weights, grouped ones) to slow generic loops, so
every layer here is rewritten as stride-1 correlations, with their gradients
written out as the same kind of correlations (custom VJPs):

- A strided convolution becomes a stride-1 correlation of the space-to-depth
  blocks of its input and kernel (`space_to_depth`, `kernel_to_depth`). With
  enough input channels (`DIRECT_STRIDED_MIN_CHANNELS`) a 2-D one runs its
  forward pass as one strided XLA convolution instead, without the
  space-to-depth copy; its gradients stay the rewrite's.
- A transposed convolution becomes one full correlation per output phase
  (the kernel taps that reach it), interleaved.
- A stride-1 correlation over 2 spatial axes (the image encoder) is one XLA
  convolution in the canonical ``NHWC``/``HWIO`` layout, and so are its two
  gradients (`conv_correlate`): XLA's CPU convolutions run near the matmul
  rate there, and gradients written as forward convolutions avoid XLA's slow
  input-dilated and weight-gradient lowerings. Over 3 axes (the tactile
  decoder and encoder), and 1, it is matrix multiplications of shifted
  copies (`matmul_correlate`), where XLA's 3-D convolutions are slower.

Under `jax.vmap` over weights the XLA convolutions become grouped ones, which
are slow again: run members one at a time (``train.member_group = 1``).
XLA's CPU backend is only this fast with its YNNPACK convolution and
reduction fusions off; every entry point sets that (`vtl.runtime.setup`).

``dtype`` is the dtype of the matmul operands (``"float32"`` or
``"bfloat16"``); products are accumulated and returned in float32, and
kernels stay float32 parameters.

The definition these layers compute, `lax.conv_general_dilated`, is the tests'
oracle (``tests/oracle_layers.py``); `replaced_convolutions` lets the tests
trace whole networks with it.
"""

from __future__ import annotations

import contextlib
import contextvars
import functools
import math
from collections.abc import Callable, Iterator, Sequence

import flax.linen as nn
import numpy as np
import jax
import jax.numpy as jnp
from jax import lax

Shape = tuple[int, ...]

DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}


def check_dtype(dtype: str) -> None:
  """Raises ValueError for an unknown compute dtype."""
  if dtype not in DTYPES:
    raise ValueError(f"unknown compute dtype {dtype!r}; choose one of "
                     f"{list(DTYPES)}")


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
         padding: Sequence[int], *, dtype: str = "float32") -> jax.Array:
  """Strided convolution with symmetric zero padding ``p`` per spatial axis.

  Args:
    x: (batch, *spatial, in_channels).
    kernel: (*kernel_size, in_channels, out_channels).
    strides: one stride per spatial axis.
    padding: zeros added to each side, one per spatial axis.
    dtype: matmul operand dtype, a key of `DTYPES`.

  Returns:
    (batch, *conv_output_shape(...), out_channels).
  """
  _check_layer_input(x, kernel, strides, padding, "conv")
  out = conv_output_shape(x.shape[1:-1], kernel.shape[:-2], strides, padding)
  if min(out) < 1:
    raise ValueError(
        f"conv: a {kernel.shape[:-2]} kernel with stride {tuple(strides)} does "
        f"not fit the spatial input {tuple(x.shape[1:-1])}; use a larger input")
  check_dtype(dtype)
  replacement = _REPLACEMENT.get()
  if replacement is not None:
    return replacement[0](x, kernel, tuple(strides), tuple(padding), dtype)
  return _strided_conv(x, kernel, tuple(strides), tuple(padding), out, dtype)


def conv_transpose(x: jax.Array, kernel: jax.Array, strides: Sequence[int],
                   padding: Sequence[int], *,
                   dtype: str = "float32") -> jax.Array:
  """Transposed convolution as Chainer's Deconvolution and PyTorch's ConvTranspose.

  By definition, ``full[s*i + j] += x[i] @ kernel[j]`` for every input position
  ``i`` and kernel offset ``j`` (per spatial axis), and the result is
  ``full[p : len(full) - p]``. Computed one output phase at a time
  (`_phase_conv_transpose`).

  Args:
    x: (batch, *spatial, in_channels).
    kernel: (*kernel_size, in_channels, out_channels).
    strides: one stride per spatial axis.
    padding: elements cropped from each side of the full output, per axis.
    dtype: matmul operand dtype, a key of `DTYPES`.

  Returns:
    (batch, *conv_transpose_output_shape(...), out_channels).
  """
  _check_layer_input(x, kernel, strides, padding, "conv_transpose")
  out = conv_transpose_output_shape(x.shape[1:-1], kernel.shape[:-2], strides,
                                    padding)
  if min(out) < 1:
    raise ValueError(
        f"conv_transpose: cropping {tuple(padding)} from the full output of "
        f"input {tuple(x.shape[1:-1])} leaves {out}; reduce the padding")
  check_dtype(dtype)
  replacement = _REPLACEMENT.get()
  if replacement is not None:
    return replacement[1](x, kernel, tuple(strides), tuple(padding), dtype)
  return _phase_conv_transpose(x, kernel, tuple(strides), tuple(padding),
                               dtype)


# What `conv` and `conv_transpose` compute instead inside
# `replaced_convolutions`; None outside: the fast layers.
_REPLACEMENT: contextvars.ContextVar[tuple[Callable, Callable] | None] = (
    contextvars.ContextVar("vtl_layers_replacement", default=None))


@contextlib.contextmanager
def replaced_convolutions(conv_fn: Callable[..., jax.Array],
                          conv_transpose_fn: Callable[..., jax.Array]
                          ) -> Iterator[None]:
  """Traces `conv` and `conv_transpose` with these functions inside the context.

  For the tests' oracle (``tests/oracle_layers.py``), to run whole networks on
  the definition. Both functions take ``(x, kernel, strides, padding, dtype)``
  after `conv` / `conv_transpose` have checked them (strides and padding as
  tuples) and return what those would.

  The replacement applies to traces made inside the context: a function jitted
  and traced before it keeps the fast layers, and one first traced inside it
  keeps the replacement when called later. Trace fresh functions (new
  closures, not a cached `jax.jit`) on each side.
  """
  token = _REPLACEMENT.set((conv_fn, conv_transpose_fn))
  try:
    yield
  finally:
    _REPLACEMENT.reset(token)


# ----------------------------------------------------------------------------
# Stride-1 correlations as matrix multiplications (used over 1 or 3 axes).
#
# `matmul_correlate(x, w)` computes ``y[m] = sum_j x[m + j] @ w[j]`` over the
# valid positions m (no padding, stride 1), for any number of spatial axes.
# XLA's CPU backend copies data slowly next to its matmuls, so each correlation
# gathers shifted copies of an array once (`_windows`, `_shifted`) and does
# everything else as matmuls and fused sums of slices:
# - in_channels <= out_channels ("input side"): the forward pass stacks the
#   K shifted windows of x into (..., K, C) columns, one (K * C, O) matmul;
#   the columns are kept for the kernel gradient; the input gradient is one
#   (O, K * C) matmul of dy whose K slices are overlap-added.
# - in_channels > out_channels ("output side"): the forward pass is one
#   (C, K * O) matmul of x whose K slices are summed; the backward pass stacks
#   dy shifted onto x's positions once, and both gradients are one matmul
#   of that stack each.


def _offsets(kernel_size: Shape) -> list[Shape]:
  return list(np.ndindex(*kernel_size))


def _window(offset: Shape, out: Sequence[int]) -> tuple[slice, ...]:
  """Index of the `out`-sized window at kernel `offset`, batch axis first."""
  return (slice(None), *(slice(j, j + o) for j, o in zip(offset, out)))


def _shift(a: jax.Array, offset: Shape, kernel_size: Shape) -> jax.Array:
  """(B, *M, C) -> (B, *(M + K - 1), C): `a` moved by `offset`, zeros around."""
  return jnp.pad(a, [(0, 0)] + [(j, k - 1 - j) for j, k in
                                zip(offset, kernel_size)] + [(0, 0)])


def _windows(x: jax.Array, kernel_size: Shape) -> jax.Array:
  """(B, *S, C) -> (B, *(S - K + 1), K, C): ``[.., m, j, :] = x[m + j]``."""
  out = [s - k + 1 for s, k in zip(x.shape[1:-1], kernel_size)]
  return jnp.stack([x[_window(offset, out)]
                    for offset in _offsets(kernel_size)], axis=-2)


def _shifted(dy: jax.Array, kernel_size: Shape) -> jax.Array:
  """(B, *M, O) -> (B, *(M + K - 1), K, O): ``[.., n, j, :] = dy[n - j]``
  (zero outside dy)."""
  return jnp.stack([_shift(dy, offset, kernel_size)
                    for offset in _offsets(kernel_size)], axis=-2)


def _sum_windows(per_offset: jax.Array, kernel_size: Shape) -> jax.Array:
  """(B, *S, K, O) -> (B, *(S - K + 1), O): ``sum_j per_offset[m + j, j]``."""
  out = [s - k + 1 for s, k in zip(per_offset.shape[1:-2], kernel_size)]
  return sum(per_offset[(*_window(offset, out), index)]
             for index, offset in enumerate(_offsets(kernel_size)))


def _overlap_add(per_offset: jax.Array, kernel_size: Shape) -> jax.Array:
  """(B, *M, K, C) -> (B, *(M + K - 1), C): ``sum_j per_offset[n - j, j]``."""
  return sum(_shift(per_offset[..., index, :], offset, kernel_size)
             for index, offset in enumerate(_offsets(kernel_size)))


def _matmul(a: jax.Array, b: jax.Array, dtype: str) -> jax.Array:
  """``a @ b`` with operands cast to `dtype`, accumulated in float32."""
  return jnp.matmul(a.astype(DTYPES[dtype]), b.astype(DTYPES[dtype]),
                    preferred_element_type=jnp.float32)


def _flat(a: jax.Array, trailing: int) -> jax.Array:
  """Merges all axes but the last `trailing` into one, then those into one."""
  return a.reshape(math.prod(a.shape[:a.ndim - trailing]), -1)


def _input_side(x, w, dtype):
  kernel_size, o = w.shape[:-2], w.shape[-1]
  columns = _windows(x.astype(DTYPES[dtype]), kernel_size)
  y = _matmul(columns.reshape(*columns.shape[:-2], -1), w.reshape(-1, o), dtype)
  return y, columns


def _output_side(x, w, dtype):
  kernel_size, (c, o) = w.shape[:-2], w.shape[-2:]
  per_offset = _matmul(x, jnp.moveaxis(w, -2, 0).reshape(c, -1), dtype)
  return _sum_windows(per_offset.reshape(*x.shape[:-1], -1, o), kernel_size)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def matmul_correlate(x: jax.Array, w: jax.Array,
                     dtype: str = "float32") -> jax.Array:
  """Valid stride-1 correlation ``y[m] = sum_j x[m + j] @ w[j]`` with matmuls.

  Args:
    x: (batch, *spatial, C).
    w: (*kernel_size, C, O).
    dtype: matmul operand dtype, a key of `DTYPES`.

  Returns:
    (batch, *(spatial - kernel_size + 1), O), float32.
  """
  return _matmul_correlate_fwd(x, w, dtype)[0]


def _matmul_correlate_fwd(x, w, dtype):
  c, o = w.shape[-2:]
  # The residual `like` only carries x's dtype (and shape) to the backward pass.
  like = jnp.zeros((0,), x.dtype)
  if c <= o:
    y, columns = _input_side(x, w, dtype)
    return y, (columns, w, like)
  return _output_side(x, w, dtype), (x, w, like)


def _matmul_correlate_bwd(dtype, residuals, dy):
  first, w, like = residuals
  kernel_size, (c, o) = w.shape[:-2], w.shape[-2:]
  k = math.prod(kernel_size)
  if c <= o:
    columns = first  # (B, *M, K, C)
    dw = _matmul(_flat(columns, 2).T, _flat(dy, 1), dtype)
    # dx[n] = sum_j dy[n - j] @ w[j]^T
    per_offset = _matmul(dy, jnp.moveaxis(w, -1, 0).reshape(o, -1), dtype)
    dx = _overlap_add(per_offset.reshape(*dy.shape[:-1], k, c), kernel_size)
  else:
    x = first
    shifted = _shifted(dy.astype(DTYPES[dtype]), kernel_size)  # (B, *S, K, O)
    flat = _flat(shifted, 2)
    dw = _matmul(_flat(x, 1).T, flat, dtype)
    dw = jnp.moveaxis(dw.reshape(c, k, o), 0, 1)
    # dx[n] = sum_j dy[n - j] @ w[j]^T
    dx = _matmul(flat, jnp.swapaxes(w.reshape(k, c, o), -1, -2).reshape(-1, c),
                 dtype)
    dx = dx.reshape(*x.shape[:-1], c)
  return dx.astype(like.dtype), dw.reshape(w.shape).astype(w.dtype)


matmul_correlate.defvjp(_matmul_correlate_fwd, _matmul_correlate_bwd)


# ----------------------------------------------------------------------------
# Stride-1 correlations as XLA convolutions in canonical layout (2-D).
#
# XLA's CPU convolution is fast only when the convolution itself has the
# canonical dimension numbers (batch, *spatial, feature) x (*spatial, in, out);
# with others (as XLA's own gradients use) it falls back to a generic loop,
# which inside `lax.scan` is ~100x slower. So every convolution here moves its
# axes into place with explicit transposes first.


def _canonical_conv(lhs: jax.Array, rhs: jax.Array, dtype: str,
                    strides: Shape | None = None) -> jax.Array:
  """Valid ``(B, *S, C) x (*K, C, O) -> (B, *((S - K) // strides + 1), O)``,
  stride 1 unless given."""
  n = rhs.ndim - 2
  return lax.conv_general_dilated(
      lhs.astype(DTYPES[dtype]), rhs.astype(DTYPES[dtype]),
      window_strides=strides or (1,) * n, padding="VALID",
      dimension_numbers=_dimension_numbers(n),
      preferred_element_type=jnp.float32)


@functools.partial(jax.custom_vjp, nondiff_argnums=(2,))
def conv_correlate(x: jax.Array, w: jax.Array,
                   dtype: str = "float32") -> jax.Array:
  """`matmul_correlate` as one XLA convolution; its gradients are
  convolutions too."""
  return _canonical_conv(x, w, dtype)


def _conv_correlate_fwd(x, w, dtype):
  return _canonical_conv(x, w, dtype), (x, w)


def _conv_correlate_bwd(dtype, residuals, dy):
  x, w = residuals
  n = w.ndim - 2
  kernel_size = w.shape[:n]
  # dx[s] = sum_j dy[s - j] @ w[j]^T: a full correlation with the flipped,
  # transposed kernel.
  padded = jnp.pad(dy, [(0, 0)] + [(k - 1, k - 1) for k in kernel_size]
                   + [(0, 0)])
  flipped = jnp.swapaxes(jnp.flip(w, axis=tuple(range(n))), -1, -2)
  dx = _canonical_conv(padded, flipped, dtype)
  # dw[j] = sum_{b, m} x[b, m + j]^T dy[b, m]: x's channels as the batch and
  # its batch as the features, dy as the kernel.
  lhs = jnp.moveaxis(x, (0, n + 1), (n + 1, 0))  # (C, *S, B)
  rhs = jnp.moveaxis(dy, 0, n)  # (*M, B, O)
  dw = jnp.moveaxis(_canonical_conv(lhs, rhs, dtype), 0, n)  # (*K, C, O)
  return dx.astype(x.dtype), dw.astype(w.dtype)


conv_correlate.defvjp(_conv_correlate_fwd, _conv_correlate_bwd)


def _correlation(num_spatial: int):
  """The stride-1 correlation over `num_spatial` axes: XLA convolutions over
  2 (as fast as matmuls there), matmuls otherwise (faster than XLA's 3-D
  convolutions)."""
  return conv_correlate if num_spatial == 2 else matmul_correlate


def space_to_depth(x: jax.Array, block: Sequence[int]) -> jax.Array:
  """(B, *S, C) -> (B, *(S / block), prod(block) * C); S divisible by block."""
  b, *spatial, c = x.shape
  n = len(spatial)
  x = x.reshape(b, *[d for s, k in zip(spatial, block) for d in (s // k, k)], c)
  order = [0, *range(1, 2 * n, 2), *range(2, 2 * n + 1, 2), 2 * n + 1]
  return x.transpose(order).reshape(
      b, *[s // k for s, k in zip(spatial, block)], math.prod(block) * c)


def kernel_to_depth(w: jax.Array, block: Sequence[int]) -> jax.Array:
  """The kernel of a stride-`block` conv as the kernel of a stride-1 conv on
  `space_to_depth` input: (*K, C, O) -> (*ceil(K / block), prod(block) * C, O)."""
  n = len(block)
  w = jnp.pad(w, [(0, -k % s) for k, s in zip(w.shape[:n], block)]
              + [(0, 0), (0, 0)])
  *kernel_size, c, o = w.shape
  w = w.reshape(*[d for k, s in zip(kernel_size, block) for d in (k // s, s)],
                c, o)
  order = [*range(0, 2 * n, 2), *range(1, 2 * n, 2), 2 * n, 2 * n + 1]
  return w.transpose(order).reshape(
      *[k // s for k, s in zip(kernel_size, block)], math.prod(block) * c, o)


# Fewest input channels at which a strided 2-D convolution's forward pass
# runs directly (`_direct_strided_conv`) rather than by space-to-depth.
# Measured on the paper's encoder (batch 15): with 32 channels (8x8/2 on
# 97x97) direct 52-60 ms vs 72-78 ms; with 1 (8x8/2 on the 200x200 image)
# direct 19-22 ms vs 15-19 ms, where space-to-depth makes 4 channels of 1.
DIRECT_STRIDED_MIN_CHANNELS = 8


def _strided_conv(x, kernel, strides, padding, out, dtype):
  """`conv` of unpadded `x` with output spatial shape `out`."""
  x = jnp.pad(x, [(0, 0)] + [(p, p) for p in padding] + [(0, 0)])
  if (len(strides) == 2 and any(s > 1 for s in strides)
      and x.shape[-1] >= DIRECT_STRIDED_MIN_CHANNELS):
    return _direct_strided_conv(x, kernel, strides, dtype)
  return _space_to_depth_conv(x, kernel, strides, out, dtype)


def _space_to_depth_conv(x, kernel, strides, out, dtype):
  """Valid strided convolution of padded `x` as a stride-1 correlation of
  its space-to-depth blocks, cropped to `out`."""
  if any(s > 1 for s in strides):
    x = jnp.pad(x, [(0, 0)] + [(0, -n % s) for n, s in
                               zip(x.shape[1:-1], strides)] + [(0, 0)])
    x, kernel = space_to_depth(x, strides), kernel_to_depth(kernel, strides)
  y = _correlation(len(strides))(x, kernel, dtype)
  return y[(slice(None), *(slice(0, o) for o in out))]


@functools.partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def _direct_strided_conv(x, kernel, strides, dtype):
  """Valid strided 2-D convolution of padded `x`, forward as one XLA
  convolution (faster than its space-to-depth form, which copies `x`),
  gradients as the space-to-depth form's (stride-1 convolutions, where
  XLA's own strided-convolution gradients are slow)."""
  return _canonical_conv(x, kernel, dtype, strides)


def _direct_strided_conv_fwd(x, kernel, strides, dtype):
  return _direct_strided_conv(x, kernel, strides, dtype), (x, kernel)


def _direct_strided_conv_bwd(strides, dtype, residuals, dy):
  x, kernel = residuals
  out = dy.shape[1:-1]
  _, vjp = jax.vjp(lambda x, kernel: _space_to_depth_conv(
      x, kernel, strides, out, dtype), x, kernel)
  return vjp(dy)


_direct_strided_conv.defvjp(_direct_strided_conv_fwd, _direct_strided_conv_bwd)


def _phase_conv_transpose(x, kernel, strides, padding, dtype):
  """Output phase r (per axis, r < s) gets the taps ``j = s * q + r``:
  ``full[s * m + r] = sum_q x[m - q] @ kernel[s * q + r]``, a full
  correlation of x with that sub-kernel, flipped."""
  n = len(strides)
  spatial_axes = tuple(range(n))
  batch, out_channels = x.shape[0], kernel.shape[-1]
  full = conv_transpose_output_shape(x.shape[1:-1], kernel.shape[:n], strides,
                                     (0,) * n)
  phase_len = [-(-f // s) for f, s in zip(full, strides)]
  correlation = _correlation(n)
  phases = []
  for phase in np.ndindex(*strides):
    taps = kernel[tuple(slice(r, None, s) for r, s in zip(phase, strides))]
    if min(taps.shape[:n]) == 0:  # a stride larger than the kernel
      phases.append(jnp.zeros((batch, *phase_len, out_channels), jnp.float32))
      continue
    padded = jnp.pad(x, [(0, 0)] + [(q - 1, q - 1) for q in taps.shape[:n]]
                     + [(0, 0)])
    y = correlation(padded, jnp.flip(taps, axis=spatial_axes), dtype)
    phases.append(jnp.pad(y, [(0, 0)] + [(0, p - d) for p, d in
                                         zip(phase_len, y.shape[1:-1])]
                          + [(0, 0)]))
  # Interleave: full[s * m + r] = phase_r[m].
  y = jnp.stack(phases, axis=-2).reshape(batch, *phase_len, *strides,
                                         out_channels)
  order = [0, *[a for i in range(n) for a in (1 + i, 1 + n + i)], 1 + 2 * n]
  y = y.transpose(order).reshape(
      batch, *[p * s for p, s in zip(phase_len, strides)], out_channels)
  return y[(slice(None), *(slice(p, f - p) for f, p in zip(full, padding)))]


class _ConvBase(nn.Module):
  features: int
  kernel_size: Shape
  strides: Shape
  padding: Shape
  use_bias: bool = True
  dtype: str = "float32"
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
    y = conv(x, kernel, self.strides, self.padding, dtype=self.dtype)
    return y if bias is None else add_bias(y, bias)


class ConvTranspose(_ConvBase):
  """`conv_transpose` as a Flax module: params ``kernel`` and ``bias``."""

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    kernel, bias = self._params(x.shape[-1])
    y = conv_transpose(x, kernel, self.strides, self.padding,
                       dtype=self.dtype)
    return y if bias is None else add_bias(y, bias)


# ----------------------------------------------------------------------------
# Batch norm and bias with every reduction as a matmul.
#
# XLA's CPU backend reduces a large activation over its leading axes several
# times slower than a matmul with a row of ones does (it splits big
# reductions into windowed ones for accuracy), and autodiff turns every
# per-channel broadcast (a bias, batch norm's scale and statistics) into such
# a reduction in the backward pass. So those sums are matmuls here, forward
# and backward.


def channel_sums(*arrays: jax.Array, scale: float = 1.0) -> list[jax.Array]:
  """``scale * a.sum(all axes but the last)`` for each array, as matmuls."""
  rows = math.prod(arrays[0].shape[:-1])
  weights = jnp.full((1, rows), scale, jnp.float32)
  return [(weights @ a.reshape(rows, a.shape[-1]).astype(jnp.float32))[0]
          for a in arrays]


def channel_moments(x: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Means of ``x`` and ``x ** 2`` per channel (last axis) over all others."""
  mean, mean_sq = channel_sums(x, x * x, scale=1.0 / math.prod(x.shape[:-1]))
  return mean, mean_sq


def _normalize(x, mean, var, scale, bias, epsilon):
  inv = lax.rsqrt(var + epsilon)
  return (x - mean) * (inv * scale) + bias, inv


@jax.custom_vjp
def add_bias(y: jax.Array, bias: jax.Array) -> jax.Array:
  """``y + bias`` (per channel), its bias gradient a matmul."""
  return y + bias


add_bias.defvjp(lambda y, bias: (y + bias, None),
                lambda _, dy: (dy, channel_sums(dy)[0]))


@functools.partial(jax.custom_vjp, nondiff_argnums=(3,))
def batch_norm(x: jax.Array, scale: jax.Array, bias: jax.Array,
               epsilon: float) -> tuple[jax.Array, jax.Array, jax.Array]:
  """Training-mode batch norm over all axes but the last.

  Returns ``(y, mean, var)``: ``y = (x - mean) / sqrt(var + epsilon) * scale
  + bias`` with the batch's mean and (biased, ``E[x^2] - E[x]^2`` clipped at
  0) variance, as Flax computes them. The backward pass is the closed form,
  its sums matmuls; gradients reaching ``mean`` and ``var`` are included.
  """
  return _batch_norm_fwd(x, scale, bias, epsilon)[0]


def _batch_norm_fwd(x, scale, bias, epsilon):
  mean, mean_sq = channel_moments(x)
  var = jnp.maximum(0.0, mean_sq - mean * mean)
  y, inv = _normalize(x, mean, var, scale, bias, epsilon)
  return (y, mean, var), (x, mean, inv, scale)


def _batch_norm_bwd(epsilon, residuals, cotangents):
  del epsilon
  x, mean, inv, scale = residuals
  dy, dmean, dvar = cotangents
  n = math.prod(x.shape[:-1])
  centred = x - mean
  normed = centred * inv
  dbias, dscale = channel_sums(dy, dy * normed)
  # d/dx of mean: 1/n; of var: 2 (x - mean) / n.
  dx = (scale * inv) * (dy - (dbias + normed * dscale) / n)
  dx = dx + (dmean + 2.0 * centred * dvar) / n
  return dx.astype(x.dtype), dscale, dbias


batch_norm.defvjp(_batch_norm_fwd, _batch_norm_bwd)


class BatchNorm(nn.Module):
  """`flax.linen.BatchNorm` over all axes but the last, computed by
  `batch_norm` (its sums as matmuls).

  Same variables (params ``scale``, ``bias``; batch_stats ``mean``, ``var``),
  the same statistics and the same running averages as Flax's, so
  checkpoints of either load in the other.
  """
  use_running_average: bool = False
  momentum: float = 0.99
  epsilon: float = 1e-5

  @nn.compact
  def __call__(self, x: jax.Array) -> jax.Array:
    features = (x.shape[-1],)
    ra_mean = self.variable("batch_stats", "mean",
                            lambda: jnp.zeros(features, jnp.float32))
    ra_var = self.variable("batch_stats", "var",
                           lambda: jnp.ones(features, jnp.float32))
    scale = self.param("scale", nn.initializers.ones, features)
    bias = self.param("bias", nn.initializers.zeros, features)
    if self.use_running_average:
      return _normalize(x, ra_mean.value, ra_var.value, scale, bias,
                        self.epsilon)[0]
    y, mean, var = batch_norm(x, scale, bias, self.epsilon)
    if not self.is_initializing():
      ra_mean.value = self.momentum * ra_mean.value + (1 - self.momentum) * mean
      ra_var.value = self.momentum * ra_var.value + (1 - self.momentum) * var
    return y

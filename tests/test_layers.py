"""Convolutions against direct numpy implementations of their definitions:
vtl's layers, and the tests' oracle (`oracle_layers`) too."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import oracle_layers
from vtl import layers
from vtl import models

# Both are checked against the numpy loops below.
LAYERS = pytest.mark.parametrize("impl", [layers, oracle_layers],
                                 ids=["fast", "oracle"])


def conv_reference(x, kernel, strides, padding):
  """out[o] = sum_j x_padded[s * o + j] @ kernel[j], looping over positions."""
  pad = [(0, 0)] + [(p, p) for p in padding] + [(0, 0)]
  x = np.pad(x, pad)
  ksize = kernel.shape[:-2]
  out_shape = [(n - k) // s + 1 for n, k, s in zip(x.shape[1:-1], ksize, strides)]
  out = np.zeros((x.shape[0], *out_shape, kernel.shape[-1]))
  for o in np.ndindex(*out_shape):
    for j in np.ndindex(*ksize):
      i = tuple(s * oi + ji for s, oi, ji in zip(strides, o, j))
      out[(slice(None), *o)] += x[(slice(None), *i)] @ kernel[j]
  return out


def conv_transpose_reference(x, kernel, strides, padding):
  """Scatter-add of kernel-weighted inputs at stride s, then crop p per side."""
  ksize = kernel.shape[:-2]
  in_shape = x.shape[1:-1]
  full_shape = [s * (n - 1) + k for n, k, s in zip(in_shape, ksize, strides)]
  full = np.zeros((x.shape[0], *full_shape, kernel.shape[-1]))
  for i in np.ndindex(*in_shape):
    for j in np.ndindex(*ksize):
      o = tuple(s * ii + jj for s, ii, jj in zip(strides, i, j))
      full[(slice(None), *o)] += x[(slice(None), *i)] @ kernel[j]
  crop = tuple(slice(p, n - p) for p, n in zip(padding, full_shape))
  return full[(slice(None), *crop)]


def _decoder_inputs():
  """(input spatial shape, in channels, out channels, spec) of each decoder layer."""
  shape = (4, 4, models.DECODER_SEED_STEPS)
  channels = (1, 32, 32, 32, 3)
  for n, spec in enumerate(models.TACTILE_DECODER):
    yield pytest.param(shape, channels[n], channels[n + 1], spec,
                       id=f"deconv{n + 1}")
    shape = layers.conv_transpose_output_shape(shape, spec.kernel, spec.stride,
                                               spec.padding)


@LAYERS
@pytest.mark.parametrize("in_shape, c_in, c_out, spec", list(_decoder_inputs()))
def test_conv_transpose_matches_definition(in_shape, c_in, c_out, spec, impl):
  rng = np.random.default_rng(0)
  x = rng.normal(size=(2, *in_shape, c_in)).astype(np.float32)
  kernel = rng.normal(size=(*spec.kernel, c_in, c_out)).astype(np.float32)
  got = impl.conv_transpose(jnp.asarray(x), jnp.asarray(kernel), spec.stride,
                            spec.padding)
  want = conv_transpose_reference(x.astype(np.float64),
                                  kernel.astype(np.float64), spec.stride,
                                  spec.padding)
  assert got.shape == want.shape
  np.testing.assert_allclose(np.asarray(got), want, rtol=1e-4, atol=1e-4)


@LAYERS
@pytest.mark.parametrize("stride, padding", [((2, 2), (0, 0)), ((1, 2), (1, 0)),
                                             ((3, 1), (2, 2))])
def test_conv_transpose_matches_definition_with_other_geometry(stride, padding,
                                                               impl):
  rng = np.random.default_rng(1)
  x = rng.normal(size=(1, 5, 4, 3)).astype(np.float32)
  kernel = rng.normal(size=(3, 4, 3, 2)).astype(np.float32)
  got = impl.conv_transpose(jnp.asarray(x), jnp.asarray(kernel), stride,
                            padding)
  want = conv_transpose_reference(x.astype(np.float64),
                                  kernel.astype(np.float64), stride, padding)
  np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-5)


@LAYERS
@pytest.mark.parametrize("in_shape, kernel_size, stride, padding", [
    ((37, 37), (8, 8), (2, 2), (0, 0)),
    ((21, 21), (4, 4), (2, 2), (0, 0)),
    ((9, 11), (3, 2), (1, 3), (1, 0)),
    ((4, 4, 30), (2, 2, 4), (1, 1, 2), (0, 0, 0)),
    ((2, 2, 10), (1, 1, 3), (1, 1, 1), (0, 0, 1)),
])
def test_conv_matches_definition(in_shape, kernel_size, stride, padding, impl):
  rng = np.random.default_rng(2)
  x = rng.normal(size=(2, *in_shape, 3)).astype(np.float32)
  kernel = rng.normal(size=(*kernel_size, 3, 4)).astype(np.float32)
  got = impl.conv(jnp.asarray(x), jnp.asarray(kernel), stride, padding)
  want = conv_reference(x.astype(np.float64), kernel.astype(np.float64),
                        stride, padding)
  assert got.shape == want.shape
  np.testing.assert_allclose(np.asarray(got), want, rtol=1e-4, atol=1e-4)


def test_output_shape_formulas():
  assert layers.conv_output_shape((200, 200), (8, 8), (2, 2), (0, 0)) == (97, 97)
  assert layers.conv_transpose_output_shape((4, 4, 25), (2, 2, 4), (1, 1, 2),
                                            (0, 0, 3)) == (5, 5, 46)
  assert layers.conv_transpose_output_shape((5, 5, 46), (2, 2, 4), (1, 1, 2),
                                            (1, 1, 2)) == (4, 4, 90)


def test_conv_transpose_module_adds_bias_and_has_named_params():
  module = layers.ConvTranspose(5, (2, 3), (1, 2), (0, 1))
  x = jnp.ones((1, 3, 4, 2))
  params = module.init(jax.random.key(0), x)["params"]
  assert params["kernel"].shape == (2, 3, 2, 5)
  assert params["bias"].shape == (5,)
  params = {"kernel": params["kernel"], "bias": jnp.arange(5.0)}
  y = module.apply({"params": params}, x)
  without_bias = layers.conv_transpose(x, params["kernel"], (1, 2), (0, 1))
  np.testing.assert_allclose(y - without_bias,
                             jnp.broadcast_to(jnp.arange(5.0), y.shape),
                             atol=1e-6)


def test_conv_rejects_wrong_channels_and_rank():
  kernel = jnp.ones((3, 3, 2, 4))
  with pytest.raises(ValueError, match="3 channels but the kernel expects 2"):
    layers.conv(jnp.ones((1, 8, 8, 3)), kernel, (1, 1), (0, 0))
  with pytest.raises(ValueError, match=r"\(batch, 2 spatial axes, channels\)"):
    layers.conv(jnp.ones((8, 8, 2)), kernel, (1, 1), (0, 0))
  with pytest.raises(ValueError, match="does not fit"):
    layers.conv(jnp.ones((1, 2, 2, 2)), kernel, (1, 1), (0, 0))
  with pytest.raises(ValueError, match="one per spatial axis"):
    layers.conv(jnp.ones((1, 8, 8, 2)), kernel, (1,), (0, 0))


def test_conv_transpose_rejects_crop_larger_than_output():
  with pytest.raises(ValueError, match="reduce the padding"):
    layers.conv_transpose(jnp.ones((1, 2, 2)), jnp.ones((2, 2, 3)), (1,), (2,))


def test_reference_helpers_agree_on_a_tiny_case():
  # Guards the references themselves: a 1-D stride-2 transpose of [1, 2] with
  # kernel [1, 10, 100] is [1, 10, 102, 20, 200] by hand.
  x = np.array([1.0, 2.0]).reshape(1, 2, 1)
  k = np.array([1.0, 10.0, 100.0]).reshape(3, 1, 1)
  full = conv_transpose_reference(x, k, (2,), (0,)).ravel()
  np.testing.assert_array_equal(full, [1, 10, 102, 20, 200])
  cropped = conv_transpose_reference(x, k, (2,), (1,)).ravel()
  np.testing.assert_array_equal(cropped, [10, 102, 20])
  # Correlation of [1, 2, 3, 4] with [1, -1] at stride 2: [1-2, 3-4].
  y = conv_reference(np.arange(1.0, 5.0).reshape(1, 4, 1),
                     np.array([1.0, -1.0]).reshape(2, 1, 1), (2,), (0,))
  np.testing.assert_array_equal(y.ravel(), [-1, -1])

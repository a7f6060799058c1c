"""vtl's layers against their definition (the oracle, `oracle_layers`): same
function, same gradients; vtl's batch norm against Flax's.

Every layer configuration of both networks is checked at its real geometry
(spatial size, kernel, stride, padding), with small channel counts: the
first layer's 1 and `layers.DIRECT_STRIDED_MIN_CHANNELS` elsewhere, so the
strided layers take both of their paths.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import oracle_layers as oracle
from vtl import defaults
from vtl import ensemble as ensemble_lib
from vtl import layers
from vtl import models


def _layer_configs():
  """(name, transpose, input shape, kernel spec, in and out channels) for
  every layer, with the networks' channel pattern at a small width."""
  configs = []
  shape, width = (200, 200), layers.DIRECT_STRIDED_MIN_CHANNELS
  for i, spec in enumerate(models.IMAGE_ENCODER, 1):
    configs.append((f"image_encoder{i}", False, shape, spec,
                    1 if i == 1 else width, width))
    shape = layers.conv_output_shape(shape, spec.kernel, spec.stride,
                                     spec.padding)
  shape = (4, 4, models.DECODER_SEED_STEPS)
  last = len(models.TACTILE_DECODER)
  for i, spec in enumerate(models.TACTILE_DECODER, 1):
    configs.append((f"decoder{i}", True, shape, spec, 1 if i == 1 else width,
                    models.NUM_AXES if i == last else width))
    shape = layers.conv_transpose_output_shape(shape, spec.kernel, spec.stride,
                                               spec.padding)
  for layout in ((4, 4), (1, 16)):
    shape = (*layout, 90)
    for i, spec in enumerate(models._fit_kernels(models.TACTILE_ENCODER, shape),
                             1):
      configs.append((f"tactile_encoder{i}_{layout[0]}x{layout[1]}", False,
                      shape, spec, models.NUM_AXES if i == 1 else width, width))
      shape = layers.conv_output_shape(shape, spec.kernel, spec.stride,
                                       spec.padding)
  return configs


# Between them these cover both sides of `matmul_correlate` (in <= out
# channels and in > out, after space-to-depth) in the forward and backward
# passes, and `conv_correlate` on every 2-D layer.
LAYER_CONFIGS = _layer_configs()


def _normal(seed, shape):
  """Random inputs from numpy: no threefry program to compile per shape."""
  return jnp.asarray(np.random.default_rng(seed).normal(size=shape),
                     jnp.float32)


# The layers' computation ("fast", `vtl.layers`) and their definition.
LAYERS = {"fast": layers, "oracle": oracle}


def _apply(transpose, x, kernel, spec, which="fast", dtype="float32"):
  module = LAYERS[which]
  fn = module.conv_transpose if transpose else module.conv
  return fn(x, kernel, spec.stride, spec.padding, dtype=dtype)


def _compare(transpose, x, kernel, spec, dtype="float32"):
  """Outputs and VJPs (for a random cotangent) of the oracle and the fast
  layers, keyed "oracle" and "fast"."""

  f = lambda x, k, which: _apply(transpose, x, k, spec, which, dtype)  # noqa: E731
  out = jax.eval_shape(lambda x, k: f(x, k, "oracle"), x, kernel)
  cotangent = _normal(7, out.shape)

  @jax.jit
  def both(x, kernel, cotangent):
    results = {}
    for which in LAYERS:
      y, vjp = jax.vjp(lambda x, k, which=which: f(x, k, which), x, kernel)
      results[which] = (y, *vjp(cotangent))
    return results

  return both(x, kernel, cotangent)


def _assert_close(results, rtol):
  for name, a, b in zip(("output", "input gradient", "kernel gradient"),
                        results["oracle"], results["fast"]):
    assert a.shape == b.shape, name
    assert a.dtype == b.dtype == jnp.float32, name
    scale = float(jnp.max(jnp.abs(a)))
    assert scale > 0, name
    error = float(jnp.max(jnp.abs(a - b))) / scale
    assert error < rtol, f"{name}: relative error {error:.2e}"


@pytest.mark.parametrize("name,transpose,shape,spec,c_in,c_out", LAYER_CONFIGS,
                         ids=[c[0] for c in LAYER_CONFIGS])
def test_fast_layers_match_the_definition_for_every_layer(name, transpose,
                                                          shape, spec, c_in,
                                                          c_out):
  x = _normal(0, (2, *shape, c_in))
  kernel = _normal(1, (*spec.kernel, c_in, c_out))
  _assert_close(_compare(transpose, x, kernel, spec), rtol=2e-5)


@pytest.mark.parametrize("index", [1, 4], ids=["encoder2", "decoder3"])
def test_fast_layers_match_the_definition_at_the_paper_channel_count(index):
  name, transpose, shape, spec, _, _ = LAYER_CONFIGS[index]
  x = _normal(0, (2, *shape, 32))
  kernel = _normal(1, (*spec.kernel, 32, 32)) * 0.1
  _assert_close(_compare(transpose, x, kernel, spec), rtol=2e-5)


def test_fast_layers_under_vmap_match_the_definition_per_member():
  """The ensemble axis: vmapped weights, each member its own kernel."""
  _, _, shape, spec, _, _ = LAYER_CONFIGS[1]
  c = layers.DIRECT_STRIDED_MIN_CHANNELS
  x = _normal(0, (3, 2, *shape, c))
  kernel = _normal(1, (3, *spec.kernel, c, 5))

  def loss(which):
    f = lambda x, k: jnp.sum(jnp.sin(_apply(False, x, k, spec, which)))  # noqa: E731
    return jax.jit(jax.vmap(jax.value_and_grad(f, argnums=(0, 1))))(x, kernel)

  (ref_value, ref_grads), (value, grads) = loss("oracle"), loss("fast")
  np.testing.assert_allclose(value, ref_value, rtol=1e-5, atol=1e-3)
  for a, b in zip(ref_grads, grads):
    np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-4 * float(jnp.abs(a).max()))


@pytest.mark.parametrize("index", [0, 1, 6], ids=["encoder1", "encoder2", "decoder3"])
def test_bfloat16_compute_stays_close_to_float32(index):
  name, transpose, shape, spec, c_in, c_out = LAYER_CONFIGS[index]
  x = _normal(0, (2, *shape, c_in))
  kernel = _normal(1, (*spec.kernel, c_in, c_out))
  exact = _compare(transpose, x, kernel, spec)["oracle"]
  for which in LAYERS:
    y = jax.jit(lambda x, k, which=which: _apply(transpose, x, k, spec, which,
                                                 "bfloat16"))(x, kernel)
    assert y.dtype == jnp.float32
    error = float(jnp.max(jnp.abs(y - exact[0])) / jnp.max(jnp.abs(exact[0])))
    # bfloat16 keeps 8 bits of mantissa: ~0.4% per operand.
    assert 1e-5 < error < 2e-2, f"{which}: {error:.2e}"


def test_stride_larger_than_kernel_leaves_zero_phases():
  x = _normal(0, (2, 5, 6, 3))
  kernel = _normal(1, (2, 1, 3, 4))
  spec = models.LayerSpec((2, 1), (3, 1), (0, 0), "linear")
  results = _compare(True, x, kernel, spec)
  _assert_close(results, rtol=2e-5)
  assert float(jnp.abs(results["fast"][0][:, 2::3]).max()) == 0.0


def test_space_to_depth_round_trips_a_strided_conv():
  x = _normal(0, (1, 6, 6, 2))
  blocks = layers.space_to_depth(x, (2, 3))
  assert blocks.shape == (1, 3, 2, 12)
  # Block (1, 0) holds x[2:4, 0:3], channels ordered (row, col, channel).
  np.testing.assert_array_equal(blocks[0, 1, 0].reshape(2, 3, 2), x[0, 2:4, 0:3])


@pytest.mark.parametrize("net", ["visuo_tactile", "classification"])
def test_networks_agree_with_their_definition(net):
  config = defaults.model_config(net)
  config.update(image_size=96, encoder_channels=(4,) * 4)
  if net == "classification":
    config.tactile_channels = (4,) * 4
  model = models.model_from_config(config)
  inputs = [jnp.tanh(_normal(i, x.shape))
            for i, x in enumerate(models.example_inputs(model, 4))]
  variables = jax.jit(model.init, compiler_options=(
      ensemble_lib.INIT_COMPILER_OPTIONS))(jax.random.key(3), *inputs)

  def value_and_grad():
    # A fresh function each call: a trace made outside `definition_layers`
    # would be reused inside it (and the other way round).
    def loss(params):
      (out, z), _ = model.apply({"params": params,
                                 "batch_stats": variables["batch_stats"]},
                                *inputs, train=True, mutable=["batch_stats"])
      return jnp.mean(out**2) + jnp.mean(z**2)
    return jax.jit(jax.value_and_grad(loss))(variables["params"])

  with oracle.definition_layers():
    ref_loss, ref_grads = value_and_grad()
  fast_loss, fast_grads = value_and_grad()
  np.testing.assert_allclose(fast_loss, ref_loss, rtol=1e-5)
  # Two computations, equal up to rounding: not one trace run twice.
  leaves = jax.tree_util.tree_leaves
  assert not all(np.array_equal(a, b)
                 for a, b in zip(leaves(ref_grads), leaves(fast_grads)))
  # Relative to the largest gradient: biases before batch norm have
  # gradients that are zero up to rounding.
  scale = max(float(jnp.abs(g).max()) for g in jax.tree_util.tree_leaves(ref_grads))
  fast_by_path = dict(jax.tree_util.tree_leaves_with_path(fast_grads))
  for path, a in jax.tree_util.tree_leaves_with_path(ref_grads):
    np.testing.assert_allclose(fast_by_path[path], a, rtol=1e-3,
                               atol=1e-5 * scale,
                               err_msg=jax.tree_util.keystr(path))


def test_unknown_dtype_is_refused():
  with pytest.raises(ValueError, match="unknown compute dtype 'float16'.*bfloat16"):
    models.ClassificationNet(compute_dtype="float16")
  with pytest.raises(ValueError, match="unknown compute dtype 'float16'.*bfloat16"):
    models.VisuoTactileNet(compute_dtype="float16")
  x, kernel = jnp.zeros((1, 8, 8, 1)), jnp.zeros((2, 2, 1, 1))
  for fn in (layers.conv, layers.conv_transpose):
    with pytest.raises(ValueError, match="unknown compute dtype 'int8'"):
      fn(x, kernel, (1, 1), (0, 0), dtype="int8")


def test_replaced_convolutions_reach_traces_inside_the_context_only():
  calls = []

  def conv(x, kernel, strides, padding, dtype):
    calls.append(("conv", strides, padding, dtype))
    return oracle.conv(x, kernel, strides, padding, dtype)

  def conv_transpose(x, kernel, strides, padding, dtype):
    calls.append(("conv_transpose", strides, padding, dtype))
    return oracle.conv_transpose(x, kernel, strides, padding, dtype)

  x, kernel = _normal(0, (1, 9, 8, 2)), _normal(1, (3, 2, 2, 3))
  fast = layers.conv(x, kernel, [2, 1], [1, 0])
  with pytest.raises(RuntimeError):
    with layers.replaced_convolutions(conv, conv_transpose):
      replaced = layers.conv(x, kernel, [2, 1], [1, 0])
      layers.conv_transpose(x, kernel, [2, 1], [1, 0], dtype="bfloat16")
      # The checks stay the library's.
      with pytest.raises(ValueError, match="unknown compute dtype"):
        layers.conv(x, kernel, (1, 1), (0, 0), dtype="float16")
      raise RuntimeError  # the context still ends
  assert calls == [("conv", (2, 1), (1, 0), "float32"),
                   ("conv_transpose", (2, 1), (1, 0), "bfloat16")]
  np.testing.assert_allclose(replaced, fast, rtol=1e-5, atol=1e-5)
  layers.conv(x, kernel, (2, 1), (1, 0))
  assert len(calls) == 2  # the fast layers again


@pytest.mark.parametrize("correlate",
                         [layers.matmul_correlate, layers.conv_correlate],
                         ids=["matmul", "conv"])
@pytest.mark.parametrize("channels", [(2, 4), (4, 2)], ids=["input_side", "output_side"])
def test_correlate_gradients_keep_the_input_dtypes(channels, correlate):
  c_in, c_out = channels
  x = jnp.ones((1, 9, 9, c_in), jnp.bfloat16)
  kernel = jnp.ones((2, 2, c_in, c_out))
  dx, dw = jax.jit(jax.grad(
      lambda x, k: jnp.sum(correlate(x, k, "bfloat16")), (0, 1)))(x, kernel)
  assert (dx.dtype, dw.dtype) == (jnp.bfloat16, jnp.float32)
  # An interior input meets every kernel tap once per output channel.
  assert float(dx[0, 4, 4, 0]) == 4 * c_out


def test_conv_correlate_inside_scan_keeps_its_gradients():
  """The training epoch is a `lax.scan`; the convolutions' gradients there
  must be the same as outside (XLA lowers them differently in a loop)."""
  x = _normal(0, (2, 7, 6, 3))
  w0 = _normal(1, (3, 2, 3, 4))
  loss = lambda w: jnp.sum(jnp.sin(layers.conv_correlate(x, w)))  # noqa: E731

  def steps(w):
    def body(w, _):
      return w - 0.1 * jax.grad(loss)(w), None
    return jax.lax.scan(body, w, None, length=3)[0]

  want = w0
  for _ in range(3):
    want = want - 0.1 * jax.grad(lambda w: jnp.sum(jnp.sin(
        layers.matmul_correlate(x, w))))(want)
  np.testing.assert_allclose(jax.jit(steps)(w0), want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("shape", [(6, 5, 4, 3), (6, 7)], ids=["conv", "dense"])
def test_batch_norm_matches_flax(shape):
  import flax.linen as nn
  x = _normal(0, shape) * 3 + 1
  kwargs = dict(momentum=0.9, epsilon=2e-5)
  ours = layers.BatchNorm(use_running_average=False, **kwargs)
  theirs = nn.BatchNorm(use_running_average=False, **kwargs)
  variables = theirs.init(jax.random.key(0), x)
  assert (jax.tree_util.tree_structure(ours.init(jax.random.key(0), x))
          == jax.tree_util.tree_structure(variables))
  params = {"scale": _normal(1, shape[-1:]), "bias": _normal(2, shape[-1:])}
  stats = {"mean": _normal(3, shape[-1:]), "var": _normal(4, shape[-1:]) ** 2}

  def run(module, params, x):
    y, updates = module.apply({"params": params, "batch_stats": stats}, x,
                              mutable=["batch_stats"])
    return jnp.sum(jnp.sin(y)), (y, updates["batch_stats"])

  grad = lambda m: jax.grad(run, argnums=(1, 2), has_aux=True)(m, params, x)  # noqa: E731
  (g_ours, (y_ours, s_ours)), (g_theirs, (y_theirs, s_theirs)) = (
      grad(ours), grad(theirs))
  np.testing.assert_allclose(y_ours, y_theirs, rtol=1e-5, atol=1e-5)
  assert float(jnp.abs(y_ours.mean(axis=tuple(range(len(shape) - 1)))
                       - params["bias"]).max()) < 1e-4
  for a, b in zip(jax.tree_util.tree_leaves((g_ours, s_ours)),
                  jax.tree_util.tree_leaves((g_theirs, s_theirs))):
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4)
  # Evaluation uses the running statistics, not the batch's.
  evaluated = layers.BatchNorm(use_running_average=True, **kwargs).apply(
      {"params": params, "batch_stats": stats}, x)
  np.testing.assert_allclose(
      evaluated, (x - stats["mean"]) / jnp.sqrt(stats["var"] + 2e-5)
      * params["scale"] + params["bias"], rtol=1e-5, atol=1e-5)

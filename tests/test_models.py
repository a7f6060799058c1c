"""The paper's networks: shapes, parameter counts, and their separate paths."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vtl import defaults
from vtl import ensemble as ensemble_lib
from vtl import models
from vtl import preprocess

# Output shape of every layer with paper defaults, from the arithmetic of
# Table I (batch axis dropped): out = floor((in - k) / s) + 1 for the encoder,
# out = s * (in - 1) + k - 2p for the decoder.
PAPER_SHAPES = {
    "encoder/conv1": (97, 97, 32),
    "encoder/conv2": (45, 45, 32),
    "encoder/conv3": (21, 21, 32),
    "encoder/conv4": (9, 9, 32),
    "latent/dense": (4,),
    "expand/dense": (160,),
    "decoder/deconv1": (4, 4, 12, 32),
    "decoder/deconv2": (4, 4, 25, 32),
    "decoder/deconv3": (5, 5, 46, 32),
    "decoder/deconv4": (4, 4, 90, 3),
}


def init(net):
  return jax.jit(net.init, compiler_options=ensemble_lib.INIT_COMPILER_OPTIONS)(
      jax.random.key(0), *models.example_inputs(net))


def shapes(net):
  """`init`'s variables as shapes only, computing (and compiling) nothing:
  for tests that read no values."""
  return jax.eval_shape(net.init, jax.random.key(0), *models.example_inputs(net))


def apply(net, variables, *args, **kwargs):
  """`net.apply` under jit, as training and prediction run it."""
  fn = jax.jit(net.apply, static_argnames=("train", "method", "mutable"))
  return fn(variables, *args, **kwargs)


@pytest.fixture(scope="module")
def paper_net():
  return models.VisuoTactileNet()


@pytest.fixture(scope="module")
def paper_variables(paper_net):
  return init(paper_net)


@pytest.fixture(scope="module")
def classification_net():
  return models.ClassificationNet()


@pytest.fixture(scope="module")
def classification_variables(classification_net):
  return init(classification_net)


def test_every_layer_shape_follows_the_paper_arithmetic(paper_net):
  rows = {r.name: r for r in models.summarize(paper_net)}
  for name, shape in PAPER_SHAPES.items():
    assert rows[name].output_shape == shape, name
  # Batch norm follows every layer except the last one.
  norms = [r.name for r in rows.values() if r.kind == "BatchNorm"]
  assert len(norms) == 9
  assert "decoder/bn4" not in rows


def test_parameter_count_is_the_papers(paper_net, paper_variables):
  assert models.count_params(paper_variables["params"]) == 133_615
  assert sum(r.params for r in models.summarize(paper_net)) == 133_615
  # Running statistics are state, not trainable parameters.
  assert set(paper_variables) == {"params", "batch_stats"}


def test_models_command_prints_the_table_and_total(capsys):
  models.main([])
  out = capsys.readouterr().out
  assert "decoder/deconv4" in out and "4x4x90x3" in out
  assert "Total trainable parameters: 133,615" in out


def test_the_envelope_decoder_outputs_six_channels():
  net = models.VisuoTactileNet(image_size=64, encoder_channels=(4, 4, 4, 4),
                               decoder_channels=(4, 4, 4),
                               tactile_target="envelope")
  assert net.output_channels == 6
  rows = {r.name: r.output_shape for r in models.summarize(net)}
  assert rows["decoder/deconv4"] == (4, 4, 90, 6)
  tactile, z = apply(net, init(net), jnp.zeros((2, 64, 64, 1)))
  assert tactile.shape == (2, 90, 16, 6) and z.shape == (2, 4)


@pytest.mark.parametrize("name", ["visuo_tactile", "regression",
                                  "classification"])
def test_mean_pooling_feeds_each_channels_mean_to_the_latent(name):
  config = defaults.model_config(name)
  config.update(image_size=100, encoder_channels=(4, 4, 4, 6),
                encoder_pooling="mean")
  net = models.model_from_config(config)
  flat = models.model_from_config(dict(config, encoder_pooling="flatten"))
  pooled, paper = shapes(net), shapes(flat)
  # 100 px leave a 3x3 map of 6 channels: 6 inputs instead of 54.
  first = "image_features" if name == "classification" else "latent"
  assert pooled["params"][first]["dense"]["kernel"].shape[0] == 6
  assert paper["params"][first]["dense"]["kernel"].shape[0] == 54
  assert (models.count_params(paper["params"])
          - models.count_params(pooled["params"])) == 48 * config.get(
              "feature_dim", config.latent_dim)
  features = jax.random.normal(jax.random.key(0), (2, 3, 3, 6))
  np.testing.assert_allclose(models.pool_features(features, "mean"),
                             features.mean(axis=(1, 2)))
  # Mean pooling is invariant to where on the map a feature appears.
  moved = jnp.roll(features, (1, 2), axis=(1, 2))
  np.testing.assert_allclose(models.pool_features(moved, "mean"),
                             models.pool_features(features, "mean"), rtol=1e-6)
  assert models.pool_features(features, "flatten").shape == (2, 54)


@pytest.mark.parametrize("name", ["visuo_tactile", "regression",
                                  "classification"])
def test_the_highlight_path_adds_each_channels_statistics_to_the_latent(name):
  config = defaults.model_config(name)
  config.update(image_size=64, image_channels=2, encoder_channels=(4, 4, 4, 6))
  paper = shapes(models.model_from_config(config))
  net = models.model_from_config(dict(config, encoder_highlights=True))
  variables = init(net)
  first = "image_features" if name == "classification" else "latent"
  path = "image_highlights" if name == "classification" else "highlights"
  # 64 px leave a 1x1 map of 6 channels; 2 statistics of each of 2 channels.
  assert paper["params"][first]["dense"]["kernel"].shape[0] == 6
  assert variables["params"][first]["dense"]["kernel"].shape[0] == 6 + 4
  assert variables["params"][path]["bn"]["scale"].shape == (4,)
  # What the path computes: the texture floor's highlight features of each
  # channel, through a batch norm still at its initial statistics.
  images = jax.random.uniform(jax.random.key(1), (3, 64, 64, 2), minval=-1)
  stats = models.HighlightFeatures().apply(
      {kind: variables[kind][path] for kind in ("params", "batch_stats")},
      images, train=False)
  expected = np.stack([preprocess.highlight_features(np.asarray(images[..., c]))
                       for c in range(2)], axis=1).reshape(3, 4)
  np.testing.assert_allclose(
      stats, expected / np.sqrt(1 + models.BATCH_NORM_EPSILON), atol=1e-5)


@pytest.mark.parametrize("name", ["visuo_tactile", "regression",
                                  "classification"])
def test_image_channels_widen_only_the_first_convolution(name):
  config = defaults.model_config(name)
  config.update(image_size=64, encoder_channels=(4, 4, 4, 6))
  one = shapes(models.model_from_config(config))
  two_net = models.model_from_config(dict(config, image_channels=2))
  two = shapes(two_net)
  conv = "image_encoder" if name == "classification" else "encoder"
  assert one["params"][conv]["conv1"]["kernel"].shape[-2] == 1
  assert two["params"][conv]["conv1"]["kernel"].shape[-2] == 2
  assert (models.count_params(two["params"]) - models.count_params(
      one["params"])) == one["params"][conv]["conv1"]["kernel"].size
  inputs = models.example_inputs(two_net, 3)
  assert inputs[0].shape == (3, 64, 64, 2)
  with pytest.raises(ValueError, match=r"\(batch, 64, 64, 2\)"):
    two_net.apply(two, jnp.zeros((3, 64, 64, 1)), *inputs[1:], train=False,
                  method="encode")
  with pytest.raises(ValueError, match="image_channels must be at least 1"):
    models.model_from_config(dict(config, image_channels=0))


@pytest.mark.parametrize("batch", [1, 15])
def test_forward_pass_shapes_and_finite(paper_net, paper_variables, batch):
  images = jax.random.uniform(jax.random.key(batch), (batch, 200, 200, 1),
                              minval=-1, maxval=1)
  tactile, z = apply(paper_net, paper_variables, images)
  assert tactile.shape == (batch, 90, 16, 3)
  assert z.shape == (batch, 4)
  assert np.all(np.isfinite(tactile)) and np.all(np.abs(tactile) <= 1)
  (tactile, z), updates = apply(paper_net, paper_variables, images, train=True,
                                          mutable=("batch_stats",))
  assert np.all(np.isfinite(tactile)) and np.all(np.isfinite(z))
  assert jax.tree_util.tree_structure(updates["batch_stats"]) == \
      jax.tree_util.tree_structure(paper_variables["batch_stats"])


def test_encode_and_decode_compose_to_the_full_net(paper_net, paper_variables):
  variables = paper_variables
  # Move the running statistics away from (0, 1) so the check sees them.
  rng = np.random.default_rng(0)
  stats = jax.tree_util.tree_map_with_path(
      lambda path, s: (s * rng.uniform(0.5, 2.0, s.shape)
                       if path[-1].key == "var"
                       else s + rng.normal(0, 0.05, s.shape)),
      variables["batch_stats"])
  variables = {"params": variables["params"], "batch_stats": stats}
  images = jax.random.uniform(jax.random.key(2), (3, 200, 200, 1),
                              minval=-1, maxval=1)
  tactile, z = apply(paper_net, variables, images)
  z_only = apply(paper_net, variables, images, method=paper_net.encode)
  decoded = apply(paper_net, variables, z_only, method=paper_net.decode)
  np.testing.assert_allclose(z_only, z, rtol=1e-6, atol=1e-6)
  np.testing.assert_allclose(decoded, tactile, rtol=1e-6, atol=1e-6)
  # The decoder really depends on z.
  other = apply(paper_net, variables, z + 2.0, method=paper_net.decode)
  assert float(jnp.abs(other - decoded).max()) > 1e-3


def test_decoder_output_is_taxel_grid_in_row_major_order():
  grid = jnp.arange(2 * 4 * 4 * 5 * 3).reshape(2, 4, 4, 5, 3)
  sequence = models.grid_to_sequence(grid)
  assert sequence.shape == (2, 5, 16, 3)
  # Taxel (row 1, col 2) is index 1 * 4 + 2 = 6.
  np.testing.assert_array_equal(sequence[:, :, 6], grid[:, 1, 2])
  np.testing.assert_array_equal(models.sequence_to_grid(sequence, (4, 4)), grid)


def test_row_layout_small_input_and_latent_options():
  net = models.VisuoTactileNet(image_size=64, encoder_channels=(4, 4, 4, 4),
                               decoder_channels=(4, 4, 4), latent_dim=6,
                               latent_activation="tanh", taxel_layout=(1, 16))
  rows = {r.name: r.output_shape for r in models.summarize(net)}
  assert rows["encoder/conv4"] == (1, 1, 4)
  assert rows["expand/dense"] == (160,)
  assert rows["decoder/deconv3"] == (2, 17, 46, 4)
  assert rows["decoder/deconv4"] == (1, 16, 90, 3)
  variables = init(net)
  images = jax.random.uniform(jax.random.key(3), (5, 64, 64, 1))
  tactile, z = apply(net, variables, images)
  assert tactile.shape == (5, 90, 16, 3) and z.shape == (5, 6)
  assert np.all(np.abs(z) < 1)  # tanh latent


@pytest.mark.parametrize("batch", [1, 15])
def test_classification_net_forward(classification_net,
                                    classification_variables, batch):
  net, variables = classification_net, classification_variables
  images, tactile = models.example_inputs(net, batch)
  images = jax.random.uniform(jax.random.key(1), images.shape, minval=-1)
  tactile = jax.random.uniform(jax.random.key(2), tactile.shape, minval=-1)
  logits, z = apply(net, variables, images, tactile)
  assert logits.shape == (batch, 15) and z.shape == (batch, 4)
  assert np.all(np.isfinite(logits)) and np.all(np.abs(z) < 1)
  z_only = apply(net, variables, images, tactile, method=net.encode)
  np.testing.assert_allclose(z_only, z, rtol=1e-6, atol=1e-6)


def test_classification_net_layers_follow_table_two():
  rows = {r.name: r.output_shape for r in
          models.summarize(models.ClassificationNet())}
  assert rows["image_encoder/conv4"] == (9, 9, 32)
  assert rows["tactile_encoder/conv1"] == (3, 3, 44, 32)
  assert rows["tactile_encoder/conv2"] == (2, 2, 21, 32)
  assert rows["tactile_encoder/conv3"] == (2, 2, 10, 32)
  assert rows["tactile_encoder/conv4"] == (2, 2, 8, 32)
  assert rows["image_features/dense"] == (10,)
  assert rows["tactile_features/dense"] == (10,)
  assert rows["latent/dense"] == (4,)
  assert rows["classifier"] == (15,)


def test_classification_net_on_the_row_layout():
  net = models.ClassificationNet(image_size=64, taxel_layout=(1, 16),
                                 num_classes=6)
  rows = {r.name: r.output_shape for r in models.summarize(net)}
  assert rows["tactile_encoder/conv1"] == (1, 15, 44, 32)
  assert rows["classifier"] == (6,)


def test_model_config_round_trip_and_unknown_field():
  config = defaults.model_config()
  assert config.name == "visuo_tactile" and config.latent_dim == 4
  config.latent_dim = 8
  assert models.model_from_config(config).latent_dim == 8
  config.latnet_dim = 3
  with pytest.raises(ValueError, match=r"no field\(s\) \['latnet_dim'\]"):
    models.model_from_config(config)
  with pytest.raises(ValueError, match="model.name must be one of"):
    models.model_from_config({"name": "vae"})
  classifier = models.model_from_config(defaults.model_config("classification"))
  assert isinstance(classifier, models.ClassificationNet)


@pytest.mark.parametrize("name", sorted(models.MODELS))
def test_the_config_defaults_are_the_networks_own(name):
  # vtl.defaults (light, read by configs) writes out what the modules'
  # attributes default to; a field added to one must be added to the other.
  assert tuple(models.MODELS) == defaults.MODELS
  fields = {f.name: f.default for f in dataclasses.fields(models.MODELS[name])
            if f.name not in ("parent", "name")}
  config = defaults.model_config(name).to_dict()
  assert config.pop("name") == name
  assert config == fields


@pytest.mark.parametrize("name", sorted(models.MODELS))
def test_layers_are_not_a_model_field(name):
  """One layer implementation: no config field chooses another, and a config
  that still names the removed ``conv_impl`` is refused, not ignored."""
  config = defaults.model_config(name)
  assert "conv_impl" not in config and config.compute_dtype == "float32"
  config.conv_impl = "xla"
  with pytest.raises(ValueError, match=r"no field\(s\) \['conv_impl'\]"):
    models.model_from_config(config)


@pytest.mark.parametrize("kwargs, message", [
    # 58 -> 26 -> 10 -> 4 -> 1 through the four encoder layers.
    (dict(image_size=57), "image_size=57 is too small.*smallest is 58"),
    (dict(latent_activation="gelu"), "unknown activation 'gelu'"),
    (dict(taxel_layout=(16,)), "taxel_layout must be"),
    (dict(encoder_channels=(32, 32)), "encoder_channels needs 4"),
    (dict(decoder_channels=(32, 32, 32, 3)), "decoder_channels needs 3"),
    (dict(latent_dim=0), "latent_dim must be at least 1"),
    (dict(tactile_target="envelop"), r"unknown tactile_target 'envelop'; "
     r"choose one of \['sequence', 'envelope'\]"),
    (dict(encoder_pooling="max"), r"unknown encoder_pooling 'max'; choose "
     r"one of \['flatten', 'mean'\]"),
])
def test_bad_model_fields_raise(kwargs, message):
  with pytest.raises(ValueError, match=message):
    models.VisuoTactileNet(**kwargs)


def test_wrong_input_shapes_raise(paper_net, paper_variables):
  with pytest.raises(ValueError, match=r"\(batch, 200, 200, 1\)"):
    apply(paper_net, paper_variables, jnp.zeros((2, 200, 200, 3)))
  with pytest.raises(ValueError, match=r"z must be \(batch, 4\)"):
    apply(paper_net, paper_variables, jnp.zeros((2, 5)),
                    method=paper_net.decode)
  net = models.ClassificationNet(image_size=64)
  images, tactile = models.example_inputs(net, 2)
  # Shapes are checked while tracing, before any computation.
  variables = jax.eval_shape(net.init, jax.random.key(0), images, tactile)
  with pytest.raises(ValueError, match=r"tactile must be \(batch, 90, 16, 3\)"):
    jax.eval_shape(net.apply, variables, images, tactile[:, :50])
  with pytest.raises(ValueError, match="2 images but 3 tactile sequences"):
    jax.eval_shape(net.apply, variables, images, jnp.zeros((3, 90, 16, 3)))


def test_smallest_image_size_is_exact():
  smallest = models.min_image_size()
  assert models.image_encoder_output_shape(smallest) == (1, 1)
  assert min(models.image_encoder_output_shape(smallest - 1)) < 1

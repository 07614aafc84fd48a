"""MobileNetV4-Conv-Small and RepViT-M0.6 (1D translations): parameter counts, shapes, training.

Also RepViT's structural re-parameterisation.

Parameter counts of the 2D originals, for comparison (BASELINES.md): MobileNetV4-Conv-Small 3.8M
(its paper; 3,774,024 by the layer list), RepViT-M0.6 none published (2,487,292 by its official
cfg's layer list with the 1000-class classifier).
"""

import functools

import jax.numpy as jnp
import numpy as np
import pytest
from baselines_helpers import abstract_model, abstract_output, synthetic_batch, train_losses
from flax import nnx

from fdio_jax.errors import ConfigError
from fdio_jax.models import build_model
from fdio_jax.models.base import eval_forward
from fdio_jax.models.mobilenetv4 import MobileNetV4Config
from fdio_jax.models.repvit import RepVGGDW1d, RepViTConfig, block_specs, reparameterize
from fdio_jax.models.resnet1d import ConvBN
from fdio_jax.models.summary import count_params, forward_mflops, mflops_per_window

# Narrow variants for the training tests: the loop and the loss, not the full width, are tested.
SMALL = {
  "mobilenetv4_s": dict(width_multiplier=0.25, trans_planes=8, fc_dim=32, dropout=0.0),
  # Every block kind: RepVGGDW with and without SE, the three stride-2 blocks, 200 -> 7 still.
  "repvit_m0_6": dict(
    widths=(8, 16, 16, 16), depths=(2, 1, 1, 2), trans_planes=8, fc_dim=32, dropout=0.0
  ),
}


# Building a model compiles each of its initialisers eagerly (seconds on a loaded 2-core machine),
# so each model is built once per run; a test that changes a model changes an `nnx.clone` of it.
@functools.cache
def full_width(name, **overrides):
  return build_model(name, **overrides)


@functools.cache
def trained_small(name):
  """A narrow variant after a few Adam steps on synthetic data, and its losses."""
  model = build_model(name, **SMALL[name])
  x, y = synthetic_batch()
  return model, train_losses(model, x, y)


@pytest.mark.parametrize(
  "name, overrides, expected",
  [
    ("mobilenetv4_s", {}, 2_031_682),
    ("mobilenetv4_s", {"last_conv": False}, 1_800_386),
    ("repvit_m0_6", {}, 2_911_154),
  ],
)
def test_parameter_counts_and_output_shape(name, overrides, expected):
  model = abstract_model(name, **overrides)
  assert count_params(model) == expected
  y = abstract_output(model)
  assert y.shape == (2, 2) and y.dtype == jnp.float32


@pytest.mark.parametrize("config", [MobileNetV4Config(), RepViTConfig()])
def test_32x_downsampling_ends_at_ronin_length(config):
  # Five stride-2 layers, as the 2D nets: 200 samples -> 7, RoNIN ResNet's final length.
  assert config.output_length() == 7
  assert type(config)(window=128).output_length() == 4


# MobileNetV4-S compiles for about 20 s: the slow tier trains it.
@pytest.mark.parametrize(
  "name",
  [pytest.param(n, marks=pytest.mark.slow) if n == "mobilenetv4_s" else n for n in sorted(SMALL)],
)
def test_forward_backward_and_training(name):
  _, losses = trained_small(name)
  assert losses[-1] < losses[0] - 0.1 * abs(losses[0]), losses


@pytest.mark.parametrize("name", sorted(SMALL))
def test_wrong_window_raises(name):
  model, _ = trained_small(name)
  with pytest.raises(ValueError, match=r"expects \(b, 200, 6\) windows"):
    model(jnp.zeros((2, 100, 6)))
  with pytest.raises(ValueError, match=r"expects \(b, 200, 6\) windows"):
    model(jnp.zeros((2, 200, 5)))


def test_repvit_block_specs_are_the_official_cfgs():
  # (c, SE, stride) columns of THU-MIG/RepViT's repvit_m0_6 and repvit_m0_9 cfgs.
  m0_6 = [(40, 1, 1), (40, 0, 1), (80, 0, 2), (80, 1, 1), (80, 0, 1), (160, 0, 2)]
  m0_6 += [(160, 1, 1), (160, 0, 1)] * 4 + [(160, 0, 1), (320, 0, 2), (320, 1, 1)]
  m0_9 = [(48, 1, 1), (48, 0, 1), (48, 0, 1), (96, 0, 2), (96, 1, 1), (96, 0, 1), (96, 0, 1)]
  m0_9 += [(192, 0, 2)] + [(192, 1, 1), (192, 0, 1)] * 7 + [(192, 0, 1)]
  m0_9 += [(384, 0, 2), (384, 1, 1), (384, 0, 1)]
  assert block_specs((40, 80, 160, 320), (2, 3, 10, 2)) == tuple(
    (c, bool(se), s) for c, se, s in m0_6
  )
  assert block_specs((48, 96, 192, 384), (3, 4, 16, 3)) == tuple(
    (c, bool(se), s) for c, se, s in m0_9
  )


def _fusable(model):
  return [m for _, m in nnx.iter_graph(model) if isinstance(m, (ConvBN, RepVGGDW1d))]


def test_repvit_reparameterized_form_equals_training_form():
  model, _ = trained_small("repvit_m0_6")  # training moved its BN statistics and affine terms
  bn = model.blocks[0].mixer.bn
  assert not np.allclose(bn.var[...], 1.0) and not np.allclose(bn.mean[...], 0.0)
  fused = reparameterize(model)
  assert not _fusable(fused) and _fusable(model)  # the caller's model keeps its training form
  assert count_params(fused) < count_params(model)
  x, _ = synthetic_batch(batch=8, seed=1)
  np.testing.assert_allclose(eval_forward(fused)(x), eval_forward(model)(x), rtol=1e-5, atol=1e-5)


# The slow tier: the full-width network built and run (the narrow one above is the fast check).
@pytest.mark.slow
def test_full_width_repvit_reparameterizes():
  model = nnx.clone(full_width("repvit_m0_6"))
  # Non-trivial statistics and affine terms in every batch norm, without a training run.
  # NumPy draws: no per-shape compilation.
  rng = np.random.default_rng(0)
  draw = lambda f, n, *args: jnp.asarray(f(*args, size=n), jnp.float32)
  for _, module in nnx.iter_graph(model):
    if isinstance(module, nnx.BatchNorm):
      n = module.scale.shape[0]
      module.mean[...] = draw(rng.normal, n, 0.0, 0.1)
      module.var[...] = draw(rng.uniform, n, 0.5, 2.0)
      module.scale[...] = draw(rng.uniform, n, 0.5, 1.5)
      module.bias[...] = draw(rng.normal, n, 0.0, 0.1)
  fused = reparameterize(model)
  assert count_params(fused) == 2_892_446
  assert not any(isinstance(m, nnx.BatchNorm) for _, m in nnx.iter_graph(fused))
  x, _ = synthetic_batch(batch=2)
  np.testing.assert_allclose(eval_forward(fused)(x), eval_forward(model)(x), rtol=1e-5, atol=1e-5)
  # The count of a model as built equals the zoo's count by name; folding each batch norm into
  # its conv removes the norms' per-element scale and shift, so the fused form counts fewer.
  training_form = forward_mflops(model, window=200, in_channels=6)
  assert training_form == pytest.approx(mflops_per_window("repvit_m0_6"), rel=1e-9)
  assert forward_mflops(fused, window=200, in_channels=6) < training_form


def test_config_checks():
  with pytest.raises(ConfigError, match="'model.widths'"):
    RepViTConfig(widths=(12, 16, 16, 16))
  with pytest.raises(ConfigError, match="'model.widths'"):
    RepViTConfig(depths=(2, 2))
  with pytest.raises(ConfigError, match="'model.width_multiplier'"):
    MobileNetV4Config(width_multiplier=0.0)
  with pytest.raises(ConfigError, match="'model.dropout'"):
    MobileNetV4Config(dropout=1.0)

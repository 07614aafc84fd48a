"""iMoT baseline: parameter count, contract, series decoupler, DSM, dropout mode, training."""

import jax.numpy as jnp
import numpy as np
import pytest
from baselines_helpers import abstract_model, abstract_output, synthetic_batch, train_losses
from flax import nnx

from fdio_jax.errors import ConfigError
from fdio_jax.models import build_model
from fdio_jax.models.imot import IMoTConfig, decouple, decoupled_tokens
from fdio_jax.models.summary import count_params

# A small variant for the value and training tests: the wiring, not the size, is tested. The token
# dimension stays the window (200), so the ASC convolutions keep their full size.
SMALL = dict(encoder_layers=1, decoder_layers=1, particles=8, num_heads=2, ff_dim=32, dropout=0.0)


def small(**overrides):
  return build_model("imot", **{**SMALL, **overrides})


# Jitted calls: eager attention models run op by op, slowly on a shared 2-core machine.
forward = nnx.jit(lambda model, x: model(x))
forward_and_decode = nnx.jit(lambda model, x: (model(x), *model.decode(x)))


def test_parameter_count_and_output_shape():
  model = abstract_model("imot")
  # Counted from the layer list in the module docstring. The paper's Table 3 gives 14.49 M for
  # widths it does not state; the third-party card's build (Conditional-DETR cross-attention
  # projections, 2T-wide queries and keys) has 7,137,482.
  assert count_params(model) == 6_495_882
  y = abstract_output(model)
  assert y.shape == (2, 2) and y.dtype == jnp.float32


# Seconds of compilation or a training run each (the fast tier stays under 10 minutes).
@pytest.mark.slow
def test_forward_backward_and_training():
  x, y = synthetic_batch()
  losses = train_losses(small(), x, y, lr=1e-3)
  assert losses[-1] < losses[0] - 0.1 * abs(losses[0]), losses


def _moving_average(x, kernel):
  """float64 NumPy reference: centred mean over `kernel` samples, edge padded."""
  half = (kernel - 1) // 2
  padded = np.pad(x, [(0, 0)] * (x.ndim - 1) + [(half, half)], mode="edge")
  windows = np.lib.stride_tricks.sliding_window_view(padded, kernel, axis=-1)
  return windows.mean(axis=-1)


def test_series_decoupler_matches_a_float64_moving_average():
  x = np.asarray(synthetic_batch(batch=3)[0], np.float64).transpose(0, 2, 1)  # (b, 6, 200)
  trend, seasonal = decouple(jnp.asarray(x, jnp.float32), (9, 3))
  expected = _moving_average(_moving_average(x, 9), 3)
  np.testing.assert_allclose(trend, expected, atol=1e-5)
  np.testing.assert_allclose(seasonal, x - expected, atol=1e-5)
  # A constant series is all trend; a ramp has no seasonal part away from the padded ends.
  const, ramp = np.full((1, 1, 50), 2.5), np.arange(50.0)[None, None]
  np.testing.assert_allclose(decouple(jnp.asarray(const), (9, 3))[1], 0.0, atol=1e-6)
  np.testing.assert_allclose(decouple(jnp.asarray(ramp), (9, 3))[1][..., 5:-5], 0.0, atol=1e-4)
  # Token layout: [acc raw, trend, seasonal, gyro raw, trend, seasonal], 3 axes each.
  tokens = np.asarray(decoupled_tokens(jnp.asarray(x, jnp.float32), (9, 3)))
  np.testing.assert_allclose(tokens[:, 0:3], x[:, 0:3], atol=1e-6)
  np.testing.assert_allclose(tokens[:, 3:6], expected[:, 0:3], atol=1e-5)
  np.testing.assert_allclose(tokens[:, 15:18], x[:, 3:6] - expected[:, 3:6], atol=1e-5)


def test_velocity_is_a_convex_combination_of_the_particles():
  model = small(particles=16, dropout=0.5)  # the dropout test's model: one compilation for both
  model.eval()
  x, _ = synthetic_batch(batch=2)
  velocity, particles, scores = (np.asarray(a, np.float64) for a in forward_and_decode(model, x))
  assert particles.shape == (2, 16, 2) and scores.shape == (2, 2, 16)
  assert np.all(scores >= 0)
  np.testing.assert_allclose(scores.sum(axis=-1), 1.0, atol=1e-5)
  np.testing.assert_allclose(velocity, np.einsum("bap,bpa->ba", scores, particles), atol=1e-5)
  assert np.all(velocity >= particles.min(axis=1) - 1e-6)
  assert np.all(velocity <= particles.max(axis=1) + 1e-6)


def test_dropout_follows_train_and_eval():
  model = small(particles=16, dropout=0.5)
  x, _ = synthetic_batch(batch=2)
  model.eval()
  np.testing.assert_array_equal(forward_and_decode(model, x)[0], forward_and_decode(model, x)[0])
  model.train()
  assert not np.allclose(forward_and_decode(model, x)[0], forward_and_decode(model, x)[0])


def test_wrong_windows_and_config_are_rejected():
  model = small()
  with pytest.raises(ValueError, match=r"expects \(b, 200, 6\)"):
    model(jnp.zeros((2, 100, 6)))
  with pytest.raises(ValueError, match=r"expects \(b, 200, 6\)"):
    model(jnp.zeros((2, 200, 5)))
  with pytest.raises(ConfigError, match="model.num_heads"):
    IMoTConfig(num_heads=7)
  with pytest.raises(ConfigError, match="model.trend_kernels"):
    IMoTConfig(trend_kernels=(8, 3))

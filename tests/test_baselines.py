"""TLIO, RNIN-VIO, IMUNet baselines: parameter counts, contract, losses, synthetic-data training."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from baselines_helpers import abstract_model, abstract_output, synthetic_batch, train_losses
from flax import nnx

from fdio_jax.errors import ConfigError
from fdio_jax.models import build_model
from fdio_jax.models.imunet import IMUNetConfig
from fdio_jax.models.losses import gaussian_nll, mean_of_gaussians
from fdio_jax.models.rnin import LSTM, RNIN, RNINConfig
from fdio_jax.models.summary import count_params, mflops_per_window

# Narrow variants for the training tests, built through the registry with config overrides: the
# loop and the loss, not the full width, are tested.
SMALL = {
  "tlio_resnet": dict(base_plane=8, trans_planes=8, fc_dim=32, dropout=0.0),
  "rnin": dict(base_plane=8, code_planes=8, lstm_size=16, fc_dim=16, dropout=0.0),
  "imunet": dict(stem_width=8, widths=(8, 16, 16, 16, 16)),
  "deepils": dict(base_plane=16, trans_planes=8, fc_dim=32, dropout=0.0),
}


def small(name, **overrides):
  return build_model(name, **{**SMALL[name], **overrides})


@pytest.mark.parametrize(
  "name, overrides, expected",
  [
    # Counted from the sources' layer lists (none of the papers states a count); the 3-output
    # variants are the sources' own networks (TLIO, RNIN-VIO regress 3D displacement).
    ("tlio_resnet", {}, 5_423_620),
    ("tlio_resnet", {"out_dim": 3}, 5_424_646),
    ("rnin", {}, 5_357_828),
    ("rnin", {"out_dim": 3}, 5_358_342),
    ("imunet", {}, 3_661_618),
    ("deepils", {}, 2_290_226),
  ],
)
def test_parameter_counts_and_output_shape(name, overrides, expected):
  model = abstract_model(name, **overrides)
  assert count_params(model) == expected
  y = abstract_output(model)
  assert y.shape == (2, overrides.get("out_dim", 2)) and y.dtype == jnp.float32


# DeepILS's LSTM compiles for about 20 s: the slow tier trains it.
_HEAVY_TO_TRAIN = ("deepils",)


@pytest.mark.parametrize(
  "name",
  [pytest.param(n, marks=pytest.mark.slow) if n in _HEAVY_TO_TRAIN else n for n in sorted(SMALL)],
)
def test_forward_backward_and_training(name):
  x, y = synthetic_batch()
  losses = train_losses(small(name), x, y)
  assert losses[-1] < losses[0] - 0.1 * abs(losses[0]), losses


@pytest.mark.parametrize("name", ["tlio_resnet", "rnin"])
def test_mse_objective_trains(name):
  x, y = synthetic_batch()
  losses = train_losses(small(name, objective="mse"), x, y)
  assert losses[-1] < 0.9 * losses[0], losses


def test_tlio_loss_is_the_gaussian_nll_of_its_two_heads():
  model = small("tlio_resnet")
  model.eval()
  x, y = synthetic_batch(batch=4)
  mean, log_std = model.predict(x)
  expected = np.mean((mean - y) ** 2 / (2 * np.exp(2 * log_std)) + log_std)
  loss, aux, velocity = model.loss(x, y)
  np.testing.assert_allclose(loss, expected, rtol=1e-6)
  np.testing.assert_allclose(aux["mse"], np.mean((mean - y) ** 2), rtol=1e-6)
  np.testing.assert_allclose(model(x), mean)
  np.testing.assert_allclose(velocity, mean)


def test_gaussian_nll_is_minimised_at_the_true_sigma():
  err = 0.3
  log_stds = jnp.linspace(-3.0, 1.0, 4001)
  nll = gaussian_nll(jnp.zeros_like(log_stds), jnp.full_like(log_stds, err), log_std=log_stds)
  best = log_stds[jnp.argmin(nll)]
  np.testing.assert_allclose(jnp.exp(best), err, rtol=1e-3)
  # The log-variance form (RNIN-VIO's) is the same likelihood.
  np.testing.assert_allclose(
    gaussian_nll(jnp.zeros_like(log_stds), jnp.full_like(log_stds, err), log_var=2 * log_stds),
    nll,
    rtol=1e-6,
    atol=1e-6,
  )
  with pytest.raises(ValueError, match="exactly one"):
    gaussian_nll(jnp.zeros(2), jnp.zeros(2))


def test_mean_of_gaussians_matches_float64_numpy_and_survives_tiny_sigmas():
  rng = np.random.default_rng(0)
  means = rng.normal(size=(3, 5, 2))
  log_stds = rng.uniform(-3.0, 1.0, size=(3, 5, 2))
  mean, log_var = mean_of_gaussians(jnp.asarray(means), jnp.asarray(log_stds))
  np.testing.assert_allclose(mean, means.mean(axis=1), rtol=1e-6, atol=1e-7)
  np.testing.assert_allclose(
    log_var, np.log(np.sum(np.exp(2 * log_stds), axis=1) / 5**2), rtol=1e-5, atol=1e-6
  )
  # sigma = e^-60: sigma^2 underflows in float32, the log variance must not (log(e^-120 / 4)).
  tiny = jnp.full((1, 4, 2), -60.0, jnp.float32)
  _, log_var = mean_of_gaussians(jnp.zeros_like(tiny), tiny)
  np.testing.assert_allclose(log_var, -120.0 - np.log(4.0), rtol=1e-6)


def test_rnin_window_is_the_mean_of_its_consecutive_sub_windows():
  model = small("rnin", num_sub_windows=4)
  model.eval()
  x, _ = synthetic_batch(batch=3)
  means, _ = model.predict_sequence(x.reshape(3, 4, 50, 6))
  np.testing.assert_allclose(model(x), means.mean(axis=1), rtol=1e-6, atol=1e-7)
  # Causal in time: the first step does not see the later sub-windows.
  x2 = x.at[:, 50:].set(0.0)
  np.testing.assert_allclose(model.predict(x2)[0][:, 0], means[:, 0], rtol=1e-6, atol=1e-7)


def test_rnin_nll_uses_the_variance_of_the_mean():
  model = small("rnin", objective="nll")
  model.eval()
  x, y = synthetic_batch(batch=4)
  means, log_stds = model.predict(x)
  var = np.sum(np.exp(2 * np.asarray(log_stds)), axis=1) / 2**2
  err = np.asarray(means).mean(axis=1) - np.asarray(y)
  np.testing.assert_allclose(
    model.loss(x, y)[0], np.mean(err**2 / (2 * var) + 0.5 * np.log(var)), rtol=1e-5
  )


def test_rnin_rejects_a_non_dividing_split():
  # A config error, raised when the config is made, before any module is built.
  with pytest.raises(ConfigError, match="'model.num_sub_windows': must divide model.window=200"):
    RNINConfig(num_sub_windows=3)


@pytest.mark.parametrize("unroll", [1, True])
def test_lstm_matches_torch(unroll):
  torch = pytest.importorskip("torch")
  lstm = LSTM(5, 4, unroll=unroll, rngs=nnx.Rngs(0))
  twin = torch.nn.LSTM(5, 4, batch_first=True)
  with torch.no_grad():
    twin.weight_ih_l0.copy_(torch.from_numpy(np.array(lstm.w_ih[...]).T))
    twin.weight_hh_l0.copy_(torch.from_numpy(np.array(lstm.w_hh[...]).T))
    twin.bias_ih_l0.copy_(torch.from_numpy(np.array(jax.random.normal(jax.random.key(1), (16,)))))
    twin.bias_hh_l0.copy_(torch.from_numpy(np.array(lstm.b_hh[...])))
  lstm.b_ih[...] = jnp.asarray(twin.bias_ih_l0.detach().numpy())
  x = np.random.default_rng(0).normal(size=(3, 6, 5)).astype(np.float32)
  with torch.no_grad():
    expected = twin(torch.from_numpy(x))[0].numpy()
  np.testing.assert_allclose(lstm(x), expected, atol=1e-6)
  assert sum(p.numel() for p in twin.parameters()) == count_params(lstm)


def test_mflops_count_every_lstm_step():
  # XLA's cost analysis counts a while-loop body once: the count unrolls CTIN's BiLSTM, whose
  # recurrent matmuls alone are 2 directions x (window - 1) more steps x 2 h (4 h) FLOPs
  # (h = width / 2).
  tiny = dict(width=8, num_heads=2, decoder_layers=1, ff_dim=16, key_groups=2, share_planes=4)
  tiny["window"] = 40
  rolled = mflops_per_window("ctin", scan_unroll=1, **tiny)
  h = tiny["width"] // 2
  assert mflops_per_window("ctin", **tiny) - rolled >= 2 * 39 * 2 * h * 4 * h / 1e6


def test_rnin_lstm_initialisation():
  lstm = RNIN(RNINConfig(), rngs=nnx.Rngs(0)).lstm
  w = np.asarray(lstm.w_hh[...])
  np.testing.assert_allclose(
    w @ w.T, np.eye(256), atol=1e-4
  )  # orthogonal rows, as torch's orthogonal_
  np.testing.assert_array_equal(
    np.asarray(lstm.b_hh[...]).reshape(4, 256).mean(axis=1), [0, 1, 0, 0]
  )


def test_imunet_input_skip_ties_it_to_200_samples():
  with pytest.raises(ConfigError, match="'model.head_channels': the input skip needs"):
    IMUNetConfig(window=100)


def test_deepils_loss_is_mse_plus_mae():
  model = small("deepils")
  model.eval()
  x, y = synthetic_batch(batch=4)
  err = np.asarray(model(x)) - np.asarray(y)
  np.testing.assert_allclose(model.loss(x, y)[0], np.mean(err**2) + np.mean(np.abs(err)), rtol=1e-5)

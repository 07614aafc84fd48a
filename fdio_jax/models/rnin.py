"""RNIN-VIO's network: a ResNet encoder per window, an LSTM over consecutive windows, two FC heads.

Source: D. Chen, N. Wang, R. Xu, W. Xie, H. Bao, G. Zhang, "RNIN-VIO: Robust Neural Inertial
Navigation Aided Visual-Inertial Odometry in Challenging Scenes", ISMAR 2021; public code
zju3dv/rnin-vio (``model/model_lstm.py``: ResNetLSTMSeqNet; ``config/resnet_lstm.yaml``:
layer_sizes [2, 2, 2, 2], lstm_size 256, 1 layer; ``config/default.yaml``: 100 Hz IMU, 1 s windows,
sequences of seq_len = 10 consecutive, non-overlapping windows; ``model/losses.py``;
``dataloader/dataset.py``).

Architecture of the source, per window of t samples (t = 100 there):
  Conv(6->64, k7, s2, p3, no bias) + BN + ReLU (no max-pool, unlike RoNIN)
  BasicBlocks [2, 2, 2, 2], planes 64/128/256/512, strides 1/2/2/2          -> (t/16 + 1, 512)
  Conv 1x1 512->128 (no bias) + BN, flatten                                -> 128 * (t/16 + 1)
  LSTM (1 layer, 256 units, zero initial state) over the sequence of windows
  per step: mean head and log-sigma head, each FC 256 + ReLU + Dropout 0.2, FC 256 + ReLU +
  Dropout 0.2, FC out_dim; the mean is the displacement of that window.
Initialisation as the source's ``initialize``: convs Kaiming-normal (fan_out, ReLU), BN (1, 0),
linear N(0, 0.01^2) / 0, LSTM weights orthogonal, biases 0 except the forget-gate part of the hidden
bias = 1. The LSTM keeps PyTorch's layout (gate order i, f, g, o; separate input and hidden biases),
so the parameter count is PyTorch's. Defaults: 5,357,828 trainable parameters (the source's network
at 100 samples per window with 3 outputs: 5,358,342).

How the LSTM sees a sequence inside this project's (b, 200, 6) -> (b, 2) contract (the choice asked
for; the source's LSTM runs over consecutive 1 s windows, which one window cannot supply):
- The 200-sample window is split into `num_sub_windows` consecutive, non-overlapping sub-windows,
  exactly as the source's sequence is made of consecutive, non-overlapping windows. Each is encoded
  by the ResNet, the LSTM runs over them in time order, each step predicts that sub-window's mean
  velocity, and the window's velocity is their mean (equal-length sub-windows, so the mean of the
  sub-window velocities is the window's mean velocity).
- Default `num_sub_windows = 2`, i.e. 100 samples per step: every layer then has the shape of the
  released network (its windows are 100 samples at 100 Hz), so the encoder, LSTM input size (896)
  and parameter count are the source's; the price is a 2-step recurrence over 0.5 s halves instead
  of 10 steps over 1 s windows. More steps (4 x 50 samples, ...) are a config change.
- `predict_sequence` exposes the source's own form, (b, s, t_sub, 6) -> per-step (b, s, 2) mean
  velocity and log sigma, for a data pipeline that supplies sequences of consecutive windows.

Loss: the source trains on per-window displacements plus 8x the error of their cumulative sums
(``get_sequence_smooth_loss``), with the covariance head switched on only after ``start_cov_epochs``
(2000 in the released config, more than its 201 epochs: the released run never trains the
covariance). Only the window's mean velocity is a target here, which is the last cumulative term
divided by the window's duration. Hence:
- ``objective="mse"`` (default, the released configuration): MSE of the window's velocity.
- ``objective="nll"``: the source's cumulative Gaussian NLL at the last step: the window mean has
  variance sum_i sigma_i^2 / S^2 (independent per-step errors, as the source's cumulative covariance
  assumes), NLL = (mu - v)^2 / (2 var) + 0.5 log var.
Output units: velocity (m/s) per step instead of displacement per window (m); horizontal axes only.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
from flax import nnx

from fdio_jax.config_fields import require
from fdio_jax.models.base import Objective, VelocityModel
from fdio_jax.models.losses import gaussian_nll, mean_of_gaussians, mse
from fdio_jax.models.resnet1d import (
  ConvBN,
  MLPHead,
  ResNet1DTrunk,
  ResNetConfig,
  flatten_channel_major,
)


@dataclasses.dataclass(frozen=True, kw_only=True)
class RNINConfig(ResNetConfig):
  """RNIN-VIO ResNet-LSTM hyper-parameters (defaults: ``config/resnet_lstm.yaml``, 2D output).

  num_sub_windows: LSTM steps the window (`ModelConfig.window`, 200) is split into (must divide
  it). objective: "mse" (released configuration) or "nll" (with the covariance head).
  scan_unroll: the LSTM's `jax.lax.scan` unroll (how it computes, not what; `mflops_per_window`
  unrolls fully, since XLA's cost analysis counts a loop body once).
  """

  num_sub_windows: int = 2
  code_planes: int = 128
  lstm_size: int = 256
  fc_dim: int = 256  # `ResNetConfig`'s, with RNIN-VIO's default
  dropout: float = 0.2  # likewise
  objective: Literal["mse", "nll"] = "mse"
  scan_unroll: int | bool = 1

  def check(self) -> None:
    super().check()
    require(
      self.num_sub_windows >= 1 and self.window % self.num_sub_windows == 0,
      "model.num_sub_windows",
      f"must divide model.window={self.window}",
    )


def lstm_sequence(xw: jax.Array, w_hh: jax.Array, *, unroll: int | bool = 1) -> jax.Array:
  """One LSTM layer over time, zero initial state, PyTorch's gate order (i, f, g, o).

  Args:
    xw: (b, s, 4h) input projections x_t W_ih + b_ih + b_hh, precomputed for all steps at once.
    w_hh: (h, 4h) recurrent kernel.
    unroll: `jax.lax.scan`'s unroll of the recurrence (how it computes, not what).

  Returns:
    (b, s, h) hidden states.
  """
  batch, hidden = xw.shape[0], w_hh.shape[0]

  def step(carry, xw_t):
    h, c = carry
    i, f, g, o = jnp.split(xw_t + h @ w_hh, 4, axis=-1)
    c = jax.nn.sigmoid(f) * c + jax.nn.sigmoid(i) * jnp.tanh(g)
    h = jax.nn.sigmoid(o) * jnp.tanh(c)
    return (h, c), h

  zeros = jnp.zeros((batch, hidden), xw.dtype)
  _, hs = jax.lax.scan(step, (zeros, zeros), jnp.swapaxes(xw, 0, 1), unroll=unroll)
  return jnp.swapaxes(hs, 0, 1)


class LSTM(nnx.Module):
  """Single-layer LSTM with PyTorch's parameters and RNIN-VIO's initialisation.

  (b, s, in) -> (b, s, h); `unroll` as `lstm_sequence`'s.
  """

  def __init__(self, in_features: int, hidden: int, *, unroll: int | bool = 1, rngs: nnx.Rngs):
    self.unroll = unroll
    orthogonal = nnx.initializers.orthogonal()
    self.w_ih = nnx.Param(orthogonal(rngs.params(), (in_features, 4 * hidden)))
    self.w_hh = nnx.Param(orthogonal(rngs.params(), (hidden, 4 * hidden)))
    self.b_ih = nnx.Param(jnp.zeros((4 * hidden,)))
    # Forget-gate bias 1 ("remember" at the start of training), as the source sets it.
    self.b_hh = nnx.Param(jnp.zeros((4 * hidden,)).at[hidden : 2 * hidden].set(1.0))

  def __call__(self, x: jax.Array) -> jax.Array:
    xw = x @ self.w_ih[...] + (self.b_ih[...] + self.b_hh[...])[None, None, :]
    return lstm_sequence(xw, self.w_hh[...], unroll=self.unroll)


class RNIN(VelocityModel):
  """RNIN-VIO ResNet-LSTM: (b, window, 6) IMU [gyro rad/s, acc m/s^2] -> (b, 2) velocity (m/s)."""

  def __init__(self, config: RNINConfig, *, rngs: nnx.Rngs):
    self.config = config
    self.sub_window = config.window // config.num_sub_windows
    self.trunk = ResNet1DTrunk(
      config.in_channels,
      base_plane=config.base_plane,
      group_sizes=config.group_sizes,
      stem_pool=False,
      rngs=rngs,
    )
    self.post = ConvBN(self.trunk.out_channels, config.code_planes, 1, rngs=rngs)
    code = config.code_planes * self.trunk.output_length(self.sub_window)
    self.lstm = LSTM(code, config.lstm_size, unroll=config.scan_unroll, rngs=rngs)
    self.mean_head = MLPHead(
      config.lstm_size, config.fc_dim, config.out_dim, dropout=config.dropout, rngs=rngs
    )
    self.log_std_head = MLPHead(
      config.lstm_size, config.fc_dim, config.out_dim, dropout=config.dropout, rngs=rngs
    )

  def predict_sequence(self, xs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The source's sequence form: consecutive windows -> per-step (mean velocity, log sigma).

    (b, s, sub_window, 6) consecutive windows -> per-step (mean velocity (b, s, 2) in m/s,
    log sigma (b, s, 2)).
    """
    b, s, t, c = xs.shape
    if (t, c) != (self.sub_window, self.config.in_channels):
      raise ValueError(
        f"expected (b, s, {self.sub_window}, {self.config.in_channels}) sequences, got {xs.shape}"
      )
    codes = flatten_channel_major(self.post(self.trunk(xs.reshape(b * s, t, c))))
    hidden = self.lstm(codes.reshape(b, s, -1))
    return self.mean_head(hidden), self.log_std_head(hidden)

  def predict(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(b, window, 6) -> per-sub-window (mean velocity (b, S, 2) in m/s, log sigma (b, S, 2))."""
    self.check_windows(x, self.config.window, self.config.in_channels)
    return self.predict_sequence(
      x.reshape(x.shape[0], self.config.num_sub_windows, self.sub_window, -1)
    )

  def __call__(self, x: jax.Array) -> jax.Array:
    return jnp.mean(self.predict(x)[0], axis=1)

  def _window_distribution(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(b, window, 6) -> (the window's mean velocity (b, 2) m/s, the log of its variance (b, 2)).

    The log variance is in log m^2/s^2. The mean of the sub-window means, whose variance is
    sum_i sigma_i^2 / S^2 (independent per-step errors, `mean_of_gaussians`); float32.
    """
    means, log_stds = self.predict(x)
    return mean_of_gaussians(means.astype(jnp.float32), log_stds.astype(jnp.float32))

  def velocity_and_sigma(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(b, window, 6) -> (velocity (b, 2) m/s, the sigma of the window's mean (b, 2) m/s).

    The sigma is the one the NLL objective scores. The method of `fdio_jax.models.base.SigmaModel`.
    """
    mean, log_var = self._window_distribution(x)
    return mean, jnp.exp(0.5 * log_var)

  def loss(self, x: jax.Array, target: jax.Array) -> Objective:
    """MSE (default) or cumulative Gaussian NLL of the window's (b, 2) velocity in m/s."""
    mean, log_var = self._window_distribution(x)
    target = target.astype(jnp.float32)
    squared = mse(mean, target)
    nll = jnp.mean(gaussian_nll(mean, target, log_var=log_var))
    aux = {"mse": squared, "nll": nll, "sigma_mean": jnp.mean(jnp.exp(0.5 * log_var))}
    return Objective(squared if self.config.objective == "mse" else nll, aux, mean)

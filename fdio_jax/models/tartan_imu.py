"""Tartan IMU's public foundation model: ResNet per 1 s sub-window, 2-layer LSTM, platform heads.

Sources: S. Zhao, S. Zhou, R. Blanchard, Y. Qiu, W. Wang, S. Scherer, "Tartan IMU: A Light
Foundation Model for Inertial Positioning in Robotics", CVPR 2025; official code
superxslam/TartanIMU (Apache-2.0; its README: "This public release includes the LSTM-based
`Foundation_Model`", the Transformer variant's core is not released), read here through forks
holding the same package:
fuRo-inc/TartanIMU ``tartan_imu/model/lstm/heads.py`` (OutputHead, FoundationModel),
``tartan_imu/model/common/losses.py`` (``single_head_velocity_loss``: 20 x L1;
``loss_distribution_diag``); resplendentHSHI/TartanIMU-Foundation ``model/model_lstm.py`` (the
older ResNetLSTMSeqNet, ResBlock, FcBlock, ``initialize``), ``config/resnet_lstm_multihead.yaml``;
and a third-party line-by-line account of superxslam @ 8a80250 with a parameter fixture
(BUG423/inertial-positioning-benchmark ``docs/algorithms/tartanimu.md``,
``tests/fixtures/algorithms/tartanimu.json``: every state-dict key and shape, 5,698,346 parameters).
Released configuration: imu_freq 200, sample_freq 40 (each 1 s sub-window decimated ``[::5]``),
layer_sizes [2, 2, 2, 2], lstm_size 128, lstm_layers 2, lstm_dropout 0.1, drop_ratio 0.3,
output_dim 3 with split_z, pred_velocity (the learnable ``velocity_scale``).

Architecture on one (b, 200, 6) window (defaults: one sub-window, S = 1):
  decimate [::5] (no anti-alias filter, as the source's data loader)        -> (b, 40, 6)
  Conv(6->64, k7, s2, p3, no bias) + BN + ReLU (no max-pool)                 -> (b, 20, 64)
  BasicBlocks [2, 2, 2, 2], planes 64/128/256/512, strides 1/2/2/2           -> (b, 3, 512)
  Conv 1x1 512->128 (no bias) + BN (no ReLU), channel-major flatten         -> (b, 384)
  LSTM 384->128, 2 layers, dropout 0.1 between them, zero initial state     -> (b, S, 128)
  per platform head (dog, human, car, drone; the released ModuleDict order), each
    xy:     FC 128->256, ReLU, Dropout 0.3, FC 256->256, ReLU, Dropout 0.3, FC 256->2
    z:      the same, FC 256->1
    log sigma: the same, FC 256->3
    mean = [xy, z] * velocity_scale (3,), initialised to ones; log sigma is not scaled
  output: the human head's (x, y), mean over the S steps                    -> (b, 2) m/s
  plus two FcBlocks 128->256->256->3 registered in the source's trunk (``model.output_block1/2``)
  that its Foundation forward never calls: kept (`trunk_fc_blocks`), never used.
Initialisation as the source: the trunk's ``initialize`` (convs Kaiming-normal fan_out / ReLU, BN
(1, 0), the trunk's linears, i.e. the unused FcBlocks, N(0, 0.01^2) / 0, both LSTM layers'
weights orthogonal and biases 0 except the forget-gate part of the hidden bias = 1); the heads are
built outside the trunk and keep PyTorch's default Linear init (U(+-1/sqrt(fan_in)) weights and
biases); velocity_scale ones. The LSTM keeps PyTorch's layout (gate order i, f, g, o; separate
input and hidden biases), so every parameter has a PyTorch counterpart.
Parameters (defaults): 5,698,346, the released model's: trunk 4,307,200 (stem 2,816, residual
groups 3,843,328, 1x1 code conv 65,792, LSTM 395,264), unused trunk FcBlocks 199,174, four heads of
297,993. The human forward uses 4,605,193 of them (trunk + human head); ``heads=("human",)``
with ``trunk_fc_blocks=False`` builds just those. 27.1 MFLOPs per window (`fdio models`).

Loss (``objective``):
- "l1" (default): the released code's training loss, ``single_head_velocity_loss``: 20 x the mean
  absolute error of the active (human) head's velocity, here over (b, 2). The released config
  never trains the log-sigma head: ``propcov`` is False and ``start_cov_epochs`` (200) exceeds the
  epochs (150 for the released weights), and in its body-frame mode the NLL branch is dead code.
- "mse": the paper's Eq. 2 (MSE on velocity), the loss the older code used before its covariance
  phase, and this project's default for every model without its own objective.
- "nll": the paper's Eq. 3, diagonal Gaussian NLL (mu - v)^2 / (2 sigma^2) + log sigma with the
  source's clamp of log sigma to [-10, 10] (``loss_distribution_diag``). The older code blends the
  MSE into it over 5 epochs; the training step here has no epoch, so the schedule is two runs as
  for TLIO (``objective=mse``, then ``objective=nll`` with ``train.init_from``).
"l1" is the default because the released code is the only source checkable here and the one
whose weights exist; the paper's schedule needs an epoch the loss does not get.

Choices where the source is silent or cannot be matched in the (b, 200, 6) -> (b, 2) contract:
- Which Tartan IMU: the public LSTM `Foundation_Model` (official code and weights). The June-2025
  checkpoint (a ResNet-LSTM-Transformer, ~2.75 M parameters by a third party's reconstruction)
  has no released core code; FDIO's text does not say which it compared, nor whether pre-trained.
  Trained from scratch here.
- Sub-windows: one 200-sample window (1 s at 200 Hz) is one of the source's sub-windows (1 s,
  decimated to 40 samples), and the LSTM runs one step from its zero state (``num_sub_windows=1``).
  Every layer then has the released shape and time scale, so released weights load and see the
  sample rate they were trained at; what is lost is the LSTM's context of the 9 preceding 1 s
  sub-windows (the source trains on 10-step sequences, each from a zero state, and reads the last
  step at test time). Splitting the 200 samples into shorter sub-windows instead would change the
  time scale (RNIN-VIO's choice) or, decimated, the layer shapes. ``num_sub_windows`` > 1 splits
  the window into consecutive sub-windows, each decimated, the window's velocity being the mean
  of theirs; ``window=2000, num_sub_windows=10`` is the source's 10 s sequence (scored here by
  the mean of its 10 steps, where the source's test reads the last one).
  `predict_sequence` takes the source's form, (b, s, 200, 6) consecutive sub-windows -> per-step
  3D velocity and log sigma of any head.
- Output: the human head's (x, y) (the released ``test.py`` reads the head of the batch's
  platform, human for pedestrians); its z output and the other heads stay built so that the
  parameter count and the state dict are the released ones (its pedestrian expert checkpoint has
  all four heads too). They get no gradient from the loss, as in the source for platforms absent
  from a batch. out_dim must be 2: the released head gives (x, y) and z from separate blocks.
- Frame: the released model reads body-frame IMU with gravity (``use_local_coord``) and regresses
  the body-frame velocity; here the input is this project's gravity-aligned, heading-agnostic
  frame and the output its horizontal velocity. From scratch this is the project's protocol;
  released weights would be used outside the frame they were trained in.
- Decimation ``[::5]`` without an anti-alias filter, as the source: 20-100 Hz content aliases into
  the 40 Hz input. Samples between the kept ones do not affect the output.
- The NLL with S sub-windows scores the window's mean, whose variance is sum_i sigma_i^2 / S^2
  (RNIN-VIO's cumulative form); with the default S = 1 it is the source's per-step NLL. The
  source's further clamp of the per-element NLL at 1e-8 (which stops the gradient wherever the NLL
  is negative) is not reproduced.
- `velocity_and_sigma` reports the human head's sigma; it is trained only with objective "nll".

Weights: Hugging Face ``Tartan-IMU/TartanIMU`` (``checkpoints/expert_human.pt``, ``unified.pt``:
``torch.save`` dicts whose ``model_state_dict`` loads ``strict`` into the released model) cannot be
downloaded in this environment. With a file at hand,
``fdio_jax.models.torch_interop.load_torch_checkpoint("tartan_imu", path)`` (or
``fdio evaluate --torch-checkpoint tartan_imu:FILE``) loads its state dict, BN statistics
included; the key map is `fdio_jax.models.torch_interop`'s ``_load_tartan_imu``.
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
from fdio_jax.models.rnin import LSTM
from fdio_jax.models.torch_style import torch_linear

Platform = Literal["dog", "human", "car", "drone"]
# The released FoundationModel's heads, in its ModuleDict's registration order.
PLATFORMS: tuple[Platform, ...] = ("dog", "human", "car", "drone")
# ``single_head_velocity_loss``'s weight of the L1 term.
L1_WEIGHT = 20.0
# ``loss_distribution_diag`` clamps log sigma to +-10 before exponentiating it.
LOG_STD_CLAMP = 10.0


@dataclasses.dataclass(frozen=True, kw_only=True)
class TartanIMUConfig(ResNetConfig):
  """Tartan IMU Foundation_Model hyper-parameters (defaults: ``resnet_lstm_multihead.yaml``).

  num_sub_windows: LSTM steps the window is split into (must divide `window`; 1: one 1 s step).
  decimation: keep every n-th sample of a sub-window (the source's imu_freq / sample_freq = 5).
  code_planes: channels of the 1x1 conv before the LSTM. lstm_size, lstm_layers, lstm_dropout: the
  LSTM (dropout between layers, train mode only). fc_dim, dropout: the FcBlocks' width and rate.
  heads: the platform heads built; output_head: the one whose (x, y) is the output.
  trunk_fc_blocks: build the two FcBlocks the source registers in its trunk but never calls.
  objective: "l1" (released code, 20 x L1), "mse" (paper Eq. 2), "nll" (paper Eq. 3).
  scan_unroll: the LSTM layers' `jax.lax.scan` unroll (how they compute, not what).
  """

  num_sub_windows: int = 1
  decimation: int = 5
  code_planes: int = 128
  lstm_size: int = 128
  lstm_layers: int = 2
  lstm_dropout: float = 0.1
  fc_dim: int = 256  # `ResNetConfig`'s, with the source's FcBlock mid_dim
  dropout: float = 0.3  # likewise, the source's drop_ratio
  heads: tuple[Platform, ...] = PLATFORMS
  output_head: Platform = "human"
  trunk_fc_blocks: bool = True
  objective: Literal["l1", "mse", "nll"] = "l1"
  scan_unroll: int | bool = 1

  def check(self) -> None:
    super().check()
    require(
      self.num_sub_windows >= 1 and self.window % self.num_sub_windows == 0,
      "model.num_sub_windows",
      f"must divide model.window={self.window}",
    )
    require(self.decimation >= 1, "model.decimation", "must be >= 1")
    require(
      self.code_planes >= 1 and self.lstm_size >= 1 and self.lstm_layers >= 1,
      "model.lstm_size",
      "code_planes, lstm_size and lstm_layers must be >= 1",
    )
    require(0 <= self.lstm_dropout < 1, "model.lstm_dropout", "must be in [0, 1)")
    require(
      bool(self.heads) and len(set(self.heads)) == len(self.heads),
      "model.heads",
      "must be non-empty, without repeats",
    )
    require(
      self.output_head in self.heads,
      "model.output_head",
      f"must be one of model.heads={self.heads}",
    )
    require(
      self.out_dim == 2,
      "model.out_dim",
      "Tartan IMU's head gives (x, y) and z from separate blocks: the output is the (x, y) pair, "
      f"out_dim 2, got {self.out_dim}",
    )


class PlatformHead(nnx.Module):
  """The released OutputHead (split_z, pred_velocity) for one platform.

  (..., lstm_size) LSTM features -> (mean velocity (..., 3) [x, y, z] m/s, times the learnable
  velocity_scale; log sigma (..., 3), log m/s, not scaled). Sub-modules and their released names:
  xy = output_block1, z = output_block1_z, log_std = output_block2.
  """

  def __init__(self, in_features: int, hidden: int, *, dropout: float, rngs: nnx.Rngs):
    def block(out: int) -> MLPHead:
      return MLPHead(in_features, hidden, out, dropout=dropout, make_linear=torch_linear, rngs=rngs)

    self.velocity_scale = nnx.Param(jnp.ones((3,)))
    self.xy = block(2)
    self.log_std = block(3)
    self.z = block(1)

  def __call__(self, h: jax.Array) -> tuple[jax.Array, jax.Array]:
    mean = jnp.concatenate([self.xy(h), self.z(h)], axis=-1)
    scale = self.velocity_scale[...].reshape((1,) * (mean.ndim - 1) + (3,))
    return mean * scale, self.log_std(h)


class TartanIMU(VelocityModel):
  """Tartan IMU Foundation_Model: (b, window, 6) IMU [gyro rad/s, acc m/s^2] -> (b, 2) m/s.

  Input and output in this project's gravity-aligned, heading-agnostic frame; the output is the
  `output_head` platform's horizontal velocity.
  """

  def __init__(self, config: TartanIMUConfig, *, rngs: nnx.Rngs):
    self.config = config
    self.sub_window = config.window // config.num_sub_windows
    self.decimated = len(range(0, self.sub_window, config.decimation))
    self.trunk = ResNet1DTrunk(
      config.in_channels,
      base_plane=config.base_plane,
      group_sizes=config.group_sizes,
      stem_pool=False,
      rngs=rngs,
    )
    self.post = ConvBN(self.trunk.out_channels, config.code_planes, 1, rngs=rngs)
    code = config.code_planes * self.trunk.output_length(self.decimated)
    self.lstm = nnx.List(
      [
        LSTM(
          code if i == 0 else config.lstm_size,
          config.lstm_size,
          unroll=config.scan_unroll,
          rngs=rngs,
        )
        for i in range(config.lstm_layers)
      ]
    )
    self.lstm_dropout = nnx.Dropout(config.lstm_dropout, rngs=rngs)
    # Registered in the source's trunk (``model.output_block1/2``, RoNIN-style init) and never
    # called: kept for the released parameter count and state dict only.
    self.trunk_fc_blocks = (
      nnx.List(
        [
          MLPHead(config.lstm_size, config.fc_dim, 3, dropout=config.dropout, rngs=rngs)
          for _ in range(2)
        ]
      )
      if config.trunk_fc_blocks
      else None
    )
    self.heads = nnx.Dict(
      {
        name: PlatformHead(config.lstm_size, config.fc_dim, dropout=config.dropout, rngs=rngs)
        for name in config.heads
      }
    )

  def _features(self, xs: jax.Array) -> jax.Array:
    """(b, s, sub_window, 6) consecutive sub-windows -> (b, s, lstm_size) LSTM outputs."""
    b, s, _, c = xs.shape
    # The source decimates in its data loader by plain slicing: samples 0, 5, 10, ... are kept.
    xs = xs[:, :, :: self.config.decimation].reshape(b * s, self.decimated, c)
    h = flatten_channel_major(self.post(self.trunk(xs))).reshape(b, s, -1)
    for i, layer in enumerate(self.lstm):
      # PyTorch's nn.LSTM(dropout=p) drops the outputs of every layer but the last.
      h = layer(self.lstm_dropout(h) if i else h)
    return h

  def predict_sequence(
    self, xs: jax.Array, head: Platform | None = None
  ) -> tuple[jax.Array, jax.Array]:
    """The source's sequence form: consecutive sub-windows -> per-step (mean velocity, log sigma).

    (b, s, sub_window, 6) consecutive sub-windows (200 Hz, this frame) -> per-step (mean velocity
    (b, s, 3) [x, y, z] m/s, log sigma (b, s, 3)) of `head` (default `output_head`); the LSTM runs
    over the s steps from a zero state.
    """
    b, s, t, c = xs.shape
    if (t, c) != (self.sub_window, self.config.in_channels):
      raise ValueError(
        f"expected (b, s, {self.sub_window}, {self.config.in_channels}) sequences, got {xs.shape}"
      )
    return self.heads[head or self.config.output_head](self._features(xs))

  def predict(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(b, window, 6) -> the output head's per-sub-window horizontal (mean velocity, log sigma).

    Mean velocity (b, S, 2) m/s, log sigma (b, S, 2), the horizontal axes.
    """
    self.check_windows(x, self.config.window, self.config.in_channels)
    mean, log_std = self.predict_sequence(
      x.reshape(x.shape[0], self.config.num_sub_windows, self.sub_window, -1)
    )
    return mean[..., :2], log_std[..., :2]

  def __call__(self, x: jax.Array) -> jax.Array:
    return jnp.mean(self.predict(x)[0], axis=1)

  def _window_distribution(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(b, window, 6) -> (the window's mean velocity (b, 2) m/s, the log of its variance (b, 2)).

    The log variance is in log m^2/s^2. The mean of the S sub-window means, variance
    sum_i sigma_i^2 / S^2 (`mean_of_gaussians`), each log sigma clamped to [-10, 10] as the
    source's NLL does; float32.
    """
    means, log_stds = self.predict(x)
    log_stds = jnp.clip(log_stds.astype(jnp.float32), -LOG_STD_CLAMP, LOG_STD_CLAMP)
    return mean_of_gaussians(means.astype(jnp.float32), log_stds)

  def velocity_and_sigma(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(b, window, 6) -> (velocity (b, 2) m/s, sigma of the window's mean (b, 2) m/s).

    The sigma is the one the NLL objective scores, meaningful only when trained with it. The method
    of `base.SigmaModel`.
    """
    mean, log_var = self._window_distribution(x)
    return mean, jnp.exp(0.5 * log_var)

  def loss(self, x: jax.Array, target: jax.Array) -> Objective:
    """20 x L1 (default), MSE or Gaussian NLL of the window's (b, 2) velocity in m/s."""
    mean, log_var = self._window_distribution(x)
    target = target.astype(jnp.float32)
    mae = jnp.mean(jnp.abs(mean - target))
    squared = mse(mean, target)
    nll = jnp.mean(gaussian_nll(mean, target, log_var=log_var))
    losses = {"l1": L1_WEIGHT * mae, "mse": squared, "nll": nll}
    aux = {"mae": mae, "mse": squared, "nll": nll, "sigma_mean": jnp.mean(jnp.exp(0.5 * log_var))}
    return Objective(losses[self.config.objective], aux, mean)

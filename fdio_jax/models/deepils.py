"""DeepILS: RoNIN's ResNet layout with depthwise separable convolutions and CBAM attention.

Source: O. Tariq et al., "DeepILS: Towards Accurate Domain Invariant AIoT-enabled Inertial
Localization System"; public code OmerTariq-KAIST/DeepILS (``src/models/DeepILS.py``: DeepILS,
BasicBlock1D, ChannelAttention, SpatialAttention, FCOutputModule; ``src/main.py``:
``DeepILS(6, 2, BasicBlock1D, [2, 2, 2, 2], base_plane=64, output_block=FCOutputModule,
kernel_size=3, fc_dim=512, in_dim=7, dropout=0.5, trans_planes=128)``, loss MSE + mean |error|).

Architecture, on (b, 200, 6):
  Conv(6->64, k5, s2, p3, no bias) + BN + ReLU + MaxPool(k3, s2, p1)          -> (b, 51, 64)
  block: DW(in, k3, stride) -> PW(in->out) -> BN -> ReLU -> DW(out, k3) -> PW(out->out) -> BN,
         times channel attention, times spatial attention, plus the input (or a strided 1x1 conv +
         BN projection), ReLU. DW = depthwise conv, PW = 1x1 conv, all without bias.
  channel attention (CBAM): sigmoid(MLP(avg over t) + MLP(max over t)), MLP = 1x1 conv C->C/16,
         ReLU, 1x1 conv C/16->C, no biases.
  spatial attention (CBAM): sigmoid(Conv(2->1, k7, p3, no bias)([mean over c, max over c])).
  groups [2, 2, 2, 2], planes 64/128/256/512, strides 1/2/2/2                 -> (b, 7, 512)
  RoNIN's head: Conv 1x1 512->128 + BN, flatten, FC 512 + ReLU + Dropout 0.5 (x2), FC 2.
Initialisation as the source's ``_initialize`` (RoNIN's: Kaiming-normal fan_out convs, BN (1, 0),
linear N(0, 0.01^2) / 0). 2,290,226 trainable parameters (counted from the source's layer list).

Loss: the source trains on MSE + mean absolute error of the velocity (``criterion(pred, targ) +
mean(|pred - targ|)``); `loss` returns that sum, with both terms in the aux dict.

Choices where the source is silent: the stem's padding 3 with a 5-tap kernel is kept as written
(it makes the stem output 101 samples, not 100); channels-last layout and PyTorch-order flatten as
in `fdio_jax.models.ronin_resnet`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import nnx

from fdio_jax.models.base import Objective, VelocityModel
from fdio_jax.models.losses import mse
from fdio_jax.models.resnet1d import (
  ConvBN,
  ResNet1DTrunk,
  ResNetConfig,
  RoninHeadConfig,
  TransitionFCHead,
  ronin_conv1d,
)
from fdio_jax.models.torch_style import batch_norm


class SeparableConv(nnx.Module):
  """Depthwise conv (k, stride), then a pointwise 1x1 conv, no biases: the source's conv_dw."""

  def __init__(
    self, in_planes: int, out_planes: int, kernel_size: int, *, stride: int = 1, rngs: nnx.Rngs
  ):
    self.depthwise = ronin_conv1d(
      in_planes, in_planes, kernel_size, stride=stride, groups=in_planes, rngs=rngs
    )
    self.pointwise = ronin_conv1d(in_planes, out_planes, 1, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    return self.pointwise(self.depthwise(x))


def _max_pool(x: jax.Array, axis: int) -> jax.Array:
  """The maximum of `x` along `axis` (kept as a length-1 axis), taken at its argmax.

  Its gradient goes to that one element, as PyTorch's max pooling sends it. `jnp.max`'s gradient
  instead spreads over the elements equal to the maximum, found by comparing `x` with it again;
  where XLA computes `x` twice and the two differ by a rounding (seen with its optimisations off),
  no element is equal and that gradient is 0/0.
  """
  return jnp.take_along_axis(x, jnp.argmax(x, axis=axis, keepdims=True), axis=axis)


class ChannelAttention(nnx.Module):
  """CBAM channel attention: (b, t, c) -> (b, 1, c) weights in (0, 1)."""

  def __init__(self, planes: int, *, ratio: int = 16, rngs: nnx.Rngs):
    self.fc1 = ronin_conv1d(planes, planes // ratio, 1, rngs=rngs)
    self.fc2 = ronin_conv1d(planes // ratio, planes, 1, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    mlp = lambda v: self.fc2(nnx.relu(self.fc1(v)))
    return jax.nn.sigmoid(mlp(jnp.mean(x, axis=1, keepdims=True)) + mlp(_max_pool(x, axis=1)))


class SpatialAttention(nnx.Module):
  """CBAM spatial (here: temporal) attention: (b, t, c) -> (b, t, 1) weights in (0, 1)."""

  def __init__(self, *, kernel_size: int = 7, rngs: nnx.Rngs):
    self.conv = ronin_conv1d(2, 1, kernel_size, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    pooled = jnp.concatenate([jnp.mean(x, axis=-1, keepdims=True), _max_pool(x, axis=-1)], axis=-1)
    return jax.nn.sigmoid(self.conv(pooled))


class AttentionBlock(nnx.Module):
  """DeepILS's residual block (see the module docstring). (b, t, in) -> (b, ceil(t/stride), out)."""

  def __init__(
    self, in_planes: int, planes: int, *, stride: int = 1, kernel_size: int = 3, rngs: nnx.Rngs
  ):
    self.conv1 = SeparableConv(in_planes, planes, kernel_size, stride=stride, rngs=rngs)
    self.bn1 = batch_norm(planes, rngs=rngs)
    self.conv2 = SeparableConv(planes, planes, kernel_size, rngs=rngs)
    self.bn2 = batch_norm(planes, rngs=rngs)
    self.channel_attention = ChannelAttention(planes, rngs=rngs)
    self.spatial_attention = SpatialAttention(rngs=rngs)
    needs_projection = stride != 1 or in_planes != planes
    self.downsample = (
      ConvBN(in_planes, planes, 1, stride=stride, rngs=rngs) if needs_projection else None
    )

  def __call__(self, x: jax.Array) -> jax.Array:
    out = nnx.relu(self.bn1(self.conv1(x)))
    out = self.bn2(self.conv2(out))
    out = self.channel_attention(out) * out
    out = self.spatial_attention(out) * out
    identity = x if self.downsample is None else self.downsample(x)
    return nnx.relu(out + identity)


@dataclasses.dataclass(frozen=True, kw_only=True)
class DeepILSConfig(ResNetConfig, RoninHeadConfig):
  """DeepILS hyper-parameters (defaults: the source's ``main.py`` network).

  `ModelConfig`'s shared fields (window, channels) beside them.
  """


class DeepILS(VelocityModel):
  """DeepILS: (b, window, 6) IMU [gyro rad/s, acc m/s^2] -> (b, 2) velocity in m/s."""

  def __init__(self, config: DeepILSConfig, *, rngs: nnx.Rngs):
    self.config = config
    self.trunk = ResNet1DTrunk(
      config.in_channels,
      base_plane=config.base_plane,
      group_sizes=config.group_sizes,
      stem_pool=True,
      stem_kernel=5,
      stem_padding=3,
      block=AttentionBlock,
      rngs=rngs,
    )
    self.head = TransitionFCHead.from_config(
      self.trunk.out_channels, config, length=self.trunk.output_length(config.window), rngs=rngs
    )

  def __call__(self, x: jax.Array) -> jax.Array:
    self.check_windows(x, self.config.window, self.config.in_channels)
    return self.head(self.trunk(x))

  def loss(self, x: jax.Array, target: jax.Array) -> Objective:
    """The source's objective: MSE + mean absolute error on (b, 2) velocities (m/s)."""
    pred, target = self(x).astype(jnp.float32), target.astype(jnp.float32)
    squared, mae = mse(pred, target), jnp.mean(jnp.abs(pred - target))
    return Objective(squared + mae, {"mse": squared, "mae": mae}, pred)

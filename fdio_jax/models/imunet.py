"""IMUNet: a ResNet-like 1D network built from depthwise separable convolutions.

Source: B. Zeinali, H. Zanddizari, M. J. Chang, "IMUNet: Efficient Regression Architecture for
Inertial IMU Navigation and Positioning", IEEE Transactions on Instrumentation and Measurement, 2024
(arXiv 2208.00068); public code BehnamZeinali/IMUNet, ``RONIN_torch/IMUNet.py``, its last complete
PyTorch version (commit e8a329a; a later stored version of the file holds only its header). Earlier
commits held other variants (a RoNIN ResNet1D with DSConv blocks and RoNIN's FC head; a Keras
network with SeparableConv1D): this module follows the final PyTorch network, the one with the
1024-filter stage, the 400-filter output convolution and the input skip described below.

Architecture, on (b, 200, 6):
  Conv(6->64, k7, s2, p3, no bias) + BN + ReLU + MaxPool(k3, s2, p1)                 -> (b, 50, 64)
  DS block = depthwise Conv(k3, stride s, p1, no bias) + BN + ELU + pointwise Conv 1x1 (no bias)
             + BN + ELU, plus the input (or a 1x1 stride-s conv + BN projection of it), then ELU.
  stage 1: 2 DS blocks 64->64 (identity shortcut)
  stages 3-7: DS block with projection (widths 64/128/256/512/1024, strides 1/2/2/2/2) followed by a
             DS block with identity shortcut                                         -> (b, 4, 1024)
  output block: Conv(1024->400, k2, s1, no padding, with bias) + BN                  -> (b, 3, 400)
  flatten (1200, PyTorch's channel-major order), then the source's learnable input skip
  ``out - W * flatten(input) + b`` (W, b: (1200,), the raw (6 x 200) window flattened channel-major;
  1200 = 400 x 3 = 6 x 200, which ties the network to 200-sample windows), ELU, FC 1200->2.
Activations are ELU (alpha 1) everywhere except the ReLU of the input block, as in the source.
Initialisation: the source sets none, so PyTorch's defaults (conv / linear weights and biases
U(+-1/sqrt(fan_in)), BN (1, 0)); W of the input skip N(0, 1), b zeros, as the source's
randn / zeros. 3,661,618 trainable parameters (counted from the source's layer list; the paper's
text gives none that could be checked here). Trained with MSE on velocity, as the source
(``torch.nn.MSELoss``).

Choices where the source is silent: channels-last layout; flattening in PyTorch's order so that the
elementwise input skip pairs the same elements as the source; batch norm as in
`fdio_jax.models.torch_style` (PyTorch's eps / momentum).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import nnx

from fdio_jax.config_fields import require
from fdio_jax.models.base import ModelConfig, VelocityModel
from fdio_jax.models.resnet1d import conv_out_length, flatten_channel_major, max_pool_3_2
from fdio_jax.models.torch_style import (
  batch_norm,
  conv1d,
  torch_default_bias_init,
  torch_default_kernel_init,
)


class DSBlock(nnx.Module):
  """IMUNet's DSConv (`project=True`) / DSConv_Regular (`project=False`) block.

  (b, t, in_channels) -> (b, ceil(t / stride), out_channels). Without projection the shortcut is the
  identity, which needs in_channels == out_channels and stride 1.
  """

  def __init__(
    self, in_channels: int, out_channels: int, *, stride: int = 1, project: bool, rngs: nnx.Rngs
  ):
    if not project and (in_channels != out_channels or stride != 1):
      raise ValueError(
        f"an identity shortcut needs equal widths and stride 1, got {in_channels}->"
        f"{out_channels}, stride {stride}"
      )
    self.depthwise = conv1d(
      in_channels, in_channels, 3, stride=stride, groups=in_channels, rngs=rngs
    )
    self.bn1 = batch_norm(in_channels, rngs=rngs)
    self.pointwise = conv1d(in_channels, out_channels, 1, rngs=rngs)
    self.bn2 = batch_norm(out_channels, rngs=rngs)
    if project:
      self.proj_conv = conv1d(in_channels, out_channels, 1, stride=stride, rngs=rngs)
      self.proj_bn = batch_norm(out_channels, rngs=rngs)
    else:
      self.proj_conv = self.proj_bn = None

  def __call__(self, x: jax.Array) -> jax.Array:
    out = nnx.elu(self.bn1(self.depthwise(x)))
    out = nnx.elu(self.bn2(self.pointwise(out)))
    residual = x if self.proj_conv is None else self.proj_bn(self.proj_conv(x))
    return nnx.elu(out + residual)


@dataclasses.dataclass(frozen=True, kw_only=True)
class IMUNetConfig(ModelConfig):
  """IMUNet hyper-parameters (defaults: the source's network).

  stem_width: channels of the input block and of the first stage's two blocks; widths / strides: the
  projected stages (the source's conv_3 .. conv_7); head_channels / head_kernel: the output conv.
  head_channels x (its output length) must equal in_channels x window for the input skip.
  """

  stem_width: int = 64
  widths: tuple[int, ...] = (64, 128, 256, 512, 1024)
  strides: tuple[int, ...] = (1, 2, 2, 2, 2)
  head_channels: int = 400
  head_kernel: int = 2

  def head_length(self) -> int:
    """Output length of the head conv: stem conv and pool, then each stage's stride."""
    length = conv_out_length(conv_out_length(self.window, 7, 2, 3), 3, 2, 1)
    for stride in self.strides:
      length = conv_out_length(length, 3, stride, 1)
    return conv_out_length(length, self.head_kernel, 1, 0)

  def check(self) -> None:
    super().check()
    require(
      len(self.widths) == len(self.strides),
      "model.widths",
      f"{len(self.widths)} widths but {len(self.strides)} strides",
    )
    features = self.head_channels * self.head_length()
    require(
      features == self.in_channels * self.window,
      "model.head_channels",
      f"the input skip needs head_channels x head output length ({features}) to equal "
      f"in_channels x window ({self.in_channels * self.window})",
    )


class IMUNet(VelocityModel):
  """IMUNet: (b, 200, 6) IMU [gyro rad/s, acc m/s^2] -> (b, 2) velocity in m/s."""

  def __init__(self, config: IMUNetConfig, *, rngs: nnx.Rngs):
    self.config = config
    self.stem_conv = conv1d(config.in_channels, config.stem_width, 7, stride=2, rngs=rngs)
    self.stem_bn = batch_norm(config.stem_width, rngs=rngs)
    blocks = [
      DSBlock(config.stem_width, config.stem_width, project=False, rngs=rngs) for _ in range(2)
    ]
    width = config.stem_width
    for out_width, stride in zip(config.widths, config.strides):
      blocks.append(DSBlock(width, out_width, stride=stride, project=True, rngs=rngs))
      blocks.append(DSBlock(out_width, out_width, project=False, rngs=rngs))
      width = out_width
    self.blocks = nnx.List(blocks)
    self.head_conv = conv1d(
      width, config.head_channels, config.head_kernel, use_bias=True, rngs=rngs
    )
    self.head_bn = batch_norm(config.head_channels, rngs=rngs)
    features = config.in_channels * config.window  # = head_channels x head_length(), checked
    self.skip_scale = nnx.Param(jax.random.normal(rngs.params(), (features,)))
    self.skip_bias = nnx.Param(jnp.zeros((features,)))
    self.fc = nnx.Linear(
      features,
      config.out_dim,
      kernel_init=torch_default_kernel_init,
      bias_init=torch_default_bias_init(features),
      rngs=rngs,
    )

  def __call__(self, x: jax.Array) -> jax.Array:
    self.check_windows(x, self.config.window, self.config.in_channels)
    y = max_pool_3_2(nnx.relu(self.stem_bn(self.stem_conv(x))))
    for block in self.blocks:
      y = block(y)
    out = flatten_channel_major(self.head_bn(self.head_conv(y)))
    out = (
      out - self.skip_scale[...][None, :] * flatten_channel_major(x) + self.skip_bias[...][None, :]
    )
    return self.fc(nnx.elu(out))

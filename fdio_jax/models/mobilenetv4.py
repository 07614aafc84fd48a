"""MobileNetV4-Conv-Small as a 1D network over IMU windows, with RoNIN's regression head.

Sources: D. Qin et al., "MobileNetV4: Universal Models for the Mobile Ecosystem", ECCV 2024
(arXiv 2404.10518); its official code, tensorflow/models
``official/vision/modeling/backbones/mobilenet.py`` (``MNV4ConvSmall_BLOCK_SPECS``) and
``official/vision/modeling/layers/nn_blocks.py`` (``UniversalInvertedBottleneckBlock``); timm's
PyTorch port (``_gen_mobilenet_v4``, ``'conv_small'``, and ``_init_weight_goog``), which has the
same block list. The FDIO paper compares against a 1D MobileNetV4-S, but no 1D version of it is
public (IMUNet's repository has 1D MobileNet, MobileNetV2, MnasNet and EfficientNet-B0, not V4;
DeepLite has no public code): this is our translation.

Translation rule (the same for `fdio_jax.models.repvit`): every k x k conv becomes a k-tap conv
over time, every 2D stride s a 1D stride s, with PyTorch's symmetric padding (k - 1) // 2; BN stays
BN, activations are the source's; the stem takes the 6 IMU channels instead of 3 RGB ones;
everything up to the global pooling is kept, and the pooling and the classifier after it are
replaced by RoNIN's head (`fdio_jax.models.resnet1d.TransitionFCHead`, as
`fdio_jax.models.ronin_resnet` uses it).

Architecture, on (b, 200, 6); ConvBN = conv (no bias) + BN, DW = depthwise, all activations ReLU:
  convbn  ConvBN k3 s2 6->32 + ReLU                                                  -> (b, 100, 32)
  convbn  ConvBN k3 s2 32->32 + ReLU, ConvBN k1 32->32 + ReLU                        -> (b, 50, 32)
  convbn  ConvBN k3 s2 32->96 + ReLU, ConvBN k1 96->64 + ReLU                        -> (b, 25, 64)
  UIB     (start DW k, middle DW k, stride, out, expand): (5, 5, 2, 96, 3), 4 x (0, 3, 1, 96, 2),
          (3, 0, 1, 96, 4)                                                           -> (b, 13, 96)
  UIB     (3, 3, 2, 128, 6), (5, 5, 1, 128, 4), (0, 5, 1, 128, 4), (0, 5, 1, 128, 3),
          2 x (0, 3, 1, 128, 4)                                                      -> (b, 7, 128)
  convbn  ConvBN k1 128->960 + ReLU                                                  -> (b, 7, 960)
  RoNIN's head: ConvBN 1x1 960->128, flatten (128 x 7, channel-major), FC 896->512 + ReLU + Dropout
          0.5, FC 512->512 + ReLU + Dropout 0.5, FC 512->2.
  UIB = [start DW ConvBN, no activation] -> 1x1 ConvBN expand to make_divisible(in x expand, 8) +
        ReLU -> [middle DW ConvBN + ReLU, carrying the stride] -> 1x1 ConvBN project (no
        activation), plus the input when stride 1 and in == out (no layer scale in Conv-Small).
The five stride-2 layers downsample 32x as in 2D: 200 samples -> 7, RoNIN ResNet's final length.
2,031,682 trainable parameters (1,800,386 with ``last_conv=False``). The 2D original has 3.8M
(the paper's table); its layer list with the 1x1 conv to 1280 and the 1000-class classifier counts
3,774,024 by our count (timm's 3.77M), 1,261,664 of them before the pooling (ours: 1,185,600).

Initialisation as timm's port (``_init_weight_goog``, "as per Tensorflow official
implementations"): conv kernels N(0, 2 / fan_out), fan_out = k x out / groups; BN (1, 0); the head
is RoNIN's (`TransitionFCHead`). Trained with MSE on velocity (the base class's `loss`).

Choices where the source is silent:
- Keep the 1x1 conv to 960 channels: it is in the block list before the global pooling (timm's
  stage 4, TF's last spec before ``gpooling``), so it is backbone; the 1x1 conv to 1280 acts on the
  pooled vector, part of the classifier head that RoNIN's head replaces. ``last_conv=False`` stops
  at the last UIB stage's 128 channels instead.
- Stages 1-2 are plain conv-BN-ReLU pairs, as in both codes (the paper's table names them FusedIB).
- Padding: PyTorch's symmetric (k - 1) // 2 (timm's), not TF's "same", which pads one sample more
  at the end for stride 2; BN: PyTorch's eps and momentum (`fdio_jax.models.torch_style`), not
  TF's 1e-3 / 0.99.
- ``width_multiplier`` scales every width by make_divisible(c x m, 8) (the TF backbone's filter
  scaling), so that narrow variants can be built for tests.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import nnx

from fdio_jax.config_fields import require
from fdio_jax.models.base import VelocityModel
from fdio_jax.models.resnet1d import ConvBN, RoninHeadConfig, TransitionFCHead, conv_out_length


def make_divisible(value: float, divisor: int = 8, *, round_limit: float = 0.9) -> int:
  """The channel count nearest `value` that `divisor` divides, at least `divisor`.

  It is not below ``round_limit x value`` (TF's ``make_divisible``, RepViT's ``_make_divisible``;
  timm's SE uses round_limit 0).
  """
  rounded = max(divisor, int(value + divisor / 2) // divisor * divisor)
  return rounded + divisor if rounded < round_limit * value else rounded


def goog_conv_init(groups: int) -> nnx.initializers.Initializer:
  """timm's ``_init_weight_goog`` for a conv kernel (k, in / groups, out): N(0, 2 / fan_out).

  fan_out = k x out / groups (so k for a depthwise conv).
  """

  def init(key, shape, dtype=jnp.float32):
    kernel_size, _, out_channels = shape
    std = math.sqrt(2.0 / (kernel_size * out_channels // groups))
    return std * jax.random.normal(key, shape, dtype)

  return init


class BlockSpec(NamedTuple):
  """One entry of a MobileNetV4 block list (TF's ``block_spec_schema``, the fields Conv-Small uses).

  kind 'convbn': ConvBN(kernel, stride) + ReLU to `filters`. kind 'uib': start / middle depthwise
  kernels (0 = absent), stride (carried by the middle depthwise), `filters` out, `expand` ratio.
  """

  kind: str
  filters: int
  stride: int = 1
  kernel: int = 0
  start_dw: int = 0
  middle_dw: int = 0
  expand: float = 0.0


def _convbn(kernel: int, stride: int, filters: int) -> BlockSpec:
  return BlockSpec("convbn", filters, stride, kernel=kernel)


def _uib(start_dw: int, middle_dw: int, stride: int, filters: int, expand: float) -> BlockSpec:
  return BlockSpec("uib", filters, stride, start_dw=start_dw, middle_dw=middle_dw, expand=expand)


# MNV4ConvSmall_BLOCK_SPECS of tensorflow/models, up to the global pooling; its last entry (the
# 1x1 conv to 960) is dropped with last_conv=False.
CONV_SMALL_SPECS: tuple[BlockSpec, ...] = (
  _convbn(3, 2, 32),
  _convbn(3, 2, 32),
  _convbn(1, 1, 32),
  _convbn(3, 2, 96),
  _convbn(1, 1, 64),
  _uib(5, 5, 2, 96, 3.0),  # ExtraDW
  *[_uib(0, 3, 1, 96, 2.0)] * 4,  # IB
  _uib(3, 0, 1, 96, 4.0),  # ConvNext
  _uib(3, 3, 2, 128, 6.0),  # ExtraDW
  _uib(5, 5, 1, 128, 4.0),  # ExtraDW
  _uib(0, 5, 1, 128, 4.0),  # IB
  _uib(0, 5, 1, 128, 3.0),  # IB
  *[_uib(0, 3, 1, 128, 4.0)] * 2,  # IB
  _convbn(1, 1, 960),
)


class ConvBNReLU(nnx.Module):
  """MobileNetV4's 'convbn' block: ConvBN + ReLU, (b, t, in) -> (b, ceil(t / stride), out)."""

  def __init__(
    self, in_channels: int, out_channels: int, kernel_size: int, *, stride: int, rngs: nnx.Rngs
  ):
    self.conv_bn = ConvBN(
      in_channels,
      out_channels,
      kernel_size,
      stride=stride,
      kernel_init=goog_conv_init(1),
      rngs=rngs,
    )

  def __call__(self, x: jax.Array) -> jax.Array:
    return nnx.relu(self.conv_bn(x))


class UniversalInvertedBottleneck(nnx.Module):
  """MobileNetV4's UIB (universal inverted bottleneck): see the module docstring.

  TF's ``UniversalInvertedBottleneckBlock`` with middle_dw_downsample, no layer scale, no ending
  depthwise.

  (b, t, in_channels) -> (b, ceil(t / stride), out_channels).
  """

  def __init__(
    self,
    in_channels: int,
    out_channels: int,
    *,
    start_dw: int,
    middle_dw: int,
    stride: int,
    expand: float,
    rngs: nnx.Rngs,
  ):
    if stride > 1 and not middle_dw:
      raise ValueError("a strided UIB needs a middle depthwise conv (TF: middle_dw_downsample)")
    hidden = make_divisible(in_channels * expand)

    def depthwise(channels: int, kernel: int, stride: int) -> ConvBN | None:
      if not kernel:
        return None
      init = goog_conv_init(channels)
      return ConvBN(
        channels, channels, kernel, stride=stride, groups=channels, kernel_init=init, rngs=rngs
      )

    self.start_dw = depthwise(in_channels, start_dw, 1)
    self.expand = ConvBN(in_channels, hidden, 1, kernel_init=goog_conv_init(1), rngs=rngs)
    self.middle_dw = depthwise(hidden, middle_dw, stride)
    self.project = ConvBN(hidden, out_channels, 1, kernel_init=goog_conv_init(1), rngs=rngs)
    self.residual = stride == 1 and in_channels == out_channels

  def __call__(self, x: jax.Array) -> jax.Array:
    y = x if self.start_dw is None else self.start_dw(x)  # no activation after the start DW
    y = nnx.relu(self.expand(y))
    if self.middle_dw is not None:
      y = nnx.relu(self.middle_dw(y))
    y = self.project(y)
    return x + y if self.residual else y


def strided_length(length: int, layers: tuple[tuple[int, int], ...]) -> int:
  """Time length (samples) after convs given as (kernel, stride) pairs.

  Each conv is padded (kernel - 1) // 2 at both ends.
  """
  for kernel, stride in layers:
    length = conv_out_length(length, kernel, stride, (kernel - 1) // 2)
  return length


@dataclasses.dataclass(frozen=True, kw_only=True)
class MobileNetV4Config(RoninHeadConfig):
  """MobileNetV4-Conv-Small (1D) hyper-parameters; defaults: the source's block list.

  Attributes:
    width_multiplier: scales every width (make_divisible(c x m, 8)); 1 = the source.
    last_conv: keep the block list's final 1x1 conv to 960 channels (module docstring).
  """

  width_multiplier: float = 1.0
  last_conv: bool = True

  def specs(self) -> tuple[BlockSpec, ...]:
    """The block list with widths scaled by `width_multiplier`."""
    specs = CONV_SMALL_SPECS if self.last_conv else CONV_SMALL_SPECS[:-1]
    # Every source width is a multiple of 8, so multiplier 1 keeps them as they are.
    scale = lambda c: make_divisible(c * self.width_multiplier)
    return tuple(s._replace(filters=scale(s.filters)) for s in specs)

  def output_length(self) -> int:
    """Time length of the last feature map (7 for 200 samples: five stride-2 layers)."""
    # The stride sits on the conv of a convbn and on the middle depthwise of a UIB.
    layers = tuple((s.kernel or s.middle_dw or 1, s.stride) for s in self.specs())
    return strided_length(self.window, layers)

  def check(self) -> None:
    super().check()
    require(self.width_multiplier > 0, "model.width_multiplier", "must be > 0")


class MobileNetV4(VelocityModel):
  """MobileNetV4-Conv-Small (1D) + RoNIN's head: (b, window, 6) IMU -> (b, 2) velocity in m/s.

  The IMU [gyro rad/s, acc m/s^2] in the heading-agnostic frame, the velocity in the same frame.
  """

  def __init__(self, config: MobileNetV4Config, *, rngs: nnx.Rngs):
    self.config = config
    blocks = []
    channels = config.in_channels
    for spec in config.specs():
      if spec.kind == "convbn":
        block = ConvBNReLU(channels, spec.filters, spec.kernel, stride=spec.stride, rngs=rngs)
      else:
        block = UniversalInvertedBottleneck(
          channels,
          spec.filters,
          start_dw=spec.start_dw,
          middle_dw=spec.middle_dw,
          stride=spec.stride,
          expand=spec.expand,
          rngs=rngs,
        )
      blocks.append(block)
      channels = spec.filters
    self.blocks = nnx.List(blocks)
    self.head = TransitionFCHead.from_config(
      channels, config, length=config.output_length(), rngs=rngs
    )

  def __call__(self, x: jax.Array) -> jax.Array:
    self.check_windows(x, self.config.window, self.config.in_channels)
    for block in self.blocks:
      x = block(x)
    return self.head(x)

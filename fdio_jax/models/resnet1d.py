"""Shared 1D building blocks of ResNet-family baselines (RoNIN, TLIO, RNIN-VIO, IMUNet, DeepILS).

All modules are channels-last: activations are (b, t, c). Where a source flattens a (b, c, t)
PyTorch tensor into a fully connected layer, `flatten_channel_major` reproduces PyTorch's element
order so that the weights of the fully connected layer are a plain transpose of PyTorch's (see
`fdio_jax.models.torch_interop`).

Initialisers follow the sources: RoNIN, TLIO, RNIN-VIO and DeepILS re-initialise every layer after
construction (convolutions Kaiming-normal with fan_out and the ReLU gain, `ronin_conv1d`; batch-norm
scale 1 and bias 0; linear weights N(0, 0.01^2) and bias 0); IMUNet keeps PyTorch's defaults.
Convolutions, batch norm and PyTorch's default initialisers are `fdio_jax.models.torch_style`'s.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx
from jax.typing import ArrayLike

from fdio_jax.config_fields import require
from fdio_jax.models.base import ModelConfig
from fdio_jax.models.torch_style import batch_norm, conv1d

# Kaiming normal, mode fan_out, ReLU gain sqrt(2): std = sqrt(2 / (out_channels * kernel_size)).
ronin_conv_init = nnx.initializers.variance_scaling(2.0, "fan_out", "normal")
# N(0, 0.01^2) weights and zero biases for every linear layer of RoNIN / TLIO / RNIN-VIO.
ronin_linear_init = nnx.initializers.normal(0.01)


def ronin_conv1d(in_channels: int, out_channels: int, kernel_size: int, **kwargs) -> nnx.Conv:
  """`torch_style.conv1d` (no bias by default) with RoNIN's Kaiming-normal (fan_out) kernel init."""
  return conv1d(in_channels, out_channels, kernel_size, kernel_init=ronin_conv_init, **kwargs)


def linear(in_features: int, out_features: int, *, rngs: nnx.Rngs) -> nnx.Linear:
  """Linear layer with RoNIN's initialisation: weight N(0, 0.01^2), bias 0."""
  return nnx.Linear(
    in_features,
    out_features,
    kernel_init=ronin_linear_init,
    bias_init=nnx.initializers.zeros_init(),
    rngs=rngs,
  )


def max_pool_3_2(x: jax.Array) -> jax.Array:
  """MaxPool1d(kernel 3, stride 2, padding 1) on (b, t, c); padded positions never win (-inf)."""
  return nnx.max_pool(x, window_shape=(3,), strides=(2,), padding=((1, 1),))


def flatten_channel_major(x: jax.Array) -> jax.Array:
  """(b, t, c) -> (b, c * t) in PyTorch's ``x.view(b, -1)`` order of a (b, c, t) tensor."""
  return jnp.swapaxes(x, 1, 2).reshape(x.shape[0], -1)


def conv_out_length(length: int, kernel_size: int, stride: int, pad: int) -> int:
  """Output length of a 1D convolution / pooling window (PyTorch's formula, dilation 1)."""
  return (length + 2 * pad - kernel_size) // stride + 1


@dataclasses.dataclass(frozen=True, kw_only=True)
class FCHeadConfig(ModelConfig):
  """The fields of a fully connected head (`MLPHead`), with their checks.

  Attributes:
    fc_dim: width of the head's fully connected layers.
    dropout: dropout rate of the head, in [0, 1).
  """

  fc_dim: int = 512
  dropout: float = 0.5

  def check(self) -> None:
    super().check()
    require(self.fc_dim >= 1, "model.fc_dim", "must be >= 1")
    require(0 <= self.dropout < 1, "model.dropout", "must be in [0, 1)")


@dataclasses.dataclass(frozen=True, kw_only=True)
class RoninHeadConfig(FCHeadConfig):
  """The fields of a backbone topped with RoNIN's head (`TransitionFCHead`), with their checks.

  Attributes:
    trans_planes: channels of the head's 1x1 transition conv.
  """

  trans_planes: int = 128

  def check(self) -> None:
    super().check()
    require(self.trans_planes >= 1, "model.trans_planes", "must be >= 1")


@dataclasses.dataclass(frozen=True, kw_only=True)
class ResNetConfig(FCHeadConfig):
  """The fields of every model built on `ResNet1DTrunk` (RoNIN's ResNet1D layout).

  With their range checks; each such model's config extends it (and may change a default). Its
  fully connected head's fields are `FCHeadConfig`'s.

  Attributes:
    base_plane: channels of the stem and of the first residual group (doubled per group).
    group_sizes: residual blocks per group.
  """

  base_plane: int = 64
  group_sizes: tuple[int, ...] = (2, 2, 2, 2)

  def check(self) -> None:
    super().check()
    require(self.base_plane >= 1, "model.base_plane", "must be >= 1")
    require(
      bool(self.group_sizes) and all(g >= 1 for g in self.group_sizes),
      "model.group_sizes",
      "must be non-empty, >= 1 each",
    )


def fold_batch_norm(
  kernel: ArrayLike, bias: ArrayLike, bn: nnx.BatchNorm
) -> tuple[np.ndarray, np.ndarray]:
  """(kernel, bias) of a conv followed by `bn` in eval mode, as the kernel and bias of one conv.

  kernel (k, in / groups, out), bias (out,): BN(conv(x) + bias) = conv'(x) + bias'. In NumPy
  float64: a one-off transform, exact up to the final cast, and free of per-shape XLA
  compilations.
  """
  as64 = lambda a: np.asarray(a, np.float64)
  scale = as64(bn.scale[...]) / np.sqrt(as64(bn.var[...]) + bn.epsilon)
  folded_bias = (as64(bias) - as64(bn.mean[...])) * scale + as64(bn.bias[...])
  return as64(kernel) * scale[None, None, :], folded_bias


def biased_conv_like(conv: nnx.Conv, kernel: ArrayLike, bias: ArrayLike) -> nnx.Conv:
  """A conv with `conv`'s geometry and dtype holding `kernel` and `bias`.

  The geometry: kernel size, stride, padding, groups; `kernel` (k, in / groups, out) and `bias`
  (out,). The inference form of a structurally re-parameterised block.
  """
  dtype = conv.kernel[...].dtype
  return nnx.Conv(
    conv.in_features,
    conv.out_features,
    kernel_size=conv.kernel_size,
    strides=conv.strides,
    padding=conv.padding,
    feature_group_count=conv.feature_group_count,
    use_bias=True,
    kernel_init=lambda *_: jnp.asarray(kernel, dtype),
    bias_init=lambda *_: jnp.asarray(bias, dtype),
    rngs=nnx.Rngs(0),  # unused: both initialisers return the given values
  )


class ConvBN(nnx.Module):
  """Conv1d (no bias, optionally grouped) + BatchNorm1d, foldable into one biased conv (`fuse`).

  RoNIN's shortcut and transition layers, MobileNetV4's "convbn" and RepViT's ``Conv2d_BN``;
  `bn_scale` sets the BN's initial gamma (RepViT zero-inits the last BN of each FFN).
  (b, t, in_channels) -> (b, ceil(t / stride), out_channels) for odd kernels.
  """

  def __init__(
    self,
    in_channels: int,
    out_channels: int,
    kernel_size: int = 1,
    *,
    stride: int = 1,
    groups: int = 1,
    kernel_init: nnx.initializers.Initializer = ronin_conv_init,
    bn_scale: float = 1.0,
    rngs: nnx.Rngs,
  ):
    self.conv = conv1d(
      in_channels,
      out_channels,
      kernel_size,
      stride=stride,
      groups=groups,
      kernel_init=kernel_init,
      rngs=rngs,
    )
    self.bn = batch_norm(out_channels, rngs=rngs)
    if bn_scale != 1.0:  # only where it changes the default: eager ops compile once per shape
      self.bn.scale[...] = jnp.full((out_channels,), bn_scale, jnp.float32)

  def __call__(self, x: jax.Array) -> jax.Array:
    return self.bn(self.conv(x))

  def folded(self) -> tuple[np.ndarray, np.ndarray]:
    """(kernel, bias) of the one conv this module equals in eval mode, in float64.

    kernel (k, in / groups, out), bias (out,): kernel x gamma / sigma and beta - mu x gamma / sigma
    (sigma = sqrt(running var + eps)), RepViT's ``Conv2d_BN.fuse``.
    """
    return fold_batch_norm(self.conv.kernel[...], np.zeros(self.conv.out_features), self.bn)

  def fuse(self) -> nnx.Conv:
    """The eval-mode equivalent: one conv with bias (`folded`).

    With this module's conv's kernel size, stride, padding and groups: (b, t, in) -> (b, t_out, out)
    as this module.
    """
    return biased_conv_like(self.conv, *self.folded())


class BasicBlock1D(nnx.Module):
  """ResNet basic block: conv-BN-ReLU-conv-BN plus the (projected) input, then ReLU.

  The first conv carries the stride; when stride != 1 or the width changes, the shortcut is a
  strided 1x1 conv + BN (RoNIN / TLIO / RNIN-VIO all do this).
  (b, t, in_planes) -> (b, ceil(t/stride), planes).
  """

  def __init__(
    self, in_planes: int, planes: int, *, stride: int = 1, kernel_size: int = 3, rngs: nnx.Rngs
  ):
    self.conv1 = ronin_conv1d(in_planes, planes, kernel_size, stride=stride, rngs=rngs)
    self.bn1 = batch_norm(planes, rngs=rngs)
    self.conv2 = ronin_conv1d(planes, planes, kernel_size, rngs=rngs)
    self.bn2 = batch_norm(planes, rngs=rngs)
    needs_projection = stride != 1 or in_planes != planes
    self.downsample = (
      ConvBN(in_planes, planes, 1, stride=stride, rngs=rngs) if needs_projection else None
    )

  def __call__(self, x: jax.Array) -> jax.Array:
    out = nnx.relu(self.bn1(self.conv1(x)))
    out = self.bn2(self.conv2(out))
    identity = x if self.downsample is None else self.downsample(x)
    return nnx.relu(out + identity)


class ResNet1DTrunk(nnx.Module):
  """The ResNet-18-style 1D trunk shared by RoNIN, TLIO, RNIN-VIO and DeepILS.

  Input block: Conv(in -> base, k `stem_kernel`, s2, p `stem_padding`, no bias) + BN + ReLU, then
  MaxPool(k3, s2, p1) when `stem_pool` (RoNIN, TLIO, DeepILS; RNIN-VIO has none). Residual groups
  of `block` (default `BasicBlock1D`; called as block(in, out, stride=, kernel_size=, rngs=)),
  widths base * 2^i, strides [1, 2, 2, ...].

  (b, t, in_channels) -> (b, `output_length(t)`, base * 2^(len(group_sizes)-1)).
  """

  def __init__(
    self,
    in_channels: int,
    *,
    base_plane: int = 64,
    group_sizes: Sequence[int] = (2, 2, 2, 2),
    kernel_size: int = 3,
    stem_pool: bool = True,
    stem_kernel: int = 7,
    stem_padding: int = 3,
    block: Callable[..., nnx.Module] | None = None,
    rngs: nnx.Rngs,
  ):
    block = BasicBlock1D if block is None else block
    self.stem_pool = stem_pool
    self.stem_kernel, self.stem_padding = stem_kernel, stem_padding
    self.stem_conv = ronin_conv1d(
      in_channels, base_plane, stem_kernel, stride=2, padding=stem_padding, rngs=rngs
    )
    self.stem_bn = batch_norm(base_plane, rngs=rngs)
    self.planes = tuple(base_plane * 2**i for i in range(len(group_sizes)))
    self.strides = tuple([1] + [2] * (len(group_sizes) - 1))
    groups = []
    in_planes = base_plane
    for planes, stride, size in zip(self.planes, self.strides, group_sizes):
      blocks = [block(in_planes, planes, stride=stride, kernel_size=kernel_size, rngs=rngs)]
      blocks += [
        block(planes, planes, stride=1, kernel_size=kernel_size, rngs=rngs) for _ in range(size - 1)
      ]
      groups.append(nnx.List(blocks))
      in_planes = planes
    self.groups = nnx.List(groups)

  @property
  def out_channels(self) -> int:
    return self.planes[-1]

  def output_length(self, length: int) -> int:
    """Time length after the trunk.

    200 -> 7 with the stem pool (RoNIN's in_dim), 200 -> 13 without.
    """
    length = conv_out_length(length, self.stem_kernel, 2, self.stem_padding)
    if self.stem_pool:
      length = conv_out_length(length, 3, 2, 1)
    for stride in self.strides:
      length = conv_out_length(length, 3, stride, 1)
    return length

  def __call__(self, x: jax.Array) -> jax.Array:
    x = nnx.relu(self.stem_bn(self.stem_conv(x)))
    if self.stem_pool:
      x = max_pool_3_2(x)
    for group in self.groups:
      for block in group:
        x = block(x)
    return x


class MLPHead(nnx.Module):
  """Linear-ReLU-Dropout-Linear-ReLU-Dropout-Linear: the fully connected head of all four sources.

  (..., in_features) -> (..., out_features). `make_linear` builds each Linear: RoNIN's
  initialisation (`linear`) by default; Tartan IMU's heads keep PyTorch's default one.
  """

  def __init__(
    self,
    in_features: int,
    hidden: int,
    out_features: int,
    *,
    dropout: float,
    make_linear: Callable[..., nnx.Linear] = linear,
    rngs: nnx.Rngs,
  ):
    self.fc1 = make_linear(in_features, hidden, rngs=rngs)
    self.fc2 = make_linear(hidden, hidden, rngs=rngs)
    self.fc3 = make_linear(hidden, out_features, rngs=rngs)
    self.dropout = nnx.Dropout(dropout, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    x = self.dropout(nnx.relu(self.fc1(x)))
    x = self.dropout(nnx.relu(self.fc2(x)))
    return self.fc3(x)


class TransitionFCHead(nnx.Module):
  """RoNIN's FCOutputModule / TLIO's FcBlock: 1x1 conv + BN to `trans_planes`, flatten, `MLPHead`.

  (b, length, in_planes) -> (b, out_features).
  """

  def __init__(
    self,
    in_planes: int,
    out_features: int,
    *,
    length: int,
    trans_planes: int = 128,
    fc_dim: int = 512,
    dropout: float = 0.5,
    rngs: nnx.Rngs,
  ):
    self.transition = ConvBN(in_planes, trans_planes, 1, rngs=rngs)
    self.mlp = MLPHead(trans_planes * length, fc_dim, out_features, dropout=dropout, rngs=rngs)

  @classmethod
  def from_config(
    cls, in_planes: int, config: RoninHeadConfig, *, length: int, rngs: nnx.Rngs
  ) -> TransitionFCHead:
    """The head of `config` on a backbone's (b, length, in_planes) output.

    From its trans_planes, fc_dim, dropout, out_dim.
    """
    return cls(
      in_planes,
      config.out_dim,
      length=length,
      trans_planes=config.trans_planes,
      fc_dim=config.fc_dim,
      dropout=config.dropout,
      rngs=rngs,
    )

  def __call__(self, x: jax.Array) -> jax.Array:
    return self.mlp(flatten_channel_major(self.transition(x)))

"""Small parameter-owning layers of FDIO and its Mamba mixer.

The maths is in `fdio_jax.ops`, the PyTorch conventions (padding, norm settings, default inits) in
`fdio_jax.models.torch_style`.
"""

from __future__ import annotations

import jax
from flax import nnx

from fdio_jax import ops
from fdio_jax.choices import Norm
from fdio_jax.models.torch_style import (
  NORM_EPSILON,
  batch_norm,
  conv1d,
  symmetric_padding,
  torch_default_bias_init,
)


class DepthwiseConv1d(nnx.Module):
  """Per-channel conv, (b, t, c) -> (b, t_out, c), PyTorch initialisation and padding."""

  def __init__(
    self, channels: int, kernel_size: int, *, stride: int = 1, use_bias: bool = True, rngs: nnx.Rngs
  ):
    # PyTorch's default Conv1d init, U(+-1/sqrt(fan_in)) with fan_in = k for a depthwise filter.
    uniform = lambda shape: torch_default_bias_init(kernel_size)(rngs.params(), shape)
    self.kernel = nnx.Param(uniform((kernel_size, channels)))
    self.bias = nnx.Param(uniform((channels,))) if use_bias else None
    self.stride = stride

  def __call__(self, x: jax.Array) -> jax.Array:
    bias = None if self.bias is None else self.bias[...]
    return ops.depthwise_conv1d(x, self.kernel[...], bias, stride=self.stride, padding="same")


class Conv1d(nnx.Module):
  """Dense 1D conv with PyTorch's symmetric padding ((k-1)//2 each side).

  (b, t, c_in) -> (b, t', c_out). Initialised as Flax's `nnx.Conv` (LeCun-normal kernel, zero
  bias), not as PyTorch's.
  """

  def __init__(
    self,
    in_channels: int,
    out_channels: int,
    kernel_size: int,
    *,
    stride: int = 1,
    use_bias: bool = True,
    rngs: nnx.Rngs,
  ):
    self.conv = conv1d(
      in_channels,
      out_channels,
      kernel_size,
      stride=stride,
      use_bias=use_bias,
      padding=symmetric_padding(kernel_size),
      kernel_init=nnx.initializers.lecun_normal(),
      bias_init=nnx.initializers.zeros_init(),
      rngs=rngs,
    )

  def __call__(self, x: jax.Array) -> jax.Array:
    return self.conv(x)


def make_norm(kind: Norm, channels: int, *, rngs: nnx.Rngs) -> nnx.Module:
  """Norm layer `kind` over `channels` channels.

  'batch': BatchNorm over (b, t) per channel, PyTorch's momentum 0.1; 'layer': LayerNorm over c.
  """
  if kind == "batch":
    return batch_norm(channels, rngs=rngs)
  if kind == "layer":
    return nnx.LayerNorm(channels, epsilon=NORM_EPSILON, rngs=rngs)
  raise ValueError(f"norm must be 'batch' or 'layer', got {kind!r}")


class Mlp(nnx.Module):
  """Channel MLP, Linear -> GELU -> Linear, (b, t, c) -> (b, t, c)."""

  def __init__(self, channels: int, hidden: int, *, rngs: nnx.Rngs):
    self.fc1 = nnx.Linear(channels, hidden, rngs=rngs)
    self.fc2 = nnx.Linear(hidden, channels, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    return self.fc2(jax.nn.gelu(self.fc1(x)))

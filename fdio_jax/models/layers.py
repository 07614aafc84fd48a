"""Small parameter-owning layers shared by the model zoo; the maths is in `fdio_jax.ops`."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import nnx

from fdio_jax import ops


class DepthwiseConv1d(nnx.Module):
  """Per-channel conv, (b, t, c) -> (b, t_out, c), PyTorch initialisation and padding."""

  def __init__(self, channels: int, kernel_size: int, *, stride: int = 1, use_bias: bool = True,
               rngs: nnx.Rngs):
    # PyTorch's default Conv1d init, U(+-1/sqrt(fan_in)) with fan_in = k for a depthwise filter.
    bound = 1.0 / math.sqrt(kernel_size)
    uniform = lambda shape: jax.random.uniform(rngs.params(), shape, jnp.float32, -bound, bound)
    self.kernel = nnx.Param(uniform((kernel_size, channels)))
    self.bias = nnx.Param(uniform((channels,))) if use_bias else None
    self.stride = stride

  def __call__(self, x: jax.Array) -> jax.Array:
    bias = None if self.bias is None else self.bias[...]
    return ops.depthwise_conv1d(x, self.kernel[...], bias, stride=self.stride, padding="same")


class Conv1d(nnx.Module):
  """Dense 1D conv with PyTorch's symmetric padding ((k-1)//2 each side), (b, t, c_in) -> (b, t', c_out)."""

  def __init__(self, in_channels: int, out_channels: int, kernel_size: int, *, stride: int = 1,
               use_bias: bool = True, rngs: nnx.Rngs):
    pad = (kernel_size - 1) // 2
    self.conv = nnx.Conv(in_channels, out_channels, (kernel_size,), (stride,), padding=((pad, pad),),
                         use_bias=use_bias, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    return self.conv(x)


def make_norm(kind: str, channels: int, *, rngs: nnx.Rngs) -> nnx.Module:
  """'batch': BatchNorm over (b, t) per channel, PyTorch's momentum 0.1; 'layer': LayerNorm over c."""
  if kind == "batch":
    return nnx.BatchNorm(channels, momentum=0.9, epsilon=1e-5, rngs=rngs)
  if kind == "layer":
    return nnx.LayerNorm(channels, epsilon=1e-5, rngs=rngs)
  raise ValueError(f"norm must be 'batch' or 'layer', got {kind!r}")


class Mlp(nnx.Module):
  """Channel MLP, Linear -> GELU -> Linear, (b, t, c) -> (b, t, c)."""

  def __init__(self, channels: int, hidden: int, *, rngs: nnx.Rngs):
    self.fc1 = nnx.Linear(channels, hidden, rngs=rngs)
    self.fc2 = nnx.Linear(hidden, channels, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    return self.fc2(jax.nn.gelu(self.fc1(x)))

"""The MambaVision mixer (Hatamizadeh & Kautz, 2024), the Mamba module of FDIO.

Intended form of the public MambaVision mixer (docs/fdio.md, "The MambaVision mixer"; public code
NVlabs/MambaVision): the dt bias is added once
(inside dt_proj, none passed to the scan), the depthwise convs have their biases, and the dt
initialisation is kept. The quirks of the public code (dt bias twice, bias-free convs, dt init
overwritten by a model-wide init) are reproduced only with ``mambavision_quirks=True``, for
bit-compatibility with checkpoints or numbers of the public code.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import nnx

from fdio_jax import ops
from fdio_jax.models.layers import DepthwiseConv1d


class MambaVisionMixer(nnx.Module):
  """(b, t, d_model) -> (b, t, d_model).

  ``x, z = split(in_proj(u))`` (d_inner/2 channels each); ``x = silu(conv_x(x))``,
  ``z = silu(conv_z(z))``; ``dt, B, C = split(x_proj(x))``; ``dt = dt_proj(dt)``;
  ``y = selective_scan(x, dt, A, B, C, D, delta_softplus=True)``; ``out = out_proj([y, z])``.
  """

  def __init__(
    self,
    d_model: int,
    *,
    d_state: int = 8,
    d_conv: int = 3,
    expand: int = 1,
    dt_min: float = 1e-3,
    dt_max: float = 0.1,
    dt_init_floor: float = 1e-4,
    scan_impl: str = "auto",
    scan_chunk: int = 32,
    scan_unroll: int | bool = 1,
    mambavision_quirks: bool = False,
    rngs: nnx.Rngs,
  ):
    d_inner = expand * d_model
    if d_inner % 2:
      raise ValueError(f"expand * d_model must be even to split into x and z, got {d_inner}")
    half = d_inner // 2
    self.dt_rank = math.ceil(d_model / 16)
    self.d_state = d_state
    self.scan_impl, self.scan_chunk, self.scan_unroll = scan_impl, scan_chunk, scan_unroll
    self.quirks = mambavision_quirks
    self.in_proj = nnx.Linear(d_model, d_inner, use_bias=False, rngs=rngs)
    # The public code's convs end up without bias (its conv1d layers are built with bias=False).
    self.conv_x = DepthwiseConv1d(half, d_conv, use_bias=not mambavision_quirks, rngs=rngs)
    self.conv_z = DepthwiseConv1d(half, d_conv, use_bias=not mambavision_quirks, rngs=rngs)
    self.x_proj = nnx.Linear(half, self.dt_rank + 2 * d_state, use_bias=False, rngs=rngs)
    # Mamba's dt initialisation: weights U(+-dt_rank^-0.5); bias = softplus^-1(dt) with dt
    # log-uniform in [dt_min, dt_max], so that softplus(dt_proj(.)) starts in that range.
    std = self.dt_rank**-0.5
    dt = jnp.exp(
      jax.random.uniform(rngs.params(), (half,)) * (math.log(dt_max) - math.log(dt_min))
      + math.log(dt_min)
    )
    dt = jnp.maximum(dt, dt_init_floor)
    if mambavision_quirks:
      # The public model's init pass later sets every Linear to trunc_normal(0.02) weights and zero
      # bias, dt_proj included, which undoes the dt initialisation.
      kernel_init = nnx.initializers.truncated_normal(0.02)
      bias_init = nnx.initializers.zeros
    else:
      kernel_init = lambda key, shape, dtype: jax.random.uniform(key, shape, dtype, -std, std)
      bias_init = lambda key, shape, dtype: (dt + jnp.log(-jnp.expm1(-dt))).astype(dtype)
    self.dt_proj = nnx.Linear(
      self.dt_rank, half, kernel_init=kernel_init, bias_init=bias_init, rngs=rngs
    )
    # S4D-real initialisation: A = -(1, 2, ..., d_state) for every channel.
    self.A_log = nnx.Param(
      jnp.log(jnp.tile(jnp.arange(1, d_state + 1, dtype=jnp.float32), (half, 1)))
    )
    self.D = nnx.Param(jnp.ones((half,), jnp.float32))
    self.out_proj = nnx.Linear(d_inner, d_model, use_bias=False, rngs=rngs)

  def __call__(self, u: jax.Array) -> jax.Array:
    x, z = jnp.split(self.in_proj(u), 2, axis=-1)
    x = jax.nn.silu(self.conv_x(x))
    z = jax.nn.silu(self.conv_z(z))
    dt, B, C = jnp.split(self.x_proj(x), [self.dt_rank, self.dt_rank + self.d_state], axis=-1)
    dt = self.dt_proj(dt)
    A = -jnp.exp(self.A_log[...])
    # The public code passes dt_proj's bias to the scan as delta_bias too: added a second time.
    delta_bias = self.dt_proj.bias[...] if self.quirks else None
    y = ops.selective_scan(
      x,
      dt,
      A,
      B,
      C,
      self.D[...],
      delta_bias=delta_bias,
      delta_softplus=True,
      impl=self.scan_impl,
      chunk_size=self.scan_chunk,
      unroll=self.scan_unroll,
    )
    return self.out_proj(jnp.concatenate([y, z], axis=-1))

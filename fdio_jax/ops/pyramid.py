"""The one-level Laplacian pyramid that FDIO uses to split a feature map into frequency bands."""

from __future__ import annotations

import jax.numpy as jnp

from fdio_jax.array_types import Features, typed
from fdio_jax.ops.conv import depthwise_conv1d


@typed
def laplacian_split(
  x: Features, *, kernel_size: int = 5, stride: int = 2
) -> tuple[Features, Features]:
  """Splits `x` into a low band and a high band with ``low + high == x``.

  As in the FDIO paper's code (a PyTorch ``Conv1d(k, stride, padding=(k-1)//2, groups=C)`` with
  fixed weights 1/k): the downsampled low band is

      low_d[i] = (1/k) * sum_{j=-(k-1)//2}^{(k-1)//2} x[stride*i + j]      (zeros outside [0, t))

  so for k=5, stride=2, output i averages x[2i-2 .. 2i+2]. It has ``ceil(t / stride)`` samples for
  odd k (t/2 for the paper's even t = 200). It is upsampled back to t by nearest neighbour,
  ``low[j] = low_d[j // stride]`` (constant on each run of `stride` samples; for odd t the last
  sample is a run of its own, and for t < k the zero padding simply covers more of the window).
  ``high = x - low``. The kernel is fixed: no parameters, gradients flow to `x`.

  Args:
    x: (batch, time, channels) or (time, channels), any float dtype.
    kernel_size: averaging kernel length k (odd).
    stride: downsampling factor of the low band before upsampling.

  Returns:
    (low, high), each the shape and dtype of `x`.
  """
  if kernel_size % 2 != 1:
    raise ValueError(f"kernel_size must be odd (centred window), got {kernel_size}")
  t, c = x.shape[-2], x.shape[-1]
  kernel = jnp.full((kernel_size, c), 1.0 / kernel_size, dtype=x.dtype)
  half = (kernel_size - 1) // 2
  # Right padding chosen so the output has ceil(t / stride) samples, one per run of the upsampling.
  num_low = -(-t // stride)
  right = (num_low - 1) * stride + kernel_size - half - t
  low_d = depthwise_conv1d(x, kernel, stride=stride, padding=(half, right))
  low = jnp.repeat(low_d, stride, axis=-2, total_repeat_length=num_low * stride)[..., :t, :]
  return low, x - low

"""Depthwise 1D convolutions and squeeze-excitation as plain jnp functions (no parameters owned).

Arrays are channels-last: (batch, time, channels) or an unbatched (time, channels); axis names
are `fdio_jax.array_types`'. Padding follows PyTorch's Conv1d
(symmetric `(k - 1) // 2` zeros for odd k) rather than XLA's "SAME", which for stride 2 pads
1 left / 2 right and would shift every output by one sample against the paper's code.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp

from fdio_jax.array_types import AnyArray, Bias, Features, FilterKernel, Float, typed

Padding = str | tuple[int, int]


def _resolve_padding(padding: Padding, kernel_size: int) -> tuple[int, int]:
  if isinstance(padding, str):
    if padding == "same":
      # PyTorch's `padding=k // 2` for odd k; for even k the extra zero goes on the right.
      return ((kernel_size - 1) // 2, kernel_size // 2)
    if padding == "valid":
      return (0, 0)
    raise ValueError(f"padding must be 'same', 'valid' or (left, right), got {padding!r}")
  left, right = padding
  return (int(left), int(right))


@typed
def depthwise_conv1d(
  x: Features,
  kernel: FilterKernel,
  bias: Bias | None = None,
  *,
  stride: int = 1,
  padding: Padding = "same",
) -> Float[AnyArray, "*batch _ channels"]:
  """Per-channel 1D convolution (cross-correlation, as in PyTorch), zero padded.

  ``out[i, c] = sum_j kernel[j, c] * xpad[i * stride + j, c] + bias[c]``, where `xpad` is `x` with
  `padding` zeros added before and after along time.

  Args:
    x: (batch, time, channels) or (time, channels).
    kernel: (kernel, channels), one filter of k taps per channel.
    bias: optional (channels,).
    stride: step between outputs, in samples.
    padding: "same" (PyTorch alignment: ((k-1)//2, k//2) zeros), "valid", or (left, right).

  Returns:
    (batch, t_out, channels) or (t_out, channels), with
    ``t_out = (time + left + right - k) // stride + 1``, in the dtype of `x`.
  """
  if kernel.ndim != 2 or kernel.shape[1] != x.shape[-1]:
    raise ValueError(f"kernel must be (k, c={x.shape[-1]}), got {kernel.shape}")
  if x.ndim not in (2, 3):
    raise ValueError(f"x must be (b, t, c) or (t, c), got {x.shape}")
  k = kernel.shape[0]
  left, right = _resolve_padding(padding, k)
  t_out = (x.shape[-2] + left + right - k) // stride + 1
  if t_out < 1:
    raise ValueError(
      f"{x.shape[-2]} samples with padding ({left}, {right}) are shorter than the kernel ({k})"
    )
  pad = [(0, 0)] * x.ndim
  pad[-2] = (left, right)
  xp = jnp.pad(x, pad)
  # Explicit broadcasting: the tests run with jax_numpy_rank_promotion='raise'.
  kernel = kernel.astype(x.dtype).reshape((k,) + (1,) * (x.ndim - 1) + (kernel.shape[1],))
  # k shifted, strided slices times one tap each: XLA's CPU backend runs a grouped convolution
  # (feature_group_count = c) as a slow generic loop, 20-80x slower forward and backward than these
  # fused multiply-adds at FDIO's shapes (measured in benchmarks/README.md); on accelerators the
  # two forms cost about the same.
  span = stride * (t_out - 1) + 1
  with jax.named_scope("depthwise_conv"):  # for profiles (benchmarks/profile_train_step.py)
    out = sum(jax.lax.slice_in_dim(xp, j, j + span, stride, axis=-2) * kernel[j] for j in range(k))
  if bias is not None:
    out = out + bias.astype(out.dtype).reshape((1,) * (x.ndim - 1) + bias.shape)
  return out


@typed
def multiscale_depthwise_conv1d(
  x: Features,
  kernels: Sequence[Float[AnyArray, "_ channels"]],
  biases: Sequence[Bias | None] | None = None,
) -> Float[AnyArray, "*batch time _"]:
  """Parallel stride-1 "same" depthwise convs of several sizes, concatenated along channels.

  FDIO's MSC uses kernel sizes 1, 3 and 7 on the high band.

  Args:
    x: (batch, time, channels) or (time, channels).
    kernels: sequence of (k_i, channels) filters.
    biases: optional sequence of (channels,) or None, one per kernel.

  Returns:
    (batch, time, channels * len(kernels)) or (time, channels * len(kernels)); block i holds the
    response to kernel i.
  """
  biases = biases if biases is not None else [None] * len(kernels)
  if len(biases) != len(kernels):
    raise ValueError(f"got {len(kernels)} kernels and {len(biases)} biases")
  return jnp.concatenate(
    [depthwise_conv1d(x, k, b, padding="same") for k, b in zip(kernels, biases)], axis=-1
  )


@typed
def squeeze_excitation(
  x: Features,
  w_reduce: Float[AnyArray, "channels hidden"],
  b_reduce: Float[AnyArray, " hidden"],
  w_expand: Float[AnyArray, "hidden channels"],
  b_expand: Bias,
) -> Features:
  """Squeeze-and-excitation (Hu et al., 2018) over time: channel gates from the temporal mean.

  ``g = sigmoid(relu(mean_t(x) @ w_reduce + b_reduce) @ w_expand + b_expand)``; returns ``x * g``.

  Args:
    x: (batch, time, channels) or (time, channels).
    w_reduce: (channels, hidden); b_reduce: (hidden,); w_expand: (hidden, channels);
    b_expand: (channels,).

  Returns:
    Same shape and dtype as `x`.
  """
  squeezed = jnp.mean(x, axis=-2, keepdims=True)  # (..., 1, c)
  # Explicit broadcasting: the tests run with jax_numpy_rank_promotion='raise'.
  as_row = lambda v: v.reshape((1,) * (x.ndim - 1) + v.shape)
  hidden = jax.nn.relu(squeezed @ w_reduce + as_row(b_reduce))
  gate = jax.nn.sigmoid(hidden @ w_expand + as_row(b_expand))
  return x * gate.astype(x.dtype)

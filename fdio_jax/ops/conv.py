"""Depthwise 1D convolutions and squeeze-excitation as plain jnp functions (no parameters owned).

Arrays are channels-last: (b, t, c) or an unbatched (t, c). Padding follows PyTorch's Conv1d
(symmetric `(k - 1) // 2` zeros for odd k) rather than XLA's "SAME", which for stride 2 pads
1 left / 2 right and would shift every output by one sample against the paper's code.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp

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


def depthwise_conv1d(
    x: jax.Array,
    kernel: jax.Array,
    bias: jax.Array | None = None,
    *,
    stride: int = 1,
    padding: Padding = "same",
) -> jax.Array:
  """Per-channel 1D convolution (cross-correlation, as in PyTorch), zero padded.

  ``out[i, c] = sum_j kernel[j, c] * xpad[i * stride + j, c] + bias[c]``, where `xpad` is `x` with
  `padding` zeros added before and after along time.

  Args:
    x: (b, t, c) or (t, c).
    kernel: (k, c), one filter per channel.
    bias: optional (c,).
    stride: step between outputs, in samples.
    padding: "same" (PyTorch alignment: ((k-1)//2, k//2) zeros), "valid", or (left, right).

  Returns:
    (b, t_out, c) or (t_out, c), with ``t_out = (t + left + right - k) // stride + 1``, in the
    dtype of `x`.
  """
  if kernel.ndim != 2 or kernel.shape[1] != x.shape[-1]:
    raise ValueError(f"kernel must be (k, c={x.shape[-1]}), got {kernel.shape}")
  if x.ndim == 2:
    return depthwise_conv1d(x[None], kernel, bias, stride=stride, padding=padding)[0]
  if x.ndim != 3:
    raise ValueError(f"x must be (b, t, c) or (t, c), got {x.shape}")
  k, c = kernel.shape
  with jax.named_scope("depthwise_conv"):  # for profiles (benchmarks/profile_train_step.py)
    out = jax.lax.conv_general_dilated(
        x,
        kernel[:, None, :].astype(x.dtype),  # (k, 1, c): WIO layout, one input channel per group
        window_strides=(stride,),
        padding=(_resolve_padding(padding, k),),
        dimension_numbers=("NWC", "WIO", "NWC"),
        feature_group_count=c,
    )
  if bias is not None:
    out = out + bias.astype(out.dtype)[None, None]
  return out


def multiscale_depthwise_conv1d(
    x: jax.Array,
    kernels: Sequence[jax.Array],
    biases: Sequence[jax.Array | None] | None = None,
) -> jax.Array:
  """Parallel stride-1 "same" depthwise convs of several sizes, concatenated along channels.

  FDIO's MSC uses kernel sizes 1, 3 and 7 on the high band.

  Args:
    x: (b, t, c) or (t, c).
    kernels: sequence of (k_i, c) filters.
    biases: optional sequence of (c,) or None, one per kernel.

  Returns:
    (b, t, c * len(kernels)) or (t, c * len(kernels)); block i holds the response to kernel i.
  """
  biases = biases if biases is not None else [None] * len(kernels)
  if len(biases) != len(kernels):
    raise ValueError(f"got {len(kernels)} kernels and {len(biases)} biases")
  return jnp.concatenate(
      [depthwise_conv1d(x, k, b, padding="same") for k, b in zip(kernels, biases)], axis=-1)


def squeeze_excitation(
    x: jax.Array,
    w_reduce: jax.Array,
    b_reduce: jax.Array,
    w_expand: jax.Array,
    b_expand: jax.Array,
) -> jax.Array:
  """Squeeze-and-excitation (Hu et al., 2018) over time: channel gates from the temporal mean.

  ``g = sigmoid(relu(mean_t(x) @ w_reduce + b_reduce) @ w_expand + b_expand)``; returns ``x * g``.

  Args:
    x: (b, t, c) or (t, c).
    w_reduce: (c, r); b_reduce: (r,); w_expand: (r, c); b_expand: (c,).

  Returns:
    Same shape and dtype as `x`.
  """
  squeezed = jnp.mean(x, axis=-2, keepdims=True)  # (..., 1, c)
  # Explicit broadcasting: the tests run with jax_numpy_rank_promotion='raise'.
  as_row = lambda v: v.reshape((1,) * (x.ndim - 1) + v.shape)
  hidden = jax.nn.relu(squeezed @ w_reduce + as_row(b_reduce))
  gate = jax.nn.sigmoid(hidden @ w_expand + as_row(b_expand))
  return x * gate.astype(x.dtype)

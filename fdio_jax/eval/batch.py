"""A whole split in one jitted call: padding on the host, integration and metrics on the device.

Shape legend: B = sequences, W = windows (padded to the longest), N = samples (padded likewise).
Padding repeats each array's last row, so padded timestamps stay finite and increasing-or-equal,
and nothing past a sequence's end can produce a NaN; the
counts returned with the padded arrays are the masks, applied in the kernels of `integrate` and
`metrics` and nowhere else.
"""

from __future__ import annotations

import functools
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from fdio_jax.eval.integrate import integrate_velocities_batch
from fdio_jax.eval.metrics import trajectory_metrics_batch


def pad_batch(arrays: Sequence[np.ndarray], multiple: int = 1) -> tuple[np.ndarray, np.ndarray]:
  """Stacks arrays of different lengths along a new first axis, padding with each one's last row.

  Args:
    arrays: B arrays (L_b, ...) with the same trailing shape and L_b >= 1.
    multiple: the padded length is rounded up to a multiple of this (fewer distinct shapes, so
      fewer recompilations across splits).

  Returns:
    (B, L, ...) padded array and (B,) int32 lengths L_b.
  """
  lengths = np.array([len(a) for a in arrays], np.int32)
  if len(arrays) == 0 or lengths.min() < 1:
    raise ValueError(f"pad_batch needs at least one non-empty array, got lengths {lengths.tolist()}")
  size = int(-(-lengths.max() // multiple) * multiple)
  out = np.stack([
      np.concatenate([a, np.repeat(a[-1:], size - len(a), axis=0)]) for a in map(np.asarray, arrays)])
  return out, lengths


@functools.partial(jax.jit,
                   static_argnames=("stride", "window", "placement", "method", "rte_delta"))
def evaluate_batch(
    vel: jax.Array,
    t: jax.Array,
    num_windows: jax.Array,
    gt: jax.Array,
    num_samples: jax.Array,
    *,
    stride: int = 10,
    window: int = 200,
    placement: str = "centre",
    method: str = "trapezoid",
    rte_delta: int = 12000,
) -> tuple[jax.Array, dict[str, jax.Array]]:
  """Reconstructs every trajectory of a padded batch and computes its metrics.

  Args:
    vel: (B, W, 2) window velocities, m/s (window k starts at sample k * stride).
    num_windows: (B,) real windows per sequence.
    t: (B, N) timestamps, s. gt: (B, N, 2) true positions, m. num_samples: (B,) real samples.
    stride, window, placement, method: as `integrate_velocities`. rte_delta: RTE interval, samples.

  Returns:
    est (B, N, 2) positions, m, starting at gt[:, 0]; and `trajectory_metrics`' dict of (B,)
    arrays (convention in each key).
  """
  est = integrate_velocities_batch(vel, t, gt[:, 0], num_windows, stride=stride, window=window,
                                   placement=placement, method=method)
  mask = jnp.arange(t.shape[1])[None, :] < num_samples[:, None]
  return est, trajectory_metrics_batch(est, gt.astype(est.dtype), mask, rte_delta=rte_delta)

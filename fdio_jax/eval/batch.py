"""A whole split in one jitted call: padding on the host, integration and metrics on the device.

Axis names and array aliases: `fdio_jax.array_types`; here B = sequences, W = windows (padded to
the longest), N = samples (padded likewise). A split is evaluated as a few such batches of
sequences of similar length (`length_buckets`): padding costs as much as real samples in the
memory-bound pass over the samples.
Padding repeats each array's last row, so padded timestamps stay finite and increasing-or-equal,
and nothing past a sequence's end can produce a NaN; the
counts returned with the padded arrays are the masks, applied in the kernels of `integrate` and
`metrics` and nowhere else.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from fdio_jax.array_types import (
  AnyArray,
  BatchCounts,
  BatchTimestamps,
  BatchTracks,
  BatchWindowVelocities,
  BatchYaws,
  Float,
  Int,
  Shaped,
  typed,
)
from fdio_jax.choices import DEFAULT_METHOD, DEFAULT_PLACEMENT, Method, Placement
from fdio_jax.data.record import STRIDE, WINDOW
from fdio_jax.eval.align import (
  ALIGNMENTS,
  Transform2D,
  frame_transform,
  rigid_transform,
  start_transform,
)
from fdio_jax.eval.integrate import positions_batch, window_tables_batch
from fdio_jax.eval.metrics import placed_metrics


@typed
def pad_batch(
  arrays: Sequence[Shaped[AnyArray, "_ ..."]], multiple: int = 1
) -> tuple[Shaped[np.ndarray, "batch _ ..."], Int[np.ndarray, " batch"]]:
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
    raise ValueError(
      f"pad_batch needs at least one non-empty array, got lengths {lengths.tolist()}"
    )
  size = int(-(-lengths.max() // multiple) * multiple)
  out = np.stack(
    [np.concatenate([a, np.repeat(a[-1:], size - len(a), axis=0)]) for a in map(np.asarray, arrays)]
  )
  return out, lengths


def length_buckets(lengths: Sequence[int], count: int) -> list[np.ndarray]:
  """Groups sequences of similar length, so that each group pads to less (one shape per group).

  Args:
    lengths: (B,) samples per sequence. count: groups wanted (fewer if B < count).

  Returns:
    Up to `count` int arrays of indices into `lengths`, each sorted by length, together covering
    every index once; groups have near-equal numbers of sequences, shortest first. For lengths
    spread evenly between L and 5 L, four groups cut the padding from about 40 % to about 10 %.
  """
  if count < 1:
    raise ValueError(f"count must be positive, got {count}")
  order = np.argsort(np.asarray(lengths), kind="stable")
  return [g for g in np.array_split(order, min(count, len(order))) if len(g)]


def _transforms_and_metrics(est, reference, frame, start_yaw, num_samples, *, rte_delta):
  """One sequence's placement under every alignment of `align.ALIGNMENTS` and its metrics.

  Two passes over the samples: the rigid fit's sums, then every alignment's metric sums at once.
  """
  mask = jnp.arange(est.shape[0]) < num_samples
  transforms = {
    "start": start_transform(reference, start_yaw),
    "rigid": rigid_transform(est, reference, mask),
    "frame": frame_transform(frame),
  }
  ref_x, ref_y = reference[:, 0], reference[:, 1]
  tracks = {"start": (ref_x, ref_y), "rigid": (ref_x, ref_y), "frame": (frame[:, 0], frame[:, 1])}
  scores = placed_metrics(
    est[:, 0],
    est[:, 1],
    [(*tracks[name], transforms[name]) for name in ALIGNMENTS],
    num_samples,
    rte_delta=rte_delta,
  )
  return transforms, dict(zip(ALIGNMENTS, scores))


@functools.partial(jax.jit, static_argnames=("offset", "stride", "placement", "rte_delta"))
def _positions_and_metrics(
  tables, t, reference, frame, start_yaw, num_samples, *, offset, stride, placement, rte_delta
):
  est = positions_batch(tables, t, offset=offset, stride=stride, placement=placement)
  transforms, metrics = jax.vmap(functools.partial(_transforms_and_metrics, rte_delta=rte_delta))(
    est,
    reference.astype(est.dtype),
    frame.astype(est.dtype),
    start_yaw.astype(est.dtype),
    num_samples,
  )
  return est, transforms, metrics


@typed
def evaluate_batch(
  vel: BatchWindowVelocities,
  t: BatchTimestamps,
  num_windows: BatchCounts,
  reference: BatchTracks,
  num_samples: BatchCounts,
  *,
  frame: BatchTracks | None = None,
  start_yaw: BatchYaws | None = None,
  stride: int = STRIDE,
  window: int = WINDOW,
  placement: Placement = DEFAULT_PLACEMENT,
  method: Method = DEFAULT_METHOD,
  rte_delta: int = 12000,
) -> tuple[BatchTracks, dict[str, Transform2D], dict[str, dict[str, Float[AnyArray, " batch"]]]]:
  """Reconstructs every trajectory of a padded batch, places it every way and scores it.

  Two jitted calls: the per-window tables (`window_tables_batch`), then the samples: the positions
  written once, the rigid fit's sums, and one pass of every alignment's metric sums (the placed
  tracks are never written: `align.place` makes one from est and its transform).

  Args:
    vel: (B, W, 2) window velocities, m/s, in the features' frame (window k starts at sample
      k * stride).
    t: (B, N) timestamps, s. num_windows: (B,) real windows per sequence.
    reference: (B, N, 2) ground-truth positions in the dataset's frame, m.
    num_samples: (B,) real samples.
    frame: (B, N, 2) ground truth in the features' frame, m, for the "frame" alignment; default
      the reference (its "frame" rows are then the caller's to discard).
    start_yaw: (B,) rad, the "start" alignment's yaw (`PreparedSequence.start_yaw`); default 0.
    stride, window, placement, method: as `integrate_velocities`. rte_delta: RTE interval, samples.

  Returns:
    (est (B, N, 2) m in the features' frame from the origin, {alignment: `align.Transform2D` of
     (B,) rad and (B, 2) m}, {alignment: `trajectory_metrics`' dict of (B,) arrays}).
  """
  frame = reference if frame is None else frame
  start_yaw = jnp.zeros(reference.shape[:1]) if start_yaw is None else start_yaw
  origin = jnp.zeros(reference.shape[:1] + (2,), reference.dtype)
  tables, offset = window_tables_batch(
    vel, t, origin, num_windows, stride=stride, window=window, placement=placement, method=method
  )
  return _positions_and_metrics(
    tables,
    t,
    reference,
    frame,
    start_yaw,
    num_samples,
    offset=offset,
    stride=stride,
    placement=placement,
    rte_delta=rte_delta,
  )

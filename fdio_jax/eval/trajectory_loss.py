"""Trajectory losses: window velocities -> integrated positions -> ATE-, RTE- and drift-like terms.

The differentiable losses of the trajectory-loss experiments (issue 14), as pure JAX functions of a
padded batch of segments. Axis names (batch B, windows K, samples N) and array aliases:
`fdio_jax.array_types`.

The setting: each of the B segments is K windows of one sequence, window k starting at sample
k * stride of the segment and spanning `window` samples (stride 200: windows 1 s apart at 200 Hz),
with the predicted and the true window velocities (B, K, 2), m/s: the mean horizontal velocity over
each window, in the features' frame (the heading-agnostic world frame of the training targets,
after any yaw augmentation); the sample timestamps (B, N), s, N >= (K - 1) * stride + window + 1;
and num_windows (B,): how many leading windows of each segment are real (the rest is padding, a
segment cut short by the end of its sequence). Positions are in the velocities' frame, m.

Both trajectories are reconstructions: `pred` and `target` each go through the evaluation's own
integrator (`integrate_velocities_batch`, placement "centre", the given method, origin 0 at the
segment's first sample). The losses therefore compare two trajectories reconstructed the same way:
they are exactly zero when pred == target, and the integrator's own discretisation costs nothing.
Comparing the reconstruction of `pred` against the true track instead would not: even the true
window velocities reconstruct the track only to a few centimetres (window means are not the
instantaneous velocity, and the integrator interpolates between window centres), so the optimum
would no longer be pred == target and the network would be pushed to absorb the integrator's error.
Since the integrator is linear in the velocities (origin 0), each loss is a positive semi-definite
quadratic form in pred - target: a velocity loss weighted along the segment.

Samples past a segment's last real window's end (index (num_windows - 1) * stride + window) are
masked out: a segment has (num_windows - 1) * stride + window + 1 valid samples, none when
num_windows is 0. Padded windows and the timestamps past the valid samples may hold anything (NaN
included): they are replaced before the integration, so that they reach neither the values nor the
gradients. Each loss is a mean over the batch of per-segment values; a segment without a valid
sample (for "rte": without a valid pair) contributes 0 and is not counted, and a batch without
any gives 0, never NaN. `trajectory_losses` integrates once and returns all three, what a training
step weights and sums.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from fdio_jax.array_types import (
  BatchCounts,
  BatchTimestamps,
  BatchTracks,
  BatchWindowVelocities,
  Scalar,
  typed,
)
from fdio_jax.choices import DEFAULT_METHOD, Method
from fdio_jax.data.record import WINDOW
from fdio_jax.eval.integrate import integrate_velocities_batch

LOSS_NAMES = ("ate", "rte", "drift")


def _segment_errors(
  pred, target, t, num_windows, *, stride: int, window: int, method: Method
) -> tuple[BatchTracks, jax.Array]:
  """The one integration and masking of every loss here (args as `trajectory_losses`).

  Returns:
    (err, count): (B, N, 2) position error of pred's reconstruction against target's, m, zero
    past each segment's valid samples; (B,) int32 number of valid samples per segment.
  """
  if pred.ndim != 3 or pred.shape[2] != 2:
    raise ValueError(f"pred must be (B, K, 2) window velocities, got shape {pred.shape}")
  if target.shape != pred.shape:
    raise ValueError(f"target must have pred's shape {pred.shape}, got {target.shape}")
  batch, num, _ = pred.shape
  if t.shape[:1] != (batch,) or t.ndim != 2:
    raise ValueError(f"t must be (B, N) = ({batch}, N) timestamps, got shape {t.shape}")
  if num_windows.shape != (batch,):
    raise ValueError(f"num_windows must be (B,) = ({batch},), got shape {num_windows.shape}")
  if stride < 1 or window < 1:
    raise ValueError(f"stride and window must be positive, got {stride} and {window}")
  if t.shape[1] < (num - 1) * stride + window + 1:
    raise ValueError(
      f"{num} windows of {window} samples at stride {stride} need at least "
      f"{(num - 1) * stride + window + 1} samples, t has {t.shape[1]}"
    )
  num_samples = t.shape[1]
  n = jnp.clip(jnp.asarray(num_windows, jnp.int32), 0, num)
  count = jnp.where(n > 0, jnp.minimum((n - 1) * stride + window + 1, num_samples), 0)
  # Padding replaced before the integration: garbage timestamps (NaN, inf) would otherwise reach
  # the gradients through the masked samples (0 * NaN), and garbage velocities the masked values
  # (a segment of no real window reads its last row; `jax_debug_nans` would stop there). Zero
  # velocities and held timestamps change nothing at the valid samples (the integrator ignores
  # padded windows, and a sample's position depends only on the timestamps up to it); a segment
  # without a valid sample gets t = 0.
  real_window = (jnp.arange(num)[None] < n[:, None])[..., None]
  pred = jnp.where(real_window, pred, 0.0)
  target = jnp.where(real_window, target, 0.0)
  valid = jnp.arange(num_samples)[None] < count[:, None]
  last_t = jnp.take_along_axis(t, jnp.maximum(count - 1, 0)[:, None], axis=1)
  t = jnp.where(valid, t, jnp.where(count[:, None] > 0, last_t, 0.0))
  origin = jnp.zeros((batch, 2), pred.dtype)

  def integrate(vel):
    return integrate_velocities_batch(
      vel, t, origin, n, stride=stride, window=window, placement="centre", method=method
    )

  err = integrate(pred) - integrate(target)
  return jnp.where(valid[..., None], err, 0.0), count


def _batch_mean(per_segment: jax.Array, counted: jax.Array) -> jax.Array:
  """Mean of (B,) per-segment values over the counted segments; 0 when none is."""
  total = jnp.sum(jnp.where(counted, per_segment, 0.0))
  return total / jnp.maximum(jnp.sum(counted), 1).astype(per_segment.dtype)


def _safe_mean(total: jax.Array, count: jax.Array) -> jax.Array:
  """(B,) total / count where count > 0, else 0, with finite gradients."""
  ok = count > 0
  return jnp.where(ok, total / jnp.where(ok, count, 1).astype(total.dtype), 0.0)


def _ate(err: jax.Array, count: jax.Array) -> jax.Array:
  """Batch mean of the per-segment mean squared error over valid samples and axes, m^2."""
  per_segment = _safe_mean(jnp.sum(jnp.square(err), axis=(1, 2)), 2 * count)
  return _batch_mean(per_segment, count > 0)


def _rte(err: jax.Array, count: jax.Array, delta: int) -> jax.Array:
  """Batch mean of the per-segment mean squared displacement error over pairs delta apart, m^2."""
  if int(delta) < 1:
    raise ValueError(f"delta must be a positive number of samples, got {delta}")
  num_samples = err.shape[1]
  pairs = jnp.maximum(count - delta, 0)
  if delta >= num_samples:  # no segment of this shape has a pair
    return jnp.zeros((), err.dtype)
  # Pair i is samples (i, i + delta); both valid iff i + delta < count (err is 0 past count).
  rel = err[:, delta:] - err[:, :-delta]
  ok = (jnp.arange(num_samples - delta)[None] < pairs[:, None])[..., None]
  total = jnp.sum(jnp.square(jnp.where(ok, rel, 0.0)), axis=(1, 2))
  return _batch_mean(_safe_mean(total, 2 * pairs), pairs > 0)


def _drift(err: jax.Array, count: jax.Array) -> jax.Array:
  """Batch mean of the squared Euclidean position error at the last valid sample, m^2."""
  last = jnp.maximum(count - 1, 0)[:, None, None]
  end = jnp.take_along_axis(err, jnp.broadcast_to(last, (err.shape[0], 1, 2)), axis=1)[:, 0]
  return _batch_mean(jnp.sum(jnp.square(end), axis=1), count > 0)


@functools.partial(jax.jit, static_argnames=("rte_delta", "stride", "window", "method"))
@typed
def trajectory_losses(
  pred: BatchWindowVelocities,
  target: BatchWindowVelocities,
  t: BatchTimestamps,
  num_windows: BatchCounts,
  *,
  rte_delta: int,
  stride: int,
  window: int = WINDOW,
  method: Method = DEFAULT_METHOD,
) -> dict[str, Scalar]:
  """All three trajectory losses of a padded batch of segments, from one integration.

  Args:
    pred: (B, K, 2) predicted mean velocity of each window, m/s, in the features' frame; window k
      of a segment starts at its sample k * stride.
    target: (B, K, 2) the true window velocities (the training targets), m/s, same frame.
    t: (B, N) sample timestamps, s, non-decreasing over the valid samples (only differences
      matter); N >= (K - 1) * stride + window + 1.
    num_windows: (B,) int, real leading windows per segment; the rest is padding (ignored).
    rte_delta: samples between the two ends of each `rte` pair (e.g. 2000: 10 s at 200 Hz).
    stride: samples between window starts (e.g. 200: windows 1 s apart).
    window: samples per window.
    method: the integrator's "trapezoid" or "euler" (`fdio_jax.eval.integrate`).

  Returns:
    {name: scalar, m^2} for `LOSS_NAMES`, each a mean over the counted segments of the batch of a
    per-segment value, p_pred and p_target being the reconstructions of pred and target from 0 at
    the first sample:
    - "ate": the mean over the valid samples and both axes of (p_pred - p_target)^2, the square of
      the evaluation's "ronin" ATE between them ("start"-aligned: both start at 0);
    - "rte": over every pair (i, i + rte_delta) of valid samples, the mean over pairs and both axes
      of the squared error of the displacement; a segment of rte_delta valid samples or fewer has
      no pair and is not counted (no RoNIN short-sequence rule);
    - "drift": |p_pred - p_target|^2 (both axes summed) at the last valid sample, the square of
      the end-point drift between them (the evaluation's PDE numerator).
  """
  err, count = _segment_errors(
    pred, target, t, num_windows, stride=stride, window=window, method=method
  )
  return {"ate": _ate(err, count), "rte": _rte(err, count, rte_delta), "drift": _drift(err, count)}

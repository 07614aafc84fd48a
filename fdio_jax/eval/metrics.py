"""Trajectory metrics ATE, RTE and PDE for one planar trajectory, with masks for padded batches.

Axis names (samples N, batch B) and array aliases: `fdio_jax.array_types`. `est` and `gt` are
(N, 2) positions in metres, in the same frame, at the same timestamps. `mask` (N,) bool marks the
real samples of a padded trajectory: the valid samples must come first (padding at the end), as
`pad_batch` lays them out. Every function here is a kernel for one trajectory; vmap it
(`trajectory_metrics_batch`) for a padded batch.

Conventions (docs/evaluation.md); every reported number says which one it uses:
- "ronin" (RoNIN, IMUNet, DeepILS): RMS over all N x 2 coordinates of the error.
- "norm" (RNIN, evo's APE/RPE translation RMSE): RMS over N of the error's Euclidean norm.
  For planar errors norm = ronin * sqrt(2) exactly.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import jax
import jax.numpy as jnp

from fdio_jax.array_types import (
  AnyArray,
  BatchSampleMasks,
  BatchTracks,
  Count,
  Float,
  Position,
  Rotation2D,
  SampleColumn,
  SampleMask,
  Scalar,
  Track,
  Yaw,
  typed,
)

CONVENTIONS = ("ronin", "norm")
# Fits `ate` can apply before the error (evo's --align / --correct_scale).
ATE_FITS = (None, "umeyama", "umeyama_scale")


def _check_pair(est: jax.Array, gt: jax.Array, mask: jax.Array | None) -> jax.Array:
  if est.ndim != 2 or est.shape[1] != 2:
    raise ValueError(f"est must be (N, 2) positions in m, got shape {est.shape}")
  if gt.shape != est.shape:
    raise ValueError(f"gt must have est's shape {est.shape}, got {gt.shape}")
  if mask is None:
    return jnp.ones(est.shape[:1], bool)
  if mask.shape != est.shape[:1]:
    raise ValueError(f"mask must be (N,) = {est.shape[:1]}, got shape {mask.shape}")
  return mask.astype(bool)


# Kernels work on the x and y columns separately: reductions over an (N, 2) array's rows, and
# norms over its axis of 2, vectorise poorly on CPU (measured 5-10x slower than on columns).


def _rms(err_x: jax.Array, err_y: jax.Array, mask: jax.Array, convention: str) -> jax.Array:
  """RMS of the (N,) x and y errors over the masked rows, per `convention`."""
  if convention not in CONVENTIONS:
    raise ValueError(f"convention must be one of {CONVENTIONS}, got {convention!r}")
  sq = jnp.sum(jnp.where(mask, jnp.square(err_x) + jnp.square(err_y), 0.0))
  count = jnp.sum(mask).astype(err_x.dtype)
  # "ronin" averages over coordinates (2 per row), "norm" over rows.
  return jnp.sqrt(sq / (count * 2 if convention == "ronin" else count))


def _path_length(gt: jax.Array, mask: jax.Array) -> jax.Array:
  """Length of the masked part of a (N, 2) path, m."""
  steps = jnp.sqrt(jnp.square(jnp.diff(gt[:, 0])) + jnp.square(jnp.diff(gt[:, 1])))
  return jnp.sum(jnp.where(mask[1:], steps, 0.0))


@typed
def umeyama_2d(
  est: Track, gt: Track, *, with_scale: bool = False, mask: SampleMask | None = None
) -> tuple[Rotation2D, Position, Scalar]:
  """Least-squares similarity transform taking est onto gt: gt ~ c R est + t.

  Umeyama, "Least-squares estimation of transformation parameters between two point patterns",
  IEEE PAMI 1991, specialised to the plane: the optimal proper rotation maximises
  sum gc . R ec over centred points, whose maximiser is the angle atan2(sum ec x gc, sum ec . gc);
  the maximum is Umeyama's tr(DS), so the scale is that over sum |ec|^2. This is Umeyama's
  constrained solution (det R = +1) without an SVD. Rotations are about the vertical only; evo,
  which aligns in 3D, may instead flip z and mirror the plane when a mirror image fits better.

  Args:
    est, gt: (N, 2) positions, m. mask: (N,) bool, rows to fit (default all).
    with_scale: also fit the scale c (else c = 1).

  Returns:
    (R (2, 2), t (2,) m, c scalar).
  """
  mask = _check_pair(est, gt, mask)
  count = jnp.sum(mask).astype(est.dtype)
  columns = (est[:, 0], est[:, 1], gt[:, 0], gt[:, 1])
  # Centred on approximate means before the products (moment formulas about zero cancel in
  # float32), then corrected to the exact means: one pass over the samples for every sum.
  shifts = [_approx_mean(x, mask) for x in columns]
  cx, cy, dx, dy = (x - a for x, a in zip(columns, shifts))
  sums = _masked_sums(
    *((x, mask) for x in (cx, cy, dx, dy)),
    (cx * dx + cy * dy, mask),
    (cx * dy - cy * dx, mask),
    (jnp.square(cx) + jnp.square(cy), mask),
  )
  mcx, mcy, mdx, mdy = (x / count for x in sums[:4])
  dot = sums[4] - count * (mcx * mdx + mcy * mdy)
  cross = sums[5] - count * (mcx * mdy - mcy * mdx)
  spread = sums[6] - count * (mcx * mcx + mcy * mcy)
  mu_e = jnp.stack([shifts[0] + mcx, shifts[1] + mcy])
  mu_g = jnp.stack([shifts[2] + mdx, shifts[3] + mdy])
  angle = jnp.arctan2(cross, dot)
  cos, sin = jnp.cos(angle), jnp.sin(angle)
  rot = jnp.stack([jnp.stack([cos, -sin]), jnp.stack([sin, cos])])
  scale = jnp.hypot(dot, cross) / spread if with_scale else jnp.ones((), est.dtype)
  return rot, mu_g - scale * rot @ mu_e, scale


@typed
def ate(
  est: Track,
  gt: Track,
  *,
  convention: str = "ronin",
  align: str | None = None,
  mask: SampleMask | None = None,
) -> Scalar:
  """Absolute trajectory error, m: RMS of est - gt over the trajectory.

  Args:
    est, gt: (N, 2) positions, m, same frame and timestamps.
    convention: "ronin" (RMS over coordinates) or "norm" (RMS of the Euclidean error; evo's APE).
    align: None (RoNIN's and the paper's: no alignment, the estimate starts at the true start),
      "umeyama" (rotation about z + translation, as evo's `--align`) or "umeyama_scale" (also
      scale, as evo's `--align --correct_scale`), fitted on the masked samples.
    mask: (N,) bool, real samples (default all).

  Returns:
    Scalar ATE in metres.
  """
  if align not in ATE_FITS:
    raise ValueError(f"align must be one of {ATE_FITS}, got {align!r}")
  mask = _check_pair(est, gt, mask)
  ex, ey = est[:, 0], est[:, 1]
  if align is not None:
    rot, trans, scale = umeyama_2d(est, gt, with_scale=align == "umeyama_scale", mask=mask)
    ex, ey = (
      scale * (rot[0, 0] * ex + rot[0, 1] * ey) + trans[0],
      scale * (rot[1, 0] * ex + rot[1, 1] * ey) + trans[1],
    )
  return _rms(ex - gt[:, 0], ey - gt[:, 1], mask, convention)


@typed
def rte(
  est: Track, gt: Track, *, delta: int, convention: str = "ronin", mask: SampleMask | None = None
) -> Scalar:
  """Relative trajectory error over `delta` samples, m (RoNIN's definition).

  RMS over every start i of (est[i + delta] - est[i]) - (gt[i + delta] - gt[i]). RoNIN's rule for
  a trajectory of n <= delta samples: use delta' = n - 1 instead and scale the result by delta / n,
  an extrapolation of the drift to delta samples. (RoNIN's code switches at n < delta and returns
  NaN at n == delta; n == delta here takes the short-trajectory branch, with scale 1.)

  Args:
    est, gt: (N, 2) positions, m. mask: (N,) bool, real samples, leading (default all).
    delta: samples between the two ends of each pair (RoNIN: one minute, 12000 at 200 Hz).
    convention: "ronin" or "norm" (evo's RPE translation RMSE with all pairs at delta frames, for
      identity orientations: evo's error is in the local frame of the pose at i).

  Returns:
    Scalar RTE in metres.
  """
  if int(delta) < 1:
    raise ValueError(f"delta must be a positive number of samples, got {delta}")
  mask = _check_pair(est, gt, mask)
  n = jnp.sum(mask)
  short = n <= delta
  d = jnp.where(short, n - 1, delta)
  # Row i of the rolled arrays is row i + d; rows that wrap around fail i + d < n and are masked.
  diff = est - gt
  err = jnp.roll(diff, -d, axis=0) - diff
  value = _rms(err[:, 0], err[:, 1], jnp.arange(est.shape[0]) + d < n, convention)
  return value * jnp.where(short, delta / n.astype(value.dtype), 1.0)


@typed
def pde(est: Track, gt: Track, *, mask: SampleMask | None = None) -> Scalar:
  """Position drift error (unitless): ||est[-1] - gt[-1]|| / length of the true trajectory.

  The paper defines it in words only; this is that text: the end-point drift divided by
  sum_i ||gt[i + 1] - gt[i]||, with [-1] the last real sample.

  Args:
    est, gt: (N, 2) positions, m. mask: (N,) bool, real samples, leading (default all).
  """
  mask = _check_pair(est, gt, mask)
  last = jnp.sum(mask) - 1
  return jnp.linalg.norm(est[last] - gt[last]) / _path_length(gt, mask)


def _approx_mean(x: jax.Array, mask: jax.Array) -> jax.Array:
  """Mean of the masked entries of (N,) x from a subsample of about 256 of them (0 if none).

  Only a shift for the moment sums below: any value near the mean keeps them accurate.
  """
  step = max(1, x.shape[0] // 256)
  keep = mask[::step]
  total = jnp.sum(keep).astype(x.dtype)
  return jnp.sum(jnp.where(keep, x[::step], 0.0)) / jnp.maximum(total, 1.0)


def _masked_sums(*terms: tuple[jax.Array, jax.Array], block: int = 128) -> tuple[jax.Array, ...]:
  """Sums of several (N,) terms over their (N,) bool masks, in one variadic reduction.

  One pass over the samples (separate sums cost a pass each, measured 6x slower on CPU).

  Summed in blocks of `block` samples, then over the blocks: a single running float32 sum over
  10^5 samples drifts by 1e-4 relative (the path length, for one), blocked sums stay near 1e-6, at
  no measured cost.
  """
  zero = jnp.zeros((), terms[0][0].dtype)
  pad = -terms[0][0].shape[0] % block
  masked = tuple(
    jnp.pad(jnp.where(mask, x, zero), (0, pad)).reshape(-1, block) for x, mask in terms
  )
  partial = jax.lax.reduce(
    masked, (zero,) * len(terms), lambda a, b: tuple(x + y for x, y in zip(a, b)), (1,)
  )
  return tuple(jnp.sum(p) for p in partial)


@typed
def trajectory_metrics(
  est: Track, gt: Track, mask: SampleMask, *, rte_delta: int
) -> dict[str, Scalar]:
  """Every metric the reports show, for one trajectory: a dict of scalars.

  Keys name the convention: ate_ronin, ate_norm, rte_ronin, rte_norm (over rte_delta samples,
  RoNIN's rule), pde; plus length_m (true path length). Alignments are applied to est before
  (`fdio_jax.eval.align`).
  Same values as `ate`, `rte`, `pde` and the path length (see `metrics_from_columns`).
  """
  mask = _check_pair(est, gt, mask)
  return metrics_from_columns(
    est[:, 0], est[:, 1], gt[:, 0], gt[:, 1], jnp.sum(mask), rte_delta=rte_delta
  )


@typed
def metrics_from_columns(
  ex: SampleColumn,
  ey: SampleColumn,
  gx: SampleColumn,
  gy: SampleColumn,
  count: Count,
  *,
  rte_delta: int,
) -> dict[str, Scalar]:
  """`trajectory_metrics` from (N,) x and y columns of est and gt (m), the first `count` real."""
  return placed_metrics(ex, ey, [(gx, gy, None)], count, rte_delta=rte_delta)[0]


def placed_metrics(
  ex: SampleColumn,
  ey: SampleColumn,
  targets: Sequence[tuple[SampleColumn, SampleColumn, tuple[Yaw, Position] | None]],
  count: Count,
  *,
  rte_delta: int,
) -> list[dict[str, Scalar]]:
  """`trajectory_metrics` of one estimate under several placements, each against its own track.

  Args:
    ex, ey: (N,) est columns, m, the first `count` real.
    targets: (gx, gy, placement) per score: the (N,) columns of the ground truth (m) and the
      placement (angle rad, shift (2,) m: scored is Rz(angle) est + shift; None: est as it is),
      as `fdio_jax.eval.align.Transform2D`.
    count: real samples. rte_delta: RTE interval, samples.

  Returns:
    One `trajectory_metrics` dict per target.

  Everything comes from one pass of sums over the samples (one variadic reduction) instead of one
  pass or more per metric and placement: the batched evaluation is memory-bound. Neither the
  placed estimate nor the per-sample error is materialised, so XLA fuses them into that pass. The
  squared error is summed about an approximate mean of the error (`_approx_mean`), so that a large
  constant offset does not cancel the variation in float32.
  """
  if int(rte_delta) < 1:
    raise ValueError(f"rte_delta must be a positive number of samples, got {rte_delta}")
  num = ex.shape[0]
  n = jnp.asarray(count, jnp.int32)
  count = n.astype(ex.dtype)
  index = jnp.arange(num)
  mask = index < n
  delta = min(int(rte_delta), num)

  def ahead(x: jax.Array, k: int) -> jax.Array:
    """x[i + k], zero past the end (those rows are masked out)."""
    return jnp.concatenate([x[k:], jnp.zeros((min(k, num),), x.dtype)])[:num]

  def placed(x, y, placement):
    if placement is None:
      return x, y
    angle, shift = placement
    c, s = jnp.cos(angle), jnp.sin(angle)
    return c * x - s * y + shift[0], s * x + c * y + shift[1]

  terms, lengths, slots = [], {}, []
  for gx, gy, placement in targets:
    px, py = placed(ex, ey, placement)
    dx, dy = px - gx, py - gy
    dsx, dsy = _approx_mean(dx, mask), _approx_mean(dy, mask)
    dcx, dcy = dx - dsx, dy - dsy
    rel_x, rel_y = ahead(dx, delta) - dx, ahead(dy, delta) - dy
    slots.append((len(terms), dsx, dsy))
    terms += [
      (dcx, mask),
      (dcy, mask),
      (jnp.square(dcx) + jnp.square(dcy), mask),
      (jnp.square(rel_x) + jnp.square(rel_y), index + delta < n),
    ]
    if id(gx) not in lengths:  # one path length per distinct track
      lengths[id(gx)] = len(terms)
      step = jnp.sqrt(jnp.square(ahead(gx, 1) - gx) + jnp.square(ahead(gy, 1) - gy))
      terms.append((step, index + 1 < n))
  sums = _masked_sums(*terms)

  # RoNIN's short-sequence rule (see `rte`): one pair, first to last sample, scaled by delta / n.
  short = n <= rte_delta
  pairs = jnp.where(short, 1.0, jnp.maximum(n - rte_delta, 1).astype(ex.dtype))
  rte_scale = jnp.where(short, rte_delta / count, 1.0)
  ends = jnp.stack([jnp.zeros_like(n), n - 1])
  out = []
  for (gx, gy, placement), (at, dsx, dsy) in zip(targets, slots):
    sd_x, sd_y, sdd, rte_sq = sums[at : at + 4]
    length = sums[lengths[id(gx)]]
    # Unaligned error about zero: d = dc + shift.
    err_sq = sdd + 2 * (dsx * sd_x + dsy * sd_y) + count * (dsx * dsx + dsy * dsy)
    # Gathered from est and gt, not from the error: that keeps the error fused into the sums.
    (first_x, last_x), (first_y, last_y) = placed(ex[ends], ey[ends], placement)
    end_x, end_y = last_x - gx[n - 1], last_y - gy[n - 1]
    short_sq = jnp.square(end_x - first_x + gx[0]) + jnp.square(end_y - first_y + gy[0])
    rte_sq = jnp.where(short, short_sq, rte_sq)
    out.append(
      {
        "ate_ronin": jnp.sqrt(err_sq / (2 * count)),
        "ate_norm": jnp.sqrt(err_sq / count),
        "rte_ronin": jnp.sqrt(rte_sq / (2 * pairs)) * rte_scale,
        "rte_norm": jnp.sqrt(rte_sq / pairs) * rte_scale,
        "pde": jnp.hypot(end_x, end_y) / length,
        "length_m": length,
      }
    )
  return out


@functools.partial(jax.jit, static_argnames=("rte_delta",))
@typed
def trajectory_metrics_batch(
  est: BatchTracks, gt: BatchTracks, mask: BatchSampleMasks, *, rte_delta: int
) -> dict[str, Float[AnyArray, " batch"]]:
  """`trajectory_metrics` over a padded batch: (B, N, 2), (B, N, 2), (B, N) -> dict of (B,)."""
  return jax.vmap(functools.partial(trajectory_metrics, rte_delta=rte_delta))(est, gt, mask)

"""Window velocities (20 Hz) -> positions at the IMU timestamps (200 Hz), in pure JAX.

Axis names (windows W, samples N, batch B) and array aliases: `fdio_jax.array_types`.
Velocities are the mean horizontal velocity over each window (m/s) in the heading-agnostic world
frame; positions come back in the same frame (m), anchored at `origin` (the ground-truth start).
Windows are those `fdio_jax.data.window_starts` makes: window k starts at sample k * stride and
its target is the mean velocity from t[k * stride] to t[k * stride + window].

`integrate_velocities` is the kernel for one sequence. It takes the number of valid windows, so
that padded inputs give the same result as unpadded ones; `integrate_velocities_batch` vmaps it over
a padded batch. Everything is differentiable with respect to the velocities (the trajectory-loss
experiments need it). The regular window grid is what keeps the kernel cheap: the window that a
sample falls under is known from its index, so per-sample values are broadcasts of per-window ones
(no search), and positions are closed-form within each window step (no 200 Hz cumulative sum).

Placements:
- "centre" (default): window k's mean velocity is placed at the window's centre, the timestamp
  c_k of its middle sample (the mean of the two middle ones for an odd window); for uniform
  timestamps that is the midpoint of the interval its target was computed over. Between centres
  the velocity is interpolated (`method`), before the first and after the last centre it is held,
  and positions are the exact integral of that velocity from t[0]. This removes the half-window
  lag of RoNIN's reconstruction: ground-truth window velocities replayed through it reproduce a
  walk to a few centimetres.
- "ronin": RoNIN's `recon_traj_with_preds` (Herath et al., ICRA 2020, public code): cumulative sum
  of the velocities times the mean step between window starts, the k-th sum placed at window k's
  start time (its origin knot, a microsecond before t[0], is never reached because the first window
  starts at t[0]), the last sum held to the end, linear interpolation back to the timestamps. The
  position at t[0] therefore already includes one step of the first window, and the trajectory
  runs half a window ahead of the truth: this mode exists for numbers comparable with the peers.

Methods (centre placement only):
- "trapezoid" (default): velocity piecewise linear between centres; positions between centres
  are its exact (quadratic) integral, at the centres the trapezoid rule. Second order in the stride.
- "euler": each window's velocity held from its centre to the next (the centred analogue of
  RoNIN's cumulative sum). First order in the stride.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from fdio_jax.array_types import (
  BatchCounts,
  BatchPositions,
  BatchTimestamps,
  BatchTracks,
  BatchWindowVelocities,
  Count,
  Position,
  Timestamps,
  Track,
  WindowPositions,
  WindowVelocities,
  typed,
)
from fdio_jax.choices import DEFAULT_METHOD, DEFAULT_PLACEMENT, Method, Placement, choices_of
from fdio_jax.data.record import STRIDE, WINDOW

PLACEMENTS = choices_of(Placement)
METHODS = choices_of(Method)


def _check_options(placement: Placement, method: Method) -> None:
  if placement not in PLACEMENTS:
    raise ValueError(f"placement must be one of {PLACEMENTS}, got {placement!r}")
  if method not in METHODS:
    raise ValueError(f"method must be one of {METHODS}, got {method!r}")


def _edge_slice(x: jax.Array, start: int, size: int) -> jax.Array:
  """x[clip(start + m, 0, len(x) - 1)] for m in range(size): a window of x, edges repeated."""
  num = x.shape[0]
  front, back = max(0, -start), max(0, start + size - num)
  parts = [
    jnp.broadcast_to(x[:1], (front,) + x.shape[1:]),
    x[max(0, start) : max(0, min(num, start + size))],
    jnp.broadcast_to(x[-1:], (back,) + x.shape[1:]),
  ]
  return jnp.concatenate(parts, axis=0)[:size]


def _every(x: jax.Array, start: int, stride: int, num: int) -> jax.Array:
  """x[min(start + k * stride, len(x) - 1)] for k in range(num), as a strided slice, not a gather.

  XLA's CPU gather is a scalar loop.
  """
  return _edge_slice(jnp.concatenate([x[start::stride], x[-1:]]), 0, num)


def _blocks(x: jax.Array, offset: int, stride: int, num_samples: int) -> tuple[jax.Array, ...]:
  """(W, ...) per-window values -> the (ceil(N / stride), ...) tables `_expand` broadcasts.

  Samples are taken in blocks of `stride`: block m's samples follow window m - q, or m - q - 1 for
  the first r of them (offset = q * stride + r). One table, or two when r > 0.
  """
  blocks = -(-num_samples // stride)
  q, r = divmod(offset, stride)
  return (_edge_slice(x, -q, blocks),) + ((_edge_slice(x, -q - 1, blocks),) if r else ())


def _expand(tables: tuple[jax.Array, ...], offset: int, stride: int, num_samples: int) -> jax.Array:
  """`_blocks`' tables -> (N, ...): sample i gets x[clip((i - offset) // stride, 0, W - 1)].

  A broadcast and a reshape, no gather and no per-sample array: XLA fuses it into its consumer.
  """
  hi = tables[0][:, None]
  rest = hi.shape[2:]
  if len(tables) > 1:
    lane = (jnp.arange(stride) < offset % stride).reshape((1, stride) + (1,) * len(rest))
    full = jnp.where(lane, tables[1][:, None], hi)
  else:
    full = jnp.broadcast_to(hi, (hi.shape[0], stride) + rest)
  return full.reshape((-1,) + rest)[:num_samples]


def _safe_div(num: jax.Array, den: jax.Array) -> jax.Array:
  """num / den where den > 0, else 0 (zero-length steps of padding), with finite gradients."""
  ok = den > 0
  return jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)


@typed
def integrate_velocities(
  vel: WindowVelocities,
  t: Timestamps,
  origin: Position,
  *,
  stride: int = STRIDE,
  window: int = WINDOW,
  num_windows: Count | None = None,
  placement: Placement = DEFAULT_PLACEMENT,
  method: Method = DEFAULT_METHOD,
) -> Track:
  """Integrates one sequence's window velocities into positions at its timestamps.

  Args:
    vel: (W, 2) mean velocity of each window, m/s, world frame; window k starts at sample
      k * stride and spans t[k * stride] .. t[k * stride + window].
    t: (N,) timestamps, s, non-decreasing. Only differences matter: the kernel works on t - t[0].
    origin: (2,) position at t[0], m (the ground-truth start).
    stride, window: window spacing and length, samples.
    num_windows: how many leading rows of vel are real (the rest is padding, ignored); default W.
      At least 2 (RoNIN's step is a mean over gaps between windows). Padded windows may run past
      the end of t (their indices are clamped).
    placement: "centre" or "ronin" (module docstring).
    method: "trapezoid" or "euler", for placement "centre" (module docstring).

  Returns:
    (N, 2) positions, m, at the timestamps t. Entries past a padded sequence's end are for the
    caller to mask.
  """
  _check_options(placement, method)
  terms, offset = _window_terms(
    vel,
    t,
    origin,
    stride=stride,
    window=window,
    num_windows=num_windows,
    placement=placement,
    method=method,
  )
  tables = [_blocks(x, offset, stride, t.shape[0]) for x in terms]
  return _positions(tables, t, offset=offset, stride=stride, placement=placement)


@typed
def window_centre_positions(
  vel: WindowVelocities,
  t: Timestamps,
  origin: Position,
  *,
  stride: int = STRIDE,
  window: int = WINDOW,
  method: Method = DEFAULT_METHOD,
) -> WindowPositions:
  """The "centre" reconstruction at its knots: the position at each window's centre.

  The same trajectory `integrate_velocities` gives at the timestamps (placement "centre"), read
  at the window centres instead: one row per window, which is what a causal consumer (the
  streaming predictor, `fdio_jax.inference.Streamer`) can emit as each window completes, since
  the position at centre k depends on windows 0..k only.

  Args:
    vel: (W, 2) window velocities, m/s; t: (N,) s; origin: (2,) m at t[0]; stride, window,
      method: as `integrate_velocities` (W >= 2, every window within t).

  Returns:
    (W, 2) positions, m, in vel's frame, at the centre times `fdio_jax.data.window_centres`.
  """
  _check_options("centre", method)
  (knot_p, *_), _ = _window_terms(
    vel,
    t,
    origin,
    stride=stride,
    window=window,
    num_windows=None,
    placement="centre",
    method=method,
  )
  return knot_p


def _window_terms(
  vel, t, origin, *, stride, window, num_windows, placement, method
) -> tuple[tuple[jax.Array, ...], int]:
  """Per-window terms of the reconstruction (args as `integrate_velocities`), and their offset.

  Returns (terms, offset): sample i uses row clip((i - offset) // stride, 0, W - 1) of each
  (W, ...) term. "centre": knot positions (W, 2) m, velocities (W, 2) m/s, slopes (W, 2) m/s^2,
  centre times (W,) s, gaps to the next centre (W,) s. "ronin": knot positions, steps to the next
  knot (W, 2) m, knot times, gaps (W,) s.
  """
  if vel.ndim != 2 or vel.shape[1] != 2:
    raise ValueError(f"vel must be (W, 2), got shape {vel.shape}")
  if t.ndim != 1:
    raise ValueError(f"t must be (N,), got shape {t.shape}")
  if origin.shape != (2,):
    raise ValueError(f"origin must be (2,), got shape {origin.shape}")
  if num_windows is None and (vel.shape[0] - 1) * stride + window >= t.shape[0]:
    raise ValueError(
      f"{vel.shape[0]} windows of {window} at stride {stride} need more than "
      f"{(vel.shape[0] - 1) * stride + window} samples, t has {t.shape[0]}"
    )
  dtype = jnp.result_type(vel.dtype, t.dtype, jnp.float32)
  num = vel.shape[0]
  rel_t = (t - t[0]).astype(dtype)
  origin = origin.astype(dtype)[None]
  n = jnp.asarray(num if num_windows is None else num_windows, jnp.int32)
  k = jnp.arange(num)
  # Padded windows repeat the last real velocity: every formula below then holds it to the end.
  vel = jnp.where((k < n)[:, None], vel.astype(dtype), vel[n - 1].astype(dtype)[None])

  if placement == "ronin":
    knot_t = _every(rel_t, 0, stride, num)
    step = (knot_t[n - 1] - knot_t[0]) / (n - 1).astype(dtype)
    knot_p = origin + jnp.cumsum(vel * step, axis=0)
    # Past the last real window the sum is held (RoNIN's `pos[-1] = pos[-2]`).
    knot_p = jnp.where((k < n)[:, None], knot_p, knot_p[n - 1][None])
    next_t = jnp.concatenate([knot_t[1:], knot_t[-1:]])
    next_p = jnp.concatenate([knot_p[1:], knot_p[-1:]])
    return (knot_p, next_p - knot_p, knot_t, next_t - knot_t), 0

  # Centres at the middle sample(s); samples from index k * stride + ceil(window / 2) on are at or
  # after centre k, so the centre a sample follows is known from its index.
  centre_t = 0.5 * (
    _every(rel_t, window // 2, stride, num) + _every(rel_t, (window + 1) // 2, stride, num)
  )
  gap = jnp.concatenate([jnp.diff(centre_t), jnp.zeros((1,), dtype)])
  next_v = jnp.concatenate([vel[1:], vel[-1:]])
  if method == "trapezoid":
    increment = 0.5 * (vel + next_v) * gap[:, None]
    slope = _safe_div(next_v - vel, gap[:, None])
  else:
    increment = vel * gap[:, None]
    slope = jnp.zeros_like(vel)
  # Position at each centre: the held first velocity up to c_0, then the per-step increments.
  start = origin + vel[:1] * centre_t[0]
  knot_p = start + jnp.concatenate([jnp.zeros_like(vel[:1]), jnp.cumsum(increment[:-1], axis=0)])
  return (knot_p, vel, slope, centre_t, gap), (window + 1) // 2


def _positions(
  tables, t: jax.Array, *, offset: int, stride: int, placement: Placement
) -> jax.Array:
  """(N, 2) positions, m, at the timestamps t (N,) s, from `_blocks` of the `_window_terms`."""
  n_samples = t.shape[0]
  per = [_expand(x, offset, stride, n_samples) for x in tables]
  rel_t = (t - t[0]).astype(per[0].dtype)
  if placement == "ronin":
    knot_p, dp, knot_t, dt = per
    frac = jnp.clip(_safe_div(rel_t - knot_t, dt), 0.0, 1.0)
    return knot_p + frac[:, None] * dp
  knot_p, vel, slope, centre_t, gap = per
  tau = rel_t - centre_t  # negative before the first centre, where only the hold applies
  tau_in = jnp.clip(tau, 0.0, gap)[:, None]
  return knot_p + vel * tau[:, None] + 0.5 * slope * jnp.square(tau_in)


@functools.partial(
  jax.jit, static_argnames=("stride", "window", "num_samples", "placement", "method")
)
def _window_tables_batch(
  vel, t, origin, num_windows, *, stride, window, num_samples, placement, method
):
  """Stage 1 of the batched reconstruction: (B, ceil(N / stride), ...) per-block tables."""

  def one(v, tt, o, n):
    terms, offset = _window_terms(
      v, tt, o, stride=stride, window=window, num_windows=n, placement=placement, method=method
    )
    return [_blocks(x, offset, stride, num_samples) for x in terms]

  return jax.vmap(one)(vel, t, origin, num_windows)


@typed
def window_tables_batch(
  vel: BatchWindowVelocities,
  t: BatchTimestamps,
  origin: BatchPositions,
  num_windows: BatchCounts,
  *,
  stride: int = STRIDE,
  window: int = WINDOW,
  placement: Placement = DEFAULT_PLACEMENT,
  method: Method = DEFAULT_METHOD,
) -> tuple[list[tuple[jax.Array, ...]], int]:
  """The per-window part of `integrate_velocities_batch`, in its own jitted call.

  Its own call because XLA (CPU) would otherwise fuse the tables' concatenations and arithmetic
  into the per-sample loop and redo them for every sample (measured 2x slower); an optimisation
  barrier does not stop that on CPU. Args as `integrate_velocities_batch`.

  Returns:
    (tables, offset) for `positions_batch`: (B, ceil(N / stride), ...) tables of the
    reconstruction's per-window terms, and the offset, samples, of their grid (sample i reads
    row (i - offset) // stride).
  """
  _check_options(placement, method)
  offset = (window + 1) // 2 if placement == "centre" else 0
  return _window_tables_batch(
    vel,
    t,
    origin,
    num_windows,
    stride=stride,
    window=window,
    num_samples=t.shape[1],
    placement=placement,
    method=method,
  ), offset


@typed
def positions_batch(
  tables: list[tuple[jax.Array, ...]],
  t: BatchTimestamps,
  *,
  offset: int,
  stride: int,
  placement: Placement,
) -> BatchTracks:
  """Stage 2 (traceable, vmapped): `window_tables_batch`' tables and (B, N) t, s -> (B, N, 2), m."""
  return jax.vmap(functools.partial(_positions, offset=offset, stride=stride, placement=placement))(
    tables, t
  )


_positions_batch = jax.jit(positions_batch, static_argnames=("offset", "stride", "placement"))


@typed
def integrate_velocities_batch(
  vel: BatchWindowVelocities,
  t: BatchTimestamps,
  origin: BatchPositions,
  num_windows: BatchCounts,
  *,
  stride: int = STRIDE,
  window: int = WINDOW,
  placement: Placement = DEFAULT_PLACEMENT,
  method: Method = DEFAULT_METHOD,
) -> BatchTracks:
  """`integrate_velocities` over a padded batch: (B, W, 2), (B, N), (B, 2), (B,) -> (B, N, 2).

  Padding: windows past num_windows[b] are ignored; samples past a sequence's end come out
  unmasked (mask them with the sample counts, as the metrics do). Two jitted calls
  (`window_tables_batch`, then the per-sample positions).
  """
  tables, offset = window_tables_batch(
    vel, t, origin, num_windows, stride=stride, window=window, placement=placement, method=method
  )
  return _positions_batch(tables, t, offset=offset, stride=stride, placement=placement)

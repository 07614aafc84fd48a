"""Window velocities (20 Hz) -> positions at the IMU timestamps (200 Hz), in pure JAX.

Shape legend: W = windows of one sequence, N = samples of one sequence, B = sequences in a batch.
Velocities are the mean horizontal velocity over each window (m/s) in the heading-agnostic world
frame; positions come back in the same frame (m), anchored at `origin` (the ground-truth start).

`integrate_velocities` is the kernel for one sequence. It takes the number of valid windows, so
that padded inputs give the same result as unpadded ones; `integrate_velocities_batch` vmaps it over
a padded batch. Everything is differentiable with respect to the velocities (the trajectory-loss
experiments need it).

Placements:
- "centre" (default): window k covers samples s_k .. s_k + window; its mean velocity is placed at
  the centre of that interval, c_k = (t[s_k] + t[s_k + window]) / 2. Between centres the velocity
  is interpolated (`method`), before the first and after the last centre it is held, and the
  velocity signal is integrated exactly from t[0]. This removes the half-window lag of RoNIN's
  reconstruction: ground-truth window velocities replayed through it reproduce the trajectory to a
  few centimetres.
- "ronin": RoNIN's `recon_traj_with_preds` (Herath et al., ICRA 2020, public code): cumulative sum
  of the velocities times the mean step between window starts, the k-th sum placed at window k's
  start time, the origin one microsecond before t[0], the last sum held to the end; linear
  interpolation back to the timestamps. The position at t[0] therefore already includes one step of
  the first window, and the whole trajectory leads the truth by about half a window: this mode
  exists only for numbers comparable with the peers.

Methods (centre placement only):
- "trapezoid" (default): the velocity is piecewise linear between centres; positions are its exact
  integral at the samples (the 200 Hz trapezoid rule is exact for a piecewise-linear integrand whose
  knots fall on samples, as centres do for uniform timestamps and an even window). Second order in
  the window stride.
- "euler": each window's velocity is held from its centre to the next centre (the centred analogue
  of RoNIN's cumulative sum). First order in the window stride.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

PLACEMENTS = ("centre", "ronin")
METHODS = ("trapezoid", "euler")

# RoNIN puts the origin this far before the first timestamp (its code's `ts[0] - 1e-06`).
_RONIN_ORIGIN_LEAD_S = 1e-6


def _check_options(placement: str, method: str) -> None:
  if placement not in PLACEMENTS:
    raise ValueError(f"placement must be one of {PLACEMENTS}, got {placement!r}")
  if method not in METHODS:
    raise ValueError(f"method must be one of {METHODS}, got {method!r}")


def _edge_padded_knots(knot_t: jax.Array, knot_v: jax.Array, num_valid: jax.Array):
  """Replaces knots past `num_valid` so that padding behaves as if it were absent.

  Padded knot times continue 1 s apart after the last valid one (keeping them strictly increasing,
  as interpolation needs) and padded values repeat the last valid value, so interpolation and
  searches past the last valid knot hold its value, exactly as for the unpadded sequence.
  """
  k = jnp.arange(knot_t.shape[0])
  last = num_valid - 1
  valid = k < num_valid
  t = jnp.where(valid, knot_t, knot_t[last] + (k - last).astype(knot_t.dtype))
  v = jnp.where(valid[:, None], knot_v, knot_v[last][None])
  return t, v


def _cumulative_integral(u: jax.Array, t: jax.Array, rule: str) -> jax.Array:
  """Integral of the sampled signal u (N, 2) from t[0] to every t[i], by the trapezoid or left rule."""
  dt = jnp.diff(t)[:, None]
  if rule == "trapezoid":
    steps = 0.5 * (u[1:] + u[:-1]) * dt
  else:
    steps = u[:-1] * dt
  return jnp.concatenate([jnp.zeros_like(u[:1]), jnp.cumsum(steps, axis=0)], axis=0)


def integrate_velocities(
    vel: jax.Array,
    t: jax.Array,
    starts: jax.Array,
    origin: jax.Array,
    *,
    num_windows: int | jax.Array | None = None,
    window: int = 200,
    placement: str = "centre",
    method: str = "trapezoid",
) -> jax.Array:
  """Integrates one sequence's window velocities into positions at its timestamps.

  Args:
    vel: (W, 2) mean velocity of each window, m/s, world frame.
    t: (N,) timestamps of the samples, s, increasing. Only differences matter: the kernel works on
      t - t[0], so absolute clock times lose no precision beyond what t's dtype already lost.
    starts: (W,) int, first sample of each window; window k spans t[starts[k]] .. t[starts[k] +
      window] (the interval its target velocity was computed over), so starts[k] + window < N.
    origin: (2,) position at t[0], m (the ground-truth start).
    num_windows: how many leading entries of vel/starts are real (the rest is padding and is
      ignored); default W. At least 2 for placement "ronin" (its step is a mean over window gaps).
    window: window length in samples.
    placement: "centre" or "ronin" (module docstring).
    method: "trapezoid" or "euler", for placement "centre" (module docstring).

  Returns:
    (N, 2) positions, m, at the timestamps t. Entries for samples past a padded sequence's end
    are computed from whatever t holds there and are for the caller to mask.
  """
  _check_options(placement, method)
  if vel.ndim != 2 or vel.shape[1] != 2:
    raise ValueError(f"vel must be (W, 2), got shape {vel.shape}")
  if t.ndim != 1:
    raise ValueError(f"t must be (N,), got shape {t.shape}")
  if starts.shape != vel.shape[:1]:
    raise ValueError(f"starts must be (W,) = {vel.shape[:1]}, got shape {starts.shape}")
  if origin.shape != (2,):
    raise ValueError(f"origin must be (2,), got shape {origin.shape}")
  dtype = jnp.result_type(vel.dtype, t.dtype, jnp.float32)
  vel = vel.astype(dtype)
  rel_t = (t - t[0]).astype(dtype)
  starts = jnp.asarray(starts, jnp.int32)
  n = jnp.asarray(vel.shape[0] if num_windows is None else num_windows, jnp.int32)

  if placement == "ronin":
    start_t = rel_t[starts]
    # Mean gap between consecutive window starts = (last start - first start) / (n - 1).
    step = (start_t[n - 1] - start_t[0]) / (n - 1).astype(dtype)
    cum = origin[None].astype(dtype) + jnp.cumsum(vel * step, axis=0)
    knot_t, knot_p = _edge_padded_knots(start_t, cum, n)
    knot_t = jnp.concatenate([jnp.full((1,), -_RONIN_ORIGIN_LEAD_S, dtype), knot_t])
    knot_p = jnp.concatenate([origin[None].astype(dtype), knot_p])
    # Holding the last sum to the end is RoNIN's `pos[-1] = pos[-2]`, and jnp.interp's right hold.
    return jnp.stack([jnp.interp(rel_t, knot_t, knot_p[:, a]) for a in range(2)], axis=-1)

  centre_t = 0.5 * (rel_t[starts] + rel_t[starts + window])
  knot_t, knot_v = _edge_padded_knots(centre_t, vel, n)
  if method == "trapezoid":
    u = jnp.stack([jnp.interp(rel_t, knot_t, knot_v[:, a]) for a in range(2)], axis=-1)
  else:
    # Left hold: the last centre at or before each sample; before the first centre, the first.
    k = jnp.clip(jnp.searchsorted(knot_t, rel_t, side="right") - 1, 0, n - 1)
    u = knot_v[k]
  return origin[None].astype(dtype) + _cumulative_integral(u, rel_t, method)


@functools.partial(jax.jit, static_argnames=("window", "placement", "method"))
def integrate_velocities_batch(
    vel: jax.Array,
    t: jax.Array,
    starts: jax.Array,
    origin: jax.Array,
    num_windows: jax.Array,
    *,
    window: int = 200,
    placement: str = "centre",
    method: str = "trapezoid",
) -> jax.Array:
  """`integrate_velocities` over a padded batch: (B, W, 2), (B, N), (B, W), (B, 2), (B,) -> (B, N, 2).

  Padding: windows past num_windows[b] are ignored; samples past a sequence's end come out
  unmasked (mask them with the sample counts, as the metrics do).
  """
  kernel = functools.partial(integrate_velocities, window=window, placement=placement, method=method)
  return jax.vmap(lambda v, tt, s, o, n: kernel(v, tt, s, o, num_windows=n))(
      vel, t, starts, origin, num_windows)

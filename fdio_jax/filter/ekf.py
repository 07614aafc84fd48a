"""A differentiable stochastic-cloning EKF after TLIO, as pure functions of pytrees.

After Liu et al., "TLIO: Tight Learned Inertial Odometry", RA-L 2020, and its public code
(CathIAS/TLIO, ``src/tracker/scekf.py`` and ``src/tracker/imu_tracker.py``); the design, its
equations and where it differs from TLIO are in docs/filter.md. In short:

- Frames and units: the IMU is raw, in the device (body) frame: gyro rad/s, specific force m/s^2
  in Android's sign (+9.81 up at rest), 200 Hz. The world frame is z up, gravity along -z;
  quaternions are (w, x, y, z), body -> world (`fdio_jax.data.record`). Times are s.
- Error state (15 + 6 C): rotation (a left, world-frame error: R = exp(dtheta) R_est), velocity,
  position, gyro bias, accelerometer bias, then C clones of (rotation, position). TLIO's order
  within the evolving state, but the clones after it.
- Propagation at the data's rate with each raw sample (`propagate`), TLIO's discrete model.
- Every `update_every` samples the clone of the window that just ended is used and replaced:
  the displacement from that clone's position to the current one is measured by the network's
  mean horizontal velocity times the window's duration, in the world frame of the features (whose
  heading is the filter's own), and vertically by a zero-displacement pseudo-measurement
  (`update`); then the current pose is cloned into the freed slot (`clone`).
- `run_filter` scans a whole sequence (`lax.scan` over blocks of `update_every` samples, each an
  inner scan over its samples), feeding the measurement function the last window of IMU rotated
  into the world frame by the filter's own orientation estimate at each sample.

Everything is float32 by default and float64 under ``jax.enable_x64(True)`` with float64 inputs;
every function is jittable, vmappable (a batch of sequences: vmap `run_filter`) and differentiable
(the measurement function's params and the `FilterTuning` leaves).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.scipy.linalg import cho_factor, cho_solve

from fdio_jax.config_fields import check_fields
from fdio_jax.data.record import STRIDE, WINDOW
from fdio_jax.filter.config import FilterConfig
from fdio_jax.ops.quaternion import hat, quat_exp, quat_multiply, quat_to_matrix, right_jacobian

# Sizes of the error state: the evolving part, then one block per clone.
EVOLVING = 15
CLONE = 6


def _normalize(q: jax.Array) -> jax.Array:
  return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def _left_correct(q: jax.Array, dtheta: jax.Array) -> jax.Array:
  """q (..., 4) corrected by the left (world-frame) error dtheta (..., 3): exp(dtheta) q."""
  return _normalize(quat_multiply(quat_exp(dtheta), q))


def gravity_aligned(acc_mean: jax.Array) -> jax.Array:
  """The shortest rotation (4,) (w, x, y, z) taking a body specific force (3,) onto world +z.

  A device at rest reads gravity's reaction along its up axis (Android's sign), so this levels
  it; its yaw is whatever the shortest rotation gives (TLIO's ``rot_2vec``). Upside down (the
  force along -z) it is the half turn about x.
  """
  f = acc_mean / jnp.linalg.norm(acc_mean)
  q = jnp.stack([1 + f[2], f[1], -f[0], jnp.zeros_like(f[0])])
  flipped = 1 + f[2] < 1e-6
  half_turn = jnp.array([0.0, 1.0, 0.0, 0.0], q.dtype)
  return jnp.where(flipped, half_turn, q / jnp.linalg.norm(jnp.where(flipped, 1.0, q)))


class FilterTuning(NamedTuple):
  """`FilterConfig`'s noise model as a pytree of scalar arrays, so that it can be learned.

  Fields as the config's of the same names (units there); `update_every` is not here, as it sets
  the state's shapes (`initial_state`).
  """

  gyro_noise: jax.Array
  acc_noise: jax.Array
  gyro_bias_walk: jax.Array
  acc_bias_walk: jax.Array
  init_tilt_sigma: jax.Array
  init_yaw_sigma: jax.Array
  init_vel_sigma: jax.Array
  init_pos_sigma: jax.Array
  init_gyro_bias_sigma: jax.Array
  init_acc_bias_sigma: jax.Array
  meas_cov_scale: jax.Array
  vertical_sigma: jax.Array
  gravity: jax.Array

  @classmethod
  def from_config(cls, config: FilterConfig, dtype: Any = None) -> FilterTuning:
    """The config's values as scalar arrays of `dtype` (JAX's default float: float32).

    Raises:
      ConfigError: a field of the wrong type or out of its range, named ``filter.FIELD``.
    """
    check_fields(config, "filter")
    config.check()
    return cls(*(jnp.asarray(getattr(config, name), dtype) for name in cls._fields))


class Nominal(NamedTuple):
  """The estimate of the evolving state (TLIO's "evolving state"); leaves may have leading axes.

  Attributes:
    q: (4,) orientation (w, x, y, z), body -> world.
    v: (3,) velocity, m/s, world frame.
    p: (3,) position, m, world frame.
    gyro_bias: (3,) rad/s, body frame; the true rate is the gyro's reading minus it.
    acc_bias: (3,) m/s^2, body frame; likewise for the specific force.
  """

  q: jax.Array
  v: jax.Array
  p: jax.Array
  gyro_bias: jax.Array
  acc_bias: jax.Array


class FilterState(NamedTuple):
  """Everything the filter carries from one sample to the next.

  C = window / update_every clone slots (20 at TLIO's 1 s window and 20 Hz), in a ring: the clone
  taken at the start of block b (sample b * update_every) lives in slot b mod C until the update
  at block b + C uses it. The error state, in `cov`'s order: rotation (3, rad, world), velocity
  (3), position (3), gyro bias (3), accelerometer bias (3), then per slot its rotation (3) and
  position (3).

  Attributes:
    nominal: the evolving state's estimate.
    clone_q: (C, 4) clones' orientations (w, x, y, z), body -> world.
    clone_p: (C, 3) clones' positions, m, world.
    clone_t: (C,) clones' times, s (the sequence's clock less its first timestamp).
    cov: (15 + 6 C, 15 + 6 C) the error state's covariance, symmetric.
    features: (window, 6) the last window's samples rotated into the world frame by the
      filter's orientation estimate at each sample, bias-corrected: [gyro rad/s, acc m/s^2], oldest
      first (what the measurement function is given).
  """

  nominal: Nominal
  clone_q: jax.Array
  clone_p: jax.Array
  clone_t: jax.Array
  cov: jax.Array
  features: jax.Array


class FilterOutput(NamedTuple):
  """`run_filter`'s result: the final state, the estimates per sample and each update's terms.

  N samples, K = ceil(N / update_every) blocks; block b starts at sample b * update_every, where
  the update of the window that started update_every * C samples earlier (C clone slots) runs.

  Attributes:
    state: the state after the last sample.
    nominal: the estimate at each sample's time, its leaves (N, ...) (q (N, 4), v (N, 3), ...):
      the state before that sample propagates it, after the update at that sample if any.
    cov: (K, 15, 15) the evolving state's covariance after each block's update.
    velocity: (K, 2) m/s and log_sigma: (K, 2), what `measure` returned for each block's window
      (zeros where no update ran).
    innovation: (K, 3) m, measured minus predicted displacement (x, y: the network's; z: the
      pseudo-measurement's).
    innovation_cov: (K, 3, 3) m^2, its covariance.
    updated: (K,) bool, whether block b had an update (its window complete and within the
      sequence); the other rows of the three above are for the caller to mask.
  """

  state: FilterState
  nominal: Nominal
  cov: jax.Array
  velocity: jax.Array
  log_sigma: jax.Array
  innovation: jax.Array
  innovation_cov: jax.Array
  updated: jax.Array


# A measurement function: (params, features (window, 6), window index) -> (velocity (2,) m/s,
# log_sigma (2,)), see `run_filter`.
Measure = Callable[[Any, jax.Array, jax.Array], tuple[jax.Array, jax.Array]]


def _pose(m: jax.Array) -> jax.Array:
  """The rows of m (15, ...) that a clone copies: the rotation's and the position's, (6, ...)."""
  return jnp.concatenate([m[0:3], m[6:9]])


def initial_state(
  acc: jax.Array,
  tuning: FilterTuning,
  *,
  orientation: jax.Array | None = None,
  window: int = WINDOW,
  update_every: int = STRIDE,
) -> FilterState:
  """The filter's state at a sequence's first sample, from its first window.

  Orientation: `orientation` where the recording has one (its first quaternion), else levelled
  from the mean specific force over the first window (`gravity_aligned`: yaw arbitrary, as
  TLIO's ``initialize``). Velocity and position zero, biases zero. Covariance diagonal with
  `tuning`'s initial sigmas (rotation: tilt, tilt, yaw about world z; TLIO's
  ``reset_covariance``), every clone slot a copy of the initial pose (overwritten before use).

  Args:
    acc: (N, 3) m/s^2, the sequence's specific force, body frame (N >= 1; the first `window`
      samples are averaged). Its dtype (promoted to float32 at least) is the state's.
    tuning: the noise model (`FilterTuning.from_config`).
    orientation: (4,) (w, x, y, z), body -> world at the first sample, or None.
    window, update_every: the network's window and the samples between updates; window must be a
      multiple of update_every (window / update_every clone slots).

  Raises:
    ValueError: a wrong shape (naming the argument and its shape), or a window that
      update_every does not divide.
  """
  if acc.ndim != 2 or acc.shape[1] != 3 or acc.shape[0] < 1:
    raise ValueError(f"acc must be (N, 3) with N >= 1, got shape {acc.shape}")
  if orientation is not None and jnp.shape(orientation) != (4,):
    raise ValueError(f"orientation must be (4,) (w, x, y, z), got shape {jnp.shape(orientation)}")
  if update_every < 1 or window < update_every or window % update_every:
    raise ValueError(
      f"window ({window}) must be a positive multiple of update_every ({update_every})"
    )
  dtype = jnp.result_type(acc.dtype, jnp.float32)
  tuning = jax.tree.map(lambda x: jnp.asarray(x, dtype), tuning)
  acc = jnp.asarray(acc, dtype)
  if orientation is None:
    q = gravity_aligned(jnp.mean(acc[:window], axis=0))
  else:
    q = _normalize(jnp.asarray(orientation, dtype))
  zero = jnp.zeros(3, dtype)
  ones = jnp.ones(3, dtype)
  sigma = jnp.concatenate(
    [
      jnp.stack([tuning.init_tilt_sigma, tuning.init_tilt_sigma, tuning.init_yaw_sigma]),
      tuning.init_vel_sigma * ones,
      tuning.init_pos_sigma * ones,
      tuning.init_gyro_bias_sigma * ones,
      tuning.init_acc_bias_sigma * ones,
    ]
  )
  evolving = jnp.diag(sigma * sigma)
  slots = window // update_every
  cross = jnp.tile(_pose(evolving).T, (1, slots))
  cov = jnp.block([[evolving, cross], [cross.T, jnp.tile(_pose(cross), (slots, 1))]])
  return FilterState(
    nominal=Nominal(q=q, v=zero, p=zero, gyro_bias=zero, acc_bias=zero),
    clone_q=jnp.tile(q, (slots, 1)),
    clone_p=jnp.zeros((slots, 3), dtype),
    clone_t=jnp.zeros(slots, dtype),
    cov=cov,
    features=jnp.zeros((window, 6), dtype),
  )


def propagate(
  nominal: Nominal,
  cov: jax.Array,
  transition: jax.Array,
  gyro: jax.Array,
  acc: jax.Array,
  dt: jax.Array,
  tuning: FilterTuning,
) -> tuple[Nominal, jax.Array, jax.Array]:
  """One raw IMU sample: the evolving state from t to t + dt, its covariance and transition.

  TLIO's ``propagate_rvt_and_jac`` and ``propagate_covariance``, with the sample at the start of
  the interval: w = gyro - b_g, a = acc - b_a, R' = R exp(w dt), v' = v + R a dt + g dt,
  p' = p + v dt + R a dt^2 / 2 + g dt^2 / 2 (g = (0, 0, -gravity)). The covariance
  P' = A P A^T + B W B^T + Q dt, W the per-sample white noise (gyro, acc), Q the bias walks;
  A and B in docs/filter.md. The clones do not move, so their cross-covariance with the evolving
  state takes the product of the A's, which `transition` accumulates (it starts at the identity,
  and `run_filter` applies it once per block instead of at every sample).

  Args:
    nominal: the evolving state at t.
    cov: (15, 15) its covariance.
    transition: (15, 15) the product of the A's so far.
    gyro: (3,) rad/s and acc: (3,) m/s^2, the raw sample at t, body frame.
    dt: () s; 0 leaves everything as it is (padding).
    tuning: the noise model.

  Returns:
    (nominal, cov, transition) at t + dt.
  """
  r = quat_to_matrix(nominal.q)
  omega_dt = (gyro - nominal.gyro_bias) * dt
  q = _normalize(quat_multiply(nominal.q, quat_exp(omega_dt)))
  dv = r @ (acc - nominal.acc_bias) * dt
  dp = 0.5 * dt * dv
  g = -tuning.gravity * jnp.array([0.0, 0.0, 1.0], cov.dtype)
  eye, zero = jnp.eye(3, dtype=cov.dtype), jnp.zeros((3, 3), cov.dtype)
  g_rot = quat_to_matrix(q) @ right_jacobian(omega_dt) * dt  # how a gyro error turns R'
  a = jnp.block(
    [
      [eye, zero, zero, -g_rot, zero],
      [-hat(dv), eye, zero, zero, -r * dt],
      [-hat(dp), eye * dt, eye, zero, -0.5 * dt * dt * r],
      [zero, zero, zero, eye, zero],
      [zero, zero, zero, zero, eye],
    ]
  )
  # The white noises enter as the biases' errors do (B = -A's bias columns on the first 9 rows).
  b = jnp.concatenate([-a[:9, 9:], jnp.zeros((6, 6), cov.dtype)])
  ones = jnp.ones(3, cov.dtype)
  white = jnp.concatenate([tuning.gyro_noise**2 * ones, tuning.acc_noise**2 * ones])
  walk = jnp.concatenate(
    [jnp.zeros(9, cov.dtype), tuning.gyro_bias_walk**2 * ones, tuning.acc_bias_walk**2 * ones]
  )
  cov = a @ cov @ a.T + (b * white[None]) @ b.T + jnp.diag(walk * dt)
  nominal = nominal._replace(
    q=q, v=nominal.v + dv + g * dt, p=nominal.p + nominal.v * dt + dp + 0.5 * g * dt * dt
  )
  return nominal, 0.5 * (cov + cov.T), a @ transition


def clone(state: FilterState, slot: jax.Array, time: jax.Array) -> FilterState:
  """The current pose cloned into `slot` (the clone there before is dropped: marginalised).

  TLIO's augmentation: the clone's error is the evolving state's rotation and position errors, so
  its rows of the covariance are theirs (their block with each other in the diagonal).

  Args:
    state: the state.
    slot: () int, 0 <= slot < C.
    time: () s, the current time (the clock of `FilterState.clone_t`).
  """
  rows = _pose(state.cov)  # (6, n)
  start = EVOLVING + CLONE * slot
  rows = lax.dynamic_update_slice_in_dim(rows, _pose(rows.T).T, start, axis=1)
  cov = lax.dynamic_update_slice_in_dim(state.cov, rows, start, axis=0)
  cov = lax.dynamic_update_slice_in_dim(cov, rows.T, start, axis=1)
  nominal = state.nominal
  return state._replace(
    clone_q=lax.dynamic_update_index_in_dim(state.clone_q, nominal.q, slot, 0),
    clone_p=lax.dynamic_update_index_in_dim(state.clone_p, nominal.p, slot, 0),
    clone_t=lax.dynamic_update_index_in_dim(
      state.clone_t, jnp.asarray(time, state.clone_t.dtype), slot, 0
    ),
    cov=cov,
  )


def update(
  state: FilterState,
  velocity: jax.Array,
  log_sigma: jax.Array,
  slot: jax.Array,
  time: jax.Array,
  tuning: FilterTuning,
  valid: jax.Array | bool = True,
) -> tuple[FilterState, jax.Array, jax.Array]:
  """The displacement update between the clone in `slot` (the window's start) and now.

  Measurement (3,): the network's mean horizontal velocity times the window's duration
  T = time - clone_t[slot], and 0 m vertically (the pseudo-measurement). Prediction: the
  displacement d = p - p_clone. The network's frame is the features', whose heading error is that
  of the filter's orientation over the window, so the horizontal rows depend on the window's mean
  heading error dpsi (the z component of the rotation error, taken as the mean of the clone's and
  the current one's): z_xy = Rz(-dpsi) d_xy, whence H = [I at p, -I at p_clone,
  (d_y, -d_x, 0) / 2 at the current and at the clone's rotation z]. Measurement covariance
  diag(s (T sigma_x)^2, s (T sigma_y)^2, vertical_sigma^2), sigma = exp(log_sigma) m/s and
  s = ``meas_cov_scale``. Joseph form, P = (I - K H) P (I - K H)^T + K R K^T (evaluated through
  K H's rank 3, without forming I - K H), then symmetrised; the correction enters the nominal
  state and every clone, rotations on the left.

  Args:
    state: the state at `time`.
    velocity: (2,) m/s, the window's mean horizontal velocity in the features' world frame.
    log_sigma: (2,) natural log of its standard deviation per axis (m/s).
    slot: () int, the slot of the window's first-sample clone.
    time: () s, now (the window's end).
    tuning: the noise model.
    valid: () bool; False makes the update an exact no-op (the gain is zeroed), for windows that
      are not there (the first ones, padding).

  Returns:
    (state, innovation (3,) m, innovation covariance (3, 3) m^2).
  """
  cov = state.cov
  dtype = cov.dtype
  start = EVOLVING + CLONE * slot
  clone_p = lax.dynamic_index_in_dim(state.clone_p, slot, keepdims=False)
  duration = time - lax.dynamic_index_in_dim(state.clone_t, slot, keepdims=False)
  d = state.nominal.p - clone_p
  innovation = jnp.concatenate([velocity * duration, jnp.zeros(1, dtype)]) - d
  eye = jnp.eye(3, dtype=dtype)
  # The horizontal rows' dependence on the heading error of the window's mean frame, half the
  # clone's and half the current one's.
  heading = 0.5 * jnp.stack([d[1], -d[0], jnp.zeros_like(d[0])])[:, None]
  h_clone = jnp.concatenate([jnp.zeros((3, 2), dtype), heading, -eye], axis=1)
  h = jnp.zeros((3, cov.shape[0]), dtype).at[:, 2:3].set(heading).at[:, 6:9].set(eye)
  h = lax.dynamic_update_slice_in_dim(h, h_clone, start, axis=1)
  sigma = jnp.exp(log_sigma) * duration
  noise = jnp.diag(
    jnp.concatenate([tuning.meas_cov_scale * sigma * sigma, tuning.vertical_sigma[None] ** 2])
  )
  hp = h @ cov  # (3, n); P is symmetric, so P H^T = hp^T
  s = hp @ h.T + noise
  # A window that is not there may have no extent (the first clone is the current pose): its S is
  # singular, so it solves against I instead, for a finite gain that is then zeroed.
  valid = jnp.asarray(valid)
  s = jnp.where(valid, 0.5 * (s + s.T), eye)
  gain = cho_solve(cho_factor(s), hp).T * valid.astype(dtype)  # (n, 3)
  dx = gain @ innovation
  kept = cov - gain @ hp  # (I - K H) P
  cov = kept - (kept @ h.T) @ gain.T + gain @ noise @ gain.T
  evolving, clones = dx[:EVOLVING], dx[EVOLVING:].reshape(-1, CLONE)
  nominal = state.nominal
  nominal = Nominal(
    q=_left_correct(nominal.q, evolving[0:3]),
    v=nominal.v + evolving[3:6],
    p=nominal.p + evolving[6:9],
    gyro_bias=nominal.gyro_bias + evolving[9:12],
    acc_bias=nominal.acc_bias + evolving[12:15],
  )
  state = state._replace(
    nominal=nominal,
    clone_q=_left_correct(state.clone_q, clones[:, :3]),
    clone_p=state.clone_p + clones[:, 3:],
    cov=0.5 * (cov + cov.T),
  )
  return state, innovation, s


def _check_state(state: FilterState) -> tuple[int, int]:
  """(window, update_every) of a state, its shapes checked."""
  window, slots = state.features.shape[0], state.clone_q.shape[0]
  size = EVOLVING + CLONE * slots
  expected = {
    "features": (window, 6),
    "clone_q": (slots, 4),
    "clone_p": (slots, 3),
    "clone_t": (slots,),
    "cov": (size, size),
  }
  for name, shape in expected.items():
    got = jnp.shape(getattr(state, name))
    if got != shape:
      raise ValueError(f"state.{name} must be {shape}, got shape {got}")
  if slots < 1 or window % slots:
    raise ValueError(f"state.features' window ({window}) must be a multiple of the {slots} clones")
  return window, window // slots


def run_filter(
  measure: Measure,
  params: Any,
  gyro: jax.Array,
  acc: jax.Array,
  t: jax.Array,
  state: FilterState,
  tuning: FilterTuning,
  *,
  num_samples: jax.Array | int | None = None,
) -> FilterOutput:
  """Runs the filter over one sequence of raw IMU samples, from `state` (`initial_state`).

  Block b (samples b * update_every onwards, update_every = window / C): the update of the window
  that ended at its first sample (from block C on: the window of the features buffer, measured by
  `measure`, between the clone of its first sample and now), the clone of the current pose into
  the freed slot, then the propagation by each of the block's samples (its features rotated and
  pushed into the buffer). Windows are those of `fdio_jax.data.window_starts` at stride
  update_every: window k spans samples k * update_every to k * update_every + window. Jit it with
  `measure` static (``jax.jit(run_filter, static_argnums=0)``); vmap it over sequences (a
  batched network: vmap run_filter with params unbatched).

  Args:
    measure: ``measure(params, features, k) -> (velocity, log_sigma)``: features (window, 6) of
      window k, [gyro rad/s, acc m/s^2] bias-corrected by the filter's estimate and rotated into
      its world frame (z up) by its orientation estimate at each sample, as the project's world
      features (`fdio_jax.data.world_frame.world_features`); k the window's index (int32 ()), for
      measurements looked up rather than computed (simulation, replayed predictions; a network
      ignores it); velocity (2,) m/s, the window's mean horizontal velocity in the features'
      frame; log_sigma (2,) the natural log of its per-axis standard deviation, m/s. Traced like
      the rest, so gradients reach `params`.
    params: any pytree `measure` takes (a network's weights).
    gyro: (N, 3) rad/s and acc: (N, 3) m/s^2, the raw IMU (biases and noise included), body
      frame, specific force in Android's sign; they set the dtype (float32 at least).
    t: (N,) s, increasing; only differences matter (the filter runs on t - t[0]; in float32 pass a
      clock that starts near 0, as an absolute one loses the 5 ms steps).
    state: the state at t[0] (`initial_state`), its window and clone slots setting the block size.
    tuning: the noise model (`FilterTuning.from_config`).
    num_samples: how many leading samples are real (the rest padding, for a padded batch): the
      padding neither propagates nor updates. Default N.

  Returns:
    `FilterOutput`.

  Raises:
    ValueError: an argument of the wrong shape (named, with its shape), or `measure` returning
      arrays of other shapes than (2,) and (2,).
  """
  if gyro.ndim != 2 or gyro.shape[1] != 3 or gyro.shape[0] < 1:
    raise ValueError(f"gyro must be (N, 3) with N >= 1, got shape {gyro.shape}")
  n = gyro.shape[0]
  if acc.shape != (n, 3):
    raise ValueError(f"acc must be ({n}, 3) like gyro, got shape {acc.shape}")
  if t.shape != (n,):
    raise ValueError(f"t must be ({n},) like gyro, got shape {t.shape}")
  window, every = _check_state(state)
  slots = window // every
  dtype = jnp.result_type(gyro.dtype, acc.dtype, jnp.float32)
  state, tuning = jax.tree.map(lambda x: jnp.asarray(x, dtype), (state, tuning))
  num = jnp.asarray(n if num_samples is None else num_samples, jnp.int32)
  blocks = -(-n // every)
  pad = blocks * every - n
  rel_t = jnp.pad(jnp.asarray(t - t[0], dtype), (0, pad), mode="edge")
  index = jnp.arange(blocks * every)
  step = jnp.concatenate([jnp.diff(rel_t), jnp.zeros(1, dtype)])
  dt = jnp.where(index + 1 < num, step, 0.0)
  per_block = lambda x: jnp.pad(jnp.asarray(x, dtype), ((0, pad), (0, 0))).reshape(blocks, every, 3)

  def sample(carry, inputs):
    nominal, cov, transition = carry
    gyro_n, acc_n, dt_n, real = inputs
    r = quat_to_matrix(nominal.q)
    features = jnp.concatenate([r @ (gyro_n - nominal.gyro_bias), r @ (acc_n - nominal.acc_bias)])
    # Padding's features are zeros whatever the padding holds, so padded and unpadded runs agree.
    features = jnp.where(real, features, 0.0)
    carry = propagate(nominal, cov, transition, gyro_n, acc_n, dt_n, tuning)
    return carry, (nominal, features)

  def block(before, inputs):
    b, time, gyro_b, acc_b, dt_b, real_b = inputs
    slot = b % slots
    live = b * every < num
    valid = (b >= slots) & live
    velocity, log_sigma = measure(params, before.features, b - slots)
    if jnp.shape(velocity) != (2,) or jnp.shape(log_sigma) != (2,):
      raise ValueError(
        "measure must return (velocity (2,), log_sigma (2,)), got shapes "
        f"{jnp.shape(velocity)} and {jnp.shape(log_sigma)}"
      )
    # Windows that are not there are still measured (shapes are static); their values are masked
    # so that nothing non-finite reaches the (zeroed) update or its gradient.
    velocity = jnp.where(valid, jnp.asarray(velocity, dtype), 0.0)
    log_sigma = jnp.where(valid, jnp.asarray(log_sigma, dtype), 0.0)
    state, innovation, innovation_cov = update(
      before, velocity, log_sigma, slot, time, tuning, valid
    )
    evolving_cov = state.cov[:EVOLVING, :EVOLVING]
    state = clone(state, slot, time)
    eye = jnp.eye(EVOLVING, dtype=dtype)
    (nominal, cov, transition), (estimates, features) = lax.scan(
      sample, (state.nominal, evolving_cov, eye), (gyro_b, acc_b, dt_b, real_b)
    )
    cross = transition @ state.cov[:EVOLVING, EVOLVING:]
    full = state.cov.at[:EVOLVING, :EVOLVING].set(cov)
    full = full.at[:EVOLVING, EVOLVING:].set(cross).at[EVOLVING:, :EVOLVING].set(cross.T)
    new = state._replace(
      nominal=nominal,
      cov=full,
      features=jnp.concatenate([state.features[every:], features]),
    )
    # A block wholly past the end leaves the state as it was: the final state is the last real
    # sample's, padded or not.
    state = jax.tree.map(lambda x, y: jnp.where(live, x, y), new, before)
    return state, (estimates, evolving_cov, velocity, log_sigma, innovation, innovation_cov, valid)

  inputs = (
    jnp.arange(blocks, dtype=jnp.int32),
    rel_t[::every],
    per_block(gyro),
    per_block(acc),
    dt.reshape(blocks, every),
    (index < num).reshape(blocks, every),
  )
  state, (estimates, *per_update) = lax.scan(block, state, inputs)
  nominal = jax.tree.map(lambda x: x.reshape((blocks * every,) + x.shape[2:])[:n], estimates)
  return FilterOutput(state, nominal, *per_update)

"""The stochastic-cloning EKF: consistency on a simulated walk, its NumPy twin, SPD, grads, vmap.

The simulated walk is the project simulator's (`fdio_jax.data.simulate`, the chest-fixed device);
the test injects the biases and white noise into the raw IMU itself, and measures each window by an
oracle that stands for a perfect yaw-equivariant network (the true window velocity, in the heading
of the features the filter gave it, plus seeded Gaussian noise of the sigma it reports).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from filter_reference import run_reference
from jax import lax
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from fdio_jax.data.record import GRAVITY
from fdio_jax.data.simulate import ACC_NOISE, GYRO_NOISE, Walk, kinematics
from fdio_jax.errors import ConfigError
from fdio_jax.filter import (
  FilterConfig,
  FilterTuning,
  gravity_aligned,
  initial_state,
  run_filter,
)
from fdio_jax.ops.quaternion import quat_to_matrix

WINDOW, EVERY = 200, 10
run_jit = jax.jit(run_filter, static_argnums=0)


def close(a, b, rtol=1e-5, atol=1e-6):
  """assert_allclose that also takes the bool masks (as 0/1)."""
  np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b, np.float64), rtol, atol)


@functools.cache
def simulated_walk(seconds: float, increments: bool, seed: int = 0) -> dict:
  """The truth of one simulated walk (chest-fixed device) at 200 Hz, noise-free IMU included.

  increments: the IMU samples are the truth's increments, gyro = log(R_n^T R_n+1) / dt and
  acc = R_n^T ((v_n+1 - v_n) / dt + g), and the positions their trapezoid integral, so that the
  filter's discrete model is exact, as a delta-angle / delta-velocity IMU would give it; else the
  simulator's instantaneous samples, whose first-order integration has coning and sculling errors
  of its own (a few 1e-5 rad/s of apparent gyro bias on this walk), outside any noise model.
  """
  rng = np.random.default_rng(seed)
  t = np.arange(int(seconds * 200)) / 200.0
  truth = kinematics(Walk(rng, t[-1] + 1.0).fd, t)
  if increments:
    rot = Rotation.from_quat(truth["orientation"], scalar_first=True)
    dt = np.diff(t)[:, None]
    v = truth["velocity"]
    truth["gyro"] = np.concatenate([(rot[:-1].inv() * rot[1:]).as_rotvec() / dt, np.zeros((1, 3))])
    specific = rot[:-1].inv().apply(np.diff(v, axis=0) / dt + [0.0, 0.0, GRAVITY])
    truth["acc"] = np.concatenate([specific, truth["acc"][-1:]])
    steps = np.cumsum(0.5 * (v[1:] + v[:-1]) * dt, axis=0)
    truth["position"] = truth["position"][0] + np.concatenate([np.zeros((1, 3)), steps])
  truth["t"] = t
  return truth


def window_velocities(truth: dict) -> np.ndarray:
  """(W, 2) m/s: each window's true mean horizontal velocity, windows every EVERY samples."""
  t, p = truth["t"], truth["position"]
  starts = np.arange(0, len(t) - WINDOW, EVERY)
  return (p[starts + WINDOW, :2] - p[starts, :2]) / (t[starts + WINDOW] - t[starts])[:, None]


def lookup_measure(params, features, k):
  """A measurement from a table and the features: velocity table[k] + 0.05 mean horizontal acc.

  Depends on the features (their buffer and rotation are exercised) and on params (gradients).
  """
  table, log_sigma = params
  row = jnp.asarray(table)[jnp.clip(k, 0, table.shape[0] - 1)]
  return row + 0.05 * jnp.mean(features[:, 3:5], axis=0), log_sigma + 0.1 * jnp.tanh(row)


def lookup_measure_numpy(params, features, k):
  """`lookup_measure` in NumPy, for the reference: (features, k) once params are bound."""
  table, log_sigma = params
  row = table[k]
  return row + 0.05 * features[:, 3:5].mean(axis=0), log_sigma + 0.1 * np.tanh(row)


def yaw_equivariant_oracle(params, features, k):
  """A perfect yaw-equivariant network: the true velocity in the features' heading, plus noise.

  The features' heading against the truth is the best rotation about z of the window's true
  world-frame IMU onto the features (both centred, so that a constant tilt's gravity leak drops
  out), horizontal gyro and acc together.
  """
  world, velocity, noise, log_sigma = params
  k = jnp.clip(k, 0, velocity.shape[0] - 1)
  true = lax.dynamic_slice_in_dim(world, k * EVERY, WINDOW).reshape(WINDOW, 2, 3)[..., :2]
  got = features.reshape(WINDOW, 2, 3)[..., :2]
  true, got = true - true.mean(axis=0, keepdims=True), got - got.mean(axis=0, keepdims=True)
  cross = jnp.sum(true[..., 0] * got[..., 1] - true[..., 1] * got[..., 0])
  yaw = jnp.arctan2(cross, jnp.sum(true * got))
  c, s = jnp.cos(yaw), jnp.sin(yaw)
  v = velocity[k]
  return jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1]]) + noise[k], log_sigma


def short_case(seconds=3.0, seed=1, dtype=jnp.float32):
  """(gyro, acc, t, q0) of a short walk with biases and noise, and the lookup measure's params."""
  truth = simulated_walk(seconds, True)
  rng = np.random.default_rng(seed)
  n = len(truth["t"])
  gyro = truth["gyro"] + rng.normal(0, 3e-4, 3) + rng.normal(0, GYRO_NOISE, (n, 3))
  acc = truth["acc"] + rng.normal(0, 0.05, 3) + rng.normal(0, ACC_NOISE, (n, 3))
  params = (window_velocities(truth), np.log(np.full(2, 0.1)))
  arrays = [jnp.asarray(x, dtype) for x in (gyro, acc, truth["t"], truth["orientation"][0])]
  return arrays, tuple(jnp.asarray(x, dtype) for x in params), params


def test_gravity_aligned_levels_the_device_and_initialises_from_the_first_window():
  for up in ([0.3, -0.5, 9.7], [9.81, 0.0, 0.0], [0.0, 0.0, -9.81], [0.1, 9.8, -0.2]):
    r = np.asarray(quat_to_matrix(gravity_aligned(jnp.asarray(up, jnp.float32))))
    np.testing.assert_allclose(r @ np.asarray(up) / np.linalg.norm(up), [0, 0, 1], atol=1e-6)
  tilted = Rotation.from_euler("xy", [20, -35], degrees=True)
  acc = np.tile(tilted.inv().apply([0.0, 0.0, GRAVITY]), (WINDOW, 1)) + 0.01
  tuning = FilterTuning.from_config(FilterConfig())
  state = initial_state(jnp.asarray(acc, jnp.float32), tuning)
  level = np.asarray(quat_to_matrix(state.nominal.q)) @ acc[0]
  np.testing.assert_allclose(level[:2], 0.0, atol=2e-3)
  # Every clone slot starts as a copy of the initial pose, its covariance block the pose's.
  pose = [0, 1, 2, 6, 7, 8]
  cov = np.asarray(state.cov)
  np.testing.assert_array_equal(cov[15:21, 15:21], cov[np.ix_(pose, pose)])
  np.testing.assert_array_equal(cov[15:21, :15], cov[pose, :15])
  assert cov.shape == (15 + 6 * WINDOW // EVERY,) * 2


def test_matches_the_numpy_reference_in_float64():
  with jax.enable_x64(True):
    (gyro, acc, t, q0), params, numpy_params = short_case(dtype=jnp.float64)
    config = FilterConfig(meas_cov_scale=2.0, init_gyro_bias_sigma=3e-4, init_acc_bias_sigma=0.05)
    tuning = FilterTuning.from_config(config, jnp.float64)
    out = run_jit(
      lookup_measure, params, gyro, acc, t, initial_state(acc, tuning, orientation=q0), tuning
    )
    ref = run_reference(
      functools.partial(lookup_measure_numpy, numpy_params),
      *(np.asarray(x) for x in (gyro, acc, t, q0)),
      {name: float(getattr(config, name)) for name in FilterTuning._fields},
      window=WINDOW,
      update_every=EVERY,
    )
  assert int(out.updated.sum()) == sum(c is not None for c in ref["cov"]) == 40
  est = out.nominal
  rot = Rotation.from_quat(np.asarray(est.q), scalar_first=True)
  ref_rot = Rotation.from_quat(ref["q"], scalar_first=True)
  assert (rot.inv() * ref_rot).magnitude().max() < 1e-6
  for name in ("v", "p", "gyro_bias", "acc_bias"):
    np.testing.assert_allclose(np.asarray(getattr(est, name)), ref[name], rtol=0, atol=1e-6)
  for b, cov in enumerate(ref["cov"]):
    if cov is not None:
      np.testing.assert_allclose(np.asarray(out.cov[b]), cov, rtol=0, atol=1e-6)
  # The final covariance, its clones in the reference's order (slot = block mod 20).
  order = np.concatenate(
    [np.arange(15)] + [15 + 6 * (b % 20) + np.arange(6) for b in ref["final_clone_blocks"]]
  )
  final = np.asarray(out.state.cov)[np.ix_(order, order)]
  np.testing.assert_allclose(final, ref["final_cov"], rtol=0, atol=1e-6)


# A minute or more of simulated walk per run: the slow tier's long runs.
@pytest.mark.slow
def test_simulated_walk_recovers_the_biases_with_a_consistent_nees():
  """Eight runs of one 60 s walk (vmapped), each its own biases, noise and initial attitude error.

  Injected: gyro biases ~ N(0, 3e-4 rad/s) (a calibrated phone gyro), accelerometer biases
  ~ N(0, 0.05 m/s^2), the simulator's white noise, an initial attitude error drawn from the
  filter's prior, and window velocities with 0.1 m/s of noise; the filter is told exactly these.
  """
  runs, sigma, seconds = 8, 0.1, 60.0
  truth = simulated_walk(seconds, True)
  t, n = truth["t"], len(truth["t"])
  rot = Rotation.from_quat(truth["orientation"], scalar_first=True)
  config = FilterConfig(
    gyro_noise=GYRO_NOISE,
    acc_noise=ACC_NOISE,
    init_gyro_bias_sigma=3e-4,
    init_acc_bias_sigma=0.05,
    meas_cov_scale=1.0,
  )
  tuning = FilterTuning.from_config(config)
  velocity = window_velocities(truth)
  prior = np.array([config.init_tilt_sigma, config.init_tilt_sigma, config.init_yaw_sigma])
  gyro, acc, q0, noise, biases = [], [], [], [], []
  for run in range(runs):
    rng = np.random.default_rng(100 + run)
    bg, ba = rng.normal(0, 3e-4, 3), rng.normal(0, 0.05, 3)
    gyro.append(truth["gyro"] + bg + rng.normal(0, GYRO_NOISE, (n, 3)))
    acc.append(truth["acc"] + ba + rng.normal(0, ACC_NOISE, (n, 3)))
    # The start's attitude error e is drawn from the prior: R_true = exp(e) R_est.
    error = Rotation.from_rotvec(rng.normal(0, 1, 3) * prior)
    q0.append((error.inv() * rot[0]).as_quat(scalar_first=True))
    noise.append(rng.normal(0, sigma, velocity.shape))
    biases.append(np.concatenate([bg, ba]))
  gyro, acc, q0, noise = (jnp.asarray(np.array(x), jnp.float32) for x in (gyro, acc, q0, noise))
  world = np.concatenate([rot.apply(truth["gyro"]), rot.apply(truth["acc"])], axis=1)
  shared = (jnp.asarray(world, jnp.float32), jnp.asarray(velocity, jnp.float32))

  @jax.jit
  @jax.vmap
  def filter_run(gyro, acc, q0, noise):
    params = (*shared, noise, jnp.log(jnp.full(2, sigma, jnp.float32)))
    state = initial_state(acc, tuning, orientation=q0)
    return run_filter(
      yaw_equivariant_oracle, params, gyro, acc, jnp.asarray(t, jnp.float32), state, tuning
    )

  out = jax.device_get(filter_run(gyro, acc, q0, noise))
  blocks = np.nonzero(out.updated[0])[0]
  at = blocks * EVERY
  p_true = truth["position"] - truth["position"][0]
  nees = np.zeros((runs, len(blocks)))
  for run in range(runs):
    est = jax.tree.map(
      functools.partial(lambda r, x: np.asarray(x[r], np.float64), run), out.nominal
    )
    error = np.concatenate(
      [
        (rot[at] * Rotation.from_quat(est.q[at], scalar_first=True).inv()).as_rotvec(),
        truth["velocity"][at] - est.v[at],
        p_true[at] - est.p[at],
        biases[run][None, :3] - est.gyro_bias[at],
        biases[run][None, 3:] - est.acc_bias[at],
      ],
      axis=1,
    )
    cov = np.asarray(out.cov[run], np.float64)[blocks]
    nees[run] = np.einsum("ki,kij,kj->k", error, np.linalg.inv(cov), error)

    # Biases: within 3 sigma of the injected ones at the end; all but the gyro's about the
    # vertical (body y on the chest: only the heading drift tells it) are observed, their sigmas
    # under a third of the prior's.
    bias_sigma = np.sqrt(np.diagonal(cov[-1])[9:])
    assert (np.abs(error[-1, 9:]) < 3 * bias_sigma).all(), (run, error[-1, 9:] / bias_sigma)
    prior_sigma = np.array([3e-4] * 3 + [0.05] * 3)
    assert (bias_sigma[[0, 2, 3, 4, 5]] < prior_sigma[[0, 2, 3, 4, 5]] / 3).all(), bias_sigma

  # NEES of the 15 evolving states, averaged over the runs at each update time: M times it is
  # chi-square with 15 M degrees of freedom for a consistent filter. The errors are correlated in
  # time, so the time average is no better known than one time's: its band is one time's (95 %),
  # and at 95 % of the update times the run average lies within the 99 % band.
  mean = nees.mean(axis=0)
  lo95, hi95 = chi2.ppf([0.025, 0.975], 15 * runs) / runs
  lo99, hi99 = chi2.ppf([0.005, 0.995], 15 * runs) / runs
  assert lo95 < mean.mean() < hi95, mean.mean()
  assert np.mean((mean > lo99) & (mean < hi99)) >= 0.95

  # Against the plain integration of the same raw IMU from the same start (strapdown, no
  # measurements): the ATE (RMS horizontal error, no alignment) is far smaller.
  dead = dead_reckoning(np.asarray(gyro), np.asarray(acc), t, np.asarray(q0))
  ate = lambda p: np.sqrt(np.mean(np.sum((p[..., :2] - p_true[:, :2]) ** 2, axis=-1), axis=-1))
  filtered, plain = ate(np.asarray(out.nominal.p)), ate(dead)
  assert (filtered < 0.01 * plain).all(), (filtered, plain)


def dead_reckoning(gyro, acc, t, q0):
  """(M, N, 3) m: M runs' raw IMU (M, N, 3) integrated from rest at their q0 (M, 4), no biases."""
  rot = Rotation.from_quat(q0, scalar_first=True)
  v, p = np.zeros((len(q0), 3)), np.zeros((len(q0), 3))
  out = np.zeros(gyro.shape)
  for i in range(len(t) - 1):
    out[:, i] = p
    dt = t[i + 1] - t[i]
    a = rot.apply(acc[:, i]) - [0.0, 0.0, GRAVITY]
    p, v = p + v * dt + 0.5 * a * dt * dt, v + a * dt
    rot = rot * Rotation.from_rotvec(gyro[:, i] * dt)
  out[:, -1] = p
  return out


# A minute or more of simulated walk per run: the slow tier's long runs.
@pytest.mark.slow
def test_covariance_stays_symmetric_positive_definite_over_a_long_run():
  """Five minutes, TLIO's defaults, float32, the simulator's own (instantaneous) IMU samples."""
  truth = simulated_walk(300.0, False)
  rng = np.random.default_rng(5)
  n = len(truth["t"])
  gyro = truth["gyro"] + rng.normal(0, 1e-4, 3) + rng.normal(0, GYRO_NOISE, (n, 3))
  acc = truth["acc"] + rng.normal(0, 0.02, 3) + rng.normal(0, ACC_NOISE, (n, 3))
  params = (jnp.asarray(window_velocities(truth), jnp.float32), jnp.log(jnp.full(2, 0.1)))
  tuning = FilterTuning.from_config(FilterConfig())
  gyro, acc, t, q0 = (
    jnp.asarray(x, jnp.float32) for x in (gyro, acc, truth["t"], truth["orientation"][0])
  )
  out = run_jit(
    lookup_measure, params, gyro, acc, t, initial_state(acc, tuning, orientation=q0), tuning
  )
  cov = np.asarray(out.cov)[np.asarray(out.updated)]
  assert len(cov) == n // EVERY - WINDOW // EVERY
  np.testing.assert_array_equal(cov, np.swapaxes(cov, 1, 2))
  # Positive definite at every update after the first second of updates (docs/filter.md: in
  # float32 the very first updates, of a velocity known to 1 m/s, cancel two digits).
  assert np.linalg.eigvalsh(cov[20:].astype(np.float64))[:, 0].min() > 0
  final = np.asarray(out.state.cov, np.float64)
  np.testing.assert_array_equal(final, final.T)
  eig = np.linalg.eigvalsh(final)
  assert eig[0] > -1e-6 * eig[-1]  # a fresh clone is an exact copy: semi-definite up to rounding
  error = np.asarray(out.nominal.p[-1, :2]) - (truth["position"][-1, :2] - truth["position"][0, :2])
  assert np.linalg.norm(error) < 5.0


# Seconds of compilation or a training run each (the fast tier stays under 10 minutes).
@pytest.mark.slow
def test_gradients_are_finite_and_match_central_differences():
  """d loss / d (the measurement function's params, two noise parameters), float64, 4 clones."""
  with jax.enable_x64(True):
    (gyro, acc, t, q0), (table, log_sigma), _ = short_case(1.5, dtype=jnp.float64)
    tuning = FilterTuning.from_config(FilterConfig(), jnp.float64)
    state = initial_state(acc, tuning, orientation=q0, window=40)

    @jax.jit
    def loss(table, log_sigma, acc_noise, meas_cov_scale):
      tune = tuning._replace(acc_noise=acc_noise, meas_cov_scale=meas_cov_scale)
      out = run_filter(lookup_measure, (table, log_sigma), gyro, acc, t, state, tune)
      return jnp.sum(out.nominal.p[-1] ** 2) + jnp.sum(jnp.diagonal(out.state.cov)[:15])

    args = [table, log_sigma, tuning.acc_noise, tuning.meas_cov_scale]
    grads = jax.jit(jax.grad(loss, argnums=(0, 1, 2, 3)))(*args)
    assert all(np.isfinite(np.asarray(g)).all() for g in grads)
    rng = np.random.default_rng(0)
    eps = 1e-6
    for i, (arg, grad) in enumerate(zip(args, grads)):
      step = eps * rng.normal(size=np.shape(arg))
      plus, minus = list(args), list(args)
      plus[i], minus[i] = arg + step, arg - step
      numeric = (loss(*plus) - loss(*minus)) / (2 * eps)
      np.testing.assert_allclose(np.sum(np.asarray(grad) * step) / eps, numeric, rtol=1e-5)


def test_jit_equals_eager():
  (gyro, acc, t, q0), params, _ = short_case(3.0)  # the vmap test's first shape: one compile
  tuning = FilterTuning.from_config(FilterConfig())
  state = initial_state(acc, tuning, orientation=q0)
  eager = run_filter(lookup_measure, params, gyro, acc, t, state, tuning)
  jitted = run_jit(lookup_measure, params, gyro, acc, t, state, tuning)
  jax.tree.map(close, eager, jitted)


# Seconds of compilation or a training run each (the fast tier stays under 10 minutes).
@pytest.mark.slow
def test_vmap_over_padded_sequences_equals_them_one_by_one():
  (gyro, acc, t, q0), (table, log_sigma), _ = short_case(3.0)
  tuning = FilterTuning.from_config(FilterConfig())
  lengths = [600, 301]  # the second padded, its last block partial
  padded = {"gyro": [], "acc": [], "t": [], "table": []}
  singles = []
  for i, n in enumerate(lengths):
    # Each sequence is a different stretch of the walk; the padding holds junk, which is ignored.
    sl = slice(20 * i, 20 * i + n)
    seq = {"gyro": gyro[sl], "acc": acc[sl], "t": t[sl], "table": table[2 * i :]}
    state = initial_state(seq["acc"], tuning, orientation=q0)
    singles.append(
      run_jit(
        lookup_measure, (seq["table"], log_sigma), seq["gyro"], seq["acc"], seq["t"], state, tuning
      )
    )
    for key, rows in (("gyro", 600), ("acc", 600), ("t", 600), ("table", len(table))):
      junk = jnp.full((rows - len(seq[key]),) + seq[key].shape[1:], 1e3, seq[key].dtype)
      padded[key].append(jnp.concatenate([seq[key], junk]))
  batch = {key: jnp.stack(value) for key, value in padded.items()}

  @jax.jit
  @jax.vmap
  def batched(gyro, acc, t, table, n):
    state = initial_state(acc, tuning, orientation=q0)
    return run_filter(
      lookup_measure, (table, log_sigma), gyro, acc, t, state, tuning, num_samples=n
    )

  out = batched(batch["gyro"], batch["acc"], batch["t"], batch["table"], jnp.asarray(lengths))
  for i, (n, single) in enumerate(zip(lengths, singles)):
    mine = jax.tree.map(lambda x, i=i: x[i], out)
    jax.tree.map(lambda a, b, n=n: close(a[:n], b), mine.nominal, single.nominal)
    jax.tree.map(close, mine.state, single.state)
    blocks = len(single.updated)
    for a, b in zip(mine[2:], single[2:]):
      close(a[:blocks], b)
    assert not mine.updated[blocks:].any()


def test_bad_shapes_raise_value_errors_naming_the_argument():
  (gyro, acc, t, q0), params, _ = short_case(2.0)
  tuning = FilterTuning.from_config(FilterConfig())
  state = initial_state(acc, tuning, orientation=q0)
  run = functools.partial(run_filter, lookup_measure, params)
  with pytest.raises(ValueError, match=r"gyro must be \(N, 3\).*\(400, 2\)"):
    run(gyro[:, :2], acc, t, state, tuning)
  with pytest.raises(ValueError, match=r"acc must be \(400, 3\).*\(399, 3\)"):
    run(gyro, acc[1:], t, state, tuning)
  with pytest.raises(ValueError, match=r"t must be \(400,\).*\(400, 1\)"):
    run(gyro, acc, t[:, None], state, tuning)
  with pytest.raises(ValueError, match=r"state.cov must be \(135, 135\)"):
    run(gyro, acc, t, state._replace(cov=state.cov[1:, 1:]), tuning)
  bad_measure = lambda p, f, k: (jnp.zeros(3), jnp.zeros(2))
  with pytest.raises(ValueError, match=r"measure must return .*\(3,\) and \(2,\)"):
    run_filter(bad_measure, None, gyro, acc, t, state, tuning)
  with pytest.raises(ValueError, match=r"orientation must be \(4,\).*\(3,\)"):
    initial_state(acc, tuning, orientation=q0[:3])
  with pytest.raises(ValueError, match=r"acc must be \(N, 3\).*\(400,\)"):
    initial_state(acc[:, 0], tuning)
  with pytest.raises(ValueError, match=r"window \(200\) must be a positive multiple.*\(7\)"):
    initial_state(acc, tuning, update_every=7)


def test_config_defaults_are_tlios_and_bad_values_raise_config_errors():
  config = FilterConfig()
  tlio = dict(
    gyro_noise=np.sqrt(1e-4),
    acc_noise=np.sqrt(1e-3),
    gyro_bias_walk=1e-6,
    acc_bias_walk=1e-4,
    init_tilt_sigma=np.radians(1.0),
    init_yaw_sigma=np.radians(0.1),
    init_vel_sigma=1.0,
    init_pos_sigma=1e-3,
    init_gyro_bias_sigma=1e-4,
    init_acc_bias_sigma=0.02,
    meas_cov_scale=10.0,
    gravity=9.81,
    update_every=10,
  )
  for name, value in tlio.items():
    assert getattr(config, name) == pytest.approx(value), name
  for field, value, message in (
    ("acc_noise", -1.0, "filter.acc_noise.*> 0"),
    ("init_yaw_sigma", float("nan"), "filter.init_yaw_sigma"),
    ("acc_bias_walk", -1e-3, "filter.acc_bias_walk.*>= 0"),
    ("update_every", 7, "filter.update_every.*divide"),
    ("gravity", 1.0, "filter.gravity"),
    ("gravity", "9.81", "filter.gravity.*expected float"),
  ):
    with pytest.raises(ConfigError, match=message):
      FilterTuning.from_config(FilterConfig(**{field: value}))
  with pytest.raises(ConfigError, match="did you mean 'update_every'"):
    config.update_evry = 5
  tuning = FilterTuning.from_config(FilterConfig(acc_noise=1))  # an int where a float is declared
  assert tuning.acc_noise.dtype == jnp.float32 and float(tuning.acc_noise) == 1.0

"""Integrator: analytic cases, convergence order, RoNIN's reconstruction, padded batch vs loop."""

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl.testing import parameterized
from jax.test_util import check_grads
from jaxtyping import TypeCheckError
from scipy.interpolate import interp1d

from fdio_jax.array_types import unchecked
from fdio_jax.eval import ate, integrate_velocities, integrate_velocities_batch, trajectory_metrics
from fdio_jax.eval.batch import evaluate_batch, pad_batch

RATE_HZ = 200.0
WINDOW = 200


def uniform_times(n: int, jitter: float = 0.0, seed: int = 0) -> np.ndarray:
  """n timestamps at 200 Hz from an arbitrary clock offset, optionally jittered (s)."""
  rng = np.random.default_rng(seed)
  return 1234.5 + np.arange(n) / RATE_HZ + rng.uniform(-jitter, jitter, n) / RATE_HZ


def starts_for(n: int, stride: int) -> np.ndarray:
  return np.arange(0, n - WINDOW, stride)


class ConstantVelocityTest(chex.TestCase):
  @chex.variants(with_jit=True, without_jit=True)
  @parameterized.product(method=["trapezoid", "euler"], jitter=[0.0, 0.3])
  def test_constant_velocity_is_exact(self, method, jitter):
    n, v, origin = 3001, np.array([1.3, -0.4]), np.array([2.0, 5.0])
    t = uniform_times(n, jitter)
    starts = starts_for(n, 10)
    integrate = self.variant(functools.partial(integrate_velocities, method=method))
    with jax.enable_x64(True):
      est = integrate(
        jnp.tile(jnp.asarray(v), (len(starts), 1)), jnp.asarray(t), jnp.asarray(origin)
      )
    chex.assert_trees_all_close(est, origin + (t - t[0])[:, None] * v, rtol=0, atol=1e-11)


def analytic(t):
  """A smooth planar walk: velocity (m/s) and its exact integral from 0 (m) at times t (s)."""
  w1, w2 = 2 * np.pi * 0.4, 2 * np.pi * 0.15
  vel = np.stack([1.0 + 0.5 * np.cos(w1 * t), 0.8 * np.sin(w2 * t)], axis=-1)
  pos = np.stack([t + 0.5 * np.sin(w1 * t) / w1, 0.8 * (1 - np.cos(w2 * t)) / w2], axis=-1)
  return vel, pos


@pytest.mark.parametrize("method,order", [("trapezoid", 2.0), ("euler", 1.0)])
def test_convergence_order_in_window_stride(method, order):
  # Window velocities are the exact velocity at each window's centre, so the only error is the
  # integrator's; it is measured between the first and last centres (outside, velocity is held).
  strides = np.array([80, 40, 20, 10])
  n = WINDOW + 1 + 80 * 50  # the last window start is the same for every stride
  t = np.arange(n) / RATE_HZ
  _, pos = analytic(t)
  inside = slice(WINDOW // 2, n - WINDOW // 2)
  errors = []
  with jax.enable_x64(True):
    for stride in strides:
      starts = starts_for(n, stride)
      vel, _ = analytic(t[starts + WINDOW // 2])
      integrate = jax.jit(
        functools.partial(integrate_velocities, stride=int(stride), method=method)
      )
      est = np.asarray(integrate(jnp.asarray(vel), jnp.asarray(t), jnp.zeros(2)))
      drift = (est - est[WINDOW // 2]) - (pos - pos[WINDOW // 2])
      errors.append(np.abs(drift[inside]).max())
  slope = np.polyfit(np.log(strides / RATE_HZ), np.log(errors), 1)[0]
  assert abs(slope - order) < 0.15, (slope, errors)


def ronin_reconstruction_reference(vel, t, starts, origin):
  """RoNIN's reconstruction (Sachini/ronin source/ronin_resnet.py), in float64 NumPy/SciPy."""
  step = np.mean(t[starts[1:]] - t[starts[:-1]])
  pos = np.concatenate([origin[None], origin + np.cumsum(vel * step, axis=0)])
  pos = np.concatenate([pos, pos[-1:]])
  knots = np.concatenate([[t[0] - 1e-6], t[starts], [t[-1] + 1e-6]])
  return interp1d(knots, pos, axis=0)(t)


class RoninPlacementTest(chex.TestCase):
  @chex.variants(with_jit=True, without_jit=True)
  def test_ronin_placement_reproduces_ronin_reconstruction(self):
    rng = np.random.default_rng(1)
    n = 4000
    t = uniform_times(n, 0.3)
    starts = starts_for(n, 10)
    vel = rng.normal(0.0, 1.0, size=(len(starts), 2))
    origin = np.array([0.5, -1.0])
    integrate = self.variant(functools.partial(integrate_velocities, placement="ronin"))
    with jax.enable_x64(True):
      est = integrate(jnp.asarray(vel), jnp.asarray(t), jnp.asarray(origin))
    chex.assert_trees_all_close(
      est, ronin_reconstruction_reference(vel, t, starts, origin), rtol=0, atol=1e-9
    )


def test_ronin_placement_leads_where_centre_placement_does_not():
  # Exact window means of a 1 m/s walk round a circle every 50 s (window averaging shortens the
  # velocity by 0.07 %). RoNIN's position at t is the true displacement from 0.5 s to t + 0.55 s
  # (sums of window velocities that start at their windows' starts, one stride ahead), so its error
  # is 0.55 u(t) - 0.5 u(0) for heading u: RMS over whole turns sqrt((0.55^2 + 0.5^2) / 2) = 0.526 m
  # per axis. The centre placement has no such floor.
  n = 200 * 100 + 1
  t = np.arange(n) / RATE_HZ
  heading = 2 * np.pi * t / 50.0
  pos = np.stack([np.sin(heading), 1 - np.cos(heading)], axis=-1) * 50.0 / (2 * np.pi)
  starts = starts_for(n, 10)
  vel = (pos[starts + WINDOW] - pos[starts]) / (t[starts + WINDOW] - t[starts])[:, None]
  args = (
    jnp.asarray(vel, jnp.float32),
    jnp.asarray(t, jnp.float32),
    jnp.asarray(pos[0], jnp.float32),
  )
  centre = float(ate(integrate_velocities(*args), jnp.asarray(pos, jnp.float32)))
  ronin = float(ate(integrate_velocities(*args, placement="ronin"), jnp.asarray(pos, jnp.float32)))
  assert centre < 0.02 and abs(ronin - 0.526) < 0.03, (centre, ronin)


def test_gradient_through_integration_and_ate():
  n = 801
  t = jnp.asarray(uniform_times(n, 0.3))
  rng = np.random.default_rng(2)
  with jax.enable_x64(True):
    vel = jnp.asarray(rng.normal(size=(len(starts_for(n, 10)), 2)))
    gt = jnp.asarray(np.cumsum(rng.normal(0, 0.01, size=(n, 2)), axis=0))
    for placement in ("centre", "ronin"):
      loss = jax.jit(
        lambda v, placement=placement: ate(
          integrate_velocities(v, t, gt[0], placement=placement), gt
        )
      )
      check_grads(loss, (vel,), order=1, modes=("rev",))


def random_split(seed: int, lengths=(2000, 1177, 950)):
  """Sequences of different lengths: timestamps (s), velocities (m/s), true walks (m)."""
  rng = np.random.default_rng(seed)
  seqs = []
  for i, n in enumerate(lengths):
    t = uniform_times(n, 0.3, seed=i)
    vel = rng.normal(0.0, 1.0, size=(len(starts_for(n, 10)), 2)).astype(np.float32)
    gt = np.cumsum(rng.normal(0.0, 0.005, size=(n, 2)), axis=0).astype(np.float32)
    seqs.append(((t - t[0]).astype(np.float32), vel, gt))
  return seqs


@pytest.mark.parametrize(
  "placement,method", [("centre", "trapezoid"), ("centre", "euler"), ("ronin", "trapezoid")]
)
def test_padded_batch_equals_per_sequence_loop(placement, method):
  seqs = random_split(3)
  t, n_samples = pad_batch([s[0] for s in seqs], multiple=256)
  vel, n_windows = pad_batch([s[1] for s in seqs], multiple=64)
  gt, _ = pad_batch([s[2] for s in seqs], multiple=256)
  est_b = integrate_velocities_batch(
    jnp.asarray(vel),
    jnp.asarray(t),
    jnp.asarray(gt[:, 0]),
    jnp.asarray(n_windows),
    placement=placement,
    method=method,
  )
  est_e, transforms, metrics_b = evaluate_batch(
    jnp.asarray(vel),
    jnp.asarray(t),
    jnp.asarray(n_windows),
    jnp.asarray(gt),
    jnp.asarray(n_samples),
    placement=placement,
    method=method,
    rte_delta=1000,
  )
  # With no start yaw, the "start" alignment is the integration from the true start.
  chex.assert_trees_all_close(
    est_b, est_e + transforms["start"].shift[:, None], rtol=1e-7, atol=1e-6
  )
  chex.assert_trees_all_close(transforms["start"].angle, jnp.zeros(len(seqs)))
  metrics_b = metrics_b["start"]

  @jax.jit
  def one_sequence(v, ts, g):
    est = integrate_velocities(v, ts, g[0], placement=placement, method=method)
    return est, trajectory_metrics(est, g, jnp.ones(ts.shape, bool), rte_delta=1000)

  for b, (ts, v, g) in enumerate(seqs):
    est, single = one_sequence(jnp.asarray(v), jnp.asarray(ts), jnp.asarray(g))
    chex.assert_trees_all_close(est_b[b, : len(ts)], est, rtol=1e-5, atol=1e-4)
    chex.assert_trees_all_close({k: m[b] for k, m in metrics_b.items()}, single, rtol=1e-4, atol=0)


def test_bad_options_and_shapes_raise():
  t, vel, gt = random_split(0, (900,))[0]
  args = (jnp.asarray(vel), jnp.asarray(t), jnp.asarray(gt[0]))
  with pytest.raises(ValueError, match="placement"):
    unchecked(integrate_velocities)(*args, placement="start")
  with pytest.raises(ValueError, match="method"):
    unchecked(integrate_velocities)(*args, method="simpson")
  # The choices are `Literal`s: under the suite's checker a bad one fails at the signature.
  with pytest.raises(TypeCheckError, match="placement"):
    integrate_velocities(*args, placement="start")
  with pytest.raises(ValueError, match=r"\(W, 2\)"):
    unchecked(integrate_velocities)(jnp.zeros((5, 3)), *args[1:])
  # Under the test suite's checker (`fdio_jax.array_types.typed`), its error comes first.
  with pytest.raises(TypeCheckError, match="parameter 'vel'"):
    integrate_velocities(jnp.zeros((5, 3)), *args[1:])
  with pytest.raises(ValueError, match="need more than"):
    integrate_velocities(jnp.zeros((100, 2)), *args[1:])

"""Trajectory losses: zero at the optimum, a float64 per-segment loop, padding, gradients."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fdio_jax.array_types import unchecked
from fdio_jax.eval import LOSS_NAMES, integrate_velocities, trajectory_losses

# Tiny segments: 5 windows of 40 samples, 20 apart (200 Hz), pairs 50 samples apart.
STRIDE, WINDOW, K, DELTA = 20, 40, 5, 50
NUM_SAMPLES = (K - 1) * STRIDE + WINDOW + 1 + 7  # 7 samples past the last window's end
# Valid samples 121, 81, 41, 61: the third segment is shorter than DELTA (no RTE pair).
NUM_WINDOWS = np.array([5, 3, 1, 2])
NAMES = LOSS_NAMES


def valid_count(n: int) -> int:
  return (n - 1) * STRIDE + WINDOW + 1 if n > 0 else 0


def segment_batch(seed: int = 0, num_windows=NUM_WINDOWS, garbage: bool = True):
  """(pred, target) (B, K, 2) m/s, t (B, N) s and num_windows (B,), in float64 NumPy.

  Past each segment's real windows and valid samples: NaN, huge values and decreasing
  timestamps where `garbage`, else zeros and uniformly continued timestamps.
  """
  rng = np.random.default_rng(seed)
  batch = len(num_windows)
  target = rng.normal(0.0, 1.0, (batch, K, 2))
  pred = target + rng.normal(0.0, 0.3, (batch, K, 2))
  steps = (1.0 + rng.uniform(-0.3, 0.3, (batch, NUM_SAMPLES))) / 200.0
  t = rng.uniform(0.0, 100.0, (batch, 1)) + np.cumsum(steps, axis=1)
  for b, n in enumerate(num_windows):
    if garbage:
      pred[b, n:], target[b, n:] = np.nan, 1e6
      t[b, valid_count(n) :] = rng.uniform(-1e4, 1e4, NUM_SAMPLES - valid_count(n))
      t[b, valid_count(n) :: 3] = np.nan
    else:
      pred[b, n:], target[b, n:] = 0.0, 0.0
  return pred, target, t, np.asarray(num_windows)


def reference_losses(pred, target, t, num_windows, *, method):
  """The three losses by a float64 loop over segments.

  Each segment is cropped to its real windows and valid samples, integrated by the one-sequence
  kernel, masked and reduced in NumPy.
  """
  ate, rte, drift = [], [], []
  with jax.enable_x64(True):
    integrate = jax.jit(
      functools.partial(
        integrate_velocities, stride=STRIDE, window=WINDOW, placement="centre", method=method
      )
    )
    for b, n in enumerate(num_windows):
      if n == 0:
        continue
      ts = jnp.asarray(t[b, : valid_count(n)], jnp.float64)
      est = np.asarray(integrate(jnp.asarray(pred[b, :n]), ts, jnp.zeros(2)))
      ref = np.asarray(integrate(jnp.asarray(target[b, :n]), ts, jnp.zeros(2)))
      err = est - ref
      ate.append(np.mean(err**2))
      if len(err) > DELTA:
        rte.append(np.mean((err[DELTA:] - err[:-DELTA]) ** 2))
      drift.append(np.sum(err[-1] ** 2))
  return {k: float(np.mean(v)) if v else 0.0 for k, v in zip(NAMES, (ate, rte, drift))}


def losses(pred, target, t, num_windows, method="trapezoid"):
  return trajectory_losses(
    pred, target, t, num_windows, rte_delta=DELTA, stride=STRIDE, window=WINDOW, method=method
  )


@pytest.mark.parametrize("method", ["trapezoid", "euler"])
def test_zero_for_perfect_predictions_and_positive_otherwise(method):
  pred, target, t, n = segment_batch(0)
  args = [jnp.asarray(x, jnp.float32) for x in (pred, target, t)] + [jnp.asarray(n)]
  perfect = losses(args[1], *args[1:], method=method)
  assert {k: float(v) for k, v in perfect.items()} == dict.fromkeys(NAMES, 0.0)
  wrong = losses(*args, method=method)
  assert all(float(wrong[k]) > 1e-4 for k in NAMES), wrong


@pytest.mark.parametrize("method", ["trapezoid", "euler"])
def test_batch_equals_float64_per_segment_loop(method):
  pred, target, t, n = segment_batch(1)
  expected = reference_losses(pred, target, t, n, method=method)
  assert all(expected[k] > 0 for k in NAMES)
  with jax.enable_x64(True):
    got = losses(pred, target, t, n, method=method)
  for k in NAMES:
    assert got[k].dtype == jnp.float64
    np.testing.assert_allclose(float(got[k]), expected[k], rtol=1e-10, err_msg=k)
  # float32, timestamps shifted to the segment's start as a data pipeline would give them.
  t32 = jnp.asarray(t - t[:, :1], jnp.float32)
  got32 = losses(jnp.asarray(pred, jnp.float32), jnp.asarray(target, jnp.float32), t32, n, method)
  for k in NAMES:
    assert got32[k].dtype == jnp.float32
    np.testing.assert_allclose(float(got32[k]), expected[k], rtol=1e-4, err_msg=k)


def test_padding_changes_nothing():
  clean = segment_batch(2, garbage=False)
  dirty = segment_batch(2, garbage=True)
  pred, target, t, n = dirty
  # Three more padded windows and 3 * STRIDE + 5 more samples, all garbage.
  more = np.full((len(n), 3, 2), np.nan)
  longer = (
    np.concatenate([pred, more], axis=1),
    np.concatenate([target, -more], axis=1),
    np.concatenate([t, np.full((len(n), 3 * STRIDE + 5), np.inf)], axis=1),
    n,
  )
  with jax.enable_x64(True):
    grad = jax.grad(lambda p, *a: sum(losses(p, *a).values()))
    expected, expected_grad = losses(*clean), grad(*clean)
    for batch in (dirty, longer):
      got = losses(*batch)
      for k in NAMES:
        np.testing.assert_allclose(float(got[k]), float(expected[k]), rtol=1e-12, err_msg=k)
      got_grad = grad(*batch)
      assert np.all(np.isfinite(got_grad))
      np.testing.assert_allclose(got_grad[:, :K], expected_grad, rtol=1e-10, atol=1e-14)


def test_segment_without_valid_samples_is_not_counted():
  pred, target, t, n = segment_batch(3, num_windows=np.array([4, 0, 2]))
  t[1] = np.nan  # nothing of an empty segment is read
  keep = np.array([0, 2])
  with jax.enable_x64(True):
    got = losses(pred, target, t, n)
    expected = losses(pred[keep], target[keep], t[keep], n[keep])
    for k in NAMES:
      np.testing.assert_allclose(float(got[k]), float(expected[k]), rtol=1e-12, err_msg=k)
    # A batch with no valid sample at all (num_windows 0, or below 0): every loss 0, no NaN.
    empty = (pred, target, t, np.array([0, 0, -1]))
    assert {k: float(v) for k, v in losses(*empty).items()} == dict.fromkeys(NAMES, 0.0)
    grad = jax.grad(lambda p: sum(losses(p, *empty[1:]).values()))(pred)
    assert np.all(grad == 0.0)


def test_padded_windows_get_zero_gradient():
  pred, target, t, n = segment_batch(4)
  real = np.arange(K)[None] < n[:, None]
  with jax.enable_x64(True):
    for k in NAMES:
      grad = np.asarray(jax.grad(lambda p, k=k: losses(p, target, t, n)[k])(pred))
      assert np.all(grad[~real] == 0.0), k
      assert np.all(np.isfinite(grad)), k
      assert np.abs(grad[real]).max() > 0, k
    # The last real window of the two-window segment ends at its last valid sample: it counts.
    assert np.abs(jax.grad(lambda p: losses(p, target, t, n)["drift"])(pred)[3, 1]).max() > 0


def test_gradient_of_a_linear_model_matches_central_differences():
  rng = np.random.default_rng(5)
  pred, target, t, n = segment_batch(5)
  windows = rng.normal(0.0, 1.0, (len(n), K, 3))
  windows[~(np.arange(K)[None] < n[:, None])] = 1e3  # padded windows: finite garbage
  params = rng.normal(0.0, 0.5, 8)

  def model_losses(theta):
    weight, bias = theta[:6].reshape(3, 2), theta[6:]
    return losses(windows @ weight + bias[None, None], target, t, n)

  with jax.enable_x64(True):
    params = jnp.asarray(params)
    step = 1e-5
    basis = np.eye(params.shape[0])
    for k in NAMES:
      fn = jax.jit(lambda theta, k=k: model_losses(theta)[k])
      grad = np.asarray(jax.grad(fn)(params))
      central = np.array(
        [(float(fn(params + step * e)) - float(fn(params - step * e))) / (2 * step) for e in basis]
      )
      assert np.abs(grad).max() > 0, k
      np.testing.assert_allclose(
        grad, central, rtol=1e-6, atol=1e-9 * np.abs(grad).max(), err_msg=k
      )


def test_bad_shapes_and_delta_raise():
  pred, target, t, n = segment_batch(0)
  kw = {"stride": STRIDE, "window": WINDOW}
  with pytest.raises(ValueError, match="need at least"):
    unchecked(trajectory_losses)(pred, target, t[:, :100], n, rte_delta=DELTA, **kw)
  with pytest.raises(ValueError, match="target"):
    unchecked(trajectory_losses)(pred, target[:, :3], t, n, rte_delta=DELTA, **kw)
  with pytest.raises(ValueError, match="delta"):
    unchecked(trajectory_losses)(pred, target, t, n, rte_delta=0, **kw)

"""The test-time shape checking of `fdio_jax.array_types` really runs: eagerly, under jit and vmap.

Every wrong call below either raises a different error or none at all when checking is off, so
each `pytest.raises(TypeCheckError)` fails if `tests/conftest.py` stops switching it on.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxtyping import TypeCheckError

from fdio_jax import array_types
from fdio_jax.eval import (
  align_frame,
  align_rigid,
  align_start,
  ate,
  integrate_velocities,
  integrate_velocities_batch,
  pde,
  rte,
  trajectory_metrics,
  trajectory_metrics_batch,
)
from fdio_jax.eval.align import frame_transform, place, rigid_transform, start_transform
from fdio_jax.eval.batch import evaluate_batch, pad_batch
from fdio_jax.eval.integrate import positions_batch, window_tables_batch
from fdio_jax.eval.metrics import metrics_from_columns, umeyama_2d
from fdio_jax.ops import (
  depthwise_conv1d,
  laplacian_split,
  multiscale_depthwise_conv1d,
  selective_scan,
  squeeze_excitation,
)

ANNOTATED = [
  depthwise_conv1d,
  multiscale_depthwise_conv1d,
  squeeze_excitation,
  laplacian_split,
  selective_scan,
  integrate_velocities,
  window_tables_batch,
  positions_batch,
  integrate_velocities_batch,
  umeyama_2d,
  ate,
  rte,
  pde,
  trajectory_metrics,
  metrics_from_columns,
  align_start,
  align_rigid,
  align_frame,
  place,
  start_transform,
  rigid_transform,
  frame_transform,
  pad_batch,
  evaluate_batch,
]


def test_checking_is_on_under_pytest():
  assert array_types.typecheck_enabled()
  for fn in ANNOTATED:
    assert array_types.unchecked(fn) is not fn, fn.__name__


def test_typed_is_the_identity_when_the_switch_is_off(monkeypatch):
  monkeypatch.setenv(array_types.TYPECHECK_ENV, "0")

  def f(x: array_types.Track) -> array_types.Track:
    return x

  assert array_types.typed(f) is f and array_types.unchecked(f) is f


def test_wrong_shape_raises_the_checker_error_not_the_kernels():
  t = jnp.arange(400) / 200.0
  # Without checking this is the kernel's own ValueError ("vel must be (W, 2)").
  with pytest.raises(TypeCheckError, match="parameter 'vel'"):
    integrate_velocities(jnp.zeros((10, 3)), t, jnp.zeros(2))
  with pytest.raises(ValueError, match=r"\(W, 2\)"):
    array_types.unchecked(integrate_velocities)(jnp.zeros((10, 3)), t, jnp.zeros(2))


def test_axis_sizes_bind_across_arguments():
  # Without checking, frame[:1] + est broadcasts and a 7-sample frame passes silently.
  with pytest.raises(TypeCheckError, match="parameter 'frame'"):
    align_frame(jnp.zeros((5, 2)), jnp.zeros((7, 2)))
  assert align_frame(jnp.zeros((5, 2)), jnp.ones((7, 2))[:5]).shape == (5, 2)


def test_dtypes_are_checked():
  # Without checking, an integer mask is cast to bool and accepted.
  with pytest.raises(TypeCheckError, match="parameter 'mask'"):
    ate(jnp.zeros((5, 2)), jnp.zeros((5, 2)), mask=jnp.ones(5, jnp.int32))
  with pytest.raises(TypeCheckError, match="parameter 'A'"):
    u = jnp.zeros((2, 8, 4))
    selective_scan(u, u, jnp.zeros((5, 3)), jnp.zeros((2, 8, 3)), jnp.zeros((2, 8, 3)))


def test_checks_run_at_trace_time_under_jit():
  est, gt = jnp.zeros((5, 2)), jnp.zeros((6, 2))
  with pytest.raises(TypeCheckError, match="parameter 'gt'"):
    jax.jit(ate)(est, gt)
  # trajectory_metrics_batch is itself jitted, with the check inside.
  with pytest.raises(TypeCheckError, match="parameter 'mask'"):
    trajectory_metrics_batch(
      jnp.zeros((3, 5, 2)), jnp.zeros((3, 5, 2)), jnp.ones((3, 4), bool), rte_delta=2
    )
  out = trajectory_metrics_batch(
    jnp.ones((3, 5, 2)), jnp.zeros((3, 5, 2)), jnp.ones((3, 5), bool), rte_delta=2
  )
  assert out["ate_norm"].shape == (3,)


def test_vmap_checks_the_per_example_shapes():
  est = jnp.asarray(np.random.default_rng(0).normal(size=(4, 50, 2)), jnp.float32)
  mask = jnp.ones((4, 50), bool)
  values = jax.vmap(lambda e, m: trajectory_metrics(e, e + 1.0, m, rte_delta=10))(est, mask)
  np.testing.assert_allclose(values["ate_norm"], np.sqrt(2.0), rtol=1e-6)
  # The per-example track is (50, 2) but its mask (49,): caught inside the vmapped call.
  with pytest.raises(TypeCheckError, match="parameter 'mask'"):
    jax.vmap(lambda e, m: trajectory_metrics(e, e, m, rte_delta=10))(est, mask[:, 1:])
  with pytest.raises(TypeCheckError, match="parameter 'start_yaw'"):
    jax.vmap(align_start)(est, est, jnp.zeros((4, 3)))


def test_unbatched_and_batched_ops_share_one_annotation():
  x = jnp.ones((20, 3))
  kernel = jnp.ones((5, 3)) / 5
  assert depthwise_conv1d(x, kernel, stride=2).shape == (10, 3)
  assert depthwise_conv1d(x[None], kernel, stride=2).shape == (1, 10, 3)
  with pytest.raises(TypeCheckError, match="parameter 'kernel'"):
    depthwise_conv1d(x, jnp.ones((5, 4)))
  low, high = laplacian_split(x)
  assert low.shape == high.shape == (20, 3)

"""The jnp quaternion and SO(3) kernels against scipy's Rotation and Slerp in float64."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from fdio_jax.ops.quaternion import (
  quat_exp,
  quat_multiply,
  quat_rotate,
  quat_slerp,
  quat_to_matrix,
  right_jacobian,
)


def random_quaternions(n: int, seed: int) -> np.ndarray:
  return Rotation.random(n, random_state=seed).as_quat(scalar_first=True)


def test_product_and_rotation_match_scipy_in_float64():
  p, q = random_quaternions(50, 0), random_quaternions(50, 1)
  v = np.random.default_rng(2).normal(size=(50, 3))
  scipy_p, scipy_q = (Rotation.from_quat(x, scalar_first=True) for x in (p, q))
  with jax.enable_x64(True):
    product = np.asarray(quat_multiply(jnp.asarray(p), jnp.asarray(q)))
    rotated = np.asarray(quat_rotate(jnp.asarray(q), jnp.asarray(v)))
  # q and -q are one rotation: compare the rotations, and the rotated vectors exactly.
  np.testing.assert_allclose(
    Rotation.from_quat(product, scalar_first=True).as_matrix(),
    (scipy_p * scipy_q).as_matrix(),
    atol=1e-12,
  )
  np.testing.assert_allclose(rotated, scipy_q.apply(v), atol=1e-12)


@pytest.mark.parametrize("flip", [False, True])
def test_slerp_matches_scipy_between_neighbours_in_float64(flip):
  # Neighbours up to about 90 degrees apart, and the same with q1 given as -q1 (the long way
  # round as a 4-vector, the same rotation): both take the shorter arc, as scipy's Slerp does.
  rng = np.random.default_rng(3)
  q0 = random_quaternions(40, 4)
  step = Rotation.from_rotvec(rng.normal(0.0, 0.8, (40, 3)))
  q1 = (Rotation.from_quat(q0, scalar_first=True) * step).as_quat(scalar_first=True)
  q1 = -q1 if flip else q1
  fraction = rng.uniform(0.0, 1.0, 40)
  expected = np.stack(
    [
      Slerp([0.0, 1.0], Rotation.from_quat(np.stack([a, b]), scalar_first=True))(f).as_matrix()
      for a, b, f in zip(q0, q1, fraction)
    ]
  )
  with jax.enable_x64(True):
    got = np.asarray(quat_slerp(jnp.asarray(q0), jnp.asarray(q1), jnp.asarray(fraction)))
  np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-12)
  np.testing.assert_allclose(
    Rotation.from_quat(got, scalar_first=True).as_matrix(), expected, atol=1e-12
  )


def test_slerp_ends_and_equal_neighbours():
  q0, q1 = random_quaternions(2, 5)
  same = np.stack([q0, q0])
  with jax.enable_x64(True):
    ends = quat_slerp(
      jnp.asarray(np.stack([q0, q0])), jnp.asarray(np.stack([q1, q1])), jnp.array([0.0, 1.0])
    )
    still = quat_slerp(jnp.asarray(same), jnp.asarray(same), jnp.array([0.3, 0.9]))
  sign = np.sign(np.dot(q0, q1))
  np.testing.assert_allclose(np.asarray(ends), [q0, sign * q1], atol=1e-12)
  np.testing.assert_allclose(np.asarray(still), same, atol=1e-15)
  assert np.isfinite(np.asarray(still)).all()


def test_so3_helpers_match_scipy_and_their_definitions():
  rng = np.random.default_rng(0)
  phis = np.concatenate([rng.normal(0, 1.0, (5, 3)), rng.normal(0, 0.01, (5, 3)), np.zeros((1, 3))])
  with jax.enable_x64(True):
    q = np.asarray(quat_exp(jnp.asarray(phis)))
    ref = Rotation.from_rotvec(phis)
    np.testing.assert_allclose(q, ref.as_quat(scalar_first=True), atol=1e-12)
    np.testing.assert_allclose(
      np.asarray(quat_to_matrix(jnp.asarray(q))), ref.as_matrix(), atol=1e-12
    )
    for phi in phis:  # exp(phi + d) = exp(phi) exp(J_r d), to first order in d
      d = 1e-7 * rng.normal(size=3)
      left = Rotation.from_rotvec(phi + d)
      right = Rotation.from_rotvec(phi) * Rotation.from_rotvec(np.asarray(right_jacobian(phi)) @ d)
      assert (left.inv() * right).magnitude() < 1e-12
  # At zero rotation the Taylor branch keeps the gradients finite, also in float32.
  grads = jax.jacobian(lambda p: quat_exp(p) + right_jacobian(p)[0, 0])(jnp.zeros(3))
  assert np.isfinite(np.asarray(grads)).all()

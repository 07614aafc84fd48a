"""Planar frames of gravity-aligned IMU windows: the maths of EqNIO's canonical frame.

The windows are in a z-up world frame whose yaw is arbitrary (the heading-agnostic frame), so the
symmetry of the problem is O(2) acting on the horizontal plane: rotations about gravity, and
reflections in vertical planes. An element Q of O(2), embedded in O(3) as diag(Q, 1), acts on
  - accelerations and velocities (vectors):          a -> diag(Q, 1) a;
  - angular velocities (pseudovectors, a cross product of vectors): w -> det(Q) diag(Q, 1) w,
    so a reflection also flips the sign of the yaw rate w_z, and horizontal w turns the other way.
`transform_window` applies that action to a window. EqNIO (Jayanth et al., "EqNIO: Subequivariant
Neural Inertial Odometry", ICLR 2025, sections 3-4) predicts a frame F(x) in O(2) from the window
with an equivariant network, F(Q x) = Q F(x); the window expressed in that frame,
``transform_window(x, F^T)``, is then invariant, any network can regress a velocity from it, and
rotating that velocity back by F gives an equivariant prediction. See docs/canonical_frame.md.

Every function takes one example or any leading batch axes (``*batch``); the last axis of a window
is [gyro xyz rad/s, acc xyz m/s^2]. Rotations are written as elementwise products and sums, not
matmuls, so that they are exact float32 on every backend (an accelerator's default matmul precision
may be lower).
"""

from __future__ import annotations

import jax.numpy as jnp

from fdio_jax.array_types import (
  AnyArray,
  Float,
  ImuWindowsAnyBatch,
  PlanarFrames,
  PlanarVectors,
  typed,
)

# Below this norm a vector counts as zero: EqNIO's clamp of the norms it divides by.
NORM_FLOOR = 1e-6
FRAME_VECTORS = 3  # acc_xy and the two vectors made from the gyro (`frame_features`)
FRAME_SCALARS = 9


def safe_norm(x: AnyArray, axis: int) -> AnyArray:
  """Euclidean norm along `axis`, floored at `NORM_FLOOR`: finite value and gradient at zero.

  jnp.linalg.norm's gradient at the zero vector is NaN.
  """
  return jnp.sqrt(jnp.maximum(jnp.sum(x * x, axis=axis), NORM_FLOOR**2))


def apply_planar(q: PlanarFrames, xy: Float[AnyArray, "*batch time 2"]) -> AnyArray:
  """``q @ v`` for every horizontal vector v of `xy`: q (*batch, 2, 2), xy (*batch, time, 2)."""
  x, y = xy[..., 0], xy[..., 1]
  return jnp.stack(
    [
      q[..., None, 0, 0] * x + q[..., None, 0, 1] * y,
      q[..., None, 1, 0] * x + q[..., None, 1, 1] * y,
    ],
    axis=-1,
  )


def planar_determinant(q: PlanarFrames) -> Float[AnyArray, "*batch"]:
  """det(q), (*batch,): +1 for a rotation, -1 for a rotation composed with a reflection."""
  return q[..., 0, 0] * q[..., 1, 1] - q[..., 0, 1] * q[..., 1, 0]


@typed
def transform_window(window: ImuWindowsAnyBatch, q: PlanarFrames) -> ImuWindowsAnyBatch:
  """The window as the O(2) element `q` (*batch, 2, 2) moves it (module docstring).

  Horizontal acceleration ``q a_xy`` (a_z kept), angular velocity ``det(q) (q w_xy, w_z)``.

  With q = F^T for a frame F, it gives the window in F's coordinates (F is orthogonal).
  """
  det = planar_determinant(q)[..., None, None]
  gyro = det * jnp.concatenate([apply_planar(q, window[..., 0:2]), window[..., 2:3]], axis=-1)
  acc = jnp.concatenate([apply_planar(q, window[..., 3:5]), window[..., 5:6]], axis=-1)
  return jnp.concatenate([gyro, acc], axis=-1)


@typed
def frame_features(
  window: ImuWindowsAnyBatch,
) -> tuple[Float[AnyArray, "*batch window_len 2 3"], Float[AnyArray, "*batch window_len 9"]]:
  """The per-sample inputs of EqNIO's O(2) frame network: 3 horizontal vectors and 9 invariants.

  Vectors (*batch, t, 2, 3), as columns: a_xy, v1_xy, v2_xy, where v1 = w x (R90 w_xy, 0) / |w|
  and v2 = w x v1 / |w| (R90: the rotation by +90 degrees about z). The angular velocity w is a
  pseudovector, but v1 and v2 transform as vectors under O(2) (the cross product of two
  pseudovectors, R90 w_xy being a vector), which is why EqNIO builds them. Scalars (*batch, t, 9),
  invariant: a_z, v1_z, v2_z, |a_xy|, |v1_xy|, |v2_xy|, a_xy.v1_xy, v1_xy.v2_xy, a_xy.v2_xy
  (EqNIO's list and order; v2_z is identically 0, because v1_xy is parallel to w_xy).

  Choice: EqNIO scales v1 and v2 to |w| and, where w has no horizontal part, substitutes
  e_y x w, which breaks the equivariance there; here they are divided by |w| only, so their
  norm is |w_xy|: continuous, zero where w is vertical, and equivariant for every input.
  """
  gyro, acc = window[..., 0:3], window[..., 3:6]
  gyro_norm = safe_norm(gyro, axis=-1)[..., None]
  turned = jnp.stack([-gyro[..., 1], gyro[..., 0], jnp.zeros_like(gyro[..., 0])], axis=-1)
  v1 = jnp.cross(gyro, turned) / gyro_norm
  v2 = jnp.cross(gyro, v1) / gyro_norm
  a_xy, v1_xy, v2_xy = acc[..., :2], v1[..., :2], v2[..., :2]
  dot = lambda u, v: jnp.sum(u * v, axis=-1)
  norm = lambda u: safe_norm(u, axis=-1)
  scalars = jnp.stack(
    [
      acc[..., 2],
      v1[..., 2],
      v2[..., 2],
      norm(a_xy),
      norm(v1_xy),
      norm(v2_xy),
      dot(a_xy, v1_xy),
      dot(v1_xy, v2_xy),
      dot(a_xy, v2_xy),
    ],
    axis=-1,
  )
  return jnp.stack([a_xy, v1_xy, v2_xy], axis=-1), scalars


@typed
def orthonormal_frame(vectors: Float[AnyArray, "*batch 2 2"]) -> PlanarFrames:
  """Gram-Schmidt on two horizontal vectors (the columns of `vectors`): the frame (*batch, 2, 2).

  Its first axis is u1 = v1 / |v1| and second u2 = s R90 u1, s = sign(v1 x v2) (+1 where the cross
  product is 0). In the plane that is exactly Gram-Schmidt's second vector, written so that the
  frame is orthonormal with det s = +-1 whenever v1 != 0, however close v2 is to v1's direction.
  Equivariant: Q applied to both vectors gives Q times the frame, for Q in O(2).
  """
  v1, v2 = vectors[..., 0], vectors[..., 1]
  u1 = v1 / safe_norm(v1, axis=-1)[..., None]
  cross = v1[..., 0] * v2[..., 1] - v1[..., 1] * v2[..., 0]
  sign = jnp.where(cross < 0, -1.0, 1.0)[..., None]
  u2 = sign * jnp.stack([-u1[..., 1], u1[..., 0]], axis=-1)
  return jnp.stack([u1, u2], axis=-1)


@typed
def rotate_vectors(q: PlanarFrames, xy: PlanarVectors) -> PlanarVectors:
  """``q @ v`` for one horizontal vector per batch element: q (*batch, 2, 2), xy (*batch, 2)."""
  return apply_planar(q, xy[..., None, :])[..., 0, :]

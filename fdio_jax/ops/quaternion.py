"""Unit quaternions (w, x, y, z) and SO(3) as plain jnp functions, for traced code.

The traced counterparts of what the readers do with scipy's `Rotation` and `Slerp` on the host
(`fdio_jax.data.record.resample`, `fdio_jax.data.world_frame.world_features`): the streaming
predictor's rotation of each window into the world frame (`fdio_jax.inference.Streamer`), and the
filter's propagation and error-state Jacobians (`fdio_jax.filter`), which need them jitted and
differentiable. A quaternion q rotates a vector v as q v q^-1 (Hamilton product, active rotation:
body -> world for the orientations here); q and -q are the same rotation. Leading axes broadcast
where a function says (..., 4); `hat` and `right_jacobian` take one vector.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from fdio_jax.array_types import AnyArray, Float, typed

# Below this angle (rad) the SO(3) formulas use their Taylor series (to the 4th power, accurate to
# 1e-10 here), so that no 0/0 appears and gradients stay finite at zero rotation.
_TAYLOR_BELOW = 0.1


def hat(v: jax.Array) -> jax.Array:
  """The (3, 3) skew-symmetric matrix of v (3,): hat(v) @ u = cross(v, u)."""
  zero = jnp.zeros_like(v[0])
  return jnp.stack(
    [
      jnp.stack([zero, -v[2], v[1]]),
      jnp.stack([v[2], zero, -v[0]]),
      jnp.stack([-v[1], v[0], zero]),
    ]
  )


def quat_to_matrix(q: jax.Array) -> jax.Array:
  """The (..., 3, 3) rotation matrices of unit quaternions q (..., 4) (w, x, y, z)."""
  w, x, y, z = (q[..., i] for i in range(4))
  rows = [
    [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
    [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
    [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
  ]
  return jnp.stack([jnp.stack(row, axis=-1) for row in rows], axis=-2)


def _angle_terms(phi: jax.Array, exact: Callable, series: Callable) -> jax.Array:
  """exact(theta) for |phi| = theta >= `_TAYLOR_BELOW`, else series(theta^2); keepdims on (..., 3).

  The exact branch sees a dummy angle 1 where it is not taken, so its gradient is finite there.
  """
  theta2 = jnp.sum(phi * phi, axis=-1, keepdims=True)
  small = theta2 < _TAYLOR_BELOW**2
  theta = jnp.sqrt(jnp.where(small, 1.0, theta2))
  return jnp.where(small, series(theta2), exact(theta))


def quat_exp(phi: jax.Array) -> jax.Array:
  """Unit quaternions (..., 4) (w, x, y, z) of rotation vectors phi (..., 3), rad (Rodrigues)."""
  cos = _angle_terms(phi, lambda t: jnp.cos(0.5 * t), lambda t2: 1 - t2 / 8 + t2 * t2 / 384)
  half_sinc = _angle_terms(
    phi, lambda t: jnp.sin(0.5 * t) / t, lambda t2: 0.5 - t2 / 48 + t2 * t2 / 3840
  )
  return jnp.concatenate([cos, half_sinc * phi], axis=-1)


def right_jacobian(phi: jax.Array) -> jax.Array:
  """The (3, 3) right Jacobian of SO(3) at phi (3,), rad: exp(phi + d) = exp(phi) exp(J_r d).

  J_r = I - (1 - cos t) / t^2 hat(phi) + (t - sin t) / t^3 hat(phi)^2, t = |phi|.
  """
  a = _angle_terms(
    phi, lambda t: 0.5 * jnp.square(jnp.sin(0.5 * t) / (0.5 * t)), lambda t2: 0.5 - t2 / 24
  )
  b = _angle_terms(
    phi, lambda t: (t - jnp.sin(t)) / t**3, lambda t2: 1 / 6 - t2 / 120 + t2 * t2 / 5040
  )
  k = hat(phi)
  return jnp.eye(3, dtype=phi.dtype) - a[0] * k + b[0] * (k @ k)


@typed
def quat_multiply(
  p: Float[AnyArray, "*batch 4"], q: Float[AnyArray, "*batch 4"]
) -> Float[AnyArray, "*batch 4"]:
  """The Hamilton product p q (apply q, then p), (..., 4) (w, x, y, z)."""
  pw, pv = p[..., :1], p[..., 1:]
  qw, qv = q[..., :1], q[..., 1:]
  w = pw * qw - jnp.sum(pv * qv, axis=-1, keepdims=True)
  v = pw * qv + qw * pv + jnp.cross(pv, qv)
  return jnp.concatenate([w, v], axis=-1)


@typed
def quat_rotate(
  q: Float[AnyArray, "*batch 4"], v: Float[AnyArray, "*batch 3"]
) -> Float[AnyArray, "*batch 3"]:
  """Vectors (..., 3) rotated by unit quaternions (..., 4): q v q^-1, in the vectors' units.

  As scipy's ``Rotation.from_quat(q, scalar_first=True).apply(v)``, in the form
  v + 2 w (u x v) + 2 u x (u x v) with u the vector part (no products of full quaternions).
  """
  w, u = q[..., :1], q[..., 1:]
  uv = jnp.cross(u, v)
  return v + 2.0 * (w * uv + jnp.cross(u, uv))


@typed
def quat_slerp(
  q0: Float[AnyArray, "*batch 4"],
  q1: Float[AnyArray, "*batch 4"],
  fraction: Float[AnyArray, "*batch"],
) -> Float[AnyArray, "*batch 4"]:
  """Spherical linear interpolation from q0 (fraction 0) to q1 (fraction 1), (..., 4).

  The shorter of the two arcs (q1 and -q1 are one rotation), as scipy's `Slerp`: q0 composed with
  the relative rotation q0^-1 q1 scaled by `fraction` about its axis. Near-equal neighbours (a
  relative angle under about 1e-6 rad, where the axis is lost in rounding) interpolate linearly
  in the relative rotation's vector part, which is the same to first order.
  """
  conj = jnp.concatenate([q0[..., :1], -q0[..., 1:]], axis=-1)
  rel = quat_multiply(conj, q1)
  rel = jnp.where(rel[..., :1] < 0, -rel, rel)
  half = jnp.arctan2(jnp.linalg.norm(rel[..., 1:], axis=-1), rel[..., 0])  # half the angle
  f = fraction.astype(q0.dtype)
  tiny = half < 1e-6
  # sin(f h) / sin(h): the scale of the vector part; f where h -> 0.
  scale = jnp.where(tiny, f, jnp.sin(f * half) / jnp.where(tiny, 1.0, jnp.sin(half)))
  step = jnp.concatenate([jnp.cos(f * half)[..., None], scale[..., None] * rel[..., 1:]], axis=-1)
  return quat_multiply(q0, step)

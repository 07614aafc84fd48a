"""Unit quaternions (w, x, y, z) as plain jnp functions: product, rotation of vectors, slerp.

The traced counterparts of what the readers do with scipy's `Rotation` and `Slerp` on the host
(`fdio_jax.data.record.resample`, `fdio_jax.data.world_frame.world_features`), for code that
must stay inside one jitted call: the streaming predictor rotates each window into the world frame
in the same call as the network (`fdio_jax.inference.Streamer`). A quaternion q rotates a vector
v as q v q^-1 (Hamilton product, active rotation: body -> world for the orientations here); q and
-q are the same rotation. Leading axes broadcast.
"""

from __future__ import annotations

import jax.numpy as jnp

from fdio_jax.array_types import AnyArray, Float, typed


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

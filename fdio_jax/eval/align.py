"""The named alignments of an estimated trajectory onto a ground-truth track, for one sequence.

Axis names (samples N) and array aliases: `fdio_jax.array_types`. `est` is (N, 2) m, integrated
in the features' frame (the frame of the orientation source the network saw) from the origin
(0, 0) at the first timestamp (`integrate_velocities` with origin 0; RoNIN's placement is already
one step past it there, as in RoNIN's code); tracks are (N, 2) m. Every reported number names its
alignment (docs/evaluation.md):

- "start" (the headline, what a user gets): the estimate starts at the reference's start position,
  rotated once by the orientation-to-reference yaw measured over the first seconds
  (`fdio_jax.data.world_frame.start_yaw`) and never corrected later. The orientation estimate's yaw
  drift stays in the score.
- "rigid": one rotation about z and one translation fitted over the whole sequence (Umeyama's
  least squares, `metrics.umeyama_2d`): the FDIO paper's "after global alignment". It hides a
  constant heading offset but not drift.
- "frame": against the ground truth expressed in the orientation estimate's own frame (OxIOD's
  Vicon track rotated by the attitude's drifting yaw), started at its start: the network's error
  alone ("network only"), never a trajectory error a user would see.
"""

from __future__ import annotations

import jax.numpy as jnp

from fdio_jax.array_types import SampleMask, Scalar, Track, Yaw, typed
from fdio_jax.eval.metrics import umeyama_2d

ALIGNMENTS = ("start", "rigid", "frame")


@typed
def rotate_xy(xy: Track, angle: Yaw) -> Track:
  """(N, 2) vectors rotated by angle (rad, scalar) about +z."""
  c, s = jnp.cos(angle), jnp.sin(angle)
  return jnp.stack([c * xy[:, 0] - s * xy[:, 1], s * xy[:, 0] + c * xy[:, 1]], axis=1)


@typed
def align_start(est: Track, reference: Track, start_yaw: Yaw) -> Track:
  """The "start" alignment: reference[0] + Rz(start_yaw) est, (N, 2) m.

  Args:
    est: (N, 2) m in the features' frame. reference: (N, 2) m.
    start_yaw: rad, v_reference = Rz(start_yaw) v_features at the start.
  """
  return reference[:1] + rotate_xy(est, start_yaw)


@typed
def align_rigid(
  est: Track, reference: Track, mask: SampleMask | None = None
) -> tuple[Track, Scalar]:
  """The "rigid" alignment: the rotation about z and translation that best fit est to reference.

  Args:
    est, reference: (N, 2) m. mask: (N,) bool, real samples to fit (default all).

  Returns:
    (aligned est (N, 2) m, the fitted rotation angle, rad). A trajectory that never moves (a
    single point) has no defined rotation: the angle is then 0 and the point goes to the
    reference's centroid.
  """
  rot, trans, _ = umeyama_2d(est, reference, mask=mask)
  return est @ rot.T + trans[None], jnp.arctan2(rot[1, 0], rot[0, 0])


@typed
def align_frame(est: Track, frame: Track) -> Track:
  """The "frame" alignment: frame[0] + est, (N, 2) m (no rotation: the same frame)."""
  return frame[:1] + est

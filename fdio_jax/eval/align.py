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

from typing import NamedTuple

import jax.numpy as jnp

from fdio_jax.array_types import Position, SampleMask, Scalar, Track, Yaw, typed
from fdio_jax.eval.metrics import umeyama_2d

ALIGNMENTS = ("start", "rigid", "frame")


class Transform2D(NamedTuple):
  """A placement in the plane: est -> Rz(angle) est + shift.

  Every alignment is one (`start_transform`, `rigid_transform`, `frame_transform`): a batched
  evaluation keeps one integrated track and these few numbers per alignment instead of three
  placed copies of the track (`fdio_jax.eval.batch`).

  Attributes:
    angle: rad about +z (scalar, or (B,) in a batch).
    shift: (2,) m (or (B, 2)).
  """

  angle: Yaw
  shift: Position


@typed
def rotate_xy(xy: Track, angle: Yaw) -> Track:
  """(N, 2) vectors rotated by angle (rad, scalar) about +z."""
  c, s = jnp.cos(angle), jnp.sin(angle)
  return jnp.stack([c * xy[:, 0] - s * xy[:, 1], s * xy[:, 0] + c * xy[:, 1]], axis=1)


@typed
def place(est: Track, transform: Transform2D) -> Track:
  """(N, 2) m placed by `transform`: Rz(angle) est + shift."""
  return rotate_xy(est, transform.angle) + transform.shift[None]


@typed
def start_transform(reference: Track, start_yaw: Yaw) -> Transform2D:
  """The "start" alignment's placement: rotated by start_yaw, shifted to reference[0].

  Args:
    reference: (N, 2) m. start_yaw: rad, v_reference = Rz(start_yaw) v_features at the start.
  """
  return Transform2D(jnp.asarray(start_yaw, reference.dtype), reference[0])


@typed
def rigid_transform(est: Track, reference: Track, mask: SampleMask | None = None) -> Transform2D:
  """The "rigid" alignment's placement: the rotation about z and shift that best fit est.

  Args:
    est, reference: (N, 2) m. mask: (N,) bool, real samples to fit (default all).

  A trajectory that never moves (a single point) has no defined rotation: the angle is then 0 and
  the point goes to the reference's centroid.
  """
  rot, trans, _ = umeyama_2d(est, reference, mask=mask)
  return Transform2D(jnp.arctan2(rot[1, 0], rot[0, 0]), trans)


@typed
def frame_transform(frame: Track) -> Transform2D:
  """The "frame" alignment's placement: no rotation (the same frame), shifted to frame[0]."""
  return Transform2D(jnp.zeros((), frame.dtype), frame[0])


@typed
def align_start(est: Track, reference: Track, start_yaw: Yaw) -> Track:
  """The "start" alignment: reference[0] + Rz(start_yaw) est, (N, 2) m (`start_transform`)."""
  return place(est, start_transform(reference, start_yaw))


@typed
def align_rigid(
  est: Track, reference: Track, mask: SampleMask | None = None
) -> tuple[Track, Scalar]:
  """The "rigid" alignment of est: (placed est (N, 2) m, the angle, rad) (`rigid_transform`)."""
  transform = rigid_transform(est, reference, mask)
  return place(est, transform), transform.angle


@typed
def align_frame(est: Track, frame: Track) -> Track:
  """The "frame" alignment: frame[0] + est, (N, 2) m (`frame_transform`)."""
  return place(est, frame_transform(frame))

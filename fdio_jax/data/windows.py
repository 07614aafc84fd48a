"""Features, targets and window indexing of prepared sequences.

Index convention (RoNIN's): a window starting at sample s covers samples s .. s + window - 1 of the
features, and its target is the mean velocity (pos[s + window] - pos[s]) / (t[s + window] - t[s]),
so s + window must be a valid index: starts run 0, stride, ... up to N - 1 - window. Defaults:
`WINDOW` samples (1 s at 200 Hz) every `STRIDE` samples.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from fdio_jax.data import world_frame
from fdio_jax.data.readers import FORMATS, NO_REFERENCE_ORIENTATION, check_orientation_source
from fdio_jax.data.record import STRIDE, WINDOW, SequenceRecord, rotations
from fdio_jax.errors import DataError


@dataclasses.dataclass(frozen=True, eq=False)
class PreparedSequence:
  """A sequence ready for windowing and scoring.

  Three tracks of the same walk may exist (docs/evaluation.md):
  - `reference_position`, the dataset's ground truth in its own world frame (Vicon xy for OxIOD,
    the dataset's pose for the others): what every trajectory is scored against;
  - `frame_position`, the same walk expressed in the frame of the features' orientation source
    (OxIOD with the device attitude: the Vicon track rotated by the attitude's drifting yaw;
    ADVIO: ARKit's own track, `SequenceRecord.frame_position`), or None where the reader has no
    such track;
  - `position`, the training targets' track: `frame_position` where it exists, else the reference
    (RoNIN-like readers align the orientation to the ground truth at the start, as the peers do).

  Attributes:
    name: the record's name.
    t: (N,) float64 s at 200 Hz.
    features: (N, 6) float32 [gyro_world rad/s, acc_world m/s^2] in the orientation source's
      frame (z up).
    reference_position: (N, 2) float64 m, ground-truth xy in the dataset's world frame.
    frame_position: (N, 2) float64 m or None, ground-truth xy in the features' frame.
    start_yaw: rad, the yaw taking the features' frame onto the reference frame at the start
      (`world_frame.start_yaw`, or from positions `world_frame.start_yaw_from_track`; 0 where the
      reader aligned the orientation at the start itself):
      v_ref = Rz(start_yaw) v_features.
    orientation_source: "device" or "reference" (`readers.ORIENTATION_SOURCES`).
    alignment_residual: RMS angle (deg) left by the Vicon -> attitude alignment (OxIOD), else None.
  """

  name: str
  t: np.ndarray
  features: np.ndarray
  reference_position: np.ndarray
  frame_position: np.ndarray | None = None
  start_yaw: float = 0.0
  orientation_source: str = "device"
  alignment_residual: float | None = None

  @property
  def position(self) -> np.ndarray:
    """(N, 2) float64 m: the training targets' track, in the features' frame where it exists."""
    return self.reference_position if self.frame_position is None else self.frame_position


def prepare(record: SequenceRecord, *, orientation: str = "device") -> PreparedSequence:
  """Rotate the IMU into the orientation source's frame and lay out the ground-truth tracks.

  orientation "device": features in the device's attitude frame. OxIOD (``meta["gt_frame"] ==
  "vicon"``) gets its frame track from `world_frame.align_vicon` and its start yaw from the Vicon
  orientation of the IMU (`world_frame.marker_to_imu`); readers whose ground truth is already in the
  orientation's world frame (aligned at the start, as the peers do) have no frame track and, where
  the ground-truth orientation is the IMU's own (the simulator, TLIO, RNIN), a start yaw from it.
  A record with its own track in the orientation's frame (`SequenceRecord.frame_position`, ADVIO:
  ARKit's positions) trains on it, and where no ground-truth orientation of the IMU exists its
  start yaw is fitted from the two tracks' first metres (`world_frame.start_yaw_from_track`).

  orientation "reference": features rotated by the ground-truth orientation of the IMU itself
  (OxIOD: Vicon composed with the solved marker-to-IMU rotation), so features, targets and the
  reference share one frame: the frame track is the reference and the start yaw is 0.

  Raises:
    DataError: if the record has no ground-truth position (nothing to train or evaluate against),
      or no ground-truth orientation where "reference" needs one.
    ConfigError: if the record's format has no ground-truth orientation of the IMU
      (`readers.check_orientation_source`).
  """
  path = record.meta.get("path", record.name)
  if record.gt_position is None:
    raise DataError(
      path, "gt_position", "missing: the sequence has no ground truth to make targets from"
    )
  fmt = record.meta.get("format", "unknown")
  check_orientation_source(fmt, orientation)
  reference_xy = record.gt_position[:, :2].copy()
  vicon = record.meta.get("gt_frame") == "vicon"
  marker = world_frame.marker_to_imu(record) if vicon else None
  imu_truth = None  # ground-truth rotation of the IMU's own axes, body -> reference world
  if record.gt_orientation is not None and fmt in FORMATS and fmt not in NO_REFERENCE_ORIENTATION:
    imu_truth = rotations(record.gt_orientation)
    if vicon:
      imu_truth = imu_truth * marker
  if orientation == "reference":
    if imu_truth is None:
      raise DataError(
        path,
        "gt_orientation",
        "missing: data.orientation='reference' needs the ground-truth orientation of the IMU",
      )
    return PreparedSequence(
      name=record.name,
      t=record.t,
      features=world_frame.world_features(record, imu_truth),
      reference_position=reference_xy,
      frame_position=reference_xy,
      start_yaw=0.0,
      orientation_source=orientation,
    )
  device = rotations(record.orientation)
  frame_xy, residual = None, None
  if vicon:
    alignment = world_frame.align_vicon(record, marker)
    frame_xy, residual = alignment.position_xy, alignment.residual_deg
  elif record.frame_position is not None:
    frame_xy = record.frame_position[:, :2].copy()
  if imu_truth is not None:
    yaw0 = world_frame.start_yaw(device, imu_truth, record.t)
  elif frame_xy is not None:
    yaw0 = world_frame.start_yaw_from_track(frame_xy, reference_xy)
  else:
    yaw0 = 0.0
  return PreparedSequence(
    name=record.name,
    t=record.t,
    features=world_frame.world_features(record, device),
    reference_position=reference_xy,
    frame_position=frame_xy,
    start_yaw=yaw0,
    orientation_source=orientation,
    alignment_residual=residual,
  )


def window_starts(num_samples: int, *, window: int = WINDOW, stride: int = STRIDE) -> np.ndarray:
  """(W,) int64 starts 0, stride, ... <= num_samples - 1 - window.

  So s + window indexes a sample.
  """
  return np.arange(0, max(num_samples - window, 0), stride, dtype=np.int64)


def window_centres(t: np.ndarray, starts: np.ndarray, *, window: int = WINDOW) -> np.ndarray:
  """(W,) float64 s: the centre time of each window.

  That of its target interval's middle sample t[s + window // 2] (the mean of the two middle ones
  for an odd window), where the "centre" reconstruction places its velocity
  (`fdio_jax.eval.integrate_velocities`).

  t: (N,) s of one sequence; starts: (W,) window starts (`window_starts`).
  """
  starts = np.asarray(starts, np.int64)
  return 0.5 * (t[starts + window // 2] + t[starts + (window + 1) // 2])


def window_index(starts: Sequence[np.ndarray]) -> np.ndarray:
  """(W, 2) int64 rows (sequence index, start) of every window, sequence after sequence, in order.

  starts: one (W_i,) array of window starts per sequence (`window_starts`).
  """
  rows = [np.stack([np.full(len(s), i), s], axis=1) for i, s in enumerate(starts)]
  return np.concatenate(rows).astype(np.int64) if rows else np.zeros((0, 2), np.int64)


def mean_velocity(
  position: np.ndarray, t: np.ndarray, first: np.ndarray, last: np.ndarray
) -> np.ndarray:
  """(W, 2) float32 m/s: (position[last] - position[first]) / (t[last] - t[first]), row by row.

  position (N, 2) m and t (N,) s of one track; first, last (W,) int indices into them. The target
  formula of every window (`window_targets`, `WindowGather.targets`).
  """
  dt = t[last] - t[first]
  return ((position[last] - position[first]) / dt[:, None]).astype(np.float32)


def window_targets(
  seq: PreparedSequence,
  starts: np.ndarray,
  *,
  window: int = WINDOW,
  track: np.ndarray | None = None,
) -> np.ndarray:
  """(W, 2) float32 m/s: (pos[s + window] - pos[s]) / (t[s + window] - t[s]) for each start s.

  pos is `track` (N, 2) m, by default the training targets' track `seq.position`.
  """
  starts = np.asarray(starts, np.int64)
  pos = seq.position if track is None else track
  end = starts + window
  if len(starts) and (starts.min() < 0 or end.max() >= len(seq.t)):
    raise ValueError(
      f"starts must lie in [0, {len(seq.t) - 1 - window}], got [{starts.min()}, {starts.max()}]"
    )
  return mean_velocity(pos, seq.t, starts, end)


@dataclasses.dataclass(frozen=True, eq=False)
class WindowGather:
  """Sequences concatenated, so that one vectorised gather serves a whole batch of windows.

  Attributes:
    features: (total, 6) float32, every sequence's features one after the other.
    position: (total, 2) float64 m, their training targets' tracks (`PreparedSequence.position`).
    t: (total,) float64 s.
    offset: (S,) int64, the first row of each sequence.
    length: (S,) int64, samples per sequence.
  """

  features: np.ndarray
  position: np.ndarray
  t: np.ndarray
  offset: np.ndarray
  length: np.ndarray

  @classmethod
  def of(cls, sequences: Sequence[PreparedSequence]) -> WindowGather:
    length = np.array([len(s.t) for s in sequences], np.int64)
    return cls(
      features=np.concatenate([s.features for s in sequences]).astype(np.float32),
      position=np.concatenate([s.position for s in sequences]).astype(np.float64),
      t=np.concatenate([s.t for s in sequences]).astype(np.float64),
      offset=np.concatenate([[0], np.cumsum(length)[:-1]]).astype(np.int64),
      length=length,
    )

  def window_features(self, seq: np.ndarray, start: np.ndarray, window: int = WINDOW) -> np.ndarray:
    """(B, window, 6) float32 features of the windows (seq[i], start[i]), (B,) int arrays each."""
    return self.features[(self.offset[seq] + start)[:, None] + np.arange(window)]

  def targets(self, seq: np.ndarray, start: np.ndarray, window: int = WINDOW) -> np.ndarray:
    """(B, 2) float32 m/s targets of the windows (seq[i], start[i]) (`mean_velocity`)."""
    first = self.offset[seq] + start
    return mean_velocity(self.position, self.t, first, first + window)

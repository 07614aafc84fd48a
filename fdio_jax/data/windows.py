"""Features, targets and window indexing of one prepared sequence.

Index convention (RoNIN's): a window starting at sample s covers samples s .. s + window - 1 of the
features, and its target is the mean velocity (pos[s + window] - pos[s]) / (t[s + window] - t[s]),
so s + window must be a valid index: starts run 0, stride, ... up to N - 1 - window.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fdio_jax.data import frames
from fdio_jax.data.record import WINDOW, SequenceRecord
from fdio_jax.errors import DataError


@dataclasses.dataclass(frozen=True, eq=False)
class PreparedSequence:
  """A sequence ready for windowing.

  Attributes:
    name: the record's name.
    t: (N,) float64 s at 200 Hz.
    features: (N, 6) float32 [gyro_world rad/s, acc_world m/s^2] in the attitude frame (z up).
    position: (N, 2) float64 m, ground-truth xy expressed in the features' frame.
    alignment_residual: RMS angle (deg) left by the Vicon -> attitude alignment (OxIOD), else None.
  """

  name: str
  t: np.ndarray
  features: np.ndarray
  position: np.ndarray
  alignment_residual: float | None = None


def prepare(record: SequenceRecord) -> PreparedSequence:
  """Rotate the IMU into the attitude frame and express the ground truth in that frame.

  Records with ``meta["gt_frame"] == "vicon"`` (OxIOD) go through `frames.align_vicon`; the others
  already have their ground truth in the orientation's world frame (the readers align it at the
  start, as the peers do).

  Raises:
    DataError: if the record has no ground-truth position (nothing to train or evaluate against).
  """
  if record.gt_position is None:
    raise DataError(record.meta.get("path", record.name), "gt_position",
                    "missing: the sequence has no ground truth to make targets from")
  features = frames.world_features(record)
  residual = None
  if record.meta.get("gt_frame") == "vicon":
    alignment = frames.align_vicon(record)
    position, residual = alignment.position_xy, alignment.residual_deg
  else:
    position = record.gt_position[:, :2].copy()
  return PreparedSequence(name=record.name, t=record.t, features=features, position=position,
                          alignment_residual=residual)


def window_starts(num_samples: int, *, window: int = WINDOW, stride: int = 10) -> np.ndarray:
  """(W,) int64 starts 0, stride, ... <= num_samples - 1 - window (so s + window indexes a sample)."""
  return np.arange(0, max(num_samples - window, 0), stride, dtype=np.int64)


def window_targets(seq: PreparedSequence, starts: np.ndarray, *, window: int = WINDOW) -> np.ndarray:
  """(W, 2) float32 m/s: (pos[s + window] - pos[s]) / (t[s + window] - t[s]) for each start s."""
  starts = np.asarray(starts, np.int64)
  end = starts + window
  if len(starts) and (starts.min() < 0 or end.max() >= len(seq.t)):
    raise ValueError(f"starts must lie in [0, {len(seq.t) - 1 - window}], got "
                     f"[{starts.min()}, {starts.max()}]")
  dt = seq.t[end] - seq.t[starts]
  return ((seq.position[end] - seq.position[starts]) / dt[:, None]).astype(np.float32)

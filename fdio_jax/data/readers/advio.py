"""ADVIO: the iPhone's files and the ground truth of ``advio-NN/{iphone,ground-truth}/*.csv``.

ADVIO (Cortes, Solin, Rahtu, Kannala, ECCV 2018): a hand-held rig walked through a mall, a metro
station, offices and outdoors. Files are headerless CSVs whose first column is time in s:
``iphone/gyro.csv`` (100 Hz: t, wx, wy, wz rad/s, iOS device axes), ``iphone/accelerometer.csv``
(about 102 Hz, its own clock: t, ax, ay, az m/s^2), ``iphone/arkit.csv`` (60 Hz: t, px, py, pz m,
qw, qx, qy, qz: ARKit's camera pose, y up) and ``ground-truth/pose.csv`` (100 Hz, the same columns,
y up). Sequence names are the folders', ``advio-NN``.

Conventions (docs/advio.md says how each was measured and which test confirms it):
1. ARKit's and the ground truth's times run ahead of the IMU's by ``arkit.csv``'s first time
   stamp: it is subtracted from both.
2. The accelerometer is interpolated onto the gyro's clock.
3. The per-batch additive biases of ADVIO's calibration notes (`BIASES`) are subtracted.
4. ARKit's quaternion rotates the camera frame into a world W; camera = `DEVICE_TO_CAMERA` device.
   W is levelled with the mean specific force and turned by the yaw that maps it onto ARKit's
   position frame made z-up (rotated specific force minus gravity against the second derivative
   of ARKit's positions, both low-passed at `YAW_FIT_CUTOFF_HZ`): that rotation is the record's
   `orientation` (the only orientation source: ADVIO's ground-truth orientation fits
   the gyro under no component order, inversion or mirror) and its frame the features' frame.
5. The ground-truth positions are mirrored: z is negated, then (x, y, z) -> (x, -z, y) (y-up ->
   z-up). They are `gt_position`, the reference every score is against; `gt_orientation` is None.
6. The record covers the span where every stream is valid: from `START_MARGIN_S` after ARKit's
   positions stop being exactly (0, 0, 0) to `END_MARGIN_S` before the first stream ends.

The record's `frame_position` is the training targets' track in the features' frame (`TARGET`):
ARKit's own positions (z up), chosen by measurement (benchmarks/advio_targets.py, docs/advio.md).

Walks that break these conventions are refused by name with `ExcludedSequence` (`EXCLUSIONS`):
ARKit's orientation lost (the mean rotated specific force far below gravity) or ARKit's positions
failing against the ground truth (a large residual of their 2-D fit).
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
from scipy.signal import butter, savgol_filter, sosfiltfilt
from scipy.spatial.transform import Rotation

from fdio_jax.data import world_frame
from fdio_jax.data.readers._io import read_csv, require_file
from fdio_jax.data.record import (
  RATE_HZ,
  SequenceRecord,
  as_wxyz,
  check_finite,
  check_quaternions,
  check_times,
  resample,
  rotations,
)
from fdio_jax.errors import DataError, ExcludedSequence

FORMAT = "advio"
# Additive biases of ADVIO's calibration notes, per batch of walks: (first walk, last walk,
# accelerometer m/s^2, gyro rad/s), subtracted from the device-axis readings.
BIASES = (
  (1, 12, (0.0407, -0.0623, 0.1017), (-0.0067, 0.0070, -0.0065)),
  (13, 17, (0.0415, -0.0617, 0.1008), (-0.0065, 0.0055, -0.0064)),
  (18, 19, (0.0393, -0.0635, 0.1024), (-0.0069, 0.0062, -0.0067)),
  (20, 23, (0.0405, -0.0620, 0.1012), (-0.0066, 0.0065, -0.0063)),
)
# camera = M device (ADVIO's iPhone camera axes against iOS's device axes): with it, ARKit's
# orientation increments over 0.1 s match the gyro to 0.008-0.013 rad/s (median) on advio-01, 08,
# 18 and 20 (tests/test_data_advio.py), 0.058 on advio-23, whose tracking was lost.
DEVICE_TO_CAMERA = Rotation.from_matrix([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
# y-up -> z-up, a proper rotation: (x, y, z) -> (x, -z, y).
Y_UP_TO_Z_UP = Rotation.from_matrix([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
# ARKit's positions are exactly (0, 0, 0) until tracking starts (3.9-4.5 s into every walk): the
# record starts a second after that, and ends half a second before the first stream does, so that
# every stream is interpolated, never extrapolated.
START_MARGIN_S = 1.0
END_MARGIN_S = 0.5
# Low-pass (Hz) of both sides of the yaw fit between ARKit's orientation and its positions: well
# above walking's path-scale dynamics, below the step frequency, where the double derivative of
# ARKit's positions is noise.
YAW_FIT_CUTOFF_HZ = 2.0
# The heading between ARKit's track and the ground truth: one yaw over this first span.
HEADING_FIT_S = 60.0
_COLUMNS = {"gyro.csv": 4, "accelerometer.csv": 4, "arkit.csv": 8, "pose.csv": 8}


# Exclusions (docs/advio.md), measured on the 16 shared walks:
# - |mean specific force| rotated by ARKit's orientation, m/s^2: 9.77-9.88 on 15 walks, 4.89 on
#   advio-23, whose ARKit tracking was lost (a wrong orientation averages gravity away).
MIN_VERTICAL_FORCE = 9.3
# - the correlation of ARKit's 1 s window-velocity changes with those of the rotated specific
#   force (`imu_agreement`): 0.49-0.97 on 14 walks, 0.12 on advio-04 (ARKit's positions fail on
#   the escalator) and 0.06 on advio-23. Where it is low, ARKit's track, the training target, is
#   not the walk the IMU felt.
MIN_ARKIT_AGREEMENT = 0.3


@dataclasses.dataclass(frozen=True)
class Checks:
  """What `measure` saw on a walk beside its record: the values the exclusions are tested on.

  Attributes:
    vertical_force: m/s^2, |mean specific force| rotated by ARKit's orientation: gravity where the
      orientation holds (`MIN_VERTICAL_FORCE`).
    arkit_agreement: `imu_agreement` of ARKit's track (`MIN_ARKIT_AGREEMENT`).
    heading_yaw: rad, the one yaw of the rigid 2-D fit of ARKit's track onto the ground truth over
      the first `HEADING_FIT_S`: v_ground_truth = Rz(heading_yaw) v_features.
  """

  vertical_force: float
  arkit_agreement: float
  heading_yaw: float

  def exclusion(self) -> str | None:
    """Why the walk breaks the conventions, or None where it keeps them."""
    if self.vertical_force < MIN_VERTICAL_FORCE:
      return (
        f"ARKit's orientation is lost: the mean specific force it rotates is "
        f"{self.vertical_force:.2f} m/s^2, not gravity (at least {MIN_VERTICAL_FORCE} needed)"
      )
    if self.arkit_agreement < MIN_ARKIT_AGREEMENT:
      return (
        f"ARKit's positions fail: their 1 s velocity changes correlate with the rotated specific "
        f"force at {self.arkit_agreement:.2f} (at least {MIN_ARKIT_AGREEMENT} needed)"
      )
    return None


def discover(root: pathlib.Path) -> list[str]:
  """Names ``advio-NN`` of every folder under root holding ``iphone/gyro.csv``."""
  return sorted(p.parent.parent.name for p in pathlib.Path(root).glob("*/iphone/gyro.csv"))


def paths(root: pathlib.Path, name: str) -> dict[str, pathlib.Path]:
  """The files of a walk by stream: gyro, accelerometer, arkit, pose."""
  folder = pathlib.Path(root) / name
  return {
    "gyro": folder / "iphone" / "gyro.csv",
    "accelerometer": folder / "iphone" / "accelerometer.csv",
    "arkit": folder / "iphone" / "arkit.csv",
    "pose": folder / "ground-truth" / "pose.csv",
  }


def walk_number(name: str) -> int:
  """NN of ``advio-NN``; other names raise `DataError`."""
  prefix, _, number = name.rpartition("-")
  if prefix != "advio" or not number.isdigit():
    raise DataError(name, "name", "not an ADVIO walk name (advio-NN)")
  return int(number)


def biases(name: str) -> tuple[np.ndarray, np.ndarray]:
  """(accelerometer m/s^2, gyro rad/s) biases (3,) of a walk's batch (`BIASES`)."""
  n = walk_number(name)
  for first, last, acc, gyro in BIASES:
    if first <= n <= last:
      return np.asarray(acc), np.asarray(gyro)
  raise DataError(name, "name", f"walk {n} is in no calibration batch of ADVIO (1-23)")


def _table(path: pathlib.Path, field: str) -> tuple[np.ndarray, np.ndarray]:
  """(t (M,) s, values (M, k)) of one headerless ADVIO CSV, checked for width and finiteness."""
  require_file(path)
  _, data = read_csv(path, header=False)
  width = _COLUMNS[path.name]
  if data.shape[1] != width:
    raise DataError(path, "columns", f"expected {width} columns, got {data.shape[1]}")
  check_times(path, "t", data[:, 0])
  check_finite(path, field, data[:, 1:])
  return data[:, 0], data[:, 1:]


def lowpass(x: np.ndarray, rate: float, cutoff: float = YAW_FIT_CUTOFF_HZ) -> np.ndarray:
  """(N, k) signal at rate Hz low-passed at cutoff Hz (4th-order Butterworth, zero phase)."""
  return sosfiltfilt(butter(4, cutoff, fs=rate, output="sos"), x, axis=0)


def second_derivative(p: np.ndarray, rate: float) -> np.ndarray:
  """(N, 3) m/s^2 of positions (N, 3) m at rate Hz (Savitzky-Golay over 0.5 s, cubic)."""
  return savgol_filter(p, int(0.5 * rate) | 1, 3, deriv=2, delta=1.0 / rate, axis=0)


def imu_agreement(track_xy: np.ndarray, world_force: np.ndarray, t: np.ndarray) -> float:
  """How well a track's 1 s window-velocity changes agree with what the IMU felt.

  The correlation (x and y pooled) of its `world_frame.velocity_changes` with those of
  `world_frame.felt_track`.

  Args:
    track_xy: (N, 2) m in the features' frame. world_force: (N, 3) m/s^2, the specific force
      rotated into that frame (z up). t: (N,) s at 200 Hz.
  """
  felt = world_frame.velocity_changes(world_frame.felt_track(world_force, t))
  changes = world_frame.velocity_changes(track_xy)
  return float(np.corrcoef(changes.ravel(), felt.ravel())[0, 1])


def measure(root: pathlib.Path, name: str, *, fmt: str = FORMAT) -> tuple[SequenceRecord, Checks]:
  """Read one walk with every convention applied -> (200 Hz `SequenceRecord`, `Checks`).

  The walks that break them are not refused (`read` does).
  """
  files = paths(root, name)
  acc_bias, gyro_bias = biases(name)
  t_gyro, gyro = _table(files["gyro"], "gyro")
  t_acc, acc = _table(files["accelerometer"], "acc")
  t_ark, ark = _table(files["arkit"], "pose")
  t_gt, gt = _table(files["pose"], "pose")
  offset = t_ark[0]
  t_ark, t_gt = t_ark - offset, t_gt - offset
  tracking = np.nonzero((ark[:, :3] != 0).any(axis=1))[0]
  if not len(tracking):
    raise DataError(files["arkit"], "position", "ARKit never tracks (every row is (0, 0, 0))")
  start = max(t_ark[tracking[0]] + START_MARGIN_S, t_gyro[0], t_acc[0], t_gt[0])
  end = min(t_gyro[-1], t_acc[-1], t_ark[-1], t_gt[-1]) - END_MARGIN_S
  rows = (t_gyro >= start) & (t_gyro <= end)
  if rows.sum() < 2:
    raise DataError(files["gyro"], "t", f"no gyro rows in the valid span {start:.3f}-{end:.3f} s")
  acc_on_gyro = np.stack([np.interp(t_gyro, t_acc, acc[:, j]) for j in range(3)], axis=1)
  t, imu, info = resample(
    files["gyro"],
    t_gyro[rows],
    {"gyro": gyro[rows] - gyro_bias, "acc": acc_on_gyro[rows] - acc_bias},
    {},
    time_field="t",
  )
  _, arkit, _ = resample(
    files["arkit"],
    t_ark,
    {"position": ark[:, :3]},
    {"orientation": check_quaternions(files["arkit"], "orientation", ark[:, 3:])},
    time_field="t",
    grid=t,
  )
  _, truth, _ = resample(files["pose"], t_gt, {"position": gt[:, :3]}, {}, time_field="t", grid=t)
  # camera -> W composed with device -> camera: device -> W.
  device_to_w = rotations(arkit["orientation"]) * DEVICE_TO_CAMERA
  force_w = device_to_w.apply(imu["acc"])
  mean_force = force_w.mean(axis=0)
  level, _ = Rotation.align_vectors([[0.0, 0.0, 1.0]], [mean_force])
  # ARKit's positions, z up: the frame the features are turned onto (its yaw; only xy are targets).
  ark_position = Y_UP_TO_Z_UP.apply(arkit["position"])
  dynamic = lowpass(
    (level * device_to_w).apply(imu["acc"]) - [0.0, 0.0, np.linalg.norm(mean_force)], RATE_HZ
  )
  kinematic = lowpass(second_derivative(ark_position, RATE_HZ), RATE_HZ)
  orientation = (
    world_frame.yaw_rotation(world_frame.yaw_fit(kinematic, dynamic)) * level * device_to_w
  )
  # The mirror: z negated (y up), then y-up -> z-up.
  gt_position = Y_UP_TO_Z_UP.apply(truth["position"] * [1.0, 1.0, -1.0])
  head = t <= t[0] + HEADING_FIT_S
  heading_yaw, _ = world_frame.track_fit(gt_position[head, :2], ark_position[head, :2])
  world_force = orientation.apply(imu["acc"])
  checks = Checks(
    vertical_force=float(np.linalg.norm(mean_force)),
    arkit_agreement=imu_agreement(ark_position[:, :2], world_force, t),
    heading_yaw=heading_yaw,
  )
  record = SequenceRecord(
    name=name,
    t=t,
    gyro=imu["gyro"],
    acc=imu["acc"],
    orientation=as_wxyz(orientation),
    gt_position=gt_position,
    frame_position=ark_position,
    meta={
      "path": str(files["gyro"]),
      "gt_path": str(files["pose"]),
      "format": fmt,
      "gt_frame": "own",
      # What `fdio data check` reports per walk beside its summary.
      "convention_checks": {
        "clock_offset_s": float(offset),
        "specific_force_mps2": checks.vertical_force,
        "arkit_imu_agreement": checks.arkit_agreement,
        "heading_yaw_deg": float(np.degrees(heading_yaw)),
      },
      **info,
    },
  )
  return record, checks


def read(root: pathlib.Path, name: str, *, fmt: str = FORMAT) -> SequenceRecord:
  """Read one ADVIO walk -> 200 Hz `SequenceRecord` (module docstring).

  Raises `ExcludedSequence` for a walk that breaks the conventions (`Checks.exclusion`).
  """
  record, checks = measure(root, name, fmt=fmt)
  reason = checks.exclusion()
  if reason is not None:
    raise ExcludedSequence(paths(root, name)["arkit"], name, reason)
  return record

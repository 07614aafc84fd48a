"""OxIOD: the official layout ``<group>/<dataN>/syn/imuK.csv`` + ``viK.csv`` (Chen et al., 2018).

Both files have no header and the same number of rows, synchronised row by row at 100 Hz. The time
column is truncated in circulating copies, so rows are indexed: t = row / 100 s.

- imu columns: time, attitude roll, pitch, yaw (rad), rotation_rate xyz (rad/s), gravity xyz (G),
  user_acc xyz (G), magnetic_field xyz (uT).
- vi columns: time, frame counter, Vicon translation xyz (m), Vicon quaternion (x, y, z, w).

Conventions (measured on the data): the attitude is CoreMotion's, the intrinsic rotation
Z(yaw) X(pitch) Y(roll), body -> a z-up world whose yaw is arbitrary; CoreMotion's acceleration
sign is opposite to Android's, so specific force = -9.81 * (gravity + user_acc) m/s^2. The Vicon
pose is that of a marker body in the Vicon frame: `frames.align_vicon` expresses it in the attitude
frame. Sequence names are ``<group>/<dataN>/<K>``, e.g. ``multi users/user2/4``.
"""

from __future__ import annotations

import pathlib

import numpy as np
from scipy.spatial.transform import Rotation

from fdio_jax.data.readers._io import find_files, read_csv, require_file
from fdio_jax.data.record import GRAVITY, SequenceRecord, as_wxyz, check_quaternions, resample
from fdio_jax.errors import DataError

FORMAT = "oxiod"
SOURCE_RATE_HZ = 100.0
_DATASET_DIR = "Oxford Inertial Tracking Dataset"
# CoreMotion's attitude angles lie in [-pi, pi] (pitch in [-pi/2, pi/2]; the 12 real sequences
# reach 3.1416); beyond it (plus the CSV's rounding) an angle is corrupt, though any angle would
# still make a valid rotation (docs/data_limits.md).
MAX_ANGLE = np.pi + 1e-3


def _base(root: pathlib.Path) -> pathlib.Path:
  """The folder holding the groups: root itself, or the dataset's own top folder inside it."""
  inner = root / _DATASET_DIR
  return inner if inner.is_dir() else root


def discover(root: pathlib.Path) -> list[str]:
  """Names ``<group>/<dataN>/<K>`` of every syn/imuK.csv under root."""
  base = _base(root)
  names = []
  for p in find_files(base, "syn/imu*.csv"):
    k = p.stem[3:]
    if k.isdigit():
      names.append(f"{p.parent.parent.relative_to(base).as_posix()}/{k}")
  return sorted(names)


def paths(root: pathlib.Path, name: str) -> tuple[pathlib.Path, pathlib.Path]:
  """(imuK.csv, viK.csv) of a sequence name."""
  folder, _, k = name.rpartition("/")
  syn = _base(root) / folder / "syn"
  return syn / f"imu{k}.csv", syn / f"vi{k}.csv"


def read(root: pathlib.Path, name: str, *, fmt: str = FORMAT) -> SequenceRecord:
  """Read one OxIOD sequence -> 200 Hz `SequenceRecord` with the Vicon pose as ground truth."""
  imu_path, vi_path = paths(root, name)
  require_file(imu_path)
  require_file(vi_path)
  _, imu = read_csv(imu_path, header=False)
  _, vi = read_csv(vi_path, header=False)
  if imu.shape[1] != 16:
    raise DataError(imu_path, "columns", f"expected 16 columns, got {imu.shape[1]}")
  if vi.shape[1] != 9:
    raise DataError(vi_path, "columns", f"expected 9 columns, got {vi.shape[1]}")
  if len(imu) != len(vi):
    raise DataError(vi_path, "rows", f"{len(vi)} rows but {imu_path.name} has {len(imu)}")
  t = np.arange(len(imu)) / SOURCE_RATE_HZ
  for field, cols, data, path in (
    ("attitude", slice(1, 4), imu, imu_path),
    ("rotation_rate", slice(4, 7), imu, imu_path),
    ("gravity+user_acc", slice(7, 13), imu, imu_path),
    ("vicon_translation", slice(2, 5), vi, vi_path),
    ("vicon_rotation", slice(5, 9), vi, vi_path),
  ):
    bad = ~np.isfinite(data[:, cols]).all(axis=1)
    if bad.any():
      raise DataError(
        path, field, f"{int(bad.sum())} non-finite rows (first at line {int(np.argmax(bad)) + 1})"
      )
  wrapped = np.abs(imu[:, 1:4]) > MAX_ANGLE
  if wrapped.any():
    i = int(np.nonzero(wrapped.any(axis=1))[0][0])
    raise DataError(
      imu_path,
      "attitude",
      f"{int(wrapped.any(axis=1).sum())} rows with an angle beyond +-pi rad, which CoreMotion "
      f"never reports (first at line {i + 1}: {imu[i, 1:4].tolist()})",
    )
  roll, pitch, yaw = imu[:, 1], imu[:, 2], imu[:, 3]
  attitude = as_wxyz(Rotation.from_euler("ZXY", np.stack([yaw, pitch, roll], axis=1)))
  acc = -GRAVITY * (imu[:, 7:10] + imu[:, 10:13])
  vicon_q = check_quaternions(vi_path, "vicon_rotation", vi[:, [8, 5, 6, 7]])  # xyzw -> wxyz
  t_new, out, info = resample(
    imu_path, t, {"rotation_rate": imu[:, 4:7], "acc": acc}, {"attitude": attitude}
  )
  # The Vicon columns on the same rows' times give the same grid; resampled apart so that their
  # errors name their own file.
  _, vicon, vicon_info = resample(
    vi_path,
    t,
    {"vicon_translation": vi[:, 2:5]},
    {"vicon_rotation": vicon_q},
    position="vicon_translation",
  )
  out.update(vicon)
  for key in ("gt_dropouts_interpolated", "gt_dropout_max_s"):
    info[key] = vicon_info[key]
  return SequenceRecord(
    name=name,
    t=t_new,
    gyro=out["rotation_rate"],
    acc=out["acc"],
    orientation=out["attitude"],
    gt_position=out["vicon_translation"],
    gt_orientation=out["vicon_rotation"],
    meta={
      "path": str(imu_path),
      "gt_path": str(vi_path),
      "format": fmt,
      "gt_frame": "vicon",
      "gt_orientation_body": "vicon marker (fixed unknown rotation from the IMU axes)",
      **info,
    },
  )

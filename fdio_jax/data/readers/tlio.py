"""TLIO: one folder per sequence with ``imu0_resampled.npy`` + ``imu0_resampled_description.json``.

The array is (N, 17) at 200 Hz: ts_us, gyr xyz (rad/s, body, bias-compensated), acc xyz (m/s^2,
body, gravity included), q (x, y, z, w) body -> world of the filter, t xyz (m, world),
vel xyz (m/s). TLIO rotates the IMU into the world with that q, so it is both orientation source
and ground truth. The description json must exist (it is how TLIO's layout is recognised); if it
gives ``num_rows`` it must match the array.
"""

from __future__ import annotations

import pathlib

import numpy as np

from fdio_jax.data.readers._io import NUMERIC_KINDS, find_files, json_field, read_json, require_file
from fdio_jax.data.record import SequenceRecord, check_quaternions, resample
from fdio_jax.errors import DataError

FORMAT = "tlio"
DATA_FILE = "imu0_resampled.npy"
DESCRIPTION_FILE = "imu0_resampled_description.json"
NUM_COLUMNS = 17


def discover(root: pathlib.Path) -> list[str]:
  """Names (folders relative to root) of every folder holding imu0_resampled.npy."""
  return sorted(p.parent.relative_to(root).as_posix() for p in find_files(root, DATA_FILE))


def read(root: pathlib.Path, name: str, *, fmt: str = FORMAT) -> SequenceRecord:
  """Read ``root/name/imu0_resampled.npy`` -> 200 Hz `SequenceRecord`."""
  path = require_file(root / name / DATA_FILE)
  desc_path = root / name / DESCRIPTION_FILE
  desc = read_json(desc_path)
  try:
    data = np.load(path, allow_pickle=False)
  except (ValueError, OSError, EOFError) as e:
    raise DataError(path, "npy", f"unreadable ({e})") from None
  if not isinstance(data, np.ndarray):  # a zip archive of arrays (.npz) loads as a mapping
    raise DataError(path, "npy", f"not one array but {type(data).__name__}")
  if data.dtype.kind not in NUMERIC_KINDS:
    raise DataError(path, "npy", f"not numeric (dtype {data.dtype})")
  if data.ndim != 2 or data.shape[1] != NUM_COLUMNS:
    raise DataError(path, "columns", f"expected shape (N, {NUM_COLUMNS}), got {data.shape}")
  if "num_rows" in desc and json_field(desc_path, desc, "num_rows") != len(data):
    raise DataError(desc_path, "num_rows", f"{desc['num_rows']} but the array has {len(data)} rows")
  data = data.astype(np.float64)
  q = check_quaternions(path, "q", data[:, [10, 7, 8, 9]])  # xyzw -> wxyz
  t_new, out, info = resample(
    path,
    data[:, 0] * 1e-6,
    {"gyr": data[:, 1:4], "acc": data[:, 4:7], "t": data[:, 11:14]},
    {"q": q},
    time_field="ts_us",
    position="t",
  )
  return SequenceRecord(
    name=name,
    t=t_new,
    gyro=out["gyr"],
    acc=out["acc"],
    orientation=out["q"],
    gt_position=out["t"],
    gt_orientation=out["q"],
    meta={"path": str(path), "format": fmt, "gt_frame": "orientation", **info},
  )

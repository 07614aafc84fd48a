"""RNIN-VIO: one folder per sequence with ``SenseINS.csv`` (public code zju3dv/rnin-vio).

Headed CSV; columns used: ``time`` or ``times`` (s), gyro_x..z (rad/s), acce_x..z (m/s^2, gravity
included), gt_q_w..z (body -> world), gt_p_x..z (m). RNIN rotates the IMU into the world frame with
the ground-truth orientation, so gt_q is both the orientation source and the ground truth here; the
VIO columns (vio_q, vio_p, vio biases) are not used. RNIN resamples to 100 Hz; FDIO's contract is
200 Hz, so this reader resamples to 200 Hz like every other.
"""

from __future__ import annotations

import pathlib

from fdio_jax.data.readers._io import csv_columns, find_files, read_csv
from fdio_jax.data.record import SequenceRecord, check_quaternions, resample
from fdio_jax.errors import DataError

FORMAT = "rnin"
DATA_FILE = "SenseINS.csv"


def discover(root: pathlib.Path) -> list[str]:
  """Names (folders relative to root) of every folder holding SenseINS.csv."""
  return sorted(p.parent.relative_to(root).as_posix() for p in find_files(root, DATA_FILE))


def read(root: pathlib.Path, name: str, *, fmt: str = FORMAT) -> SequenceRecord:
  """Read ``root/name/SenseINS.csv`` -> 200 Hz `SequenceRecord`."""
  path = root / name / DATA_FILE
  names, data = read_csv(path, header=True)
  time_col = next((c for c in ("times", "time") if c in names), None)
  if time_col is None:
    raise DataError(path, "time", "missing column (expected 'time' or 'times')")
  t = csv_columns(path, names, data, [time_col])[:, 0]
  gyro = csv_columns(path, names, data, [f"gyro_{a}" for a in "xyz"])
  acc = csv_columns(path, names, data, [f"acce_{a}" for a in "xyz"])
  q = check_quaternions(path, "gt_q", csv_columns(path, names, data, [f"gt_q_{a}" for a in "wxyz"]))
  pos = csv_columns(path, names, data, [f"gt_p_{a}" for a in "xyz"])
  t_new, out, info = resample(
    path,
    t,
    {"gyro": gyro, "acce": acc, "gt_p": pos},
    {"gt_q": q},
    time_field=time_col,
    position="gt_p",
  )
  return SequenceRecord(
    name=name,
    t=t_new,
    gyro=out["gyro"],
    acc=out["acce"],
    orientation=out["gt_q"],
    gt_position=out["gt_p"],
    gt_orientation=out["gt_q"],
    meta={"path": str(path), "format": fmt, "gt_frame": "orientation", **info},
  )

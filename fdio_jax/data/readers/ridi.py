"""RIDI: one folder per sequence with ``processed/data.csv`` at 200 Hz (Yan et al., ECCV 2018).

Headed CSV; columns used: time (ns), gyro_x..z (rad/s), acce_x..z (m/s^2, gravity included),
pos_x..z (m), ori_w..z (Tango orientation), rv_w..z (rotation vector). Other columns (a leading
pandas index, linacce, grav, magnet) are ignored. Preprocessing as RoNIN's RIDI loader: the rotation
vector aligned to the Tango frame at the first sample, init = ori[0] * rv[0]^-1, orientation =
init * rv.
"""

from __future__ import annotations

import pathlib

from fdio_jax.data.readers._io import csv_columns, find_files, read_csv
from fdio_jax.data.record import SequenceRecord, as_wxyz, check_quaternions, resample, rotations

FORMAT = "ridi"
DATA_FILE = "processed/data.csv"


def _cols(prefix: str, axes: str) -> list[str]:
  return [f"{prefix}_{a}" for a in axes]


def discover(root: pathlib.Path) -> list[str]:
  """Names (folders relative to root) of every folder holding processed/data.csv."""
  return sorted(p.parent.parent.relative_to(root).as_posix() for p in find_files(root, DATA_FILE))


def read(root: pathlib.Path, name: str, *, fmt: str = FORMAT) -> SequenceRecord:
  """Read ``root/name/processed/data.csv`` -> 200 Hz `SequenceRecord`."""
  path = root / name / DATA_FILE
  names, data = read_csv(path, header=True)
  t = csv_columns(path, names, data, ["time"])[:, 0] * 1e-9
  gyro = csv_columns(path, names, data, _cols("gyro", "xyz"))
  acc = csv_columns(path, names, data, _cols("acce", "xyz"))
  pos = csv_columns(path, names, data, _cols("pos", "xyz"))
  ori = check_quaternions(path, "ori", csv_columns(path, names, data, _cols("ori", "wxyz")))
  rv = check_quaternions(path, "rv", csv_columns(path, names, data, _cols("rv", "wxyz")))
  init = rotations(ori[:1]) * rotations(rv[:1]).inv()
  t_new, out, info = resample(
    path,
    t,
    {"gyro": gyro, "acce": acc, "pos": pos},
    {"rv": as_wxyz(init * rotations(rv)), "ori": ori},
    position="pos",
  )
  return SequenceRecord(
    name=name,
    t=t_new,
    gyro=out["gyro"],
    acc=out["acce"],
    orientation=out["rv"],
    gt_position=out["pos"],
    gt_orientation=out["ori"],
    meta={"path": str(path), "format": fmt, "gt_frame": "orientation", **info},
  )

"""A real OxIOD walk as a user's CSV recording, and the convention mistakes users make with one.

`base_record` is a shared OxIOD walk (its first `SECONDS`) with its Vicon track turned into the
attitude's frame, as the plain CSV format wants it; `VARIANTS` maps each mistake of
docs/data_limits.md's "Recording checks" table to a function making it from that record.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fdio_jax.data.readers import reader
from fdio_jax.data.record import GRAVITY, SequenceRecord
from fdio_jax.data.windows import prepare

WALK = "handheld/data1/2"
SECONDS = 60.0


def base_record(oxiod_root) -> SequenceRecord:
  """The walk's first `SECONDS` at 200 Hz, ground truth in the attitude's frame (plain CSV's)."""
  record = reader("oxiod").read(oxiod_root, WALK, fmt="oxiod")
  frame = prepare(record).frame_position
  n = int(SECONDS * 200)
  gt = np.concatenate([frame[:n], record.gt_position[:n, 2:]], axis=1)
  return SequenceRecord(
    name="walk",
    t=record.t[:n] - record.t[0],
    gyro=record.gyro[:n],
    acc=record.acc[:n],
    orientation=record.orientation[:n],
    gt_position=gt - gt[0],
    meta={"gt_frame": "orientation"},
  )


def _replace(record, **fields):
  return dataclasses.replace(record, **fields)


def _subsampled(record, rate):
  """The IMU sampled at rate Hz, then linearly interpolated back onto the 200 Hz grid."""
  step = int(round(200 / rate))
  keep = np.arange(0, len(record.t), step)
  interp = {
    name: np.stack(
      [np.interp(record.t, record.t[keep], getattr(record, name)[keep, j]) for j in range(3)], 1
    )
    for name in ("acc", "gyro")
  }
  return _replace(record, **interp)


def _gaps(record):
  """Every 3 s, 0.4-0.45 s of rows missing (a logger that stalls)."""
  drop = np.zeros(len(record.t), bool)
  for i, start in enumerate(range(200, len(record.t) - 200, 600)):
    drop[start : start + 80 + (i % 2) * 9] = True
  return {"keep": ~drop}


def _dropouts(record):
  """Every 5 s, 0.3 s of the ground truth reported as (0, 0, 0)."""
  gt = record.gt_position.copy()
  for start in range(300, len(gt) - 300, 1000):
    gt[start : start + 60] = 0.0
  return _replace(record, gt_position=gt)


# name -> (record -> record, or a dict of rows to keep, for `write_variant`).
VARIANTS = {
  "acc in g": lambda r: _replace(r, acc=r.acc / GRAVITY),
  "acc in iOS's sign": lambda r: _replace(r, acc=-r.acc),
  "gyro and acc columns swapped": lambda r: _replace(r, acc=r.gyro, gyro=r.acc),
  "quaternion x, y, z, w": lambda r: _replace(r, orientation=r.orientation[:, [1, 2, 3, 0]]),
  "quaternion conjugate": lambda r: _replace(r, orientation=r.orientation * [1, -1, -1, -1]),
  "quaternion identity": lambda r: _replace(
    r, orientation=np.tile([1.0, 0.0, 0.0, 0.0], (len(r.t), 1))
  ),
  "time in deciseconds": lambda r: _replace(r, t=r.t * 10),
  "imu at 10 Hz": lambda r: _subsampled(r, 10),
  "imu at 2.5 Hz": lambda r: _subsampled(r, 2.5),
  "gyro zero": lambda r: _replace(r, gyro=np.zeros_like(r.gyro)),
  "acc frozen": lambda r: _replace(r, acc=np.tile(r.acc[0], (len(r.t), 1))),
  "gaps of 0.4 s": _gaps,
  "truth mirrored": lambda r: _replace(r, gt_position=r.gt_position[:, [1, 0, 2]]),
  "truth turned 90 deg": lambda r: _replace(
    r, gt_position=np.stack([-r.gt_position[:, 1], r.gt_position[:, 0], r.gt_position[:, 2]], 1)
  ),
  "truth scaled x10": lambda r: _replace(r, gt_position=r.gt_position * 10),
  "truth standing still": lambda r: _replace(r, gt_position=np.zeros_like(r.gt_position) + 1.0),
  "truth with 0.3 s dropouts": _dropouts,
}


def write_variant(path, record, name, *, truth=True):
  """Write `VARIANTS[name]` of record as a plain CSV at path; returns path."""
  from fdio_jax.data.readers import plain_csv

  made = VARIANTS[name](record)
  if isinstance(made, dict):
    keep = made["keep"]
    made = dataclasses.replace(record)
    lines = plain_csv.write(path, record, truth=truth).read_text().splitlines()
    path.write_text("\n".join([lines[0], *np.asarray(lines[1:])[keep]]) + "\n")
    return path
  return plain_csv.write(path, made, truth=truth)

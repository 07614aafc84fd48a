"""A plain CSV per sequence, for a user's own phone recordings (docs/recording_format.md).

Layout: ``root/**/NAME.csv``, one file per sequence; the name is the file's path relative to root
without ``.csv`` (posix), e.g. ``walks/2024-05-01``. One header line, comma-separated, columns in
any order:

- ``time_s``: s on any clock, strictly increasing, any rate (resampled to 200 Hz by
  `record.resample`);
- ``gyro_x, gyro_y, gyro_z``: rad/s, device (body) frame;
- ``acc_x, acc_y, acc_z``: m/s^2, device frame, specific force with gravity included in Android's
  sign (a device at rest reads about +9.81 along world up);
- ``ori_w, ori_x, ori_y, ori_z``: unit quaternion (w, x, y, z) rotating device -> a z-up world frame
  whose yaw is arbitrary (game rotation vector, CoreMotion attitude);
- optional ``gt_x, gt_y`` (both or neither) and ``gt_z`` (0 if absent, noted in ``meta["gt_z"]``):
  ground-truth position in m in the orientation's world frame (``meta["gt_frame"] ==
  "orientation"``).

Any other column is refused, so that a misspelt optional column cannot silently drop the ground
truth.
"""

from __future__ import annotations

import collections
import pathlib

import numpy as np

from fdio_jax.data.readers._io import csv_columns, find_files, read_csv
from fdio_jax.data.record import SequenceRecord, resample
from fdio_jax.errors import DataError

FORMAT = "csv"
SUFFIX = ".csv"
TIME = "time_s"
GYRO = ("gyro_x", "gyro_y", "gyro_z")
ACC = ("acc_x", "acc_y", "acc_z")
ORIENTATION = ("ori_w", "ori_x", "ori_y", "ori_z")
TRUTH = ("gt_x", "gt_y", "gt_z")
REQUIRED = (TIME, *GYRO, *ACC, *ORIENTATION)
COLUMNS = (*REQUIRED, *TRUTH)
# meta["gt_z"] of a file with gt_x, gt_y and no gt_z; `write` then leaves gt_z out again.
GT_Z_ABSENT = "absent from the file; set to 0"


def discover(root: pathlib.Path) -> list[str]:
  """Names (paths relative to root without ``.csv``, posix) of every ``*.csv`` file under root."""
  # removesuffix, not with_suffix: a file named ".csv" has no suffix to pathlib (a dotfile).
  return sorted(
    p.relative_to(root).as_posix().removesuffix(SUFFIX) for p in find_files(root, f"*{SUFFIX}")
  )


def path_of(root: pathlib.Path, name: str) -> pathlib.Path:
  """The file of a sequence name: ``root/NAME.csv``."""
  return root / f"{name}{SUFFIX}"


def _header(path: pathlib.Path, names: list[str]) -> None:
  """Refuse a header that does not name each column once with known names.

  `read_csv` has checked that it names as many columns as the rows have.
  """
  repeated = sorted(n for n, c in collections.Counter(names).items() if c > 1)
  if repeated:
    raise DataError(path, ",".join(repeated), "column given more than once")
  unknown = [n for n in names if n not in COLUMNS]
  if unknown:
    raise DataError(
      path,
      ",".join(repr(n) for n in unknown),
      f"unknown column; known: {', '.join(COLUMNS)} (gt_* optional)",
    )
  given = [c for c in TRUTH if c in names]
  if given and not {"gt_x", "gt_y"} <= set(given):
    missing = "gt_y" if "gt_x" in given else "gt_x"
    raise DataError(
      path, missing, f"missing column while {', '.join(given)} is given: ground truth needs both"
    )


def read(root: pathlib.Path, name: str, *, fmt: str = FORMAT) -> SequenceRecord:
  """Read ``root/NAME.csv`` (see module docstring) -> 200 Hz `SequenceRecord`.

  The record: t (N,) s; gyro (N, 3) rad/s and acc (N, 3) m/s^2 in the device frame; orientation
  (N, 4) (w, x, y, z) device -> world; gt_position (N, 3) m in that world frame or None; no
  gt_orientation.

  Raises:
    DataError: naming the file and the field, for a missing file, header or required column, an
      unknown or repeated column, only one of gt_x / gt_y, an unparsable row (its line number),
      non-finite values, non-increasing times, a gap over `record.MAX_GAP_S`, quaternions far from
      unit norm, or fewer samples than one window.
  """
  path = path_of(root, name)
  names, data = read_csv(path, header=True)
  _header(path, names)
  t = csv_columns(path, names, data, [TIME])[:, 0]
  vectors = {
    "gyro": csv_columns(path, names, data, list(GYRO)),
    "acc": csv_columns(path, names, data, list(ACC)),
  }
  meta = {"path": str(path), "format": fmt}
  if "gt_x" in names:
    gt = csv_columns(path, names, data, [c for c in TRUTH if c in names])
    if "gt_z" not in names:
      gt = np.concatenate([gt, np.zeros((len(gt), 1))], axis=1)
      meta["gt_z"] = GT_Z_ABSENT
    vectors["gt"] = gt
    meta["gt_frame"] = "orientation"
  quats = {"ori": csv_columns(path, names, data, list(ORIENTATION))}
  t_new, out, info = resample(
    path, t, vectors, quats, time_field=TIME, position="gt" if "gt" in vectors else None
  )
  return SequenceRecord(
    name=name,
    t=t_new,
    gyro=out["gyro"],
    acc=out["acc"],
    orientation=out["ori"],
    gt_position=out.get("gt"),
    meta={**meta, **info},
  )


def write(path: pathlib.Path, record: SequenceRecord, *, truth: bool = True) -> pathlib.Path:
  """Write a `SequenceRecord` as this format's CSV at path (parents created); returns path.

  One row per sample: time_s (t (N,), s), gyro_x..z (gyro (N, 3), rad/s) and acc_x..z (acc
  (N, 3), m/s^2) in the body frame, ori_w..z (orientation (N, 4), (w, x, y, z), body -> world)
  and, if truth and the record has a ground-truth position, gt_x, gt_y, gt_z (gt_position (N, 3),
  m; gt_z left out where the record was read without one). gt_orientation is not written (the
  format has no column for it). Values are written
  as the shortest decimal that reads back to the same float64, so `read` returns the record's
  arrays exactly (a 200 Hz record maps onto itself).

  Raises:
    DataError: if truth is asked for and the record's ground truth is not in its orientation's
      world frame (``meta["gt_frame"] != "orientation"``, e.g. OxIOD's Vicon track): written as is
      it would be a different frame from the one the columns promise; ``truth=False`` writes the
      IMU only.
  """
  path = pathlib.Path(path)
  header = [TIME, *GYRO, *ACC, *ORIENTATION]
  columns = [record.t[:, None], record.gyro, record.acc, record.orientation]
  if truth and record.gt_position is not None:
    frame = record.meta.get("gt_frame")
    if frame != "orientation":
      where = "an unstated frame" if frame is None else f"the {frame!r} frame"
      raise DataError(
        record.meta.get("path", record.name),
        "gt_frame",
        f"the ground truth is in {where}, not in the orientation's world frame that gt_x, gt_y, "
        "gt_z are defined in; write(..., truth=False) writes the IMU only",
      )
    z_absent = record.meta.get("gt_z") == GT_Z_ABSENT
    header += list(TRUTH[:2] if z_absent else TRUTH)
    columns.append(record.gt_position[:, :2] if z_absent else record.gt_position)
  rows = np.concatenate(columns, axis=1).tolist()
  path.parent.mkdir(parents=True, exist_ok=True)
  with open(path, "w") as f:
    f.write(",".join(header) + "\n")
    f.writelines(",".join(map(repr, row)) + "\n" for row in rows)
  return path

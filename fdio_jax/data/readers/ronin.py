"""RoNIN: one folder per sequence holding ``data.hdf5`` and ``info.json`` (Herath et al., 2020).

Preprocessing as RoNIN's own loader: gyro = synced/gyro_uncalib - imu_init_gyro_bias;
acc = imu_acce_scale * (synced/acce - imu_acce_bias); orientation = game_rv aligned to the Tango
frame at ``start_frame``: init = tango_ori[s] * start_calibration * game_rv[s]^-1,
ori = init * game_rv. Everything before ``start_frame`` is dropped. The Tango pose is then in the
orientation's world frame (up to the game_rv's yaw drift, which the peers accept as it is).
"""

from __future__ import annotations

import pathlib

import h5py
import numpy as np

from fdio_jax.data.readers._io import find_files, h5_dataset, json_field, read_json, require_file
from fdio_jax.data.record import SequenceRecord, as_wxyz, check_quaternions, resample, rotations
from fdio_jax.errors import DataError

FORMAT = "ronin"


def discover(root: pathlib.Path) -> list[str]:
  """Names (folder paths relative to root) of every folder under root holding a data.hdf5."""
  return sorted(p.parent.relative_to(root).as_posix() for p in find_files(root, "data.hdf5"))


def read(root: pathlib.Path, name: str, *, fmt: str = FORMAT) -> SequenceRecord:
  """Read ``root/name/{data.hdf5, info.json}`` -> 200 Hz `SequenceRecord` (see module docstring)."""
  folder = root / name
  h5_path = require_file(folder / "data.hdf5")
  info_path = folder / "info.json"
  info = read_json(info_path)
  try:
    with h5py.File(h5_path, "r") as f:
      t = h5_dataset(h5_path, f, "synced/time", None)
      gyro_uncalib = h5_dataset(h5_path, f, "synced/gyro_uncalib", 3)
      acce = h5_dataset(h5_path, f, "synced/acce", 3)
      game_rv = h5_dataset(h5_path, f, "synced/game_rv", 4)
      has_pose = "pose/tango_pos" in f
      if has_pose:
        pos = h5_dataset(h5_path, f, "pose/tango_pos", 3)
        tango_ori = h5_dataset(h5_path, f, "pose/tango_ori", 4)
  # HDF5's own errors on a damaged file (h5py maps them to these, e.g. RuntimeError "bad symbol
  # table node signature" for a flipped byte in the metadata).
  except (OSError, RuntimeError, KeyError) as e:
    raise DataError(h5_path, "hdf5", f"unreadable ({e})") from None
  n = len(t)
  arrays = {"synced/gyro_uncalib": gyro_uncalib, "synced/acce": acce, "synced/game_rv": game_rv}
  if has_pose:
    arrays.update({"pose/tango_pos": pos, "pose/tango_ori": tango_ori})
  for key, value in arrays.items():
    if len(value) != n:
      raise DataError(h5_path, key, f"{len(value)} rows but synced/time has {n}")
  start_value = json_field(info_path, info, "start_frame", 0)
  if start_value != np.floor(start_value):
    raise DataError(info_path, "start_frame", f"not a whole number: {info['start_frame']!r}")
  start = int(start_value)
  if not 0 <= start < n:
    raise DataError(info_path, "start_frame", f"{start} outside [0, {n})")
  gyro_bias = json_field(info_path, info, "imu_init_gyro_bias", width=3)
  acce_bias = json_field(info_path, info, "imu_acce_bias", width=3)
  acce_scale = json_field(info_path, info, "imu_acce_scale", width=3)
  gyro = gyro_uncalib[start:] - gyro_bias
  acc = acce_scale * (acce[start:] - acce_bias)
  game_rv = check_quaternions(h5_path, "synced/game_rv", game_rv[start:])
  vectors = {"synced/gyro_uncalib": gyro, "synced/acce": acc}
  quats = {}
  if has_pose:
    calib = check_quaternions(
      info_path,
      "start_calibration",
      json_field(info_path, info, "start_calibration", width=4)[None],
    )
    tango_ori = check_quaternions(h5_path, "pose/tango_ori", tango_ori[start:])
    init = rotations(tango_ori[:1]) * rotations(calib) * rotations(game_rv[:1]).inv()
    quats["synced/game_rv"] = as_wxyz(init * rotations(game_rv))
    quats["pose/tango_ori"] = tango_ori
    vectors["pose/tango_pos"] = pos[start:]
  else:
    quats["synced/game_rv"] = game_rv
  t_new, out, rinfo = resample(
    h5_path,
    t[start:],
    vectors,
    quats,
    time_field="synced/time",
    position="pose/tango_pos" if has_pose else None,
  )
  meta = {
    "path": str(h5_path),
    "format": fmt,
    "gt_frame": "orientation",
    **rinfo,
    **{k: info[k] for k in ("device", "walk", "mode_schedule") if k in info},
  }
  return SequenceRecord(
    name=name,
    t=t_new,
    gyro=out["synced/gyro_uncalib"],
    acc=out["synced/acce"],
    orientation=out["synced/game_rv"],
    gt_position=out.get("pose/tango_pos"),
    gt_orientation=out.get("pose/tango_ori"),
    meta=meta,
  )

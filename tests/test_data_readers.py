"""Round trip per format: a simulated walk in each peer's exact layout reads back the same."""

import json
import pathlib

import h5py
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fdio_jax.data import load_sequences, prepare, window_starts, window_targets
from fdio_jax.data.simulate import Walk, kinematics

DURATION_S = 12.0
YAW0 = 0.7  # yaw of the device's own orientation frame against the ground truth's


def _truth(rate: float, device: str = "md"):
  walk = Walk(np.random.default_rng(3), DURATION_S + 1.0)
  t = np.arange(int(DURATION_S * rate)) / rate
  return t, kinematics(getattr(walk, device), t)


def _rot(q_wxyz):
  return Rotation.from_quat(q_wxyz, scalar_first=True)


def _wxyz(r):
  return r.as_quat(scalar_first=True)


def _csv(path, header, columns):
  path.parent.mkdir(parents=True, exist_ok=True)
  data = np.concatenate([np.atleast_2d(c.T).T if c.ndim == 1 else c for c in columns], axis=1)
  lines = [] if header is None else [",".join(header)]
  lines += [",".join(repr(float(v)) for v in row) for row in data]
  path.write_text("\n".join(lines) + "\n")


def write_ronin(root, name, t, k):
  folder = root / name
  folder.mkdir(parents=True)
  bias, acc_bias, scale = np.array([0.01, -0.02, 0.03]), np.array([0.1, 0.2, -0.1]), 1.01
  grv = _wxyz(Rotation.from_euler("z", YAW0) * _rot(k["orientation"]))
  with h5py.File(folder / "data.hdf5", "w") as f:
    f["synced/time"] = t
    f["synced/gyro_uncalib"] = k["gyro"] + bias
    f["synced/acce"] = k["acc"] / scale + acc_bias
    f["synced/game_rv"] = grv
    f["pose/tango_pos"] = k["position"]
    f["pose/tango_ori"] = k["orientation"]
  (folder / "info.json").write_text(
    json.dumps(
      {
        "imu_init_gyro_bias": bias.tolist(),
        "imu_acce_bias": acc_bias.tolist(),
        "imu_acce_scale": [scale] * 3,
        "start_calibration": [1, 0, 0, 0],
        "start_frame": 0,
      }
    )
  )


def write_ridi(root, name, t, k):
  rv = _wxyz(Rotation.from_euler("z", YAW0) * _rot(k["orientation"]))
  header = (
    ["", "time"]
    + [f"{p}_{a}" for p in ("gyro", "acce") for a in "xyz"]
    + [f"pos_{a}" for a in "xyz"]
    + [f"ori_{a}" for a in "wxyz"]
    + [f"rv_{a}" for a in "wxyz"]
  )
  _csv(
    root / name / "processed" / "data.csv",
    header,
    [
      np.arange(len(t)),
      np.round(t * 1e9),
      k["gyro"],
      k["acc"],
      k["position"],
      k["orientation"],
      rv,
    ],
  )


def write_rnin(root, name, t, k):
  header = (
    ["times"]
    + [f"{p}_{a}" for p in ("gyro", "acce") for a in "xyz"]
    + [f"gt_q_{a}" for a in "wxyz"]
    + [f"gt_p_{a}" for a in "xyz"]
  )
  _csv(
    root / name / "SenseINS.csv", header, [t, k["gyro"], k["acc"], k["orientation"], k["position"]]
  )


def write_tlio(root, name, t, k):
  folder = root / name
  folder.mkdir(parents=True)
  q = k["orientation"][:, [1, 2, 3, 0]]
  data = np.concatenate(
    [np.round(t * 1e6)[:, None], k["gyro"], k["acc"], q, k["position"], k["velocity"]], axis=1
  )
  np.save(folder / "imu0_resampled.npy", data)
  (folder / "imu0_resampled_description.json").write_text(json.dumps({"num_rows": len(data)}))


def write_csv(root, name, t, k):
  """docs/recording_format.md's columns, in an order of their own.

  The ground truth is in the orientation's frame.
  """
  header = (
    [f"ori_{a}" for a in "wxyz"]
    + ["time_s"]
    + [f"{p}_{a}" for p in ("acc", "gyro") for a in "xyz"]
    + [f"gt_{a}" for a in "xyz"]
  )
  _csv(root / f"{name}.csv", header, [k["orientation"], t, k["acc"], k["gyro"], k["position"]])


# Vicon frame and marker body of the OxIOD writer: a yaw apart from the attitude's world frame, and
# a fixed marker-to-IMU rotation, as measured on the real data.
VICON_YAW = -1.1
MARKER = Rotation.from_euler("xyz", [0.3, -0.2, 1.0])


def write_oxiod(root, name, t, k, attitude_drift=None):
  """OxIOD's layout.

  The attitude is the truth turned by attitude_drift (N,) rad about z, if given.
  """
  group, _, num = name.rpartition("/")
  syn = root / "Oxford Inertial Tracking Dataset" / group / "syn"
  r = _rot(k["orientation"])
  attitude = r if attitude_drift is None else Rotation.from_euler("z", attitude_drift[:, None]) * r
  yaw, pitch, roll = attitude.as_euler("ZXY").T
  gravity = r.inv().apply([0.0, 0.0, -1.0])  # in G, CoreMotion's sign
  user = -k["acc"] / 9.81 - gravity
  n = len(t)
  _csv(
    syn / f"imu{num}.csv",
    None,
    [np.full(n, 1.4955e11), roll, pitch, yaw, k["gyro"], gravity, user, np.zeros((n, 3))],
  )
  vicon = Rotation.from_euler("z", VICON_YAW)
  q_marker = (vicon * r * MARKER.inv()).as_quat()  # (x, y, z, w)
  _csv(
    syn / f"vi{num}.csv",
    None,
    [np.full(n, 1.4955e11), np.arange(n), vicon.apply(k["position"]), q_marker],
  )


WRITERS = {
  "ronin": (write_ronin, "a000_1", 200.0),
  "ridi": (write_ridi, "seq1", 200.0),
  "imunet": (write_ridi, "seq1", 200.0),
  "rnin": (write_rnin, "s1", 200.0),
  "tlio": (write_tlio, "s1", 200.0),
  "oxiod": (write_oxiod, "handheld/data1/2", 100.0),
  "csv": (write_csv, "phone/walk 1", 200.0),
}


@pytest.mark.parametrize("fmt", sorted(WRITERS))
def test_round_trip(tmp_path, fmt):
  write, name, rate = WRITERS[fmt]
  t, k = _truth(rate)
  write(tmp_path, name, t, k)
  (rec,) = load_sequences(tmp_path, fmt)
  assert rec.name == name
  step = int(round(200.0 / rate))  # 100 Hz sources: every other 200 Hz sample is a source sample
  assert np.allclose(rec.t[1] - rec.t[0], 1 / 200.0)
  assert len(rec.t) == (len(t) - 1) * step + 1
  np.testing.assert_allclose(rec.t[::step], t, atol=1e-9)
  np.testing.assert_allclose(rec.gyro[::step], k["gyro"], atol=1e-6)
  np.testing.assert_allclose(rec.acc[::step], k["acc"], atol=1e-5)
  if fmt == "oxiod":
    # The attitude is the truth's own world; the Vicon track must come back into it.
    angle = (_rot(rec.orientation[::step]).inv() * _rot(k["orientation"])).magnitude()
    assert angle.max() < 1e-5
    seq = prepare(rec)
    assert seq.alignment_residual < 0.5  # degrees; exact data leaves only the fit's smoothing
    starts = window_starts(len(seq.t))
    truth = k["position"][:, :2]
    true_v = (truth[starts // step + 100] - truth[starts // step]) / 1.0
    est_v = window_targets(seq, starts)
    assert np.abs(est_v - true_v).max() < 0.02
  else:
    angle = (_rot(rec.orientation[::step]).inv() * _rot(k["orientation"])).magnitude()
    assert angle.max() < 1e-6
    np.testing.assert_allclose(rec.gt_position[::step], k["position"], atol=1e-6)
    seq = prepare(rec)
    starts = window_starts(len(seq.t))
    v = window_targets(seq, starts)
    np.testing.assert_allclose(v[0], (k["position"][200, :2] - k["position"][0, :2]), atol=1e-5)


def test_oxiod_names_with_spaces(tmp_path):
  t, k = _truth(100.0)
  write_oxiod(tmp_path, "multi users/user2/4", t, k)
  (rec,) = load_sequences(tmp_path, "oxiod")
  assert rec.name == "multi users/user2/4"


@pytest.mark.parametrize("fmt", ["ronin", "ridi", "oxiod", "imunet"])
def test_packaged_splits_are_disjoint_and_non_empty(fmt):
  from fdio_jax.data.readers import split_names

  splits = {name: split_names(pathlib.Path("."), fmt, name) for name in ("train", "val", "test")}
  assert all(splits.values())
  assert all(len(set(v)) == len(v) for v in splits.values())
  for a, b in [("train", "val"), ("train", "test"), ("val", "test")]:
    assert not set(splits[a]) & set(splits[b]), (fmt, a, b)

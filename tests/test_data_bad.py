"""Every bad-input case raises DataError naming the file (and the CLI prints it without a trace)."""

import json

import h5py
import numpy as np
import pytest

from fdio_jax.cli import main
from fdio_jax.data import load_sequences
from fdio_jax.errors import DataError


def _ronin(root, n=400, **overrides):
  folder = root / "a000_1"
  folder.mkdir(parents=True)
  arrays = {
    "synced/time": np.arange(n) / 200.0,
    "synced/gyro_uncalib": np.zeros((n, 3)),
    "synced/acce": np.tile([0, 0, 9.81], (n, 1)),
    "synced/game_rv": np.tile([1.0, 0, 0, 0], (n, 1)),
    "pose/tango_pos": np.zeros((n, 3)),
    "pose/tango_ori": np.tile([1.0, 0, 0, 0], (n, 1)),
  }
  arrays.update(overrides)
  with h5py.File(folder / "data.hdf5", "w") as f:
    for k, v in arrays.items():
      if v is not None:
        f[k] = v
  (folder / "info.json").write_text(
    json.dumps(
      {
        "imu_init_gyro_bias": [0, 0, 0],
        "imu_acce_bias": [0, 0, 0],
        "imu_acce_scale": [1, 1, 1],
        "start_calibration": [1, 0, 0, 0],
      }
    )
  )
  return folder


def _raises(root, fmt, *fragments):
  with pytest.raises(DataError) as e:
    load_sequences(root, fmt)
  for f in fragments:
    assert f in str(e.value), str(e.value)
  return e.value


def test_good_ronin_reads(tmp_path):
  _ronin(tmp_path)
  (rec,) = load_sequences(tmp_path, "ronin")
  assert rec.meta["gaps_interpolated"] == 0


def test_missing_file(tmp_path):
  (_ronin(tmp_path) / "info.json").unlink()
  _raises(tmp_path, "ronin", "info.json", "missing")


def test_missing_column(tmp_path):
  _ronin(tmp_path, **{"synced/acce": None})
  _raises(tmp_path, "ronin", "data.hdf5", "synced/acce", "missing")


def test_non_finite(tmp_path):
  gyro = np.zeros((400, 3))
  gyro[120, 1] = np.nan
  _ronin(tmp_path, **{"synced/gyro_uncalib": gyro})
  _raises(tmp_path, "ronin", "data.hdf5", "non-finite", "row 120")


@pytest.mark.parametrize("kind", ["duplicated", "not increasing"])
def test_bad_timestamps(tmp_path, kind):
  t = np.arange(400) / 200.0
  t[200] = t[199] if kind == "duplicated" else t[198]
  _ronin(tmp_path, **{"synced/time": t})
  _raises(tmp_path, "ronin", "data.hdf5", kind)


def test_small_gap_interpolated_and_counted(tmp_path):
  t = np.arange(400) / 200.0
  t[200:] += 0.05
  _ronin(tmp_path, **{"synced/time": t})
  (rec,) = load_sequences(tmp_path, "ronin")
  assert rec.meta["gaps_interpolated"] == 1 and len(rec.t) == 410


def test_large_gap_refused(tmp_path):
  t = np.arange(400) / 200.0
  t[200:] += 2.0
  _ronin(tmp_path, **{"synced/time": t})
  _raises(tmp_path, "ronin", "data.hdf5", "gap of 2.005 s")


def test_quaternion_far_from_unit(tmp_path):
  q = np.tile([1.0, 0, 0, 0], (400, 1))
  q[10] = [0.5, 0, 0, 0]
  _ronin(tmp_path, **{"synced/game_rv": q})
  _raises(tmp_path, "ronin", "data.hdf5", "synced/game_rv", "unit norm")


def test_shorter_than_a_window(tmp_path):
  _ronin(tmp_path, n=150)
  _raises(tmp_path, "ronin", "data.hdf5", "shorter than one window")


def test_unparsable_csv_row(tmp_path):
  syn = tmp_path / "handheld" / "data1" / "syn"
  syn.mkdir(parents=True)
  rows = ["1," + ",".join(["0.5"] * 15)] * 300
  rows[7] = rows[7].replace("0.5", "abc", 1)
  (syn / "imu1.csv").write_text("\n".join(rows) + "\n")
  (syn / "vi1.csv").write_text("\n".join(["1,2,0,0,0,0,0,0,1"] * 300) + "\n")
  _raises(tmp_path, "oxiod", "imu1.csv", "line 8", "unparsable")


def test_missing_csv_column(tmp_path):
  path = tmp_path / "s1" / "SenseINS.csv"
  path.parent.mkdir()
  path.write_text("times,gyro_x,gyro_y\n0,0,0\n")
  _raises(tmp_path, "rnin", "SenseINS.csv", "missing column")


def test_unknown_format_and_cli_prints_without_traceback(tmp_path, capsys):
  with pytest.raises(DataError, match="unknown format"):
    load_sequences(tmp_path, "kitti")
  _ronin(tmp_path, n=150)
  assert main(["data", "check", str(tmp_path), "--format", "ronin"]) == 1
  err = capsys.readouterr().err
  assert "data.hdf5" in err and "Traceback" not in err
  assert main(["data", "check", str(tmp_path), "--format", "kitti"]) == 2
  assert "unknown format" in capsys.readouterr().err

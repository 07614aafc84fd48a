"""Every bad-input case raises DataError naming the file (and the CLI prints it without a trace)."""

import json

import h5py
import numpy as np
import pytest

from fdio_jax.cli import main
from fdio_jax.data import load_sequences, sequence_names
from fdio_jax.data.check import summarise
from fdio_jax.data.readers import reader
from fdio_jax.errors import DataError


def _ronin(root, n=400, name="a000_1", **overrides):
  folder = root / name
  folder.mkdir(parents=True)
  arrays = {
    "synced/time": np.arange(n) / 200.0,
    # A phone at rest: gravity and each sensor's own noise (a sensor without noise is dead).
    "synced/gyro_uncalib": np.random.default_rng(0).normal(0, 0.01, (n, 3)),
    "synced/acce": np.tile([0, 0, 9.81], (n, 1)) + np.random.default_rng(1).normal(0, 0.05, (n, 3)),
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


def _read(root, fmt):
  """The readers' records of every sequence under root, before the recording checks."""
  mod = reader(fmt)
  return [mod.read(root, name, fmt=fmt) for name in sequence_names(root, fmt)]


def _raises(root, fmt, *fragments):
  with pytest.raises(DataError) as e:
    load_sequences(root, fmt)
  for f in fragments:
    assert f in str(e.value), str(e.value)
  return e.value


def test_good_ronin_reads(tmp_path):
  _ronin(tmp_path)
  (rec,) = _read(tmp_path, "ronin")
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
  (rec,) = _read(tmp_path, "ronin")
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


def _oxiod(root, n=300, edit_imu=None, edit_vi=None):
  """An OxIOD sequence handheld/data1/1 of n rows: a phone at rest, its Vicon marker moving slowly.

  The phone's gravity is -1 G on z (CoreMotion's sign); edit_imu / edit_vi change the (n, 16) /
  (n, 9) arrays before they are written. Returns (imu path, vi path).
  """
  syn = root / "handheld" / "data1" / "syn"
  syn.mkdir(parents=True)
  imu = np.zeros((n, 16))
  imu[:, 9] = -1.0
  vi = np.zeros((n, 9))
  vi[:, 1] = np.arange(n)
  vi[:, 2:5] = [1.0, -2.0, 1.2] + np.arange(n)[:, None] * [0.005, 0.002, 0.0]
  vi[:, 8] = 1.0
  for array, edit in ((imu, edit_imu), (vi, edit_vi)):
    if edit is not None:
      edit(array)
  paths = syn / "imu1.csv", syn / "vi1.csv"
  for path, array in zip(paths, (imu, vi)):
    path.write_text("\n".join(",".join(repr(float(v)) for v in row) for row in array) + "\n")
  return paths


def _set_rows(rows, cols, value):
  def edit(array):
    array[rows, cols] = value

  return edit


def test_good_oxiod_reads(tmp_path):
  _oxiod(tmp_path)
  (rec,) = _read(tmp_path, "oxiod")
  assert rec.meta["gt_dropouts_interpolated"] == 0


def test_non_utf8_byte_in_csv(tmp_path):
  imu, _ = _oxiod(tmp_path)
  lines = imu.read_bytes().split(b"\n")
  lines[4] = lines[4][:3] + b"\xff" + lines[4][3:]
  imu.write_bytes(b"\n".join(lines))
  _raises(tmp_path, "oxiod", "imu1.csv", "line 5", "not UTF-8", "0xff")


def test_binary_garbage_csv(tmp_path):
  _, vi = _oxiod(tmp_path)
  vi.write_bytes(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8).tobytes())
  _raises(tmp_path, "oxiod", "vi1.csv")


def test_control_characters_in_csv_name_the_right_line(tmp_path):
  imu, _ = _oxiod(tmp_path)
  lines = imu.read_text().split("\n")
  lines[2] = lines[2].replace(",", ",\x0c", 1)  # whitespace to a float; str.splitlines splits here
  lines[4] = lines[4].replace("0.0", "abc", 1)
  imu.write_text("\n".join(lines))
  _raises(tmp_path, "oxiod", "imu1.csv: line 5: unparsable")


# One sample at rest as (file, header, row) of the headed CSV formats.
_ONE_ROW_CSV = {
  "csv": (
    "rec.csv",
    "time_s,gyro_x,gyro_y,gyro_z,acc_x,acc_y,acc_z,ori_w,ori_x,ori_y,ori_z",
    "0,0,0,0,0,0,9.81,1,0,0,0",
  ),
  "ridi": (
    "seq1/processed/data.csv",
    "time,gyro_x,gyro_y,gyro_z,acce_x,acce_y,acce_z,pos_x,pos_y,pos_z,"
    "ori_w,ori_x,ori_y,ori_z,rv_w,rv_x,rv_y,rv_z",
    "0,0,0,0,0,0,9.81,0,0,0,1,0,0,0,1,0,0,0",
  ),
  "rnin": (
    "s1/SenseINS.csv",
    "times,gyro_x,gyro_y,gyro_z,acce_x,acce_y,acce_z,gt_q_w,gt_q_x,gt_q_y,gt_q_z,"
    "gt_p_x,gt_p_y,gt_p_z",
    "0,0,0,0,0,0,9.81,1,0,0,0,0,0,0",
  ),
}
_ONE_ROW_CSV["imunet"] = _ONE_ROW_CSV["ridi"]


def _one_row(root, fmt):
  """A sequence of one sample at rest in fmt's layout (the readers' modules describe each)."""
  if fmt in ("ronin", "synthetic"):
    _ronin(root, n=1)
  elif fmt == "oxiod":
    _oxiod(root, n=1)
  elif fmt == "tlio":
    (root / "s1").mkdir()
    row = [0.0, 0, 0, 0, 0, 0, 9.81, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0]  # ts, gyr, acc, q xyzw, t, v
    np.save(root / "s1" / "imu0_resampled.npy", np.array([row]))
    (root / "s1" / "imu0_resampled_description.json").write_text("{}")
  else:
    file, header, row = _ONE_ROW_CSV[fmt]
    (root / file).parent.mkdir(parents=True, exist_ok=True)
    (root / file).write_text(f"{header}\n{row}\n")


@pytest.mark.parametrize(
  "fmt", ["ronin", "synthetic", "ridi", "imunet", "rnin", "tlio", "oxiod", "csv"]
)
def test_one_row_sequence(tmp_path, fmt):
  _one_row(tmp_path, fmt)
  _raises(tmp_path, fmt, "1 row(s): shorter than one window")


def test_dead_accelerometer(tmp_path):
  _oxiod(tmp_path, edit_imu=_set_rows(slice(None), slice(7, 13), 0.0))
  _raises(tmp_path, "oxiod", "imu1.csv: acc: all zero (dead sensor)")


def test_imu_file_of_zeros(tmp_path):
  _oxiod(tmp_path, edit_imu=_set_rows(slice(None), slice(None), 0.0))
  _raises(tmp_path, "oxiod", "imu1.csv: acc: all zero (dead sensor)")


def test_accelerometer_block_of_zeros(tmp_path):
  _oxiod(tmp_path, edit_imu=_set_rows(slice(100, 120), slice(7, 13), 0.0))
  _raises(tmp_path, "oxiod", "imu1.csv: acc:", "exactly (0, 0, 0)", "t = 1.000 s")


def test_unreadable_file(tmp_path, monkeypatch):
  imu, _ = _oxiod(tmp_path)
  real_open = open

  def refusing_open(path, *args, **kwargs):  # the tests may run as root, whom chmod cannot stop
    if str(path) == str(imu):
      raise PermissionError(13, "Permission denied", str(path))
    return real_open(path, *args, **kwargs)

  monkeypatch.setattr("builtins.open", refusing_open)
  _raises(tmp_path, "oxiod", "imu1.csv: file: cannot be read (Permission denied)")


def _rewrite(folder, key, make):
  with h5py.File(folder / "data.hdf5", "a") as f:
    del f[key]
    make(f, key)


def test_hdf5_group_instead_of_dataset(tmp_path):
  _rewrite(_ronin(tmp_path), "synced/acce", lambda f, k: f.create_group(k))
  _raises(tmp_path, "ronin", "data.hdf5: synced/acce: an HDF5 group, not a dataset")


def test_hdf5_string_dataset(tmp_path):
  _rewrite(_ronin(tmp_path), "synced/time", lambda f, k: f.create_dataset(k, data=[b"0.0"] * 400))
  _raises(tmp_path, "ronin", "data.hdf5: synced/time: not numeric")


def _info(folder, **changes):
  path = folder / "info.json"
  path.write_text(json.dumps({**json.loads(path.read_text()), **changes}))


def test_start_calibration_of_zero_norm(tmp_path):
  _info(_ronin(tmp_path), start_calibration=[0, 0, 0, 0])
  _raises(tmp_path, "ronin", "info.json: start_calibration:", "unit norm")


@pytest.mark.parametrize("value", [[3, 4], 2.5, "3"])
def test_start_frame_not_a_whole_number(tmp_path, value):
  _info(_ronin(tmp_path), start_frame=value)
  _raises(tmp_path, "ronin", "info.json: start_frame:")


def test_info_json_not_an_object(tmp_path):
  (_ronin(tmp_path) / "info.json").write_text("[1, 2]")
  _raises(tmp_path, "ronin", "info.json: json: expected an object")


@pytest.mark.parametrize("text", ['{"start_frame": ' + "1" * 5000 + "}", "[" * 100000])
def test_info_json_beyond_the_parser(tmp_path, text):
  (_ronin(tmp_path) / "info.json").write_text(text)  # a 5000-digit integer; nesting too deep
  _raises(tmp_path, "ronin", "info.json: json: unparsable")


def test_calibration_of_another_shape(tmp_path):
  _info(_ronin(tmp_path), imu_acce_bias=[[0], [0], [0]])
  (rec,) = _read(tmp_path, "ronin")  # 3 values in any nesting are the 3 biases
  _info(tmp_path / "a000_1", imu_acce_bias=[0, 0])
  _raises(tmp_path, "ronin", "info.json: imu_acce_bias: expected 3 values, got 2")


def test_check_reports_every_bad_sequence_and_carries_on(tmp_path, capsys):
  _ronin(tmp_path, name="good")
  _ronin(tmp_path, n=1, name="one_row")
  _rewrite(_ronin(tmp_path, name="group"), "synced/acce", lambda f, k: f.create_group(k))
  _info(_ronin(tmp_path, name="calibration"), start_calibration=[0, 0, 0, 0])
  (_ronin(tmp_path, name="latin1") / "info.json").write_bytes(b'{"device": "t\xe9l\xe9phone"}')
  assert main(["data", "check", str(tmp_path), "--format", "ronin"]) == 1
  out, err = capsys.readouterr()
  assert "1 sequences read, 4 bad" in out and "\ngood " in out, out
  for name in ("one_row", "group", "calibration", "latin1"):
    assert f"BAD {tmp_path / name}" in out and f"bad: {tmp_path / name}" in err
  assert "Traceback" not in out + err


def test_check_strict_counts_warnings_as_bad(tmp_path, capsys):
  t = np.arange(2000) / 200.0
  t[1000:] += 0.05  # a gap, interpolated with a warning (0.5 % of the recording)
  _ronin(tmp_path, n=2000, **{"synced/time": t})
  assert main(["data", "check", str(tmp_path), "--format", "ronin"]) == 0
  assert "1 gaps interpolated" in capsys.readouterr().out
  assert main(["data", "check", str(tmp_path), "--format", "ronin", "--strict"]) == 1
  assert "warning (--strict): a000_1: " in capsys.readouterr().err


def test_check_help_states_the_exit_codes(capsys):
  with pytest.raises(SystemExit):
    main(["data", "check", "--help"])
  help_text = " ".join(capsys.readouterr().out.split())
  assert "0 every sequence is good" in help_text and "--strict" in help_text
  assert "1 some sequence is bad" in help_text and "2 a usage error" in help_text


# Physical plausibility limits (fdio_jax/data/record.py, docs/data_limits.md).


@pytest.mark.parametrize("value", [1e300, 1e30, 100.0])
def test_accelerometer_beyond_any_phone(tmp_path, value):
  _oxiod(tmp_path, edit_imu=_set_rows(slice(100, 110), 10, value))  # user_acc x, in G
  # t = 0.995 s: the 200 Hz sample between the source rows at 0.99 and 1.00 s.
  _raises(tmp_path, "oxiod", "imu1.csv: acc: ", "no phone sensor's range", "t = 0.995 s")


def test_gyro_beyond_any_phone(tmp_path):
  _ronin(tmp_path, **{"synced/gyro_uncalib": np.tile([0.0, 0.0, 70.0], (400, 1))})
  _raises(tmp_path, "ronin", "data.hdf5: gyro: 400 samples beyond |gyro| = 60.5 rad/s")


def test_acc_just_inside_the_limit_reads(tmp_path):
  _ronin(tmp_path, **{"synced/acce": np.tile([150.0, 150.0, 150.0], (400, 1))})
  _read(tmp_path, "ronin")  # 260 m/s^2: three axes just inside +-16 g


@pytest.mark.parametrize("value", [1e30, 1e6])
def test_vicon_position_huge(tmp_path, value):
  _oxiod(tmp_path, edit_vi=_set_rows(slice(100, 110), 2, value))
  _raises(tmp_path, "oxiod", "vi1.csv: gt_position: ")


def test_vicon_position_offset_by_a_constant(tmp_path):
  _oxiod(tmp_path, edit_vi=_set_rows(slice(None), 2, 1e30))
  _raises(tmp_path, "oxiod", "vi1.csv: gt_position: ", "further than 100000 m")


def test_position_jump_faster_than_a_person(tmp_path):
  pos = np.ones((400, 3))
  pos[250:, 0] = 21.0  # 20 m in one sample
  _ronin(tmp_path, **{"pose/tango_pos": pos})
  _raises(tmp_path, "ronin", "data.hdf5: gt_position: moves faster than 15.0 m/s")


def test_attitude_angles_beyond_pi(tmp_path):
  _oxiod(tmp_path, edit_imu=_set_rows(slice(50, 53), 3, 1e30))  # yaw
  _raises(tmp_path, "oxiod", "imu1.csv: attitude: 3 rows with an angle beyond +-pi", "line 51")


@pytest.mark.parametrize("rows", [1, 30])
def test_short_vicon_dropout_interpolated_and_counted(tmp_path, rows):
  _oxiod(tmp_path, edit_vi=_set_rows(slice(100, 100 + rows), slice(2, 5), 0.0))
  (rec,) = _read(tmp_path, "oxiod")
  assert rec.meta["gt_dropouts_interpolated"] == 1
  # The track is the straight line it was: the dropout interpolated over, no spike.
  speed = np.linalg.norm(np.diff(rec.gt_position, axis=0), axis=1) * 200.0
  np.testing.assert_allclose(speed, np.hypot(0.5, 0.2), rtol=1e-6)
  # The fixture's IMU is a phone at rest without noise, which the recording checks refuse.
  (summary,) = summarise(tmp_path, "oxiod", accept_warnings=True).sequences
  assert "1 ground-truth dropouts to (0, 0, 0) interpolated" in summary["warnings"]


def test_dropout_at_the_start_holds_the_first_position(tmp_path):
  _oxiod(tmp_path, edit_vi=_set_rows(slice(0, 5), slice(2, 5), 0.0))
  (rec,) = _read(tmp_path, "oxiod")
  assert rec.meta["gt_dropouts_interpolated"] == 1
  np.testing.assert_allclose(rec.gt_position[:10], np.tile([1.025, -1.99, 1.2], (10, 1)))


def test_long_vicon_dropout_refused(tmp_path):
  _oxiod(tmp_path, edit_vi=_set_rows(slice(100, 160), slice(2, 5), 0.0))
  _raises(tmp_path, "oxiod", "vi1.csv: vicon_translation: dropout to (0, 0, 0)", "0.610 s")


def test_track_starting_at_the_origin_is_no_dropout(tmp_path):
  pos = np.zeros((400, 3))
  pos[50:, 0] = np.arange(350) * 0.005  # stands at the origin for 0.25 s, then walks at 1 m/s
  _ronin(tmp_path, **{"pose/tango_pos": pos})
  (rec,) = _read(tmp_path, "ronin")
  assert rec.meta["gt_dropouts_interpolated"] == 0
  np.testing.assert_array_equal(rec.gt_position, pos)


def _tlio(root, n=400):
  """A TLIO sequence s1 of n rows at rest (gravity +z, identity pose)."""
  (root / "s1").mkdir()
  data = np.zeros((n, 17))
  data[:, 0] = np.arange(n) * 5000.0  # us
  data[:, 6], data[:, 10] = 9.81, 1.0
  np.save(root / "s1" / "imu0_resampled.npy", data)
  (root / "s1" / "imu0_resampled_description.json").write_text(json.dumps({"num_rows": n}))
  return root / "s1"


def _write_npz(path):
  """An .npz archive (a zip of arrays) under the .npy name: numpy loads it as a mapping."""
  with open(path, "wb") as f:
    np.savez(f, a=np.zeros(3))


def test_good_tlio_reads(tmp_path):
  _tlio(tmp_path)
  (rec,) = _read(tmp_path, "tlio")
  assert rec.num_samples == 400


@pytest.mark.parametrize(
  "write, fragments",
  [
    (lambda p: p.write_bytes(b""), ["npy: unreadable"]),  # numpy: EOFError
    (_write_npz, ["npy: not one array but NpzFile"]),
    (lambda p: np.save(p, np.array([["1.0"] * 17] * 300)), ["npy: not numeric"]),
  ],
  ids=["empty", "npz", "strings"],
)
def test_tlio_array_file(tmp_path, write, fragments):
  write(_tlio(tmp_path) / "imu0_resampled.npy")
  _raises(tmp_path, "tlio", "imu0_resampled.npy: ", *fragments)


def test_tlio_num_rows_not_a_number(tmp_path):
  (_tlio(tmp_path) / "imu0_resampled_description.json").write_text('{"num_rows": "many"}')
  _raises(tmp_path, "tlio", "imu0_resampled_description.json: num_rows: not numeric")


def test_split_list_not_utf8(tmp_path):
  _ronin(tmp_path / "data")
  (tmp_path / "val.txt").write_bytes(b"a000_1\n\xe9t\xe9\n")
  with pytest.raises(DataError, match=r"val.txt: line 2: not UTF-8 text \(byte 0xe9"):
    load_sequences(tmp_path / "data", "ronin", tmp_path / "val.txt")

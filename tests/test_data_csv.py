"""The plain CSV format of a user's own recordings (`readers.plain_csv`, docs/recording_format.md).

Write -> read round trips, resampling of a slower file, every bad input, and `fdio data check` on
files with and without ground truth.
"""

import dataclasses
import json
import os
import pathlib
import re

import numpy as np
import pytest

from fdio_jax.cli import main
from fdio_jax.data import ensure_synthetic
from fdio_jax.data.check import summarise
from fdio_jax.data.readers import plain_csv, reader
from fdio_jax.data.record import rotations
from fdio_jax.data.simulate import ACC_NOISE, GYRO_NOISE
from fdio_jax.errors import DataError

TEMPLATE = pathlib.Path(__file__).resolve().parents[1] / "docs" / "recording_template.csv"


@pytest.fixture(scope="module")
def record(tmp_path_factory):
  """A 12 s synthetic walk at 200 Hz with ground truth in the orientation's frame."""
  root = ensure_synthetic(tmp_path_factory.mktemp("syn"), sequences=3, minutes=0.2, seed=0)
  syn = reader("synthetic")
  return syn.read(root, syn.discover(root)[0], fmt="synthetic")


def _same_imu(back, rec, n=None):
  n = len(back.t) if n is None else n
  np.testing.assert_allclose(back.t, rec.t[:n], rtol=1e-12, atol=0)
  np.testing.assert_allclose(back.gyro, rec.gyro[:n], rtol=1e-9, atol=1e-12)
  np.testing.assert_allclose(back.acc, rec.acc[:n], rtol=1e-9, atol=1e-12)
  np.testing.assert_allclose(back.orientation, rec.orientation[:n], rtol=1e-9, atol=1e-12)


def test_round_trip_with_truth(record, tmp_path):
  path = plain_csv.write(tmp_path / "walks" / "w1.csv", record)
  assert plain_csv.discover(tmp_path) == ["walks/w1"]
  back = plain_csv.read(tmp_path, "walks/w1")
  assert back.name == "walks/w1" and len(back.t) == len(record.t)
  _same_imu(back, record)
  np.testing.assert_allclose(back.gt_position, record.gt_position, rtol=1e-9, atol=1e-12)
  assert back.gt_orientation is None
  assert back.meta["gt_frame"] == "orientation" and back.meta["path"] == str(path)
  assert back.meta["format"] == "csv" and "gt_z" not in back.meta


def test_round_trip_without_truth(record, tmp_path):
  path = plain_csv.write(tmp_path / "w1.csv", record, truth=False)
  assert path.read_text().splitlines()[0] == ",".join(plain_csv.REQUIRED)
  back = plain_csv.read(tmp_path, "w1")
  _same_imu(back, record)
  assert back.gt_position is None and "gt_frame" not in back.meta


def test_missing_gt_z_is_zero_and_stays_out(record, tmp_path):
  lines = plain_csv.write(tmp_path / "a.csv", record).read_text().splitlines()
  assert lines[0].endswith(",gt_x,gt_y,gt_z")
  (tmp_path / "b.csv").write_text("\n".join(line.rpartition(",")[0] for line in lines) + "\n")
  back = plain_csv.read(tmp_path, "b")
  np.testing.assert_allclose(back.gt_position[:, :2], record.gt_position[:, :2], rtol=1e-9)
  assert (back.gt_position[:, 2] == 0).all() and back.meta["gt_z"] == plain_csv.GT_Z_ABSENT
  again = plain_csv.write(tmp_path / "c.csv", back).read_text().splitlines()[0]
  assert again.endswith(",gt_x,gt_y")


def test_column_order_is_free(record, tmp_path):
  lines = plain_csv.write(tmp_path / "a.csv", record).read_text().splitlines()
  order = np.random.default_rng(0).permutation(len(plain_csv.COLUMNS))
  shuffled = [",".join(np.array(line.split(","))[order]) for line in lines]
  (tmp_path / "b.csv").write_text("\n".join(shuffled) + "\n")
  back = plain_csv.read(tmp_path, "b")
  _same_imu(back, record)
  np.testing.assert_allclose(back.gt_position, record.gt_position, rtol=1e-9, atol=1e-12)


def test_100_hz_file_reads_back_at_200_hz(record, tmp_path):
  lines = plain_csv.write(tmp_path / "a.csv", record).read_text().splitlines()
  (tmp_path / "half.csv").write_text("\n".join([lines[0], *lines[1::2]]) + "\n")
  back = plain_csv.read(tmp_path, "half")
  assert back.meta["source_rate_hz"] == pytest.approx(100.0)
  n = len(back.t)  # the original's last sample is dropped when it fell on an odd row
  assert n in (len(record.t), len(record.t) - 1)
  np.testing.assert_allclose(np.diff(back.t), 1 / 200.0, rtol=1e-6)
  kept, mid = slice(0, n, 2), slice(1, n - 1, 2)
  # The kept rows come back exactly; the dropped ones are the mean of their neighbours (linear).
  for field in ("t", "gyro", "acc", "gt_position"):
    got, want = getattr(back, field), getattr(record, field)[:n]
    np.testing.assert_allclose(got[kept], want[kept], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got[mid], (want[0 : n - 2 : 2] + want[2:n:2]) / 2, atol=1e-12)
  # Against the dropped samples themselves the error is the simulator's white noise: a sample
  # minus its neighbours' mean has std sqrt(1.5) * sigma (the smooth signal adds h^2/8 |f''|,
  # ~1e-4 of it at h = 5 ms), so its RMS stays within 1.3 times that; the noise-free pose
  # (slerped attitude, linear position) is off by its curvature only.
  for field, sigma in (("gyro", GYRO_NOISE), ("acc", ACC_NOISE)):
    err = getattr(back, field)[mid] - getattr(record, field)[:n][mid]
    assert np.sqrt((err**2).mean()) < 1.3 * np.sqrt(1.5) * sigma, field
  angle = (
    rotations(back.orientation[mid]).inv() * rotations(record.orientation[:n][mid])
  ).magnitude()
  assert np.degrees(angle.max()) < 0.01
  assert np.abs(back.gt_position[mid] - record.gt_position[:n][mid]).max() < 1e-4


def test_template_header_is_the_known_columns():
  lines = TEMPLATE.read_text().splitlines()
  header = lines[0].split(",")
  assert sorted(header) == sorted(plain_csv.COLUMNS) and len(header) == len(set(header))
  rows = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
  assert rows.shape == (3, len(header))
  col = {name: rows[:, i] for i, name in enumerate(header)}
  np.testing.assert_allclose(np.diff(col["time_s"]), 1 / 200.0)
  np.testing.assert_allclose(col["acc_z"], 9.81, atol=0.05)  # lying flat: +g along device z
  q = np.stack([col[c] for c in plain_csv.ORIENTATION], axis=1)
  np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)


def test_vicon_ground_truth_refuses_truth(record, tmp_path):
  oxiod_like = dataclasses.replace(record, meta={**record.meta, "gt_frame": "vicon"})
  with pytest.raises(DataError) as e:
    plain_csv.write(tmp_path / "x.csv", oxiod_like)
  assert "'vicon'" in str(e.value) and "not in the orientation's world frame" in str(e.value)
  assert "truth=False" in str(e.value) and not (tmp_path / "x.csv").exists()
  plain_csv.write(tmp_path / "x.csv", oxiod_like, truth=False)
  assert plain_csv.read(tmp_path, "x").gt_position is None


def _rest(n=400):
  """Columns of a phone lying flat at rest, 200 Hz, with ground truth."""
  cols = {"time_s": np.arange(n) / 200.0}
  cols.update({c: np.zeros(n) for c in (*plain_csv.GYRO, *plain_csv.TRUTH)})
  cols.update({"acc_x": np.zeros(n), "acc_y": np.zeros(n), "acc_z": np.full(n, 9.81)})
  cols.update({"ori_w": np.ones(n), "ori_x": np.zeros(n), "ori_y": np.zeros(n)})
  cols["ori_z"] = np.zeros(n)
  return cols


def _write(path, cols, bad_cell=None):
  """Write columns as a CSV; bad_cell = (row, text) replaces that data row's first value."""
  names = list(cols)
  rows = [[repr(float(v)) for v in r] for r in np.stack([cols[c] for c in names], axis=1)]
  if bad_cell is not None:
    rows[bad_cell[0]][0] = bad_cell[1]
  path.write_text("\n".join([",".join(names)] + [",".join(r) for r in rows]) + "\n")


def _drop(*names):
  return lambda c: {k: v for k, v in c.items() if k not in names}


def _set(column, row, value):
  def edit(c):
    c[column] = c[column].copy()
    c[column][row] = value
    return c

  return edit


def _gap(c):
  c["time_s"] = c["time_s"] + np.where(np.arange(len(c["time_s"])) >= 200, 2.0, 0.0)
  return c


# (id, edit of the resting columns, fragments the DataError must contain after the file's path)
BAD = [
  ("missing column", _drop("acc_y"), ["acc_y", "missing column"]),
  ("unknown column", lambda c: {**c, "gt_yy": c["gt_y"]}, ["'gt_yy'", "unknown column", "gt_z"]),
  ("duplicated time", _set("time_s", 200, 199 / 200.0), ["time_s", "duplicated timestamp"]),
  ("decreasing time", _set("time_s", 200, 198 / 200.0), ["time_s", "not increasing"]),
  ("non-finite time", _set("time_s", 5, np.nan), ["time_s", "non-finite"]),
  ("non-finite gyro", _set("gyro_y", 120, np.inf), ["gyro", "non-finite", "row 120"]),
  ("non-finite gt", _set("gt_x", 3, np.nan), ["gt", "non-finite"]),
  ("quaternion norm", _set("ori_w", 10, 0.5), ["ori", "unit norm", "row 10"]),
  ("gap", _gap, ["time", "gap of 2.005 s"]),
  ("only gt_x", _drop("gt_y", "gt_z"), ["gt_y", "missing column", "both"]),
  ("only gt_y", _drop("gt_x"), ["gt_x", "missing column", "both"]),
  ("short", lambda c: {k: v[:150] for k, v in c.items()}, ["t", "shorter than one window"]),
  ("one row", lambda c: {k: v[:1] for k, v in c.items()}, ["time_s", "shorter than one window"]),
]


@pytest.mark.parametrize("edit, fragments", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_input(tmp_path, edit, fragments):
  path = tmp_path / "rec.csv"
  _write(path, edit(_rest()))
  with pytest.raises(DataError) as e:
    plain_csv.read(tmp_path, "rec")
  message = str(e.value)
  assert message.startswith(f"{path}: "), message
  for fragment in fragments:
    assert fragment in message, message


@pytest.mark.parametrize(
  "text, fragments",
  [
    (None, ["file", "missing"]),
    ("", ["header", "empty file"]),
    (",".join(plain_csv.COLUMNS) + "\n", ["rows", "no data rows"]),
    ("time_s,gyro_x,gyro_x\n0,0,0\n", ["gyro_x", "more than once"]),
    ("time_s,gyro_x\n0,0,0\n", ["header", "2 column names", "3 values"]),
  ],
  ids=["no file", "empty", "header only", "repeated column", "header width"],
)
def test_bad_file(tmp_path, text, fragments):
  path = tmp_path / "rec.csv"
  if text is not None:
    path.write_text(text)
  with pytest.raises(DataError) as e:
    plain_csv.read(tmp_path, "rec")
  assert str(e.value).startswith(f"{path}: ")
  assert all(f in str(e.value) for f in fragments), str(e.value)


@pytest.mark.parametrize(
  ("make", "problem"),
  [
    (lambda p: p.mkdir(), "file: is a folder, not a file"),
    (lambda p: os.mkfifo(p), "file: not a regular file (a FIFO, socket or device)"),
    (lambda p: p.symlink_to(p.name), "file: a loop of symbolic links"),
    (lambda p: p.symlink_to("gone.csv"), "file: a symbolic link to gone.csv, which is missing"),
  ],
  ids=["folder", "fifo", "link-loop", "broken-link"],
)
def test_what_is_not_a_readable_file_is_named_for_what_it_is(tmp_path, make, problem):
  make(tmp_path / "rec.csv")
  assert plain_csv.discover(tmp_path) == ["rec"]
  with pytest.raises(DataError, match=f"^{tmp_path / 'rec.csv'}: {re.escape(problem)}$"):
    plain_csv.read(tmp_path, "rec")


def test_a_file_named_only_csv_and_cr_line_endings_read(tmp_path):
  (tmp_path / "sub").mkdir()
  _write(tmp_path / "sub" / ".csv", _rest())
  text = (tmp_path / "sub" / ".csv").read_text()
  (tmp_path / "sub" / ".csv").write_text(text.replace("\n", "\r"))  # classic Mac line endings
  assert plain_csv.discover(tmp_path) == ["sub/"]
  assert plain_csv.read(tmp_path, "sub/").num_samples == 400


def test_a_folder_that_cannot_be_listed_is_named_not_skipped(tmp_path, monkeypatch):
  from fdio_jax.data.readers import _io

  (tmp_path / "a").mkdir()
  _write(tmp_path / "a" / "rec.csv", _rest())
  walk = os.walk

  def walk_refused_in_b(root, onerror=None, **kwargs):
    yield from walk(root, onerror=onerror, **kwargs)
    onerror(PermissionError(13, "Permission denied", str(tmp_path / "b")))

  monkeypatch.setattr(_io.os, "walk", walk_refused_in_b)
  message = f"{tmp_path / 'b'}: folder: cannot be read (Permission denied): the recordings"
  with pytest.raises(DataError, match=re.escape(message)):
    plain_csv.discover(tmp_path)


def test_unparsable_row_names_its_line(tmp_path):
  path = tmp_path / "rec.csv"
  _write(path, _rest(), bad_cell=(7, "abc"))
  with pytest.raises(DataError) as e:
    plain_csv.read(tmp_path, "rec")
  assert str(e.value).startswith(f"{path}: line 9: unparsable row"), str(e.value)


def test_byte_order_mark_is_ignored(tmp_path):
  _write(tmp_path / "rec.csv", _rest())
  (tmp_path / "rec.csv").write_text("\ufeff" + (tmp_path / "rec.csv").read_text())
  assert plain_csv.read(tmp_path, "rec").num_samples == 400


def test_check_without_truth(record, tmp_path, capsys):
  plain_csv.write(tmp_path / "mine" / "walk.csv", record, truth=False)
  (summary,) = summarise(tmp_path, "csv").sequences
  assert summary["name"] == "mine/walk" and summary["samples"] == len(record.t)
  assert summary["warnings"] == ["no ground truth"]
  for field in ("path_length_m", "median_speed_mps", "start_yaw_deg", "alignment_residual"):
    assert summary[field] is None
  assert summary["mean_world_specific_force"][2] == pytest.approx(9.81, abs=0.05)
  assert main(["data", "check", str(tmp_path), "--format", "csv"]) == 0
  out, err = capsys.readouterr()
  (row,) = [line for line in out.splitlines() if line.startswith("mine/walk ")]
  cells = row.split()
  assert cells[4:6] == ["-", "-"] and cells[9:11] == ["-", "-"], row  # path, v50, align, yaw0
  assert cells[11:15] == ["-"] * 4 and row.endswith("no ground truth"), row  # the floor's ATE
  assert "1 sequences read, 0 bad" in out
  assert "floor: sequences without a ground-truth position have no floor" in out
  assert "Traceback" not in out + err and err == ""


def test_check_mixed_folder_and_a_bad_file(record, tmp_path, capsys):
  plain_csv.write(tmp_path / "bare.csv", record, truth=False)
  plain_csv.write(tmp_path / "truth.csv", record)
  assert main(["data", "check", str(tmp_path), "--format", "csv", "--json"]) == 0
  report = json.loads(capsys.readouterr().out)
  bare, truth = report["sequences"]
  assert bare["floor"]["device"] is None and truth["floor"]["reference"] is None
  assert truth["floor"]["device"]["start"]["ate_ronin_m"] < 0.5
  assert truth["path_length_m"] > 1 and truth["warnings"] == []
  (tmp_path / "broken.csv").write_text("time_s,gyro_x\n0,0\n")
  assert main(["data", "check", str(tmp_path), "--format", "csv"]) == 1
  out, err = capsys.readouterr()
  assert "2 sequences read, 1 bad" in out and f"BAD {tmp_path / 'broken.csv'}: " in out
  assert "broken.csv" in err and "Traceback" not in out + err


def test_split_is_a_list_file_not_a_packaged_split(record, tmp_path):
  for name in ("a", "b"):
    plain_csv.write(tmp_path / "data" / f"{name}.csv", record, truth=False)
  (tmp_path / "val.txt").write_text("# held out\nb\n")
  report = summarise(tmp_path / "data", "csv", tmp_path / "val.txt")
  assert [s["name"] for s in report.sequences] == ["b"]
  with pytest.raises(DataError, match="format 'csv' has no packaged val list: pass a list file"):
    summarise(tmp_path / "data", "csv", "val")

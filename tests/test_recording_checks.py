"""The recording checks (`fdio_jax.data.recording_checks`), row by row of their table.

Every convention mistake of docs/data_limits.md's table, made from a real OxIOD walk, is refused
by name by `fdio data check`, `predict`, `evaluate` and `train`, and read with a warning under
--accept-warnings; every shared OxIOD and ADVIO walk passes.
"""

import json
import pathlib

import numpy as np
import pytest
import recording_variants as rv

from fdio_jax.cli import main
from fdio_jax.config import ExperimentConfig
from fdio_jax.data import recording_checks
from fdio_jax.data.readers import plain_csv, reader
from fdio_jax.data.sources import load_split, sequence_names
from fdio_jax.errors import ExcludedSequence
from fdio_jax.inference import Streamer
from fdio_jax.train.checkpoint import restore_best

# variant -> (check, a fragment of its finding's message)
EXPECTED = {
  "acc in g": ("gravity", "the accelerometer is in g"),
  "acc in iOS's sign": ("gravity", "iOS's sign"),
  "gyro and acc columns swapped": ("gravity", "columns are swapped"),
  "quaternion x, y, z, w": ("gravity", "(x, y, z, w) order"),
  "quaternion conjugate": ("gravity", "world -> device"),
  "quaternion identity": ("sensors", "the orientation turns at 0.00x the gyro's rate"),
  "time in deciseconds": ("time", "the time stamps give 20 Hz"),
  "imu at 10 Hz": ("time", "acc carries new samples at about 10 Hz"),
  "imu at 2.5 Hz": ("time", "acc carries new samples at about 2 Hz"),
  "gyro zero": ("sensors", "(all zero)"),
  "acc frozen": ("sensors", "acc_x holds one value for"),
  "gaps of 0.4 s": ("time", "the longest 0.45 s"),
  "truth mirrored": ("ground_truth", "a mirror image fits the IMU"),
  "truth turned 90 deg": ("ground_truth", "the track is turned"),
  "truth scaled x10": ("ground_truth", "9.85x what the IMU felt"),
  "truth standing still": ("ground_truth", "0.00x what the IMU felt"),
  "truth with 0.3 s dropouts": ("ground_truth", "a dropout to (0, 0, 0) of 0.3"),
}
GROUND_TRUTH_ROWS = [v for v, (check, _) in EXPECTED.items() if check == "ground_truth"]
IMU_ROWS = [v for v in EXPECTED if v not in GROUND_TRUTH_ROWS]


def _stem(variant: str) -> str:
  return "".join(c if c.isalnum() else "_" for c in variant)


@pytest.fixture(scope="module")
def recordings(oxiod_root, tmp_path_factory):
  """A folder of CSV recordings: ``base`` and one per variant, each in a folder of its own."""
  root = tmp_path_factory.mktemp("recordings")
  base = rv.base_record(oxiod_root)
  plain_csv.write(root / "base" / "base.csv", base)
  for variant in EXPECTED:
    rv.write_variant(root / _stem(variant) / f"{_stem(variant)}.csv", base, variant)
  return root


def test_the_base_recording_keeps_every_convention(recordings):
  record = plain_csv.read(recordings / "base", "base")
  assert recording_checks.findings(record) == []


@pytest.mark.parametrize("variant", list(EXPECTED))
def test_each_mistake_is_found_by_its_check(recordings, variant):
  stem = _stem(variant)
  record = plain_csv.read(recordings / stem, stem)
  found = recording_checks.findings(record)
  check, fragment = EXPECTED[variant]
  assert any(f.check == check and fragment in f.message() for f in found), [
    f.message() for f in found
  ]


def test_data_check_refuses_every_mistake_and_accepts_them_when_asked(recordings, capsys):
  argv = ["data", "check", str(recordings), "--format", "csv", "--json"]
  assert main(argv) == 1
  report = json.loads(capsys.readouterr().out)
  assert [s["name"] for s in report["sequences"]] == ["base/base"]
  assert report["sequences"][0]["warnings"] == []
  assert len(report["errors"]) == len(EXPECTED)
  for variant in EXPECTED:
    stem = _stem(variant)
    (error,) = [e for e in report["errors"] if e.startswith(str(recordings / stem / stem))]
    assert EXPECTED[variant][1] in error and "--accept-warnings" in error, error
  assert main([*argv, "--accept-warnings"]) == 0
  report = json.loads(capsys.readouterr().out)
  assert report["errors"] == [] and len(report["sequences"]) == len(EXPECTED) + 1
  for summary in report["sequences"]:
    variant = next((v for v in EXPECTED if _stem(v) == summary["name"].split("/")[0]), None)
    if variant is not None:
      assert any(EXPECTED[variant][1] in w for w in summary["warnings"]), summary["warnings"]
    assert summary["recording_checks"]["world_force"] is not None


@pytest.mark.parametrize("variant", IMU_ROWS)
def test_predict_refuses_by_name(recordings, tiny_workdir, tmp_path, capsys, variant):
  stem = _stem(variant)
  argv = ["predict", "--workdir", str(tiny_workdir), "--data", str(recordings / stem)]
  argv += ["--format", "csv", "--sequence", stem, "--out", str(tmp_path / "out")]
  assert main(argv) == 2
  err = capsys.readouterr().err
  assert EXPECTED[variant][1] in err and "Traceback" not in err, err
  assert not (tmp_path / "out").exists()


def test_predict_with_accepted_warnings_writes_them_into_its_summary(
  recordings, tiny_workdir, tmp_path, capsys
):
  stem = _stem("acc in iOS's sign")
  out = tmp_path / "out"
  argv = ["predict", "--workdir", str(tiny_workdir), "--data", str(recordings / stem)]
  argv += ["--format", "csv", "--sequence", stem, "--out", str(out), "--accept-warnings"]
  assert main(argv) == 0
  assert "iOS's sign" in capsys.readouterr().err
  (track,) = json.loads((out / "summary.json").read_text())["sequences"]
  assert any("iOS's sign" in w for w in track["warnings"])


def _csv_config(recordings: pathlib.Path, variant: str, **data) -> ExperimentConfig:
  split = recordings / f"{_stem(variant)}.txt"
  split.write_text(f"{_stem(variant)}/{_stem(variant)}\n")
  config = ExperimentConfig()
  config.data.format, config.data.root = "csv", str(recordings)
  config.data.train_split = config.data.val_split = config.data.test_split = str(split)
  for key, value in data.items():
    setattr(config.data, key, value)
  return config


@pytest.mark.parametrize("variant", list(EXPECTED))
def test_training_and_evaluation_read_through_the_checks(recordings, variant):
  """`fdio train` (before any step) and `fdio evaluate` read every split through `load_split`."""
  config = _csv_config(recordings, variant)
  for role in ("train", "test"):
    with pytest.raises(recording_checks.RecordingRefused) as e:
      load_split(config, role)
    assert EXPECTED[variant][1] in str(e.value)
  accepted = load_split(_csv_config(recordings, variant, accept_warnings=True), "train")
  assert len(accepted) == 1 and np.isfinite(accepted[0].features).all()


def test_fdio_train_refuses_before_any_step(recordings, tmp_path, capsys):
  config = _csv_config(recordings, "truth mirrored")
  workdir = tmp_path / "run"
  argv = ["train", "--config", "quickstart", "--workdir", str(workdir)]
  argv += ["--config.data.format=csv", f"--config.data.root={config.data.root}"]
  argv += [f"--config.data.{s}_split={config.data.train_split}" for s in ("train", "val", "test")]
  assert main(argv) == 2
  err = capsys.readouterr().err
  assert "a mirror image fits the IMU" in err and "Traceback" not in err, err
  assert not (workdir / "checkpoints").exists()


def test_fdio_evaluate_refuses_by_name(recordings, tiny_workdir, tmp_path, capsys):
  variant = "truth scaled x10"
  config = _csv_config(recordings, variant)
  argv = ["evaluate", "--workdir", str(tiny_workdir), "--data", str(recordings)]
  argv += ["--format", "csv", "--split", config.data.test_split, "--out", str(tmp_path / "o")]
  assert main(argv) == 2
  err = capsys.readouterr().err
  assert EXPECTED[variant][1] in err and "Traceback" not in err, err


def test_every_shared_advio_walk_keeps_every_convention(advio_root):
  """The 12 OxIOD sequences: tests/test_data_oxiod.py reads them all through `fdio data check`."""
  for name in sequence_names(advio_root, "advio"):
    try:
      record = reader("advio").read(advio_root, name, fmt="advio")
    except ExcludedSequence:
      continue
    assert recording_checks.findings(record) == [], name


def _raw_rows(recordings: pathlib.Path, variant: str | None):
  """The CSV file's own rows (t, gyro, acc, orientation), as a logger would push them."""
  stem = "base" if variant is None else _stem(variant)
  path = recordings / stem / f"{stem}.csv"
  header = path.read_text().split("\n", 1)[0].split(",")
  rows = np.loadtxt(path, delimiter=",", skiprows=1)
  col = {name: rows[:, header.index(name)] for name in header}
  return (
    col["time_s"],
    np.stack([col[f"gyro_{a}"] for a in "xyz"], 1),
    np.stack([col[f"acc_{a}"] for a in "xyz"], 1),
    np.stack([col[f"ori_{a}"] for a in "wxyz"], 1),
  )


def _push_seconds(streamer, rows, seconds):
  """Push rows one second (of their own clock) at a time, up to `seconds`; the emitted windows."""
  t = rows[0]
  emitted = []
  for start in np.arange(t[0], t[0] + seconds, 1.0):
    sel = (t >= start) & (t < start + 1.0)
    emitted.append(len(streamer.push(*(r[sel] for r in rows))))
  return emitted


@pytest.fixture(scope="module")
def tiny_model(tiny_workdir):
  return restore_best(tiny_workdir)


@pytest.mark.parametrize("variant", [v for v in IMU_ROWS if v != "time in deciseconds"])
def test_the_streamer_refuses_the_imu_mistakes_before_any_position(recordings, tiny_model, variant):
  streamer = Streamer.from_model(*tiny_model)
  rows = _raw_rows(recordings, variant)
  with pytest.raises(recording_checks.RecordingRefused) as e:
    _push_seconds(streamer, rows, 10.0)
  assert EXPECTED[variant][1] in str(e.value) and str(e.value).startswith("stream: ")


def test_the_streamer_goes_on_with_accepted_warnings(recordings, tiny_model):
  variant = "acc in iOS's sign"
  streamer = Streamer.from_model(*tiny_model, accept_warnings=True)
  emitted = _push_seconds(streamer, _raw_rows(recordings, variant), 7.0)
  assert emitted == [0] * 5 + [100, 20]
  assert any(EXPECTED[variant][1] in w for w in streamer.warnings)


def test_the_streamer_refuses_time_stamps_in_deciseconds(recordings, tiny_model):
  rows = _raw_rows(recordings, "time in deciseconds")
  streamer = Streamer.from_model(*tiny_model)
  with pytest.raises(recording_checks.RecordingRefused, match="the time stamps give 20 Hz"):
    _push_seconds(streamer, rows, 10.0)


def test_the_streamer_holds_its_first_seconds_then_returns_them(recordings, tiny_model):
  streamer = Streamer.from_model(*tiny_model)
  emitted = _push_seconds(streamer, _raw_rows(recordings, None), 8.0)
  # Window k closes with sample 10 k + 200 (stride 10, window 200): the 100 windows that the
  # first 6 s close come out together, once those seconds pass the checks; then 20 a second.
  assert emitted == [0] * 5 + [100, 20, 20]
  assert streamer.warnings == []

"""`fdio predict` and the streamer on the suite's trained tiny workdir.

The offline track is the evaluation's reconstruction, the streamed track is the offline one, with or
without ground truth.
"""

import dataclasses
import json
import os

import numpy as np
import pytest

from fdio_jax.cli import main as fdio_main
from fdio_jax.data import load_sequences, prepare, window_starts
from fdio_jax.data.record import SequenceRecord, resample
from fdio_jax.data.sources import resolve_split
from fdio_jax.errors import DataError
from fdio_jax.eval import evaluate_sequences, file_stem
from fdio_jax.eval.config import EvalConfig
from fdio_jax.inference import Streamer, predict_record
from fdio_jax.models.base import eval_forward
from fdio_jax.train.checkpoint import restore_best


@pytest.fixture(scope="module")
def trained(tiny_workdir):
  model, config = restore_best(tiny_workdir)
  records = load_sequences(
    config.data.root, config.data.format, resolve_split(config.data.datasets()[0], "val")
  )
  return model, config, records


def test_predicted_track_is_the_evaluations_start_aligned_reconstruction(trained):
  model, config, records = trained
  forward = eval_forward(model)
  results = evaluate_sequences(
    forward,
    [prepare(r) for r in records],
    mean_velocity=np.zeros(2),
    evaluation=EvalConfig(batch_size=64),
  )
  for record in records:
    track = predict_record(forward, record, batch_size=64)
    starts = window_starts(len(record.t))
    centre = starts + config.model.window // 2  # window 200: the centre is a sample
    np.testing.assert_array_equal(track.t, record.t[centre])
    np.testing.assert_allclose(track.velocity, results["velocities"][record.name], atol=1e-6)
    # evaluate's "start" estimate starts at the true start, rotated by the start yaw.
    est = results["trajectories"][record.name]["est_start"]
    np.testing.assert_allclose(track.start_aligned, est[centre], atol=2e-4)
    np.testing.assert_allclose(track.reference, record.gt_position[:, :2])
    assert track.path_length_m > 1.0


def test_the_track_does_not_need_ground_truth(trained):
  model, _, records = trained
  forward = eval_forward(model)
  with_truth = predict_record(forward, records[0], batch_size=64)
  bare = dataclasses.replace(records[0], gt_position=None, gt_orientation=None)
  without = predict_record(forward, bare, batch_size=64)
  assert without.reference is None and without.start_aligned is None
  np.testing.assert_array_equal(without.position, with_truth.position)
  with pytest.raises(DataError, match="gt_orientation.*data.orientation='reference'"):
    predict_record(forward, bare, orientation="reference")


def _source_at_100_hz(record: SequenceRecord):
  """The record's IMU decimated to 100 Hz with a small clock offset: what a phone might log."""
  keep = slice(0, None, 2)
  return record.t[keep] + 1234.5, record.gyro[keep], record.acc[keep], record.orientation[keep]


def test_streamed_track_equals_the_offline_track_at_any_rate_and_chunking(trained):
  model, config, records = trained
  t, gyro, acc, q = _source_at_100_hz(records[0])
  # Offline: the readers' resampling to 200 Hz, then `predict_record`.
  t200, arrays, _ = resample("test", t, {"gyro": gyro, "acc": acc}, {"q": q})
  offline = predict_record(
    eval_forward(model),
    SequenceRecord("decimated", t200, arrays["gyro"], arrays["acc"], arrays["q"]),
    batch_size=64,
  )
  streamer = Streamer.from_model(model, config)
  chunks = np.cumsum(np.resize([1, 7, 2, 13, 40, 3], len(t)))
  chunks = chunks[chunks < len(t)]
  emitted = [
    streamer.push(*(a[lo:hi] for a in (t, gyro, acc, q)))
    for lo, hi in zip(np.concatenate([[0], chunks]), np.concatenate([chunks, [len(t)]]))
  ]
  assert sum(len(e) == 0 for e in emitted) > 0  # short pushes complete no window
  streamed = {k: np.concatenate([getattr(e, k) for e in emitted]) for k in ("t", "velocity")}
  position = np.concatenate([e.position for e in emitted])
  assert len(streamed["t"]) == len(offline.t)
  np.testing.assert_allclose(streamed["t"], offline.t, rtol=0, atol=1e-9)
  np.testing.assert_allclose(streamed["velocity"], offline.velocity, atol=1e-5)
  np.testing.assert_allclose(position, offline.position, atol=2e-4)


def test_a_refused_push_leaves_the_stream_as_it_was(trained):
  model, config, records = trained
  t, gyro, acc, q = _source_at_100_hz(records[0])
  n = 600
  reference = Streamer.from_model(model, config).push(t[:n], gyro[:n], acc[:n], q[:n])
  streamer = Streamer.from_model(model, config)
  first = streamer.push(t[:300], gyro[:300], acc[:300], q[:300])
  rest = (t[300:n], gyro[300:n], acc[300:n], q[300:n])
  unit_norm_broken = rest[3].copy()
  unit_norm_broken[5] *= 2.0
  for bad, problem in (
    ((rest[0][::-1], *rest[1:]), "stream: t: timestamps not increasing"),
    ((rest[0] + 1.0, *rest[1:]), "stream: t: gap of 1.0"),
    ((*rest[:3], unit_norm_broken), "stream: orientation: 1 quaternions far from unit norm"),
    ((rest[0], rest[1][:, :2], *rest[2:]), "stream: gyro: expected shape"),
    ((rest[0], rest[1] * np.nan, *rest[2:]), "stream: gyro: .* non-finite"),
    ((rest[0], rest[1], rest[2] * 0.0, rest[3]), "stream: acc: all zero"),
    ((rest[0], rest[1] * 1000.0, *rest[2:]), "stream: gyro: .* no phone"),
    ((rest[0], rest[1], rest[2] * (1 + 1j), rest[3]), "stream: acc: expected real numbers, got"),
    (
      (rest[0], rest[1].astype(str), *rest[2:]),
      "stream: gyro: expected real numbers, got dtype <U",
    ),
    ((rest[0][:, None], *rest[1:]), r"stream: t: expected shape \(M,\): .* got \(300, 1\)"),
    ((rest[0][0], rest[1][0], rest[2][0], rest[3][0]), r"stream: t: expected shape \(M,\)"),
    ((rest[0], [[0.0, 0.0, 0.0], [1.0]], *rest[2:]), "stream: gyro: not an array of numbers"),
  ):
    with pytest.raises(DataError, match=problem):
      streamer.push(*bad)
  # An empty push (nothing arrived) changes nothing either.
  assert not len(streamer.push(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4))))
  second = streamer.push(*rest)
  # The first 3 s are held back until the recording checks have seen 5 s (STREAM_CHECK_S).
  assert not len(first) and len(second)
  for key in ("t", "position", "velocity"):
    np.testing.assert_array_equal(
      np.concatenate([getattr(first, key), getattr(second, key)]), getattr(reference, key)
    )


def test_predict_cli_writes_a_track_csv_a_figure_and_a_summary(tiny_workdir, trained, tmp_path):
  model, _, records = trained
  out = tmp_path / "tracks"
  argv = ["predict", "--workdir", str(tiny_workdir), "--split", "val", "--out", str(out)]
  assert fdio_main([*argv, "--batch-size", "64"]) == 0
  summary = json.loads((out / "summary.json").read_text())
  assert [s["name"] for s in summary["sequences"]] == [r.name for r in records]
  for record, row in zip(records, summary["sequences"]):
    track = predict_record(eval_forward(model), record, batch_size=64)
    stem = file_stem(record.name)
    header = (out / f"{stem}.csv").read_text().splitlines()[0]
    assert header == "time_s,x_m,y_m,vx_mps,vy_mps"
    written = np.loadtxt(out / f"{stem}.csv", delimiter=",", skiprows=1)
    expected = np.column_stack([track.t, track.position, track.velocity])
    np.testing.assert_allclose(written, expected, rtol=1e-8, atol=1e-8)
    assert (out / f"{stem}.png").stat().st_size > 10_000
    assert row["has_ground_truth"] and row["path_length_m"] == pytest.approx(track.path_length_m)


def test_predict_cli_names_a_bad_source_in_one_line(tiny_workdir, tmp_path, capsys):
  out = str(tmp_path / "o")
  assert fdio_main(["predict", "--workdir", str(tmp_path / "missing"), "--out", out]) == 2
  assert "--workdir" in capsys.readouterr().err
  code = fdio_main(["predict", "--workdir", str(tiny_workdir), "--sequence", "nope", "--out", out])
  err = capsys.readouterr().err
  assert code == 2 and "nope" in err and "Traceback" not in err


@pytest.mark.parametrize(
  ("command", "flags", "message"),
  [
    ("predict", ["--batch-size", "100000000"], "100000000 windows: must be 1 to 65536"),
    ("predict", ["--batch-size", "0"], "0 windows: must be 1 to 65536"),
    ("evaluate", ["--batch-size", "1.5"], "'1.5' is not a whole number"),
    ("evaluate", ["--rte-seconds", "inf"], "--rte-seconds must be a finite number of s > 0"),
    ("evaluate", ["--rte-seconds", "nan"], "--rte-seconds must be a finite number of s > 0"),
  ],
)
def test_request_sizes_out_of_range_are_one_line_errors(
  tiny_workdir, tmp_path, capsys, command, flags, message
):
  out = tmp_path / "o"
  argv = [command, "--workdir", str(tiny_workdir), "--out", str(out), *flags]
  try:
    code = fdio_main(argv)
  except SystemExit as e:  # argparse's own refusals
    code = e.code
  assert code == 2
  err = capsys.readouterr().err
  assert message in err and "Traceback" not in err and not out.exists()


def test_predict_keeps_the_recordings_and_gives_every_track_a_file_of_its_own(
  tiny_workdir, tmp_path, capsys
):
  from fdio_jax.data import ensure_synthetic
  from fdio_jax.data.readers import plain_csv, reader

  syn = reader("synthetic")
  root = ensure_synthetic(tmp_path / "syn", sequences=3, minutes=0.2, seed=0)
  record = syn.read(root, syn.discover(root)[0], fmt="synthetic")
  walks = tmp_path / "walks"
  for name in ("a b", "a_b", "sub/walk", "sub_walk", "ü"):
    plain_csv.write(walks / f"{name}.csv", record, truth=False)
  # A name whose bytes are not UTF-8 (Latin-1's ÿ): shown as U+FFFD in figures and summary.json.
  plain_csv.write(walks / "w.csv", record, truth=False)
  os.rename(walks / "w.csv", os.fsencode(walks) + b"/w\xffalk.csv")
  before = {p: p.read_bytes() for p in walks.rglob("*.csv")}
  argv = ["predict", "--workdir", str(tiny_workdir), "--data", str(walks), "--format", "csv"]
  for out in (walks, walks / "tracks", tmp_path):
    assert fdio_main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "the data folder" in err and "Traceback" not in err
  assert {p: p.read_bytes() for p in walks.rglob("*.csv")} == before
  out = tmp_path / "tracks"
  assert fdio_main([*argv, "--out", str(out)]) == 0
  summary = json.loads((out / "summary.json").read_text())["sequences"]
  files = [s["file"] for s in summary]
  assert len(set(files)) == 6 and all((out / f).is_file() for f in files)
  assert "w\ufffdalk" in [s["name"] for s in summary] and (out / "w_alk.png").is_file()
  assert not any(f.startswith(".") for f in files)

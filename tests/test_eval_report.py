"""evaluate_sequences -> write_report -> compare: synthetic prepared sequences, a tiny model."""

import dataclasses
import json
import re

import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from fdio_jax.cli import main as fdio_main
from fdio_jax.data import PreparedSequence, window_starts, window_targets
from fdio_jax.eval import (
  ALIGNMENTS,
  METRIC_FIELDS,
  ate,
  compare_runs,
  evaluate_predictions,
  evaluate_sequences,
  load_report,
  predict_windows,
  write_report,
)
from fdio_jax.eval.config import EvalConfig
from fdio_jax.models.base import eval_forward


class TinyModel(nnx.Module):
  """(b, 200, 6) -> (b, 2): linear map of the window mean, with dropout to tell train from eval."""

  def __init__(self, seed: int = 0):
    rngs = nnx.Rngs(seed)
    self.linear = nnx.Linear(6, 2, rngs=rngs)
    self.dropout = nnx.Dropout(0.5, rngs=rngs)

  def __call__(self, x):
    return self.dropout(self.linear(jnp.mean(x, axis=1)))


# The features' frame turns against the reference at this rate (rad/s): the orientation's drift.
DRIFT_RATE = 0.02
START_YAW = 0.6  # rad, v_reference = Rz(START_YAW + DRIFT_RATE t) v_features
MEAN_VELOCITY = np.array([0.3, -0.1])


def _rotate(xy, angle):
  c, s = np.cos(angle), np.sin(angle)
  return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], -1)


def synthetic_sequences():
  """Two short walks of different lengths with random features.

  Each has a reference track, and the same walk in a features' frame that starts START_YAW away from
  it and drifts at DRIFT_RATE.
  """
  rng = np.random.default_rng(0)
  seqs = []
  for name, n in (("walk/a", 2500), ("walk/b", 1700)):
    t = 100.0 + np.arange(n) / 200.0
    heading = np.cumsum(rng.normal(0, 0.01, n))
    ref = 3.0 + np.cumsum(np.stack([np.cos(heading), np.sin(heading)], -1), axis=0) / 200.0
    yaw = START_YAW + DRIFT_RATE * (t - t[0])
    steps = _rotate(np.diff(ref, axis=0), -0.5 * (yaw[1:] + yaw[:-1]))
    frame = np.array([-1.0, 2.0]) + np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)])
    seqs.append(
      PreparedSequence(
        name=name,
        t=t,
        features=rng.normal(size=(n, 6)).astype(np.float32),
        reference_position=ref,
        frame_position=frame,
        start_yaw=START_YAW,
      )
    )
  return seqs


def _ate(est, gt):
  return float(np.sqrt(np.mean(np.square(est - gt))))


@pytest.fixture(scope="module")
def evaluated():
  model = TinyModel()
  seqs = synthetic_sequences()
  return (
    model,
    seqs,
    evaluate_sequences(
      eval_forward(model), seqs, evaluation=EvalConfig(batch_size=64), mean_velocity=MEAN_VELOCITY
    ),
  )


def test_predictions_are_the_eval_mode_model_on_every_window(evaluated):
  model, seqs, _ = evaluated
  assert not model.dropout.deterministic  # the caller's model is left in train mode
  starts = [window_starts(len(s.t)) for s in seqs]
  preds = predict_windows(eval_forward(model), [s.features for s in seqs], starts, batch_size=64)
  model.eval()
  for s, st, p in zip(seqs, starts, preds):
    x = np.stack([s.features[i : i + 200] for i in st])
    np.testing.assert_allclose(p, np.asarray(model(jnp.asarray(x))), rtol=1e-5, atol=1e-6)
  model.train()


def test_every_metric_is_nested_under_its_alignment(evaluated):
  _, seqs, results = evaluated
  metrics = results["metrics"]
  assert [r["name"] for r in metrics["sequences"]] == ["walk/a", "walk/b"]
  assert set(metrics["alignments"]) == set(ALIGNMENTS) and metrics["frame_note"] is None
  assert (
    metrics["orientation"] == "device" and "RoNIN convention" in metrics["fields"]["ate_ronin_m"]
  )
  for name in ALIGNMENTS:
    for key in (*METRIC_FIELDS, "heading_err_deg"):
      values = [r[name][key] for r in metrics["sequences"]]
      assert metrics["mean"][name][key] == pytest.approx(np.mean(values), rel=1e-6), (name, key)
    row = metrics["sequences"][0][name]
    assert row["ate_norm_m"] == pytest.approx(row["ate_ronin_m"] * np.sqrt(2), rel=1e-5)
  # Both sequences are shorter than a minute: RTE uses RoNIN's extrapolation rule.
  assert metrics["rte_delta_samples"] == 12000
  for seq, row in zip(seqs, metrics["sequences"]):
    tr = results["trajectories"][seq.name]
    assert tr["est_start"].shape == tr["reference"].shape == (len(seq.t), 2)
    # One integration in the features' frame, placed three ways.
    est = tr["est_frame"] - seq.frame_position[0]
    np.testing.assert_allclose(
      tr["est_start"], seq.reference_position[0] + _rotate(est, START_YAW), atol=1e-4
    )
    for name, gt in (("start", seq.reference_position), ("frame", seq.frame_position)):
      assert row[name]["ate_ronin_m"] == pytest.approx(_ate(tr[f"est_{name}"], gt), rel=1e-4)
    # The rigid fit is the best rotation + shift: no worse than the start alignment, and the
    # Umeyama optimum of the same estimate.
    assert row["rigid"]["ate_ronin_m"] <= row["start"]["ate_ronin_m"]
    expected = float(
      ate(jnp.asarray(est), jnp.asarray(seq.reference_position, jnp.float32), align="umeyama")
    )
    assert row["rigid"]["ate_ronin_m"] == pytest.approx(expected, rel=1e-3)
  starts = window_starts(1700)
  pred = predict_windows(eval_forward(TinyModel()), [seqs[1].features], [starts], batch_size=64)[0]
  expected = np.sqrt(np.mean(np.square(pred - window_targets(seqs[1], starts))))
  assert metrics["sequences"][1]["vel_rmse_mps"] == pytest.approx(expected, rel=1e-5)


def test_trivial_predictors_are_scored_beside_the_model(evaluated):
  _, seqs, results = evaluated
  metrics = results["metrics"]
  for seq, row in zip(seqs, metrics["sequences"]):
    ref, t = seq.reference_position, seq.t - seq.t[0]
    zero, mean = row["baselines"]["zero_velocity"], row["baselines"]["mean_velocity"]
    # Standing still holds the start; the constant velocity integrates exactly to v t.
    assert zero["start"]["ate_ronin_m"] == pytest.approx(_ate(ref[:1], ref), rel=1e-5)
    assert zero["frame"]["ate_ronin_m"] == pytest.approx(
      _ate(seq.frame_position[:1], seq.frame_position), rel=1e-5
    )
    const = ref[0] + _rotate(MEAN_VELOCITY * t[:, None], START_YAW)
    assert mean["start"]["ate_ronin_m"] == pytest.approx(_ate(const, ref), rel=1e-4)
    assert zero["start"]["heading_err_deg"] == 180.0  # a predictor that never moves
    assert zero["speed_err_mps"] == pytest.approx(
      np.median(np.hypot(*window_targets(seq, window_starts(len(t))).T)), rel=1e-5
    )
    for name in ALIGNMENTS:
      assert row["ate_ratio_to_zero"][name] == pytest.approx(
        row[name]["ate_ronin_m"] / zero[name]["ate_ronin_m"], rel=1e-6
      )
  mean = metrics["mean"]
  assert mean["ate_ratio_to_zero"]["start"] == pytest.approx(
    mean["start"]["ate_ronin_m"] / mean["baselines"]["zero_velocity"]["start"]["ate_ronin_m"]
  )
  assert metrics["mean_velocity_mps"] == pytest.approx(MEAN_VELOCITY.tolist())


def test_true_velocities_score_the_drift_only_under_start(evaluated):
  _, seqs, _ = evaluated
  true = [window_targets(s, window_starts(len(s.t))) for s in seqs]
  metrics = evaluate_predictions(seqs, true, mean_velocity=MEAN_VELOCITY)["metrics"]
  for row in metrics["sequences"]:
    assert row["frame"]["ate_ronin_m"] < 0.01 and row["frame"]["heading_err_deg"] < 1e-3
    assert row["vel_rmse_mps"] < 1e-6
    # The drift, 0.02 rad/s, turns the start-aligned estimate away from the truth.
    assert row["start"]["ate_ronin_m"] > 10 * row["frame"]["ate_ronin_m"]
    assert 0.5 < row["start"]["heading_err_deg"] < np.degrees(DRIFT_RATE * 12.5)


def test_sequences_without_a_frame_track_say_why():
  seqs = [dataclasses.replace(s, frame_position=None, start_yaw=0.0) for s in synthetic_sequences()]
  results = evaluate_sequences(
    eval_forward(TinyModel()),
    seqs,
    evaluation=EvalConfig(batch_size=64),
    mean_velocity=MEAN_VELOCITY,
  )
  metrics = results["metrics"]
  assert metrics["mean"]["frame"] is None and "null" in metrics["frame_note"]
  assert all(
    r["frame"] is None and r["ate_ratio_to_zero"]["frame"] is None for r in metrics["sequences"]
  )
  assert results["trajectories"]["walk/a"]["est_frame"] is None
  json.dumps(metrics, allow_nan=False)


def test_report_files_round_trip(evaluated, tmp_path):
  _, _, results = evaluated
  metrics = results["metrics"]
  write_report(results, tmp_path, title="tiny")
  assert json.loads((tmp_path / "results.json").read_text()) == metrics
  table = (tmp_path / "results.md").read_text()
  assert "| walk/a |" in table and "**mean**" in table and "RoNIN's convention" in table
  assert "zero velocity (stands still)" in table and "Orientation source: device" in table
  assert f"{metrics['mean']['start']['ate_ronin_m']:.3f}" in table
  for name in ("traj_walk_a.png", "traj_walk_b.png", "ate_cdf.png", "rte_cdf.png", "pde_box.png"):
    assert (tmp_path / name).stat().st_size > 10_000, name
  loaded, trajectories = load_report(tmp_path)
  assert loaded == metrics
  for key in ("est_start", "est_rigid", "est_frame", "reference", "frame"):
    np.testing.assert_array_equal(
      trajectories["walk/a"][key], results["trajectories"]["walk/a"][key]
    )


def test_ronin_placement_is_recorded_and_differs(evaluated):
  model, seqs, centre = evaluated
  ronin = evaluate_sequences(
    eval_forward(model),
    seqs,
    evaluation=EvalConfig(batch_size=64, placement="ronin"),
    mean_velocity=MEAN_VELOCITY,
  )
  assert ronin["metrics"]["placement"] == "ronin"
  assert (
    ronin["metrics"]["mean"]["start"]["ate_ronin_m"]
    != centre["metrics"]["mean"]["start"]["ate_ronin_m"]
  )


def test_compare_cli_puts_runs_in_one_table(evaluated, tmp_path, capsys):
  model, seqs, results = evaluated
  other = evaluate_sequences(
    eval_forward(TinyModel(seed=1)),
    seqs,
    evaluation=EvalConfig(batch_size=64),
    mean_velocity=MEAN_VELOCITY,
  )
  for run, res in (("run_a", results), ("run_b", other)):
    write_report(res, tmp_path / run / "eval" / "val", title=run)
  out = tmp_path / "cmp"
  assert (
    fdio_main(["compare", str(tmp_path / "run_a"), str(tmp_path / "run_b"), "--out", str(out)]) == 0
  )
  table = (out / "compare.md").read_text()
  assert "| run_a |" in table and "| run_b |" in table and "| walk/a |" in table
  assert "zero velocity (stands still)" in table
  for name in ("ate_cdf.png", "rte_cdf.png", "pde_box.png", "traj_walk_a.png"):
    assert (out / name).exists(), name
  assert "tables and figures in" in capsys.readouterr().out


def test_compare_cli_reports_missing_evaluations(tmp_path, capsys):
  (tmp_path / "empty").mkdir()
  assert fdio_main(["compare", str(tmp_path / "empty")]) == 2
  assert "run `fdio evaluate" in capsys.readouterr().err


@pytest.mark.parametrize(
  "content, message",
  [
    ("{garbage", "cannot be read as an evaluation report"),
    ("[1, 2]", "not an evaluation report \\(no 'mean' metrics under 'start'\\)"),
    ('{"mean": {"rigid": {}}}', "not an evaluation report \\(no 'mean' metrics under 'start'\\)"),
  ],
  ids=["garbage", "list", "no-start"],
)
def test_compare_refuses_a_results_json_that_is_not_a_report(
  evaluated, tmp_path, capsys, content, message
):
  write_report(evaluated[2], tmp_path / "run_a" / "eval" / "val", title="run_a")
  damaged = tmp_path / "run_b" / "eval" / "val"
  damaged.mkdir(parents=True)
  (damaged / "results.json").write_text(content)
  argv = ["compare", str(tmp_path / "run_a"), str(tmp_path / "run_b"), "--out", str(tmp_path / "c")]
  assert fdio_main(argv) == 2
  err = capsys.readouterr().err
  assert re.search(f"{damaged / 'results.json'}: {message}", err) and "Traceback" not in err


def test_compare_runs_table_matches_loaded_reports(evaluated, tmp_path):
  _, _, results = evaluated
  write_report(results, tmp_path / "a")
  table = compare_runs({"a": load_report(tmp_path / "a")}, tmp_path / "out")
  mean = results["metrics"]["mean"]
  assert f"{mean['start']['ate_ronin_m']:.3f}" in table
  assert f"{mean['ate_ratio_to_zero']['start']:.2f}" in table

"""`fdio evaluate` end to end on a real (tiny) training workdir: checkpoint -> report files."""

import hashlib
import json
import math
import shutil

import jax.numpy as jnp
import numpy as np
import pytest
from train_helpers import PRESET

from fdio_jax.cli import main as fdio_main
from fdio_jax.data import window_starts, window_targets
from fdio_jax.eval import METRIC_FIELDS, load_report
from fdio_jax.inference import load_weights
from fdio_jax.train.checkpoint import restore_best
from fdio_jax.train.config import read_config
from fdio_jax.train.workdir import evaluate_workdir, load_mean_velocity, load_split


@pytest.fixture(scope="module")
def workdir(tmp_path_factory, tiny_workdir):
  # These tests write reports into the workdir: a copy of the suite's trained one.
  run = tmp_path_factory.mktemp("eval_workdir") / "run"
  shutil.copytree(tiny_workdir, run)
  return run


def test_training_evaluates_selection_and_test_splits(workdir):
  for split, role in (("val", "selection"), ("test", "test")):
    metrics = json.loads((workdir / "eval" / split / "results.json").read_text())
    assert (
      metrics["split"] == split and metrics["role"] == role and metrics["orientation"] == "device"
    )
  # The mean-velocity predictor's constant: every training window's target, averaged.
  config = read_config(workdir / "config.json")
  train = load_split(config, "train")
  expected = np.concatenate([window_targets(s, window_starts(len(s.t))) for s in train]).mean(0)
  np.testing.assert_allclose(load_mean_velocity(config, workdir), expected, rtol=1e-5)


def test_evaluate_cli_writes_a_consistent_report(workdir, capsys):
  assert fdio_main(["evaluate", "--workdir", str(workdir), "--split", "test"]) == 0
  outdir = workdir / "eval" / "test"
  metrics = json.loads((outdir / "results.json").read_text())
  rows = metrics["sequences"]
  assert metrics["num_sequences"] == len(rows) >= 1 and metrics["placement"] == "centre"
  assert metrics["role"] == "test" and "null" in metrics["frame_note"]  # synthetic: no frame track
  for row in rows:
    assert row["frame"] is None
    for name in ("start", "rigid"):
      for key in (*METRIC_FIELDS, "heading_err_deg"):
        assert row[name][key] is not None and math.isfinite(row[name][key]), (row["name"], key)
      assert row[name]["ate_norm_m"] == pytest.approx(
        math.sqrt(2) * row[name]["ate_ronin_m"], rel=1e-5
      )
    assert row["rigid"]["ate_ronin_m"] <= row["start"]["ate_ronin_m"] * (1 + 1e-5)
  for key in METRIC_FIELDS:
    assert metrics["mean"]["start"][key] == pytest.approx(
      np.mean([r["start"][key] for r in rows]), rel=1e-6
    )
  table = (outdir / "results.md").read_text()
  assert all(r["name"] in table for r in rows) and "test (held out" in table
  assert f"{metrics['mean']['start']['ate_ronin_m']:.3f}" in table
  pngs = sorted(p.name for p in outdir.glob("*.png"))
  assert {"ate_cdf.png", "rte_cdf.png", "pde_box.png"} <= set(pngs)
  assert sum(p.startswith("traj_") for p in pngs) == len(rows)
  # The saved trajectories are those the metrics came from.
  loaded, trajectories = load_report(outdir)
  assert loaded == metrics and sorted(trajectories) == sorted(r["name"] for r in rows)
  for row in rows:
    traj = trajectories[row["name"]]
    assert traj["est_start"].shape == traj["reference"].shape == (row["num_samples"], 2)
    np.testing.assert_allclose(traj["est_start"][0], traj["reference"][0], atol=1e-4)
    err = traj["est_start"] - traj["reference"]
    assert math.sqrt(np.mean(err**2)) == pytest.approx(row["start"]["ate_ronin_m"], rel=1e-3)
  out = capsys.readouterr().out
  mean = metrics["mean"]
  for words in (
    "RoNIN convention",
    "orientation device",
    "frame n/a",
    "model/zero",
    f"start {mean['start']['ate_ronin_m']:.3f} m",
    f"rigid {mean['rigid']['ate_ronin_m']:.3f} m",
    f"heading error start {mean['start']['heading_err_deg']:.1f} deg",
  ):
    assert words in out, words
  assert fdio_main(["evaluate", "--workdir", str(workdir.parent / "missing")]) == 2


def test_evaluate_workdir_defaults_to_the_validation_split(workdir):
  results, outdir = evaluate_workdir(workdir, placement="ronin")
  assert outdir == workdir / "eval" / "val"
  saved = json.loads((outdir / "results.json").read_text())
  assert saved["placement"] == "ronin" == results["metrics"]["placement"]
  assert saved["role"] == "selection" and "selection" in (outdir / "results.md").read_text()
  assert saved["sequences"] == json.loads(json.dumps(results["metrics"]["sequences"]))


def test_reference_orientation_is_refused_where_the_truth_is_another_body(tmp_path, capsys):
  code = fdio_main(
    [
      "train",
      "--config",
      str(PRESET),
      "--workdir",
      str(tmp_path / "w"),
      f"--config.data.root={tmp_path}",
      "--config.data.format=ronin",
      "--config.data.orientation=reference",
    ]
  )
  assert code == 2
  err = capsys.readouterr().err
  assert "data.orientation='reference'" in err and "Tango" in err and "Traceback" not in err


def test_weights_export_reloads_and_scores_as_the_workdir(workdir, tmp_path, capsys):
  out = tmp_path / "weights"
  assert fdio_main(["export-weights", "--workdir", str(workdir), "--out", str(out)]) == 0
  manifest = json.loads((out / "weights.json").read_text())
  blob = (out / "weights.msgpack").read_bytes()
  assert manifest["model"] == "fdio" and manifest["bytes"] == len(blob)
  assert manifest["sha256"] == hashlib.sha256(blob).hexdigest()
  # The reloaded model is the best checkpoint's, bit for bit, in eval mode.
  model, config = load_weights(out)
  best, _ = restore_best(workdir)
  x = jnp.asarray(np.random.default_rng(0).normal(size=(5, config.model.window, 6)), jnp.float32)
  np.testing.assert_array_equal(np.asarray(model(x)), np.asarray(best(x)))
  card = (out / "MODEL_CARD.md").read_text()
  val = json.loads((workdir / "eval" / "val" / "results.json").read_text())
  assert f"| {val['mean']['start']['ate_ronin_m']:.3f} |" in card and "Known limits" in card
  # `fdio evaluate --weights` reproduces the workdir's evaluation, and writes into --out only.
  for flag, folder in (("--workdir", workdir), ("--weights", out)):
    assert (
      fdio_main(
        ["evaluate", flag, str(folder), "--split", "val", "--out", str(tmp_path / flag.strip("-"))]
      )
      == 0
    )
  reports = [
    json.loads((tmp_path / name / "val" / "results.json").read_text())
    for name in ("workdir", "weights")
  ]
  assert reports[0]["mean"] == reports[1]["mean"] and not (out / "eval").exists()
  capsys.readouterr()
  assert fdio_main(["evaluate", "--weights", str(out)]) == 2
  assert "--weights needs --out" in capsys.readouterr().err
  (out / "weights.msgpack").write_bytes(blob[: len(blob) // 2])
  assert fdio_main(["evaluate", "--weights", str(out), "--out", str(tmp_path / "r2")]) == 2
  assert "weights.msgpack: cannot be read" in capsys.readouterr().err

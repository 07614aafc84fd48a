"""`fdio evaluate` end to end on a real (tiny) training workdir: checkpoint -> report files."""

import json
import math

import numpy as np
import pytest

from fdio_jax.cli import main as fdio_main
from fdio_jax.eval import METRIC_FIELDS, evaluate_workdir, load_report
from train_helpers import tiny_config


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
  from fdio_jax.train.loop import train_and_evaluate

  base = tmp_path_factory.mktemp("eval_workdir")
  run = base / "run"
  train_and_evaluate(tiny_config(base / "data"), run)
  return run


def test_evaluate_cli_writes_a_consistent_report(workdir, capsys):
  assert fdio_main(["evaluate", "--workdir", str(workdir), "--split", "test"]) == 0
  outdir = workdir / "eval" / "test"
  metrics = json.loads((outdir / "results.json").read_text())
  rows = metrics["sequences"]
  assert metrics["num_sequences"] == len(rows) >= 1 and metrics["placement"] == "centre"
  for row in rows:
    for key in (*METRIC_FIELDS, "vel_rmse_mps", "length_m"):
      assert row[key] is not None and math.isfinite(row[key]), (row["name"], key)
    assert row["ate_norm_m"] == pytest.approx(math.sqrt(2) * row["ate_ronin_m"], rel=1e-5)
    assert row["ate_umeyama_norm_m"] <= row["ate_norm_m"] * (1 + 1e-5)
  for key in METRIC_FIELDS:
    assert metrics["mean"][key] == pytest.approx(np.mean([r[key] for r in rows]), rel=1e-6)
  table = (outdir / "results.md").read_text()
  assert all(r["name"] in table for r in rows)
  assert f"{metrics['mean']['ate_ronin_m']:.3f}" in table
  pngs = sorted(p.name for p in outdir.glob("*.png"))
  assert {"ate_cdf.png", "rte_cdf.png", "pde_box.png"} <= set(pngs)
  assert sum(p.startswith("traj_") for p in pngs) == len(rows)
  # The saved trajectories are those the metrics came from.
  loaded, trajectories = load_report(outdir)
  assert loaded == metrics and sorted(trajectories) == sorted(r["name"] for r in rows)
  for row in rows:
    traj = trajectories[row["name"]]
    assert traj["est"].shape == traj["gt"].shape == (row["num_samples"], 2)
    np.testing.assert_allclose(traj["est"][0], traj["gt"][0], atol=1e-4)  # started at the truth
    err = traj["est"] - traj["gt"]
    assert math.sqrt(np.mean(err**2)) == pytest.approx(row["ate_ronin_m"], rel=1e-3)
  out = capsys.readouterr().out
  assert "RoNIN convention" in out and f"{metrics['mean']['ate_ronin_m']:.3f}" in out
  assert fdio_main(["evaluate", "--workdir", str(workdir.parent / "missing")]) == 2


def test_evaluate_workdir_defaults_to_the_validation_split(workdir):
  results, outdir = evaluate_workdir(workdir, placement="ronin")
  assert outdir == workdir / "eval" / "val"
  saved = json.loads((outdir / "results.json").read_text())
  assert saved["placement"] == "ronin" == results["metrics"]["placement"]
  assert saved["sequences"] == json.loads(json.dumps(results["metrics"]["sequences"]))

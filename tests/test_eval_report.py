"""evaluate_sequences -> write_report -> compare, on synthetic prepared sequences and a tiny model."""

import json

import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from fdio_jax.cli import main as fdio_main
from fdio_jax.data import PreparedSequence, window_starts, window_targets
from fdio_jax.eval import compare_runs, evaluate_sequences, load_report, predict_windows, write_report


class TinyModel(nnx.Module):
  """(b, 200, 6) -> (b, 2): a linear map of the window mean, with dropout to tell train from eval."""

  def __init__(self, seed: int = 0):
    rngs = nnx.Rngs(seed)
    self.linear = nnx.Linear(6, 2, rngs=rngs)
    self.dropout = nnx.Dropout(0.5, rngs=rngs)

  def __call__(self, x):
    return self.dropout(self.linear(jnp.mean(x, axis=1)))


def synthetic_sequences():
  """Two short walks (s, m) with random features, of different lengths."""
  rng = np.random.default_rng(0)
  seqs = []
  for name, n in (("walk/a", 2500), ("walk/b", 1700)):
    t = 100.0 + np.arange(n) / 200.0
    heading = np.cumsum(rng.normal(0, 0.01, n))
    pos = np.cumsum(np.stack([np.cos(heading), np.sin(heading)], -1), axis=0) / 200.0
    seqs.append(PreparedSequence(name=name, t=t, features=rng.normal(size=(n, 6)).astype(np.float32),
                                 position=pos))
  return seqs


@pytest.fixture(scope="module")
def evaluated():
  model = TinyModel()
  seqs = synthetic_sequences()
  return model, seqs, evaluate_sequences(model, seqs, batch_size=64)


def test_predictions_are_the_eval_mode_model_on_every_window(evaluated):
  model, seqs, _ = evaluated
  assert not model.dropout.deterministic  # the caller's model is left in train mode
  starts = [window_starts(len(s.t)) for s in seqs]
  preds = predict_windows(model, seqs, starts, batch_size=64)
  model.eval()
  for s, st, p in zip(seqs, starts, preds):
    x = np.stack([s.features[i:i + 200] for i in st])
    np.testing.assert_allclose(p, np.asarray(model(jnp.asarray(x))), rtol=1e-5, atol=1e-6)
  model.train()


def test_results_are_json_with_conventions_and_means(evaluated, tmp_path):
  _, seqs, results = evaluated
  metrics = results["metrics"]
  assert [r["name"] for r in metrics["sequences"]] == ["walk/a", "walk/b"]
  assert "RoNIN convention" in metrics["fields"]["ate_ronin_m"]
  for key in ("ate_ronin_m", "rte_ronin_m", "ate_norm_m", "pde", "vel_rmse_mps"):
    values = [r[key] for r in metrics["sequences"]]
    assert metrics["mean"][key] == pytest.approx(np.mean(values), rel=1e-6)
  row = metrics["sequences"][0]
  assert row["ate_norm_m"] == pytest.approx(row["ate_ronin_m"] * np.sqrt(2), rel=1e-5)
  # Both sequences are shorter than a minute: RTE uses RoNIN's extrapolation rule.
  assert metrics["rte_delta_samples"] == 12000
  tr = results["trajectories"]["walk/b"]
  assert tr["est"].shape == tr["gt"].shape == (1700, 2)
  np.testing.assert_allclose(tr["est"][0], seqs[1].position[0], atol=1e-6)
  starts = window_starts(1700)
  pred = predict_windows(TinyModel(), seqs[1:], [starts], batch_size=64)[0]
  expected = np.sqrt(np.mean(np.square(pred - window_targets(seqs[1], starts))))
  assert metrics["sequences"][1]["vel_rmse_mps"] == pytest.approx(expected, rel=1e-5)

  write_report(results, tmp_path, title="tiny")
  assert json.loads((tmp_path / "results.json").read_text()) == metrics
  table = (tmp_path / "results.md").read_text()
  assert "| walk/a |" in table and "**mean**" in table and "RoNIN's convention" in table
  for name in ("traj_walk_a.png", "traj_walk_b.png", "ate_cdf.png", "rte_cdf.png", "pde_box.png"):
    assert (tmp_path / name).stat().st_size > 10_000, name
  loaded, trajectories = load_report(tmp_path)
  assert loaded == metrics
  np.testing.assert_array_equal(trajectories["walk/a"]["est"], results["trajectories"]["walk/a"]["est"])


def test_ronin_placement_is_recorded_and_differs(evaluated):
  model, seqs, centre = evaluated
  ronin = evaluate_sequences(model, seqs, batch_size=64, placement="ronin")
  assert ronin["metrics"]["placement"] == "ronin"
  assert ronin["metrics"]["mean"]["ate_ronin_m"] != centre["metrics"]["mean"]["ate_ronin_m"]


def test_compare_cli_puts_runs_in_one_table(evaluated, tmp_path, capsys):
  model, seqs, results = evaluated
  other = evaluate_sequences(TinyModel(seed=1), seqs, batch_size=64)
  for run, res in (("run_a", results), ("run_b", other)):
    write_report(res, tmp_path / run / "eval" / "val", title=run)
  out = tmp_path / "cmp"
  assert fdio_main(["compare", str(tmp_path / "run_a"), str(tmp_path / "run_b"), "--out", str(out)]) == 0
  table = (out / "compare.md").read_text()
  assert "| run_a |" in table and "| run_b |" in table and "| walk/a |" in table
  for name in ("ate_cdf.png", "rte_cdf.png", "pde_box.png", "traj_walk_a.png"):
    assert (out / name).exists(), name
  assert "tables and figures in" in capsys.readouterr().out


def test_compare_cli_reports_missing_evaluations(tmp_path, capsys):
  (tmp_path / "empty").mkdir()
  assert fdio_main(["compare", str(tmp_path / "empty")]) == 2
  assert "run `fdio evaluate" in capsys.readouterr().err


def test_compare_runs_table_matches_loaded_reports(evaluated, tmp_path):
  _, _, results = evaluated
  write_report(results, tmp_path / "a")
  table = compare_runs({"a": load_report(tmp_path / "a")}, tmp_path / "out")
  mean_ate = results["metrics"]["mean"]["ate_ronin_m"]
  assert f"{mean_ate:.3f}" in table

"""A run of two datasets end to end.

Per-dataset validation, the selection number, the final evaluation of each, and `fdio evaluate`
picking a dataset of the run.
"""

import json

import numpy as np
import pytest
from train_helpers import tiny_config

from fdio_jax.cli import main as fdio_main
from fdio_jax.data.sources import dataset_of
from fdio_jax.errors import ConfigError
from fdio_jax.metrics_log import METRICS_JSONL, read_metrics
from fdio_jax.train.loop import selection_mse, train_and_evaluate


def _two_sources(root):
  """One simulated root read as two datasets.

  "walks" validates on the val split, "others" on the test split (so that their validation numbers
  differ).
  """
  sources = (
    f"({{'name': 'walks', 'format': 'synthetic', 'root': '{root}'}}, "
    f"{{'name': 'others', 'format': 'synthetic', 'root': '{root}', 'val_split': 'test', "
    "'test_split': 'val', 'weight': 3.0})"
  )
  return tiny_config(root, f"--config.data.sources={sources}", "--config.train.epochs=2")


@pytest.fixture(scope="module")
def mixed_run(tmp_path_factory):
  base = tmp_path_factory.mktemp("mixed")
  config = _two_sources(base / "data")
  summary = train_and_evaluate(config, base / "run")
  return base, config, summary


@pytest.mark.slow
def test_each_dataset_is_validated_and_the_schedule_follows_their_mean(mixed_run):
  base, config, summary = mixed_run
  epochs = [r for r in read_metrics(base / "run" / METRICS_JSONL) if r["type"] == "epoch"]
  assert len(epochs) == 2
  for row in epochs:
    walks, others = row["val_mse/walks"], row["val_mse/others"]
    assert walks != others
    assert row["val_mse"] == pytest.approx((walks + others) / 2, rel=1e-12)
  best = min(epochs, key=lambda r: r["val_mse"])
  assert summary["best_epoch"] == best["epoch"] and summary["best_val_mse"] == best["val_mse"]
  # The final evaluation scores each dataset's splits, in folders named by dataset.
  assert set(summary["eval"]) == {"walks", "others"}
  for name, role_of in (("walks", {"val": "selection", "test": "test"}), ("others", {})):
    dataset = next(d for d in config.data.datasets() if d.name == name)
    for key, split in (("selection", dataset.val_split), ("test", dataset.test_split)):
      metrics = json.loads((base / "run" / "eval" / f"{name}-{split}" / "results.json").read_text())
      assert metrics["dataset"] == name and metrics["format"] == "synthetic"
      assert metrics["role"] == role_of.get(split, key)
      assert summary["eval"][name][key]["start"]["ate_ronin_m"] == pytest.approx(
        metrics["mean"]["start"]["ate_ronin_m"]
      )


def test_selection_is_the_mean_of_the_datasets_or_of_all_their_windows():
  sums = {"a": (8.0, 2.0), "b": (2.0, 8.0)}  # MSEs 2.0 and 0.125
  assert selection_mse(sums, "mean") == pytest.approx((2.0 + 0.125) / 2)
  assert selection_mse(sums, "pooled") == pytest.approx(10.0 / 20.0)
  assert selection_mse({"a": (8.0, 2.0)}, "mean") == selection_mse({"a": (8.0, 2.0)}, "pooled")


@pytest.mark.slow
def test_evaluate_picks_one_of_the_run_datasets(mixed_run, capsys):
  base, config, _ = mixed_run
  with pytest.raises(ConfigError, match="trained on 2 datasets"):
    dataset_of(config)
  assert fdio_main(["evaluate", "--workdir", str(base / "run")]) == 2
  assert "trained on 2 datasets (walks, others)" in capsys.readouterr().err
  root = str(base / "data")
  code = fdio_main(["evaluate", "--workdir", str(base / "run"), "--format", "synthetic"])
  assert code == 0
  # Two datasets share format and root: the first is taken, its validation split scored.
  metrics = json.loads((base / "run" / "eval" / "walks-val" / "results.json").read_text())
  assert metrics["role"] == "selection"
  assert dataset_of(config, fmt="synthetic", root=root).name == "walks"
  with pytest.raises(ConfigError, match="pass its --data root"):
    dataset_of(config, fmt="ridi")
  assert np.isfinite(metrics["mean"]["start"]["ate_ronin_m"])

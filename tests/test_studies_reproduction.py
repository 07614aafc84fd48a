"""The reproduction table (`fdio compare --results DIR`): runs grouped by model over seeds."""

import json

import pytest
from test_eval_report import MEAN_VELOCITY, synthetic_sequences

from fdio_jax.cli import main as fdio_main
from fdio_jax.config import default_config, save_config
from fdio_jax.data import window_starts, window_targets
from fdio_jax.eval import evaluate_predictions, write_report
from fdio_jax.models import model_config
from fdio_jax.studies.reproduction import load_runs, reproduction_table

# Each run predicts the true window velocities (features' frame) scaled by this gain: the runs
# differ, seeds of one model differ a little, and every score is a real one of the evaluator.
RUNS = {("fdio", 0): 0.9, ("fdio", 1): 0.8, ("ronin_resnet18", 0): 0.5}


@pytest.fixture(scope="module")
def results_dir(tmp_path_factory):
  root = tmp_path_factory.mktemp("results")
  seqs = synthetic_sequences()
  truth = [window_targets(s, window_starts(len(s.t)), track=s.frame_position) for s in seqs]
  for (model, seed), gain in RUNS.items():
    folder = root / f"{model}-s{seed}"
    config = default_config()
    config.model = model_config(model)
    config.train.seed, config.data.format = seed, "oxiod"
    folder.mkdir()
    save_config(config, folder / "config.json")
    groups = (
      {"grad_norm_conv_branch": gain / 10, "grad_norm_mamba_branch": gain}
      if model == "fdio"
      else {}
    )
    # ResNet's run logs trajectory terms (as a segment run does, whatever their weights).
    terms = [
      {"traj_ate": 10 * gain + k, "traj_rte": gain} if model != "fdio" else {} for k in range(3)
    ]
    (folder / "metrics.jsonl").write_text(
      "".join(
        json.dumps(
          {
            "type": "train",
            "epoch": e,
            "step": e * 3 + k,
            "grad_norm": gain + k,
            **groups,
            **terms[k],
          }
        )
        + "\n"
        for e in range(3)
        for k in range(3)
      )
      + "".join(
        json.dumps({"type": "epoch", "epoch": e, "step": e * 3 + 2, "val_mse": gain / (e + 1)})
        + "\n"
        for e in range(3)
      )
    )
    (folder / "run.json").write_text(
      json.dumps(
        {
          "invocations": [
            {
              "command": f"fdio train --config.model.name={model} --config.train.seed={seed}",
              "commit": "0123456789abcdef0123456789abcdef01234567",
            }
          ]
        }
      )
    )
    results = evaluate_predictions(seqs, [gain * v for v in truth], mean_velocity=MEAN_VELOCITY)
    results["metrics"].update(split="val", role="selection")
    write_report(results, folder / "eval" / "val", title=folder.name)
  return root


def row(table: str, label: str) -> list[str]:
  line = next(l for l in table.splitlines() if l.startswith(f"| {label} |"))
  return [c.strip() for c in line.strip("|").split("|")]


def test_models_are_averaged_over_their_seeds(results_dir):
  runs = load_runs(results_dir)
  assert [(r["model"], r["seed"]) for r in runs] == sorted(RUNS)
  assert runs[0]["val_mse"] == [(0, 0.9), (1, 0.45), (2, 0.3)]
  # Medians over each epoch's steps (gain + 0, 1, 2): gain + 1; FDIO's branch groups beside.
  assert runs[0]["grad_norms"][1] == pytest.approx(
    {"grad_norm": 1.9, "grad_norm_conv_branch": 0.09, "grad_norm_mamba_branch": 0.9}
  )
  assert runs[2]["grad_norms"][0] == pytest.approx({"grad_norm": 1.5})
  assert runs[0]["trajectory_terms"] == {}
  assert runs[2]["trajectory_terms"][2] == pytest.approx({"traj_ate": 6.0, "traj_rte": 0.5})
  table = reproduction_table(runs)
  ate = {(r["model"], r["seed"]): r["metrics"]["mean"]["start"]["ate_ronin_m"] for r in runs}
  a, b = ate[("fdio", 0)], ate[("fdio", 1)]
  assert a != b
  cells = row(table, "fdio")
  assert cells[1] == "0, 1"
  assert cells[2] == f"{(a + b) / 2:.3f} ± {abs(a - b) / 2:.3f}"
  assert (
    row(table, "ronin_resnet18")[2] == f"{ate[('ronin_resnet18', 0)]:.3f}"
  )  # one seed: no spread
  gain = 100 * (ate[("ronin_resnet18", 0)] - (a + b) / 2) / ate[("ronin_resnet18", 0)]
  assert row(table, "FDIO vs RoNIN ResNet (% lower)")[2] == f"{gain:+.0f} %"
  zero = runs[0]["metrics"]["mean"]["baselines"]["zero_velocity"]["start"]["ate_ronin_m"]
  assert row(table, "zero velocity (stands still)")[2] == f"{zero:.3f}"
  # The paper's OxIOD numbers beside ours, and every run's command and commit.
  assert "| ronin_resnet18 | 3.498 | 1.305 |" in table
  assert "`fdio-s1` (commit 0123456): `fdio train --config.model.name=fdio" in table
  assert "| epoch | grad_norm | grad_norm_conv_branch | grad_norm_mamba_branch |" in table
  assert "| 2 | 1.8000 | 0.0800 | 0.8000 |" in table  # fdio-s1, epoch 2
  assert "`ronin_resnet18-s0`: median gradient norm" not in table  # no groups logged
  assert "`ronin_resnet18-s0`: median trajectory terms per epoch" in table
  assert "`fdio-s0`: median trajectory terms" not in table  # none logged
  # ResNet-s0 (gain 0.5): terms 5, 6, 7 and 0.5, grad norms 0.5, 1.5, 2.5 per epoch.
  assert (
    "| epoch | traj_ate | traj_rte | grad_norm |\n|---|---|---|---|\n| 0 | 6.000 | 0.500 | 1.500 |"
    in table
  )


def test_compare_cli_writes_the_table_and_refuses_mixed_arguments(results_dir, tmp_path, capsys):
  assert fdio_main(["compare", "--results", str(results_dir), "--out", str(tmp_path)]) == 0
  assert (tmp_path / "reproduction.md").read_text() in capsys.readouterr().out
  assert (tmp_path / "val_mse.png").stat().st_size > 1000
  assert fdio_main(["compare"]) == 2
  assert "give one of: workdirs, --results DIR, --cross DIR" in capsys.readouterr().err
  assert fdio_main(["compare", "--results", str(tmp_path / "none")]) == 2
  assert "no <run>/eval/val/results.json" in capsys.readouterr().err


def test_trajectory_and_fine_tuned_runs_get_rows_of_their_own():
  from fdio_jax.config import apply_overrides
  from fdio_jax.studies.reproduction import run_label

  def label(*overrides):
    return run_label(apply_overrides(default_config(), list(overrides)).to_dict())

  segments = "--config.data.segment_windows=60"
  start = "--config.train.init_from=weights/fdio-oxiod-s0"
  assert label() == "fdio"
  assert label("--config.train.seed=3") == "fdio"  # seeds share a row
  assert label(segments, "--config.loss.ate=0.02", "--config.loss.rte=0.1", start) == (
    "fdio + ate 0.02, rte 0.1 (from fdio-oxiod-s0, lr 0.0001)"
  )
  assert label(segments, start) == "fdio, velocity on segments (from fdio-oxiod-s0, lr 0.0001)"
  # Another fine-tuning learning rate is another protocol: a row of its own.
  assert label(segments, start, "--config.optim.lr=1e-5") == (
    "fdio, velocity on segments (from fdio-oxiod-s0, lr 1e-05)"
  )
  # A segment run trained from scratch says so, beside the velocity-only runs' plain row.
  assert label(segments, "--config.loss.ate=0.02", "--config.optim.lr=1e-3") == (
    "fdio + ate 0.02 (from scratch, lr 0.001)"
  )
  # Trajectory terms on the eval-mode forward are another arm.
  assert label(
    segments, "--config.loss.ate=0.02", "--config.loss.trajectory_statistics=running", start
  ) == ("fdio + ate 0.02, running statistics (from fdio-oxiod-s0, lr 0.0001)")
  # A changed model field is a row of its own too.
  assert label("--config.model.dropout=0.0", "--config.model.widths=(8, 8, 8, 8)") == (
    "fdio (widths [8, 8, 8, 8], dropout 0)"
  )

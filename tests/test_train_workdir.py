"""`fdio evaluate` end to end on a real (tiny) training workdir: checkpoint -> report files."""

import hashlib
import json
import math
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx
from train_helpers import PRESET

from fdio_jax.cli import main as fdio_main
from fdio_jax.config import read_config
from fdio_jax.data import window_starts, window_targets
from fdio_jax.data.sources import load_split
from fdio_jax.errors import FdioError
from fdio_jax.eval import METRIC_FIELDS, load_report
from fdio_jax.eval.config import EvalConfig
from fdio_jax.eval.mean_train_velocity import load_mean_velocity
from fdio_jax.inference import load_weights
from fdio_jax.inference import weights as weights_module
from fdio_jax.inference.weights import weights_state
from fdio_jax.models.base import eval_forward
from fdio_jax.train.checkpoint import restore_best, restore_step
from fdio_jax.train.workdir import evaluate_workdir

# The evaluations whose figures no test reads leave them out (the slowest part of a report).
NO_FIGURES = "--no-figures"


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
  results, outdir = evaluate_workdir(workdir, evaluation=EvalConfig(placement="ronin"))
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
  # The reloaded model is the best checkpoint's, bit for bit (every parameter and running
  # statistic), in eval mode (no dropout, running statistics).
  model, _ = load_weights(out)
  best, _ = restore_best(workdir)
  reloaded, kept = weights_state(model), weights_state(best)
  assert jax.tree.structure(reloaded) == jax.tree.structure(kept)
  for a, b in zip(jax.tree.leaves(reloaded), jax.tree.leaves(kept)):
    np.testing.assert_array_equal(a, b)
  modes = [
    getattr(node, flag)
    for _, node in nnx.iter_graph(model)
    for flag in ("deterministic", "use_running_average")
    if isinstance(node, nnx.Module) and hasattr(node, flag)
  ]
  assert modes and all(modes)
  card = (out / "MODEL_CARD.md").read_text()
  val = json.loads((workdir / "eval" / "val" / "results.json").read_text())
  assert f"| {val['mean']['start']['ate_ronin_m']:.3f} |" in card and "Known limits" in card
  # `fdio evaluate --weights` reproduces the workdir's evaluation, and writes into --out only.
  for flag, folder in (("--workdir", workdir), ("--weights", out)):
    assert (
      fdio_main(
        [
          "evaluate",
          flag,
          str(folder),
          "--split",
          "val",
          "--out",
          str(tmp_path / flag.strip("-")),
          NO_FIGURES,
        ]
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
  # A truncated file: refused by its hash before anything is read from it.
  assert "weights.msgpack: SHA-256" in capsys.readouterr().err


def test_float16_weights_round_the_large_arrays_and_load_as_the_network_float32(
  workdir, tmp_path, monkeypatch
):
  # The tiny model's arrays are all below the real threshold: lower it so that most are rounded.
  monkeypatch.setattr(weights_module, "FLOAT16_MIN_SIZE", 64)
  full, half = tmp_path / "full", tmp_path / "half"
  assert fdio_main(["export-weights", "--workdir", str(workdir), "--out", str(full)]) == 0
  args = ["export-weights", "--workdir", str(workdir), "--out", str(half), "--dtype", "float16"]
  assert fdio_main(args) == 0
  manifest = json.loads((half / "weights.json").read_text())
  assert manifest["dtype"] == "float16" and manifest["float16_min_size"] == 64
  assert json.loads((full / "weights.json").read_text())["dtype"] == "float32"
  model, config = load_weights(half)
  reference, _ = load_weights(full)
  params = jax.tree.leaves(nnx.state(model, nnx.Param))
  assert params and all(p.dtype == jnp.float32 for p in params)
  # Two bytes saved per rounded value (and up to 3 per array on msgpack's length headers).
  rounded = [a.size for a in jax.tree.leaves(weights_state(reference)) if a.size >= 64]
  saved = (full / "weights.msgpack").stat().st_size - manifest["bytes"]
  assert 2 * sum(rounded) <= saved <= 2 * sum(rounded) + 3 * len(rounded)
  # A stored array of 64 values or more is the float32 one rounded to float16 (11 significant
  # bits); a smaller one is kept bit for bit.
  pairs = list(zip(params, jax.tree.leaves(nnx.state(reference, nnx.Param))))
  assert any(p.size >= 64 for p, _ in pairs) and any(p.size < 64 for p, _ in pairs)
  for got, want in pairs:
    want = np.asarray(want)
    expected = want.astype(np.float16) if want.size >= 64 else want
    np.testing.assert_array_equal(np.asarray(got), expected)
  x = jnp.asarray(np.random.default_rng(1).normal(size=(8, config.model.window, 6)), jnp.float32)
  np.testing.assert_allclose(
    np.asarray(eval_forward(model)(x)), np.asarray(eval_forward(reference)(x)), rtol=0.02, atol=2e-3
  )


def test_float16_storage_keeps_the_arrays_below_the_threshold_float32(tmp_path):
  n = weights_module.FLOAT16_MIN_SIZE
  values = np.random.default_rng(0).normal(size=n).astype(np.float32)
  stored = weights_module._stored({"big": values, "small": values[: n - 1]}, "float16", tmp_path)
  assert stored["big"].dtype == np.float16 and stored["small"].dtype == np.float32
  np.testing.assert_array_equal(stored["small"], values[: n - 1])
  np.testing.assert_array_equal(stored["big"], values.astype(np.float16))


def test_a_weights_folder_converted_to_float16_is_the_float16_export(
  workdir, tmp_path, capsys, monkeypatch
):
  monkeypatch.setattr(weights_module, "FLOAT16_MIN_SIZE", 64)  # as above: most arrays rounded
  full, direct, converted = tmp_path / "full", tmp_path / "direct", tmp_path / "converted"
  assert fdio_main(["export-weights", "--workdir", str(workdir), "--out", str(full)]) == 0
  half = ["--out", str(direct), "--dtype", "float16"]
  assert fdio_main(["export-weights", "--workdir", str(workdir), *half]) == 0
  args = ["export-weights", "--weights", str(full), "--out", str(converted), "--dtype", "float16"]
  assert fdio_main(args) == 0
  # The same bytes as exporting the workdir at float16: nothing is lost but the rounding.
  assert (converted / "weights.msgpack").read_bytes() == (direct / "weights.msgpack").read_bytes()
  source, manifest = (json.loads((d / "weights.json").read_text()) for d in (full, converted))
  assert manifest["converted_from"] == {"sha256": source["sha256"], "dtype": "float32"}
  storage = ("sha256", "bytes", "dtype", "float16_min_size", "converted_from")
  assert {k: v for k, v in manifest.items() if k not in storage} == {
    k: v for k, v in source.items() if k not in storage
  }
  card, source_card = ((d / "MODEL_CARD.md").read_text() for d in (converted, full))
  assert f"`weights.msgpack` {manifest['bytes'] / 1e6:.1f} MB (float16)" in card
  assert "Converted from the float32 export" in card and card.count("\n") == source_card.count("\n")
  for name in ("config.json", "mean_train_velocity.json"):
    assert (converted / name).read_text() == (full / name).read_text()
  capsys.readouterr()
  again = ["export-weights", "--weights", str(full), "--out", str(full), "--dtype", "float16"]
  assert fdio_main(again) == 2
  assert "is, holds or lies inside the weights folder it reads" in capsys.readouterr().err
  with pytest.raises(FdioError, match="write the converted weights to another folder"):
    weights_module.convert_weights(full, full, dtype="float16")  # the API refuses it too
  assert fdio_main(["export-weights", "--weights", str(tmp_path / "none"), "--out", "x"]) == 2
  assert "--weights" in capsys.readouterr().err


def test_float16_export_refuses_values_beyond_its_range(tmp_path):
  n = weights_module.FLOAT16_MIN_SIZE
  scale = np.ones(n, np.float32)
  scale[1] = 7e4
  tree = {"block": {"scale": scale}, "count": np.array(3)}
  with pytest.raises(FdioError, match="block/scale holds values beyond float16's range"):
    weights_module._stored(tree, "float16", tmp_path)
  scale[1] = np.inf
  stored = weights_module._stored({"w": scale}, "float16", tmp_path)
  assert stored["w"].dtype == np.float16 and np.isinf(stored["w"][1])


def test_test_subsets_are_reported_apart_with_the_configured_rte(tmp_path, workdir):
  from fdio_jax.train.loop import final_evaluation

  model, config = restore_best(workdir)
  first_test = load_split(config, "test")[0].name
  subset = tmp_path / "first_test.txt"
  subset.write_text(first_test + "\n")
  config.eval.test_subsets = (str(subset),)
  config.eval.rte_seconds = 5.0
  run = tmp_path / "run"
  shutil.copytree(workdir, run)
  out = final_evaluation(config, run, model)
  assert set(out) == {"selection", "test", str(subset)}
  report, _ = load_report(run / "eval" / "first_test")
  assert report["role"] == "test" and report["num_sequences"] == 1
  assert [row["name"] for row in report["sequences"]] == [first_test]
  assert report["rte_delta_samples"] == 1000  # 5 s at 200 Hz
  assert out[str(subset)] == report["mean"]


def test_a_test_subset_without_a_list_fails_before_training(tmp_path):
  from train_helpers import tiny_config

  from fdio_jax.errors import DataError
  from fdio_jax.train.loop import train_and_evaluate

  config = tiny_config(tmp_path / "data", "--config.eval.test_subsets=('test_seen',)")
  with pytest.raises(DataError, match="test_seen"):
    train_and_evaluate(config, tmp_path / "run")
  assert not (tmp_path / "run" / "metrics.jsonl").exists()


def _kept_steps(workdir, folder):
  return sorted(int(p.name) for p in (workdir / folder).iterdir() if p.name.isdigit())


# Seconds of compilation or a training run each (the fast tier stays under 10 minutes).
@pytest.mark.slow
def test_evaluate_any_kept_step(tmp_path, workdir, capsys):
  best = _kept_steps(workdir, "best")[-1]
  other = next(s for s in reversed(_kept_steps(workdir, "checkpoints")) if s != best)
  for step in (best, other):
    assert fdio_main(["evaluate", "--workdir", str(workdir), "--step", str(step), NO_FIGURES]) == 0
  rte = ["--rte-seconds", "5", "--out", str(tmp_path / "rte"), NO_FIGURES]
  assert fdio_main(["evaluate", "--workdir", str(workdir), "--step", str(best), *rte]) == 0
  assert load_report(tmp_path / "rte" / "val")[0]["rte_delta_samples"] == 1000  # 5 s at 200 Hz
  reports = {s: load_report(workdir / "eval" / f"step-{s}" / "val")[0] for s in (best, other)}
  # The best step scores as the best checkpoint does; another step is another model.
  assert fdio_main(["evaluate", "--workdir", str(workdir), "--out", str(tmp_path), NO_FIGURES]) == 0
  assert reports[best]["mean"] == load_report(tmp_path / "val")[0]["mean"]
  assert reports[other]["mean"]["start"] != reports[best]["mean"]["start"]
  model, _ = restore_step(workdir, other)
  expected, _ = restore_best(workdir)
  pairs = zip(jax.tree.leaves(weights_state(model)), jax.tree.leaves(weights_state(expected)))
  assert not all(np.array_equal(a, b) for a, b in pairs)
  capsys.readouterr()
  assert fdio_main(["evaluate", "--workdir", str(workdir), "--step", "7"]) == 2
  err = capsys.readouterr().err
  assert "no checkpoint of step 7 is kept" in err and "best/: " in err and str(best) in err
  assert fdio_main(["evaluate", "--weights", str(workdir), "--out", "x", "--step", "7"]) == 2
  assert "--step needs --workdir" in capsys.readouterr().err


def test_evaluate_a_torch_checkpoint_equals_the_same_weights_in_python(tmp_path, workdir, capsys):
  torch = pytest.importorskip("torch")
  from torch_twins import ronin_resnet1d

  from fdio_jax.config import default_config
  from fdio_jax.eval.split import evaluate_model_on_split
  from fdio_jax.models import import_torch_state_dict, model_config

  twin = ronin_resnet1d(seed=0)
  checkpoint = tmp_path / "ronin_resnet.pt"
  torch.save({"model_state_dict": twin.state_dict(), "epoch": 1}, checkpoint)
  data_root = read_config(workdir / "config.json").data.root
  args = ["--data", data_root, "--format", "synthetic", "--split", "val"]
  source = ["--torch-checkpoint", f"ronin_resnet18:{checkpoint}"]
  assert fdio_main(["evaluate", *source, *args, "--out", str(tmp_path / "cli"), NO_FIGURES]) == 0
  cli, _ = load_report(tmp_path / "cli" / "val")
  config = default_config()
  config.model = model_config("ronin_resnet18")
  config.data.root, config.data.format = data_root, "synthetic"
  model = import_torch_state_dict("ronin_resnet18", twin.state_dict())
  (tmp_path / "py").mkdir()
  results, _ = evaluate_model_on_split(model, config, tmp_path / "py", out=tmp_path / "py")
  # Equal up to float32 rounding of the forward (two compilations may sum in another order).
  flat = lambda d: jax.tree.leaves(d)
  np.testing.assert_allclose(flat(cli["mean"]), flat(results["metrics"]["mean"]), rtol=1e-6)
  assert cli["stride"] == 10 and cli["window"] == 200
  assert cli["mean"]["start"]["ate_ronin_m"] > 0
  capsys.readouterr()
  assert fdio_main(["evaluate", *source, "--out", str(tmp_path / "x")]) == 2
  assert "--torch-checkpoint needs --data, --format" in capsys.readouterr().err
  garbage = tmp_path / "garbage.pt"
  garbage.write_bytes(b"not a checkpoint")
  source = ["--torch-checkpoint", f"ronin_resnet18:{garbage}"]
  assert fdio_main(["evaluate", *source, *args, "--out", str(tmp_path / "x")]) == 2
  assert f"--torch-checkpoint {garbage}: " in capsys.readouterr().err
  assert fdio_main(["evaluate", "--torch-checkpoint", "ronin_resnet18", *args, "--out", "x"]) == 2
  assert "expected NAME:FILE" in capsys.readouterr().err

"""The per-sequence files of a report (`write_sequence_files`).

TUM trajectories that evo reads to our own numbers, the per-window CSV, the sigmas of models with an
uncertainty head, the plots.
"""

import dataclasses
import os
import pathlib
import re
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx
from test_baselines import small
from test_eval_report import MEAN_VELOCITY, TinyModel, synthetic_sequences

from fdio_jax.config import read_config
from fdio_jax.data import window_centres, window_starts, window_targets
from fdio_jax.eval import evaluate_predictions, evaluate_sequences, file_stem, write_report
from fdio_jax.eval.config import EvalConfig
from fdio_jax.eval.report import write_tum
from fdio_jax.eval.split import evaluate_model_on_split
from fdio_jax.models.base import eval_copy, eval_forward_with_sigma, has_sigma

file_interface = pytest.importorskip("evo.tools.file_interface")
from evo.core import metrics as evo_metrics  # noqa: E402
from evo.core import sync  # noqa: E402
from evo.main_ape import ape  # noqa: E402

CSV_COLUMNS = ["window", "t_s", "vx_pred_mps", "vy_pred_mps", "vx_true_mps", "vy_true_mps"]
SIGMA_COLUMNS = ["sigma_x_mps", "sigma_y_mps"]


@pytest.fixture(scope="module")
def report(tmp_path_factory):
  """An evaluation of estimates close to the truth.

  Every window's true velocity with a gain, a bias and noise. (A random tiny network's track is
  nearly a straight line, whose mirror image fits the walk about as well: evo mirrored it for 3 of 6
  walks of `TinyModel` seeds 0-2, scoring 0.08-0.2 % below our rigid ATE; see `evo_rmse`.)
  """
  seqs = synthetic_sequences()
  rng = np.random.default_rng(3)
  predictions = []
  for s in seqs:
    true = window_targets(s, window_starts(len(s.t)))
    noise = rng.normal(0.0, 0.05, true.shape)
    predictions.append((0.9 * true + [0.03, -0.02] + noise).astype(np.float32))
  results = evaluate_predictions(seqs, predictions, mean_velocity=MEAN_VELOCITY)
  outdir = tmp_path_factory.mktemp("report")
  write_report(results, outdir, title="near truth")
  return seqs, results, outdir


def _folder(outdir: pathlib.Path, name: str) -> pathlib.Path:
  return outdir / "sequences" / file_stem(name)


def _read_csv(path: pathlib.Path) -> tuple[list[str], np.ndarray]:
  lines = path.read_text().splitlines()
  return lines[0].split(","), np.loadtxt(lines[1:], delimiter=",", ndmin=2)


def evo_rmse(ref_path, est_path, *, align: bool) -> tuple[float, np.ndarray | None]:
  """evo's APE RMSE of a TUM pair, and the fit's 3 x 3 rotation.

  The RMSE is of the translation, in m (the norm convention), after evo's SE(3) Umeyama fit
  (align, no scale) or none.

  evo fits in 3-D. For planar tracks (z = 0) a rotation by pi about an in-plane axis keeps the
  plane and mirrors it, so evo's fit is the best of the rotations about z (our "rigid" fit) and
  the mirror images: it scores a mirrored estimate better than we do, and equals ours exactly when
  the best fit is a rotation, i.e. its rotation's zz entry is +1 (not -1).
  """
  ref, est = sync.associate_trajectories(
    file_interface.read_tum_trajectory_file(ref_path),
    file_interface.read_tum_trajectory_file(est_path),
  )
  assert ref.num_poses == est.num_poses  # every timestamp matched its twin
  result = ape(ref, est, evo_metrics.PoseRelation.translation_part, align=align)
  rotation = result.np_arrays["alignment_transformation_sim3"][:3, :3] if align else None
  return result.stats["rmse"], rotation


def test_each_sequence_gets_tum_tracks_a_window_csv_and_plots(report):
  seqs, results, outdir = report
  for seq in seqs:
    folder = _folder(outdir, seq.name)
    tr = results["trajectories"][seq.name]
    for key in ("reference", "frame", "est_start", "est_rigid", "est_frame"):
      table = np.loadtxt(folder / f"{key}.tum")
      assert table.shape == (len(seq.t), 8), key
      # Timestamps in s from the first sample; x y in m; z 0; the identity quaternion (x y z w).
      np.testing.assert_allclose(table[:, 0], seq.t - seq.t[0], atol=1e-6)
      np.testing.assert_allclose(table[:, 1:3], tr[key], atol=1e-6)
      np.testing.assert_array_equal(table[:, 3:], np.tile([0, 0, 0, 0, 1], (len(seq.t), 1)))
    for name in ("velocity.png", "position_error.png"):
      assert (folder / name).stat().st_size > 10_000, name


def test_a_sequence_without_a_frame_track_gets_no_frame_files(tmp_path):
  seqs = [dataclasses.replace(s, frame_position=None, start_yaw=0.0) for s in synthetic_sequences()]
  true = [window_targets(s, window_starts(len(s.t))) for s in seqs]
  write_report(evaluate_predictions(seqs, true, mean_velocity=MEAN_VELOCITY), tmp_path)
  folder = _folder(tmp_path, "walk/b")
  names = {p.name for p in folder.iterdir()}
  assert names == {
    "reference.tum",
    "est_start.tum",
    "est_rigid.tum",
    "windows.csv",
    "velocity.png",
    "position_error.png",
  }


def test_a_report_without_figures_holds_every_other_file_unchanged(tmp_path):
  seqs = synthetic_sequences()
  true = [window_targets(s, window_starts(len(s.t))) for s in seqs]
  results = evaluate_predictions(seqs, true, mean_velocity=MEAN_VELOCITY)
  write_report(results, tmp_path / "with")
  write_report(results, tmp_path / "without", figures=False)
  files = lambda root: {p.relative_to(root) for p in root.rglob("*") if p.is_file()}
  with_figures, without = files(tmp_path / "with"), files(tmp_path / "without")
  assert without == {p for p in with_figures if p.suffix != ".png"}
  assert len(with_figures - without) == 3 * len(seqs) + 3  # per sequence and the summaries
  for name in without:
    if name.suffix != ".npz":  # npz archives carry their write times
      assert (tmp_path / "with" / name).read_bytes() == (tmp_path / "without" / name).read_bytes()


def test_evo_reads_the_tum_pair_to_our_ate(report):
  seqs, results, outdir = report
  for seq, row in zip(seqs, results["metrics"]["sequences"]):
    folder = _folder(outdir, seq.name)
    ref = folder / "reference.tum"
    # Without a fit, evo scores each written estimate to our number for its alignment.
    for alignment in ("start", "rigid"):
      rmse, _ = evo_rmse(ref, folder / f"est_{alignment}.tum", align=False)
      assert rmse == pytest.approx(row[alignment]["ate_norm_m"], rel=1e-6), alignment
    rmse, _ = evo_rmse(folder / "frame.tum", folder / "est_frame.tum", align=False)
    assert rmse == pytest.approx(row["frame"]["ate_norm_m"], rel=1e-6)
    # evo's own SE(3) Umeyama fit of the start estimate (`evo_ape tum REF EST -a`) is our rigid
    # fit: the same rotation about z (the one taking the start-aligned estimate to the rigid one)
    # and the same ATE, since the best fit here is a rotation, not a mirror image.
    rmse, rotation = evo_rmse(ref, folder / "est_start.tum", align=True)
    assert rotation[2, 2] == pytest.approx(1.0, abs=1e-12)
    turn = np.degrees(np.arctan2(rotation[1, 0], rotation[0, 0]))
    expected_turn = row["rigid_yaw_deg"] - row["start_yaw_deg"]
    assert (turn - expected_turn + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=1e-3)
    assert rmse == pytest.approx(row["rigid"]["ate_norm_m"], rel=1e-6)


def test_evo_mirrors_a_mirrored_estimate_where_our_rigid_fit_cannot(report, tmp_path):
  seqs, results, _ = report
  tr = results["trajectories"][seqs[0].name]
  mirrored = tr["est_start"] * [1.0, -1.0]
  write_tum(tmp_path / "ref.tum", tr["t"], tr["reference"])
  write_tum(tmp_path / "mirrored.tum", tr["t"], mirrored)
  rmse, rotation = evo_rmse(tmp_path / "ref.tum", tmp_path / "mirrored.tum", align=True)
  # evo flips z to undo the mirror, back to the unmirrored estimate's rigid ATE.
  assert rotation[2, 2] == pytest.approx(-1.0, abs=1e-12)
  assert rmse == pytest.approx(results["metrics"]["sequences"][0]["rigid"]["ate_norm_m"], rel=1e-6)


def test_evo_ape_command_line_prints_our_rigid_ate(report, tmp_path):
  evo_ape = pathlib.Path(sys.executable).parent / "evo_ape"
  if not evo_ape.exists():
    pytest.skip(f"no evo_ape beside {sys.executable}")
  seqs, results, outdir = report
  folder = _folder(outdir, seqs[1].name)
  run = subprocess.run(
    [str(evo_ape), "tum", str(folder / "reference.tum"), str(folder / "est_start.tum"), "-a"],
    capture_output=True,
    text=True,
    # A fresh HOME: evo writes its settings file there on a first run.
    env={**os.environ, "HOME": str(tmp_path), "MPLBACKEND": "Agg"},
    timeout=120,
  )
  assert run.returncode == 0, run.stderr
  rmse = float(re.search(r"^\s*rmse\s+([0-9.eE+-]+)", run.stdout, re.MULTILINE).group(1))
  # evo prints 6 significant digits.
  assert rmse == pytest.approx(results["metrics"]["sequences"][1]["rigid"]["ate_norm_m"], rel=1e-5)


def test_windows_csv_holds_the_predictions_and_the_true_window_means(report):
  seqs, results, outdir = report
  for seq in seqs:
    header, table = _read_csv(_folder(outdir, seq.name) / "windows.csv")
    assert header == CSV_COLUMNS  # no uncertainty head: no sigma columns
    starts = window_starts(len(seq.t))
    np.testing.assert_array_equal(table[:, 0], np.arange(len(starts)))
    np.testing.assert_allclose(table[:, 1], window_centres(seq.t, starts) - seq.t[0], atol=1e-6)
    # Written to the float32 digit: read back exactly.
    np.testing.assert_array_equal(table[:, 2:4].astype(np.float32), results["velocities"][seq.name])
    # The targets are the training targets: the features' frame track over each window.
    np.testing.assert_array_equal(table[:, 4:6].astype(np.float32), window_targets(seq, starts))
    first, last = starts[7], starts[7] + 200
    mean = (seq.frame_position[last] - seq.frame_position[first]) / (seq.t[last] - seq.t[first])
    np.testing.assert_allclose(table[7, 4:6], mean, rtol=1e-6)


@pytest.fixture(scope="module")
def tlio():
  """A tiny TLIO network (random weights; its log-sigma head is near 0, sigma near 1 m/s)."""
  return small("tlio_resnet")


def test_sigma_columns_exist_exactly_for_a_model_with_an_uncertainty_head(tlio, tmp_path):
  seqs = synthetic_sequences()
  assert has_sigma(tlio) and has_sigma(small("rnin")) and not has_sigma(TinyModel())
  with pytest.raises(TypeError, match="no sigma"):
    eval_forward_with_sigma(TinyModel())
  results = evaluate_sequences(
    eval_forward_with_sigma(tlio),
    seqs,
    mean_velocity=MEAN_VELOCITY,
    with_sigma=True,
    evaluation=EvalConfig(batch_size=512),
  )
  write_report(results, tmp_path)
  for seq in seqs:
    header, table = _read_csv(_folder(tmp_path, seq.name) / "windows.csv")
    assert header == CSV_COLUMNS + SIGMA_COLUMNS
    np.testing.assert_array_equal(table[:, 6:8].astype(np.float32), results["sigmas"][seq.name])
    np.testing.assert_array_equal(table[:, 2:4].astype(np.float32), results["velocities"][seq.name])
  # The sigma is exp of TLIO's log-sigma head, beside its mean head's velocity (eval mode): checked
  # on the first windows of each sequence, in one jitted call.
  x = np.concatenate([np.stack([s.features[i : i + 200] for i in range(0, 50, 10)]) for s in seqs])
  mean, log_std = nnx.jit(lambda model, x: model.predict(x))(eval_copy(tlio), jnp.asarray(x))
  sigma = np.concatenate([results["sigmas"][s.name][:5] for s in seqs])
  velocity = np.concatenate([results["velocities"][s.name][:5] for s in seqs])
  np.testing.assert_allclose(sigma, np.exp(np.asarray(log_std)), rtol=1e-5)
  np.testing.assert_allclose(velocity, mean, rtol=1e-5, atol=1e-6)


def test_rnin_sigma_is_that_of_its_window_mean():
  model = small("rnin", num_sub_windows=4)
  model.eval()
  x = jnp.asarray(np.random.default_rng(0).normal(size=(3, 200, 6)), jnp.float32)
  velocity, sigma = model.velocity_and_sigma(x)
  means, log_stds = model.predict(x)
  # The mean of 4 independent sub-window velocities: variance sum_i sigma_i^2 / 4^2.
  expected = np.sqrt(np.sum(np.exp(2.0 * np.asarray(log_stds)), axis=1)) / 4.0
  np.testing.assert_allclose(sigma, expected, rtol=1e-5)
  np.testing.assert_allclose(velocity, model(x), rtol=1e-6)


def test_workdir_evaluation_writes_sigmas_only_for_a_sigma_model(tiny_workdir, tlio, tmp_path):
  # The end of training evaluated the tiny FDIO (no uncertainty head) on its validation split.
  fdio_csv = sorted((tiny_workdir / "eval" / "val" / "sequences").glob("*/windows.csv"))
  assert fdio_csv and all(_read_csv(p)[0] == CSV_COLUMNS for p in fdio_csv)
  config = read_config(tiny_workdir / "config.json")
  config.eval.batch_size = 512
  results, outdir = evaluate_model_on_split(tlio, config, tiny_workdir, out=tmp_path)
  names = [r["name"] for r in results["metrics"]["sequences"]]
  assert set(results["sigmas"]) == set(names) == {p.parent.name for p in fdio_csv}
  for name in names:
    header, table = _read_csv(outdir / "sequences" / file_stem(name) / "windows.csv")
    assert header == CSV_COLUMNS + SIGMA_COLUMNS
    np.testing.assert_array_equal(table[:, 6:8].astype(np.float32), results["sigmas"][name])

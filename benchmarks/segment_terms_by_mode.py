"""The trajectory terms of a trained model on its training segments, model mode by model mode.

A trajectory-loss run logs its terms (`traj_ate`, `traj_rte`, `traj_drift` in metrics.jsonl) in
training mode: dropout on, BatchNorm normalising by the statistics of the batch (8 segments of
correlated windows), each segment under its one random yaw and shift. The evaluation scores the
model in eval mode (running statistics, no dropout) on unaugmented walks. This measurement takes a
workdir's best checkpoint and the same segment stream as its training (config.json: split, seed,
segment length and spacing) and reports each term, with the velocity MSE, in four modes:

  train           dropout and batch statistics: what the training step sees and logs;
  batch-stats     batch statistics, dropout off;
  eval            running statistics, dropout off: the mode the evaluation scores;
  eval-unaugmented  eval mode on the same segment starts without random yaw or shift.

The differences say which part of the training-mode terms the evaluated model does not carry.
Medians (and 10th/90th percentiles) over `--batches` batches, m^2 (MSE m^2/s^2); a measurement,
not a timing.

Usage:
  python benchmarks/segment_terms_by_mode.py --workdir runs/trajloss/synthetic/fdio-vel-scratch-s0 \
      [--batches 30] [--split train] [--out DIR]
"""

from __future__ import annotations

import argparse
import itertools
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx
from timing import cpu_name

from fdio_jax.data import pipeline
from fdio_jax.data.sources import load_split
from fdio_jax.eval.trajectory_loss import LOSS_NAMES, trajectory_losses
from fdio_jax.models.losses import squared_error
from fdio_jax.train.checkpoint import restore_best

MODES = ("train", "batch-stats", "eval", "eval-unaugmented")


def _model_in(mode: str, graphdef: nnx.GraphDef, state: nnx.State) -> nnx.Module:
  """A copy of the trained model in `mode` with Variables of its own.

  A plain merge would share the statistics with `state`, and training mode would then update them
  for every later mode.
  """
  model = nnx.merge(graphdef, state, copy=True)
  if mode in ("train", "batch-stats"):
    model.train()
    if mode == "batch-stats":
      model.set_attributes(nnx.Dropout, deterministic=True, raise_if_not_found=False)
  else:
    model.eval()
  return model


def _segment_batches(config, sequences, *, batches: int, augmented: bool) -> list[dict]:
  dc, tc = config.data, config.train
  dataset = pipeline.train_dataset(
    sequences,
    batch_size=tc.batch_size,
    segment_windows=dc.segment_windows,
    stride=dc.segment_stride,
    seed=tc.seed,
    window=config.model.window,
    max_shift=dc.max_shift if augmented else 0,
    rotate=dc.rotate and augmented,
    bias_noise=dc.bias_noise if augmented else 0.0,
    gravity_tilt_noise=dc.gravity_tilt_noise if augmented else 0.0,
    num_epochs=None,
  )
  return list(itertools.islice(dataset, batches))


def measure(workdir: pathlib.Path, *, batches: int, split: str) -> dict:
  """{mode: {term: [value per batch]}} for `MODES` (module docstring)."""
  model, config = restore_best(workdir)
  if not config.data.segment_windows:
    raise SystemExit(f"{workdir / 'config.json'}: data.segment_windows is 0; not a segment run")
  sequences = load_split(config, split)
  graphdef, state = nnx.split(model)
  step_rng = jax.random.key(config.train.seed)
  stream = {
    aug: _segment_batches(config, sequences, batches=batches, augmented=aug)
    for aug in (True, False)
  }

  @nnx.jit
  def terms(model, batch):
    b, k = batch["features"].shape[:2]
    velocity = model(batch["features"].reshape(b * k, *batch["features"].shape[2:]))
    velocity = velocity.astype(jnp.float32).reshape(b, k, 2)
    targets = batch["targets"].astype(jnp.float32)
    out = trajectory_losses(
      velocity,
      targets,
      batch["t"],
      batch["num_windows"],
      rte_delta=config.loss.rte_samples,
      stride=config.data.segment_stride,
      window=config.model.window,
      method=config.eval.method,
    )
    return dict(out, mse=jnp.mean(squared_error(velocity, targets)))

  results = {}
  for mode in MODES:
    rows = []
    for i, batch in enumerate(stream[mode != "eval-unaugmented"]):
      model = _model_in(mode, graphdef, state)
      nnx.reseed(model, default=jax.random.fold_in(step_rng, i))
      values = terms(model, {k: jnp.asarray(v) for k, v in batch.items()})
      rows.append({k: float(v) for k, v in values.items()})
    results[mode] = {k: [r[k] for r in rows] for k in ("mse", *LOSS_NAMES)}
  return {
    "workdir": str(workdir),
    "split": split,
    "batches": batches,
    "segments_per_batch": config.train.batch_size,
    "segment_windows": config.data.segment_windows,
    "model": config.model.name,
    "machine": {"cpu": cpu_name(), "jax": jax.__version__},
    "modes": results,
  }


def _table(result: dict) -> str:
  lines = [
    f"`{result['workdir']}`, {result['split']} split, {result['batches']} batches of "
    f"{result['segments_per_batch']} segments of {result['segment_windows']} windows; "
    "median [10th, 90th percentile]",
    "",
    "| mode | MSE (m^2/s^2) | ATE term (m^2) | RTE term (m^2) | drift term (m^2) |",
    "|---|---|---|---|---|",
  ]
  for mode, values in result["modes"].items():
    cells = []
    for name in ("mse", *LOSS_NAMES):
      lo, mid, hi = np.percentile(values[name], [10, 50, 90])
      cells.append(f"{mid:.4g} [{lo:.3g}, {hi:.3g}]")
    lines.append(f"| {mode} | " + " | ".join(cells) + " |")
  return "\n".join(lines) + "\n"


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--workdir", type=pathlib.Path, required=True)
  parser.add_argument("--batches", type=int, default=30)
  parser.add_argument("--split", default="train")
  parser.add_argument(
    "--out", type=pathlib.Path, default=None, help="writes terms_by_mode.{json,md}"
  )
  args = parser.parse_args()
  result = measure(args.workdir, batches=args.batches, split=args.split)
  table = _table(result)
  print(table)
  if args.out is not None:
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "terms_by_mode.json").write_text(json.dumps(result, indent=2) + "\n")
    (args.out / "terms_by_mode.md").write_text(table)


if __name__ == "__main__":
  main()

"""A training workdir's best checkpoint evaluated on a split: what `fdio evaluate` and the end of
training both run."""

from __future__ import annotations

import os
import pathlib

import jax

from fdio_jax.eval.evaluate import evaluate_sequences
from fdio_jax.eval.report import write_report


def split_label(split: str) -> str:
  """Folder name for a split: its name, or a list file's stem."""
  path = pathlib.Path(split)
  return path.stem if path.suffix or len(path.parts) > 1 else split


def evaluate_workdir(workdir: str | os.PathLike, *, root: str | None = None,
                     fmt: str | None = None, split: str | None = None, batch_size: int = 1024,
                     placement: str = "centre", method: str = "trapezoid"
                     ) -> tuple[dict, pathlib.Path]:
  """Evaluates a workdir's best checkpoint on a split and writes the report.

  Args:
    workdir: training workdir (config.json and a best checkpoint).
    root, fmt: dataset root and format; default the run's config.
    split: "train", "val" or "test" (the config's split of that role), another split name, or a
      list file; default the config's validation split.
    batch_size: windows per forward pass. placement, method: reconstruction (`evaluate_sequences`).

  Returns:
    (`evaluate_sequences`' results, the report folder WORKDIR/eval/<split label>). The report is
    written by process 0 only; every process gets the results.
  """
  # Data and checkpoints belong to other packages that import the evaluation: imported on use.
  from fdio_jax.data import load_sequences, prepare
  from fdio_jax.train.checkpoint import restore_best

  workdir = pathlib.Path(workdir)
  model, config = restore_best(workdir)
  data = config.data
  root = data.root if root is None else root
  fmt = data.format if fmt is None else fmt
  split = data.val_split if split is None else split
  label = split_label(split)
  resolved = {"train": data.train_split, "val": data.val_split, "test": data.test_split}.get(
      split, split)
  sequences = [prepare(r) for r in load_sequences(root, fmt, resolved)]
  results = evaluate_sequences(model, sequences, batch_size=batch_size, window=data.window,
                               stride=data.stride, placement=placement, method=method)
  outdir = workdir / "eval" / label
  if jax.process_index() == 0:
    write_report(results, outdir, title=f"{workdir.name}: {config.model.name} on {fmt} {label}")
  return results, outdir

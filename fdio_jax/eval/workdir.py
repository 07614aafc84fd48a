"""A training workdir's best checkpoint evaluated on a split: what `fdio evaluate` and the end of
training both run."""

from __future__ import annotations

import os
import pathlib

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
  """Evaluates a workdir's best checkpoint on a split and writes the report (single process).

  Args:
    workdir: training workdir (config.json and a best checkpoint).
    root, fmt, split, batch_size, placement, method: as `evaluate_model_on_split`.

  Returns:
    (`evaluate_sequences`' results, the report folder WORKDIR/eval/<split label>).
  """
  # Checkpoints belong to the training package, which imports the evaluation: imported on use.
  from fdio_jax.train.checkpoint import restore_best

  model, config = restore_best(workdir)
  return evaluate_model_on_split(model, config, workdir, root=root, fmt=fmt, split=split,
                                 batch_size=batch_size, placement=placement, method=method)


def evaluate_model_on_split(model, config, workdir: str | os.PathLike, *, root: str | None = None,
                            fmt: str | None = None, split: str | None = None,
                            batch_size: int = 1024, placement: str = "centre",
                            method: str = "trapezoid") -> tuple[dict, pathlib.Path]:
  """Evaluates `model` (trained under `config`, an `ExperimentConfig`) on a split; writes the report.

  Args:
    model: NNX velocity model, (b, window, 6) -> (b, 2) m/s.
    config: the run's config (data root, format, splits, window and stride).
    workdir: the run's workdir; the report goes to WORKDIR/eval/<split label>.
    root, fmt: dataset root and format; default the config's.
    split: "train", "val" or "test" (the config's split of that role), another split name, or a
      list file; default the config's validation split.
    batch_size: windows per forward pass. placement, method: reconstruction (`evaluate_sequences`).

  Returns:
    (`evaluate_sequences`' results, the report folder).
  """
  from fdio_jax.data import load_sequences, prepare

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
  outdir = pathlib.Path(workdir) / "eval" / label
  write_report(results, outdir, title=f"{pathlib.Path(workdir).name}: {config.model.name} on "
               f"{fmt} {label}")
  return results, outdir

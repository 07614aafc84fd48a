"""IMU sequences: the peers' dataset readers, frames, windows, the grain pipeline, the simulator.

Layers, bottom up: `record` (one validated 200 Hz sequence, the resampler) -> `readers` (one module
per dataset layout) -> `frames` (body -> world rotation, OxIOD's Vicon alignment) -> `windows`
(features, targets, window indexing) -> `pipeline` (grain datasets for training and evaluation).
`simulate` writes synthetic dual-device walks in RoNIN's layout; `check` summarises a dataset.
"""

from __future__ import annotations

import os
import pathlib
import sys

from fdio_jax.data import simulate
from fdio_jax.data.readers import FORMATS, reader, split_names
from fdio_jax.data.record import SequenceRecord
from fdio_jax.data.windows import (
  STRIDE,
  WINDOW,
  PreparedSequence,
  WindowGather,
  prepare,
  window_centres,
  window_index,
  window_starts,
  window_targets,
)
from fdio_jax.errors import DataError, ExcludedSequence

__all__ = [
  "FORMATS",
  "STRIDE",
  "WINDOW",
  "PreparedSequence",
  "SequenceRecord",
  "WindowGather",
  "ensure_synthetic",
  "load_sequences",
  "prepare",
  "sequence_names",
  "window_centres",
  "window_index",
  "window_starts",
  "window_targets",
]


def ensure_synthetic(
  root: str | os.PathLike, *, sequences: int = 10, minutes: float = 2.0, seed: int = 0
) -> pathlib.Path:
  """Generate the synthetic dual-device dataset at root once (see `simulate.ensure_synthetic`)."""
  return simulate.ensure_synthetic(root, sequences=sequences, minutes=minutes, seed=seed)


def sequence_names(
  root: str | os.PathLike, fmt: str, split: str | os.PathLike | None = None
) -> list[str]:
  """Names of the sequences of a split (see `load_sequences`), without reading them."""
  mod = reader(fmt)
  root = pathlib.Path(root)
  if fmt == "synthetic" and not root.exists():
    ensure_synthetic(root)
  if not root.is_dir():
    raise DataError(root, "root", "not a directory")
  names = split_names(root, fmt, split) if split is not None else mod.discover(root)
  if not names:
    raise DataError(root, "sequences", f"no {fmt} sequences found")
  return names


def load_sequences(
  root: str | os.PathLike, fmt: str, split: str | os.PathLike | None = None
) -> list[SequenceRecord]:
  """Read the sequences of a dataset, resampled to 200 Hz.

  Args:
    root: the dataset's root folder.
    fmt: one of `FORMATS`. ``"synthetic"`` reads RoNIN's layout and first generates root with
      `ensure_synthetic`'s defaults if it does not exist.
    split: ``"train"``, ``"val"`` or ``"test"`` (the packaged lists, or for ``synthetic`` the
      lists written into root), a path to a list file, or None for every sequence under root.

  Returns:
    One `SequenceRecord` per listed sequence, in list order, less the sequences that break their
    dataset's conventions (`ExcludedSequence`, e.g. ADVIO's advio-04 and advio-23): each is
    skipped with one line on stderr naming it and the reason.

  Raises:
    DataError: unknown format, missing root or file, any bad input in a sequence (the first), or
      a split of which every sequence is excluded.
  """
  mod = reader(fmt)
  root = pathlib.Path(root)
  records, excluded = [], []
  for name in sequence_names(root, fmt, split):
    try:
      records.append(mod.read(root, name, fmt=fmt))
    except ExcludedSequence as e:
      print(f"excluded {e.name}: {e.reason}", file=sys.stderr)
      excluded.append(e.name)
  if not records:
    raise DataError(
      root, "sequences", f"every {fmt} sequence listed is excluded ({', '.join(excluded)})"
    )
  return records

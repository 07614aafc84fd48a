"""The datasets a run reads and their splits.

Which dataset an evaluation reads (`dataset_of`), the split a role names (`resolve_split`), its
sequences prepared in the run's orientation source (`load_split`), its role in the run's protocol
(`split_role`) and its report folder's name (`report_label`); and reading a split's sequences
(`load_sequences`). ``config`` is always the run's `fdio_jax.config.ExperimentConfig` (its data
section, and the eval section's test subsets).
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import sys

from fdio_jax.data import recording_checks, simulate
from fdio_jax.data.config import DataSource
from fdio_jax.data.readers import reader, split_names
from fdio_jax.data.record import SequenceRecord
from fdio_jax.data.windows import prepare
from fdio_jax.errors import ConfigError, DataError, ExcludedSequence

# A split's role in a run (`split_role`): it picked the checkpoint, it is a test split, or neither.
ROLES = ("selection", "test", "other")


def sequence_names(
  root: str | os.PathLike, fmt: str, split: str | os.PathLike | None = None
) -> list[str]:
  """Names of the sequences of a split (see `load_sequences`), without reading them."""
  mod = reader(fmt)
  root = pathlib.Path(root)
  if fmt == "synthetic" and not root.exists():
    simulate.ensure_synthetic(root)
  if not root.is_dir():
    raise DataError(root, "root", "not a directory")
  names = split_names(root, fmt, split) if split is not None else mod.discover(root)
  if not names:
    raise DataError(root, "sequences", f"no {fmt} sequences found")
  return names


def read_sequence(
  root: str | os.PathLike, fmt: str, name: str, *, accept_warnings: bool = False
) -> SequenceRecord:
  """Read one sequence with its reader and run the recording checks on it.

  The checks (`fdio_jax.data.recording_checks.verify`) refuse a recording that breaks a
  convention (gravity, sensors, time, ground truth); with accept_warnings it is read, each
  failed check printed on stderr and kept in ``meta["recording_warnings"]``.

  Raises:
    DataError: from the reader (`ExcludedSequence` among them), or `RecordingRefused`.
  """
  record = reader(fmt).read(pathlib.Path(root), name, fmt=fmt)
  record = recording_checks.verify(record, accept_warnings=accept_warnings)
  for warning in record.meta["recording_warnings"]:
    print(f"warning: {record.meta.get('path', name)}: {warning} (accepted)", file=sys.stderr)
  return record


def load_sequences(
  root: str | os.PathLike,
  fmt: str,
  split: str | os.PathLike | None = None,
  *,
  accept_warnings: bool = False,
) -> list[SequenceRecord]:
  """Read the sequences of a dataset, resampled to 200 Hz, each through `read_sequence`.

  Args:
    root: the dataset's root folder.
    fmt: one of `FORMATS`. ``"synthetic"`` reads RoNIN's layout and first generates root with
      `fdio_jax.data.simulate.ensure_synthetic`'s defaults if it does not exist.
    split: ``"train"``, ``"val"`` or ``"test"`` (the packaged lists, or for ``synthetic`` the
      lists written into root), a path to a list file, or None for every sequence under root.
    accept_warnings: read recordings that fail a recording check, with a warning
      (`read_sequence`).

  Returns:
    One `SequenceRecord` per listed sequence, in list order, less the sequences that break their
    dataset's conventions (`ExcludedSequence`, e.g. ADVIO's advio-04 and advio-23): each is
    skipped with one line on stderr naming it and the reason.

  Raises:
    DataError: unknown format, missing root or file, any bad input in a sequence (the first, a
      failed recording check among them), or a split of which every sequence is excluded.
  """
  root = pathlib.Path(root)
  records, excluded = [], []
  for name in sequence_names(root, fmt, split):
    try:
      records.append(read_sequence(root, fmt, name, accept_warnings=accept_warnings))
    except ExcludedSequence as e:
      print(f"excluded {e.name}: {e.reason}", file=sys.stderr)
      excluded.append(e.name)
  if not records:
    raise DataError(
      root, "sequences", f"every {fmt} sequence listed is excluded ({', '.join(excluded)})"
    )
  return records


def split_label(split: str) -> str:
  """Folder name for a split: its name, or a list file's stem."""
  path = pathlib.Path(split)
  return path.stem if path.suffix or len(path.parts) > 1 else split


def dataset_of(config, *, root: str | None = None, fmt: str | None = None) -> DataSource:
  """The dataset an evaluation reads: one of the run's (``config.data.datasets()``), or another.

  With fmt None the run's only dataset (a run of several needs fmt to pick one); with fmt the
  run's dataset of that format (of that format and root, where two share a format); root, where
  given, replaces its root. A format the run never
  trained on is a new dataset named by its format, its splits the packaged lists' names, and needs
  root.

  Raises:
    ConfigError: fmt None for a run of several datasets, or a new format without root.
  """
  datasets = config.data.datasets()
  if fmt is None and len(datasets) > 1:
    raise ConfigError(
      f"this run trained on {len(datasets)} datasets ({', '.join(d.name for d in datasets)}): "
      "pass --format (and --data) to pick the one to evaluate on"
    )
  candidates = [d for d in datasets if fmt is None or d.format == fmt]
  # Two datasets of one format (two simulated sets, say) are told apart by their roots.
  own = next((d for d in candidates if root is None or d.root == str(root)), None)
  own = own or next(iter(candidates), None)
  if own is not None:
    return own if root is None else dataclasses.replace(own, root=str(root))
  if root is None:
    raise ConfigError(f"--format {fmt}: this run never read a {fmt} dataset: pass its --data root")
  return DataSource(name=fmt, format=fmt, root=str(root))


def resolve_split(dataset: DataSource, split: str) -> str:
  """The split a role names; any other name or list file is returned as it is.

  The roles "train", "val" and "test" name the dataset's splits of that role.
  """
  return {
    "train": dataset.train_split,
    "val": dataset.val_split,
    "test": dataset.test_split,
  }.get(split, split)


def load_split(config, split: str, *, dataset: DataSource | None = None) -> list:
  """The `PreparedSequence`s of a split of a dataset, in the run's orientation source.

  The split as `resolve_split` resolves it; the dataset by default the run's only one
  (`dataset_of`).
  """
  dataset = dataset_of(config) if dataset is None else dataset
  return [
    prepare(r, orientation=config.data.orientation)
    for r in load_sequences(
      dataset.root,
      dataset.format,
      resolve_split(dataset, split),
      accept_warnings=config.data.accept_warnings,
    )
  ]


def missing_sequences(root: str | os.PathLike, fmt: str, split: str) -> list[str]:
  """Names a split lists that are not under root (e.g. OxIOD's test set beside a partial copy)."""
  present = set(reader(fmt).discover(pathlib.Path(root)))
  return [n for n in sequence_names(root, fmt, split) if n not in present]


def split_role(config, dataset: DataSource, split: str) -> str:
  """A split's role in the run's protocol: "selection", "test" or "other" (`ROLES`).

  "selection" for a split that picked the checkpoint (the validation split of one of the run's
  datasets), "test" for a test split and its parts (``eval.test_subsets``), "other" for anything
  else.
  """
  resolved = resolve_split(dataset, split)
  if _is_own(config, dataset) and resolved == dataset.val_split:
    return "selection"
  return "test" if resolved in (dataset.test_split, *config.eval.test_subsets) else "other"


def report_label(config, dataset: DataSource, split: str) -> str:
  """The report folder's name for a split of a dataset.

  The split's label (`split_label`) for a run's only dataset, else prefixed with the dataset's
  name ("advio-test").
  """
  label = split_label(resolve_split(dataset, split))
  return (
    label
    if len(config.data.datasets()) == 1 and _is_own(config, dataset)
    else (f"{dataset.name}-{label}")
  )


def _is_own(config, dataset: DataSource) -> bool:
  """Whether `dataset` is one of the run's, by name and format.

  `dataset_of` may have given it another root.
  """
  return any(d.name == dataset.name and d.format == dataset.format for d in config.data.datasets())

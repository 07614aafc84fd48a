"""What a training workdir holds beside its checkpoints, and its best checkpoint evaluated on a
split: what `fdio evaluate` and the end of training both run."""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import pathlib
import shutil
from collections.abc import Sequence

import numpy as np

from fdio_jax.choices import DEFAULT_METHOD, DEFAULT_PLACEMENT, Branch, Method, Placement
from fdio_jax.data import load_sequences, prepare, sequence_names, window_starts, window_targets
from fdio_jax.data.readers import reader
from fdio_jax.data.record import STRIDE, WINDOW
from fdio_jax.errors import ConfigError
from fdio_jax.eval.evaluate import evaluate_sequences, predict_windows
from fdio_jax.eval.report import write_report
from fdio_jax.models.base import eval_forward, eval_forward_with_sigma, has_sigma
from fdio_jax.models.fdio import silence_branch as silenced_copy
from fdio_jax.models.losses import mse
from fdio_jax.train.checkpoint import restore_best
from fdio_jax.train.config import DataSource, ExperimentConfig, from_dict, read_config

# The mean training-window velocity (the "mean_velocity" predictor), cached in the workdir so that
# `fdio evaluate` need not read the training split again.
MEAN_VELOCITY_JSON = "mean_train_velocity.json"
ROLES = ("selection", "test", "other")
# Where `move_run_aside` keeps the runs a workdir held before a restart.
PREVIOUS_RUNS = "previous"


def split_label(split: str) -> str:
  """Folder name for a split: its name, or a list file's stem."""
  path = pathlib.Path(split)
  return path.stem if path.suffix or len(path.parts) > 1 else split


def mean_window_velocity(
  sequences: Sequence, *, window: int = WINDOW, stride: int = STRIDE
) -> np.ndarray:
  """(2,) float64 m/s: the mean target velocity over every window of `PreparedSequence`s, in their
  features' frames and without augmentation (the constant that fits them best in MSE)."""
  targets = [
    window_targets(s, window_starts(len(s.t), window=window, stride=stride), window=window)
    for s in sequences
  ]
  return np.concatenate(targets).astype(np.float64).mean(axis=0)


def save_mean_velocity(workdir: str | os.PathLike, velocity: np.ndarray) -> None:
  (pathlib.Path(workdir) / MEAN_VELOCITY_JSON).write_text(
    json.dumps({"mean_velocity_mps": [float(v) for v in velocity]}) + "\n"
  )


def check_workdir_config(config: ExperimentConfig, workdir: str | os.PathLike) -> None:
  """A workdir belongs to one experiment: resuming it with a different config is refused.

  The saved config.json is read through `from_dict` (so an older file compares in today's
  schema), and both sides are compared field by field after a JSON round trip (tuples and lists
  equal).

  Raises:
    ConfigError: naming every field that differs, old -> new.
  """
  path = pathlib.Path(workdir) / "config.json"
  if not path.exists():
    return
  saved = read_config(path).to_dict()
  new = from_dict(json.loads(json.dumps(config.to_dict()))).to_dict()
  diff = [
    f"{s}.{k}: {saved[s].get(k, '(absent)')!r} -> {new[s][k]!r}"
    for s in new
    for k in new[s]
    if saved[s].get(k, "(absent)") != new[s][k]
  ]
  if diff:
    raise ConfigError(
      f"{workdir} holds a run with another config ({'; '.join(diff)}); "
      "use a new --workdir, or the same config to resume"
    )


def move_run_aside(workdir: str | os.PathLike) -> pathlib.Path | None:
  """Moves everything a run left in `workdir` (checkpoints/, best/, metrics.jsonl, config.json,
  run.json, eval/, ...) into ``WORKDIR/previous/<UTC time>/``, deleting nothing, so that the
  workdir starts a new run (`fdio train --restart`).

  Returns:
    The folder the old run now lives in, or None if there was nothing to move.
  """
  workdir = pathlib.Path(workdir)
  entries = (
    sorted(e for e in workdir.iterdir() if e.name != PREVIOUS_RUNS) if workdir.is_dir() else []
  )
  if not entries:
    return None
  stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
  target = workdir / PREVIOUS_RUNS / stamp
  suffix = 1
  while target.exists():  # two restarts within one second
    target = workdir / PREVIOUS_RUNS / f"{stamp}-{suffix}"
    suffix += 1
  target.mkdir(parents=True)
  for entry in entries:
    shutil.move(str(entry), target / entry.name)
  return target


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
  """The split a role names ("train", "val", "test": the dataset's splits of that role); any other
  name or list file is returned as it is."""
  return {
    "train": dataset.train_split,
    "val": dataset.val_split,
    "test": dataset.test_split,
  }.get(split, split)


def load_split(config, split: str, *, dataset: DataSource | None = None) -> list:
  """The `PreparedSequence`s of a split (as `resolve_split`) of a dataset (default: the run's
  only one, `dataset_of`), in the run's orientation source."""
  dataset = dataset_of(config) if dataset is None else dataset
  return [
    prepare(r, orientation=config.data.orientation)
    for r in load_sequences(dataset.root, dataset.format, resolve_split(dataset, split))
  ]


def load_mean_velocity(config, workdir: str | os.PathLike) -> np.ndarray:
  """The run's mean training-window velocity (2,) m/s: from the workdir, or computed once from the
  training split (and saved) for a workdir that predates the file."""
  path = pathlib.Path(workdir) / MEAN_VELOCITY_JSON
  if path.is_file():
    return np.asarray(json.loads(path.read_text())["mean_velocity_mps"], np.float64)
  train = [
    s for dataset in config.data.datasets() for s in load_split(config, "train", dataset=dataset)
  ]
  velocity = mean_window_velocity(train, window=config.model.window, stride=config.data.stride)
  save_mean_velocity(workdir, velocity)
  return velocity


def missing_sequences(root: str | os.PathLike, fmt: str, split: str) -> list[str]:
  """Names a split lists that are not under root (e.g. OxIOD's test set beside a partial copy)."""
  present = set(reader(fmt).discover(pathlib.Path(root)))
  return [n for n in sequence_names(root, fmt, split) if n not in present]


def split_role(config, dataset: DataSource, split: str) -> str:
  """ "selection" for a split that picked the checkpoint (the validation split of one of the run's
  datasets), "test" for a test split and its parts (``eval.test_subsets``), "other" for anything
  else (`ROLES`)."""
  resolved = resolve_split(dataset, split)
  if _is_own(config, dataset) and resolved == dataset.val_split:
    return "selection"
  return "test" if resolved in (dataset.test_split, *config.eval.test_subsets) else "other"


def report_label(config, dataset: DataSource, split: str) -> str:
  """The report folder's name for a split of a dataset: the split's label (`split_label`) for a
  run's only dataset, else prefixed with the dataset's name ("advio-test")."""
  label = split_label(resolve_split(dataset, split))
  return (
    label
    if len(config.data.datasets()) == 1 and _is_own(config, dataset)
    else (f"{dataset.name}-{label}")
  )


def _is_own(config, dataset: DataSource) -> bool:
  """Whether `dataset` is one of the run's (by name and format: `dataset_of` may have given it
  another root)."""
  return any(d.name == dataset.name and d.format == dataset.format for d in config.data.datasets())


def evaluate_workdir(
  workdir: str | os.PathLike,
  *,
  root: str | None = None,
  fmt: str | None = None,
  split: str | None = None,
  batch_size: int = 1024,
  placement: Placement = DEFAULT_PLACEMENT,
  method: Method = DEFAULT_METHOD,
  silence_branch: Branch | None = None,
) -> tuple[dict, pathlib.Path]:
  """Evaluates a workdir's best checkpoint on a split and writes the report (single process).

  Args:
    workdir: training workdir (config.json and a best checkpoint).
    root, fmt: the dataset (`dataset_of`); default the run's only one.
    split, batch_size, placement, method: as `evaluate_model_on_split`.
    silence_branch: None, or "conv" / "mamba": evaluate the FDIO model with that branch's output
      zeroed (`fdio_jax.models.fdio.silence_branch`); the report goes to
      WORKDIR/eval/<split label>-without-<branch> and its metrics gain "silenced_branch": the
      branch and the RMS change of the window velocities relative to the RMS of the full model's.

  Returns:
    (`evaluate_sequences`' results, the report folder WORKDIR/eval/<split label>).
  """
  model, config = restore_best(workdir)
  return evaluate_model_on_split(
    model,
    config,
    workdir,
    dataset=dataset_of(config, root=root, fmt=fmt),
    split=split,
    batch_size=batch_size,
    placement=placement,
    method=method,
    silence_branch=silence_branch,
  )


def evaluate_model_on_split(
  model,
  config,
  workdir: str | os.PathLike,
  *,
  dataset: DataSource | None = None,
  split: str | None = None,
  batch_size: int = 1024,
  placement: Placement = DEFAULT_PLACEMENT,
  method: Method = DEFAULT_METHOD,
  silence_branch: Branch | None = None,
  out: str | os.PathLike | None = None,
) -> tuple[dict, pathlib.Path]:
  """Evaluates `model` (trained under `config`) on a split; writes the report.

  The sequences are prepared with the run's orientation source (``config.data.orientation``) and
  scored beside the zero-velocity and mean-velocity predictors; the report names the split and
  its role (`split_role`: validation is "selection", since it picked the checkpoint). A model with
  an uncertainty head (`fdio_jax.models.base.has_sigma`: TLIO, RNIN-VIO) also reports its sigmas.

  Args:
    model: NNX velocity model, (b, window, 6) -> (b, 2) m/s.
    config: the run's `ExperimentConfig` (data root, format, splits, window, stride, orientation).
    workdir: the run's workdir, or a weights folder (`fdio_jax.inference.export_weights`): it
      holds the mean training velocity; the report goes to WORKDIR/eval/<split label>.
    dataset: the dataset to read (`dataset_of`: one of the run's or another); default the run's
      only one.
    split: "train", "val" or "test" (the config's split of that role), another split name, or a
      list file; default the config's validation split.
    batch_size: windows per forward pass. placement, method: reconstruction (`evaluate_sequences`).
    silence_branch: as `evaluate_workdir`.
    out: the report's parent folder instead of WORKDIR/eval (the report goes to OUT/<label>).

  Returns:
    (`evaluate_sequences`' results with "split", "split_list" and "role" added, the report folder).
  """
  dataset = dataset_of(config) if dataset is None else dataset
  split = "val" if split is None else split
  role = split_role(config, dataset, split)
  resolved = resolve_split(dataset, split)
  label = report_label(config, dataset, split)
  sequences = load_split(config, split, dataset=dataset)
  mean_velocity = load_mean_velocity(config, workdir)
  window, stride = config.model.window, config.data.stride
  scored = model if silence_branch is None else silenced_copy(model, silence_branch)
  with_sigma = has_sigma(scored)
  results = evaluate_sequences(
    eval_forward_with_sigma(scored) if with_sigma else eval_forward(scored),
    sequences,
    mean_velocity=mean_velocity,
    with_sigma=with_sigma,
    batch_size=batch_size,
    window=window,
    stride=stride,
    placement=placement,
    method=method,
    rte_seconds=config.eval.rte_seconds,
  )
  if silence_branch is not None:
    full = np.concatenate(
      predict_windows(
        eval_forward(model),
        [s.features for s in sequences],
        [window_starts(len(s.t), window=window, stride=stride) for s in sequences],
        batch_size=batch_size,
        window=window,
      )
    )
    quiet = np.concatenate([results["velocities"][s.name] for s in sequences])
    change = np.sqrt(mse(quiet, full) / mse(full, np.zeros_like(full)))
    results["metrics"]["silenced_branch"] = {
      "branch": silence_branch,
      "output_change_rel": float(change),
    }
    label = f"{label}-without-{silence_branch}"
  results["metrics"].update(
    split=label, split_list=str(resolved), role=role, dataset=dataset.name, format=dataset.format
  )
  outdir = (pathlib.Path(workdir) / "eval" if out is None else pathlib.Path(out)) / label
  write_report(
    results,
    outdir,
    title=f"{pathlib.Path(workdir).name}: {config.model.name} on {dataset.format} {label} ({role})",
  )
  return results, outdir

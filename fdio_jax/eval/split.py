"""A trained model scored on one split beside the trivial predictors, and its report written.

One split of a dataset; what `fdio evaluate` and the end of training both run.
"""

from __future__ import annotations

import os
import pathlib

import numpy as np

from fdio_jax.choices import Branch
from fdio_jax.data.config import DataSource
from fdio_jax.data.sources import dataset_of, load_split, report_label, resolve_split, split_role
from fdio_jax.data.windows import window_starts
from fdio_jax.eval.evaluate import evaluate_sequences, predict_windows
from fdio_jax.eval.mean_train_velocity import load_mean_velocity
from fdio_jax.eval.report import write_report
from fdio_jax.models.base import eval_forward, eval_forward_with_sigma, has_sigma
from fdio_jax.models.fdio import silence_branch as silenced_copy
from fdio_jax.models.losses import mse


def evaluate_model_on_split(
  model,
  config,
  workdir: str | os.PathLike,
  *,
  dataset: DataSource | None = None,
  split: str | None = None,
  silence_branch: Branch | None = None,
  out: str | os.PathLike | None = None,
) -> tuple[dict, pathlib.Path]:
  """Evaluates `model` (trained under `config`) on a split; writes the report.

  The sequences are prepared with the run's orientation source (``config.data.orientation``) and
  scored as its eval section says (``config.eval``: batch size, reconstruction, RTE interval),
  beside the zero-velocity and mean-velocity predictors; the report names the split and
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
    window=window,
    stride=stride,
    evaluation=config.eval,
  )
  if silence_branch is not None:
    full = np.concatenate(
      predict_windows(
        eval_forward(model),
        [s.features for s in sequences],
        [window_starts(len(s.t), window=window, stride=stride) for s in sequences],
        batch_size=config.eval.batch_size,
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
    figures=config.eval.figures,
  )
  return results, outdir

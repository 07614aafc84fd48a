"""A training workdir: checked, set aside on a restart, and its best checkpoint evaluated.

One experiment's (`check_workdir_config`), set aside whole on a restart (`move_run_aside`), and its
best checkpoint evaluated on a split (`evaluate_workdir`).
"""

from __future__ import annotations

import datetime
import json
import os
import pathlib
import shutil

from fdio_jax.choices import Branch
from fdio_jax.config import ExperimentConfig, from_dict, read_config
from fdio_jax.data.sources import dataset_of
from fdio_jax.errors import ConfigError
from fdio_jax.eval.config import EvalConfig
from fdio_jax.eval.split import evaluate_model_on_split
from fdio_jax.train.checkpoint import restore_best

# Where `move_run_aside` keeps the runs a workdir held before a restart.
PREVIOUS_RUNS = "previous"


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
  """Moves everything a run left in `workdir` into ``WORKDIR/previous/<UTC time>/``.

  Everything: checkpoints/, best/, metrics.jsonl, config.json, run.json, eval/, ...; deleting
  nothing, so that the workdir starts a new run (`fdio train --restart`).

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


def evaluate_workdir(
  workdir: str | os.PathLike,
  *,
  root: str | None = None,
  fmt: str | None = None,
  split: str | None = None,
  evaluation: EvalConfig | None = None,
  silence_branch: Branch | None = None,
) -> tuple[dict, pathlib.Path]:
  """Evaluates a workdir's best checkpoint on a split and writes the report (single process).

  Args:
    workdir: training workdir (config.json and a best checkpoint).
    root, fmt: the dataset (`dataset_of`); default the run's only one.
    split: as `evaluate_model_on_split`.
    evaluation: how to score (`EvalConfig`); default the run's own eval section.
    silence_branch: None, or "conv" / "mamba": evaluate the FDIO model with that branch's output
      zeroed (`fdio_jax.models.fdio.silence_branch`); the report goes to
      WORKDIR/eval/<split label>-without-<branch> and its metrics gain "silenced_branch": the
      branch and the RMS change of the window velocities relative to the RMS of the full model's.

  Returns:
    (`evaluate_sequences`' results, the report folder WORKDIR/eval/<split label>).
  """
  model, config = restore_best(workdir)
  if evaluation is not None:
    config.eval = evaluation
  return evaluate_model_on_split(
    model,
    config,
    workdir,
    dataset=dataset_of(config, root=root, fmt=fmt),
    split=split,
    silence_branch=silence_branch,
  )

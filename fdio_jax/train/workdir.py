"""A training workdir: one trainer at a time, checked, set aside on a restart, and evaluated.

Trained by one process group at a time (`training_lock`), holding one experiment's run
(`check_workdir_config`), set aside whole on a restart (`move_run_aside`), and its best checkpoint
evaluated on a split (`evaluate_workdir`).
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import json
import os
import pathlib
from collections.abc import Iterator

from fdio_jax.choices import Branch
from fdio_jax.config import ExperimentConfig, from_dict, read_config
from fdio_jax.data.sources import dataset_of
from fdio_jax.errors import ConfigError, FdioError
from fdio_jax.eval.config import EvalConfig
from fdio_jax.eval.split import evaluate_model_on_split
from fdio_jax.train.checkpoint import recorded_config, restore_best

# Where `move_run_aside` keeps the runs a workdir held before a restart.
PREVIOUS_RUNS = "previous"
# The file `training_lock` locks; it stays in the workdir (an unlocked file is no claim).
LOCK_FILE = ".fdio-train.lock"
# What a run writes into its workdir: `move_run_aside` moves a folder of these only.
RUN_ENTRIES = frozenset(
  {
    "checkpoints",
    "checkpoints_unreadable",
    "best",
    "metrics.jsonl",
    "config.json",
    "run.json",
    "mean_train_velocity.json",
    "eval",
    "tensorboard",
    "curves.png",
  }
)


@contextlib.contextmanager
def training_lock(workdir: str | os.PathLike, *, holder: bool = True) -> Iterator[None]:
  """One trainer per workdir: an exclusive lock on ``WORKDIR/.fdio-train.lock`` while it trains.

  The lock is the operating system's (`fcntl.flock`), so it ends with its process however that
  ends: a killed run leaves nothing stuck. The processes of one multi-process run share it: only
  process 0 (`holder`) takes it, and the others write only what process 0 coordinates. Creates
  `workdir` (and its parents) if missing.

  Raises:
    FdioError: another process holds the lock (its pid and start time are named), or the workdir
      cannot be created or locked (a file in the way, no write permission).
  """
  if not holder:
    yield
    return
  workdir = pathlib.Path(workdir)
  path = workdir / LOCK_FILE
  try:
    workdir.mkdir(parents=True, exist_ok=True)
    handle = open(path, "a+")  # noqa: SIM115 (held open for the whole run)
  except OSError as e:
    raise FdioError(f"{workdir}: cannot be used as a workdir ({e.strerror or e})") from e
  with handle:
    try:
      fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
      handle.seek(0)
      holder_text = handle.read().strip() or "another process"
      raise FdioError(
        f"{workdir}: another fdio train is training in it ({holder_text}); two runs in one "
        "workdir would mix their checkpoints and metrics: wait for it to end, or use another "
        "--workdir"
      ) from None
    stamp = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    handle.truncate(0)
    handle.write(f"pid {os.getpid()} on {os.uname().nodename}, started {stamp}\n")
    handle.flush()
    try:
      yield
    finally:
      fcntl.flock(handle, fcntl.LOCK_UN)


def _config_difference(saved: dict, config: ExperimentConfig) -> list[str]:
  """'section.field: old -> new' for every field where `saved` (a config dict) and `config` differ.

  `saved` is read through `from_dict` (so an older file compares in today's schema), and both
  sides are compared after a JSON round trip (tuples and lists equal).
  """
  old = from_dict(saved).to_dict()
  new = from_dict(json.loads(json.dumps(config.to_dict()))).to_dict()
  return [
    f"{s}.{k}: {old[s].get(k, '(absent)')!r} -> {new[s][k]!r}"
    for s in new
    for k in new[s]
    if old[s].get(k, "(absent)") != new[s][k]
  ]


def check_workdir_config(config: ExperimentConfig, workdir: str | os.PathLike) -> None:
  """A workdir belongs to one experiment: resuming it with a different config is refused.

  The experiment is config.json's; without one, the config its newest checkpoint recorded
  (`fdio_jax.train.checkpoint.recorded_config`), so that a deleted config.json does not let
  another experiment take over the checkpoints.

  Raises:
    ConfigError: naming every field that differs, old -> new; or checkpoints without config.json
      that record no config (written before checkpoints recorded theirs).
  """
  workdir = pathlib.Path(workdir)
  path = workdir / "config.json"
  if path.exists():
    saved, source = read_config(path).to_dict(), "a run"
  else:
    saved, source = recorded_config(workdir), "checkpoints of a run"
    if saved is None:
      return
    if not saved:
      raise ConfigError(
        f"{workdir}: holds checkpoints but no config.json, and they do not record the config "
        "they were trained under, so resuming them could continue another experiment: put the "
        "run's config.json back, use a new --workdir, or pass --restart"
      )
  if diff := _config_difference(saved, config):
    raise ConfigError(
      f"{workdir} holds {source} with another config ({'; '.join(diff)}); "
      "use a new --workdir, or the same config to resume"
    )


def _run_folder_entries(workdir: pathlib.Path) -> list[pathlib.Path]:
  """What `move_run_aside` moves out of `workdir`: everything but previous/ and the lock.

  Raises:
    FdioError: the folder is not a workdir: it holds neither config.json nor checkpoints/, or it
      holds entries that no run writes (the user's own files), which --restart must not move.
  """
  entries = sorted(e for e in workdir.iterdir() if e.name not in (PREVIOUS_RUNS, LOCK_FILE))
  names = {e.name for e in entries}
  if not entries:
    return []
  if not names & {"config.json", "checkpoints", "metrics.jsonl"}:
    raise FdioError(
      f"{workdir}: --restart moves a training workdir's run aside, and this folder holds none "
      "(no config.json, checkpoints/ or metrics.jsonl): nothing was moved; choose a new --workdir"
    )
  if foreign := sorted(names - RUN_ENTRIES):
    raise FdioError(
      f"{workdir}: --restart moves only what a run writes, and this folder also holds "
      f"{', '.join(foreign)}: nothing was moved; move those out first, or use a new --workdir"
    )
  return entries


def move_run_aside(workdir: str | os.PathLike) -> pathlib.Path | None:
  """Moves everything a run left in `workdir` into ``WORKDIR/previous/<UTC time>/``.

  Everything: checkpoints/, best/, metrics.jsonl, config.json, run.json, eval/, ...; deleting
  nothing, so that the workdir starts a new run (`fdio train --restart`). Only a workdir is
  touched (`_run_folder_entries`), and a move that fails half way is undone, so the run stays in
  one place.

  Returns:
    The folder the old run now lives in, or None if there was nothing to move.

  Raises:
    FdioError: not a workdir, or a move failed (what was moved is back where it was).
  """
  workdir = pathlib.Path(workdir)
  entries = _run_folder_entries(workdir) if workdir.is_dir() else []
  if not entries:
    return None
  stamp = datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
  target = workdir / PREVIOUS_RUNS / stamp
  suffix = 1
  while target.exists():  # two restarts within one second
    target = workdir / PREVIOUS_RUNS / f"{stamp}-{suffix}"
    suffix += 1
  moved = []
  try:
    target.mkdir(parents=True)
    for entry in entries:
      # A rename within the workdir: all or nothing per entry (no copy half done).
      entry.rename(target / entry.name)
      moved.append(entry)
  except OSError as e:
    for entry in reversed(moved):
      (target / entry.name).rename(entry)
    with contextlib.suppress(OSError):
      target.rmdir()
    raise FdioError(
      f"{workdir}: --restart could not move {e.filename or workdir} aside ({e.strerror or e}); "
      "everything is back where it was"
    ) from e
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

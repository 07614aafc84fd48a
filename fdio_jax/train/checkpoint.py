"""Orbax checkpoints of a workdir: the latest few (for resume) and the best (for evaluation).

Layout: ``WORKDIR/checkpoints/<step>/`` (train state, grain iterator state, loop metadata; the
last `keep` steps) and ``WORKDIR/best/<step>/`` (train state and metadata of the best validation
epoch, and of the best before it: an unreadable best falls back to the previous one, with a
warning). Saves are asynchronous. The model's RNG streams are not saved: every step reseeds them
from ``fold_in(rng, step)``, and `rng` itself is saved.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import pathlib
import shutil
from typing import Any

import grain
import jax
import numpy as np
import orbax.checkpoint as ocp
from flax import nnx
from jax.experimental import multihost_utils

from fdio_jax.config import (
  from_dict,
  model_to_restore,
  read_config,
  trained_under,
  trained_under_difference,
)
from fdio_jax.errors import FdioError
from fdio_jax.inference.weights import WEIGHTS_FILE, load_weights
from fdio_jax.train.state import TrainState, init_state

log = logging.getLogger(__name__)


def _saved_tree(state: TrainState, rng: jax.Array) -> dict:
  return {
    "params": state.params,
    "stats": state.stats,
    "opt_state": state.opt_state,
    "plateau": state.plateau,
    "step": state.step,
    "rng": jax.random.key_data(rng),
  }


def _restored_state(tree: dict, template: TrainState) -> tuple[TrainState, jax.Array]:
  state = dataclasses.replace(
    template,
    params=tree["params"],
    stats=tree["stats"],
    opt_state=tree["opt_state"],
    plateau=tree["plateau"],
    step=tree["step"],
  )
  return state, jax.random.wrap_key_data(tree["rng"])


# Best states kept: the best and the one before it, to fall back to if the best is unreadable.
BEST_KEPT = 2


def _leaf_layout(tree: Any) -> dict[str, tuple]:
  """{dotted path: (shape, dtype name)} of a pytree of arrays, shape structs or orbax metadata."""

  def key_name(key) -> str:
    for attribute in ("key", "name", "idx"):
      if hasattr(key, attribute):
        return str(getattr(key, attribute))
    return str(key)

  return {
    ".".join(map(key_name, path)): (tuple(leaf.shape), str(leaf.dtype))
    for path, leaf in jax.tree_util.tree_leaves_with_path(tree)
  }


def _layout_difference(saved: Any, expected: Any) -> str | None:
  """The first difference between a saved state's layout and the expected one, or None."""
  old, new = _leaf_layout(saved), _leaf_layout(expected)
  for name in sorted(set(old) | set(new)):
    if old.get(name) != new.get(name):
      return f"{name}: saved {old.get(name, 'absent')}, expected {new.get(name, 'absent')}"
  return None


# Errors of the machine, not of a checkpoint's bytes: restoring fails for them whatever the files
# hold, so they stop the run instead of moving good checkpoints aside.
_NOT_CORRUPTION = (MemoryError, PermissionError, IsADirectoryError, NotADirectoryError)


def _is_corruption(error: Exception) -> bool:
  """True for what a truncated, partial or damaged checkpoint raises; False for machine errors.

  Orbax raises many types: missing files, undecodable JSON or msgpack, tensorstore read errors.
  The errors of the machine: `_NOT_CORRUPTION`, and I/O errors other than a missing file.
  """
  if isinstance(error, _NOT_CORRUPTION):
    return False
  return not isinstance(error, OSError) or isinstance(error, FileNotFoundError)


def _abstract(tree: Any) -> Any:
  return jax.tree.map(ocp.utils.to_shape_dtype_struct, tree)


class Checkpoints:
  """The two checkpoint managers of a workdir."""

  def __init__(self, workdir: str | os.PathLike, *, keep: int):
    workdir = pathlib.Path(workdir).resolve()

    def options(keep: int, name: str) -> ocp.CheckpointManagerOptions:
      # Distinct barrier prefixes: both managers save the same step at an epoch's end, and
      # orbax's multi-process barriers are otherwise keyed by the step alone.
      return ocp.CheckpointManagerOptions(
        max_to_keep=keep,
        create=True,
        enable_async_checkpointing=True,
        multiprocessing_options=ocp.options.MultiprocessingOptions(barrier_sync_key_prefix=name),
      )

    self.latest = ocp.CheckpointManager(
      workdir / "checkpoints", options=options(keep, "latest"), item_names=("state", "data", "meta")
    )
    self.best = ocp.CheckpointManager(
      workdir / "best", options=options(BEST_KEPT, "best"), item_names=("state", "meta")
    )

  def save(
    self, state: TrainState, rng: jax.Array, data_iter: grain.DatasetIterator, meta: dict
  ) -> None:
    step = int(state.step)
    self.latest.save(
      step,
      args=ocp.args.Composite(
        state=ocp.args.StandardSave(_saved_tree(state, rng)),
        data=grain.checkpoint.CheckpointSave(data_iter),
        meta=ocp.args.JsonSave(meta),
      ),
      force=True,
    )

  def save_best(self, state: TrainState, rng: jax.Array, meta: dict) -> None:
    step = int(state.step)
    if step in self.best.all_steps():
      # A run that fell back past an unreadable checkpoint retrains steps it had already taken;
      # the best state it saved at this step then belongs to the abandoned attempt: replaced.
      self.best.wait_until_finished()
      self.best.delete(step)
    self.best.save(
      step,
      args=ocp.args.Composite(
        state=ocp.args.StandardSave(_saved_tree(state, rng)), meta=ocp.args.JsonSave(meta)
      ),
      force=True,
    )

  def restore_latest(
    self, template: TrainState, rng: jax.Array, data_iter: grain.DatasetIterator
  ) -> tuple[TrainState, jax.Array, dict] | None:
    """The newest readable checkpoint (restoring `data_iter` in place), or None if there is none.

    An incomplete or unreadable checkpoint is reported, moved aside to
    ``WORKDIR/checkpoints_unreadable/<step>`` (kept for inspection, out of the way of the step
    that will be saved again), and the previous one tried.

    Raises:
      FdioError: a checkpoint holds a state of another layout than `template` (the model config
        or the code changed), or reading it failed for a reason of the machine (memory,
        permissions, an I/O error other than a missing file): nothing is moved.
    """
    target = _abstract(_saved_tree(template, rng))
    args = ocp.args.Composite(
      state=ocp.args.StandardRestore(target),
      data=grain.checkpoint.CheckpointRestore(data_iter),
      meta=ocp.args.JsonRestore(),
    )
    restored, unreadable = _restore_newest_readable(self.latest, target, args)
    if unreadable:
      self._move_aside(unreadable)
    if restored is None:
      return None
    state, rng = _restored_state(restored["state"], template)
    return state, rng, dict(restored["meta"])

  def restore_best_state(self, template: TrainState, sharding) -> TrainState:
    """The best state, restored by every process together as arrays with `sharding`."""
    target = jax.tree.map(
      lambda a: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=sharding),
      _saved_tree(template, jax.random.key(0)),
    )
    return _restored_state(_restore_best_tree(self.best, target), template)[0]

  def _move_aside(self, steps: list[int]) -> None:
    folder = pathlib.Path(self.latest.directory)
    aside = folder.parent / "checkpoints_unreadable"
    if jax.process_index() == 0:
      aside.mkdir(exist_ok=True)
      for step in steps:
        target = aside / str(step)
        if target.exists():
          shutil.rmtree(target)
        shutil.move(str(folder / str(step)), target)
        log.warning("moved the unreadable checkpoint of step %d to %s", step, target)
    if jax.process_count() > 1:
      multihost_utils.sync_global_devices("fdio_move_unreadable_checkpoints")
    self.latest.reload()

  def wait(self) -> None:
    self.latest.wait_until_finished()
    self.best.wait_until_finished()

  def close(self) -> None:
    self.latest.close()
    self.best.close()


def _restore_if_same_layout(
  manager: ocp.CheckpointManager, step: int, target: dict, args: ocp.args.Composite
) -> tuple[Any, str | None]:
  """(restored, None) when `step`'s saved state has `target`'s layout, else (None, how they differ).

  The layout is read from orbax's metadata first, so nothing of another layout is loaded.
  """
  path = pathlib.Path(manager.directory) / str(step) / "state"
  saved = ocp.StandardCheckpointHandler().metadata(path)
  difference = _layout_difference(saved, target)
  return (manager.restore(step, args=args) if difference is None else None), difference


def _restore_newest_readable(
  manager: ocp.CheckpointManager, target: dict, args: ocp.args.Composite
) -> tuple[Any, list[int]]:
  """Restores (with `args`) the newest step of `manager` whose files are intact.

  Before restoring a step it checks that its saved state has `target`'s layout (read from orbax's
  metadata first).

  Returns:
    (restored, unreadable): the restored items, or None when no step is readable, and the newer
    steps found damaged on the way (reported; the caller decides what becomes of them).

  Raises:
    FdioError: a step holds a state of another layout (the model config or the code changed
      since it was saved), or reading it failed for a reason of the machine (memory,
      permissions, an I/O error other than a missing file): not damage, so the search stops.
  """
  folder = pathlib.Path(manager.directory)
  unreadable = []
  for step in sorted(manager.all_steps(), reverse=True):
    try:
      restored, difference = _restore_if_same_layout(manager, step, target, args)
      if difference is None:
        return restored, unreadable
    except Exception as e:
      if not _is_corruption(e):
        raise FdioError(
          f"{folder / str(step)}: cannot be read ({type(e).__name__}: {e}); this is not damage "
          "to the checkpoint, so nothing was moved: fix the cause and run again"
        ) from e
      log.warning(
        "checkpoint at step %d in %s is unreadable (%s: %s); trying the previous one",
        step,
        folder,
        type(e).__name__,
        str(e).splitlines()[0][:200] if str(e) else "",
      )
      unreadable.append(step)
      continue
    raise FdioError(
      f"{folder / str(step)}: holds a training state of another layout than this run's "
      f"({difference}): the model config or the code changed since it was saved. Nothing was "
      "moved; use the version that wrote it, or train in a new --workdir (or pass --restart)"
    )
  return None, unreadable


def _restore_best_tree(manager: ocp.CheckpointManager, target: dict) -> dict:
  """The saved tree of the newest readable best checkpoint (`_restore_newest_readable`).

  A damaged newer one is reported and the one before it used; nothing is moved.

  Raises:
    FdioError: naming the folder, when it holds no best checkpoint or none is readable, and as
      `_restore_newest_readable`.
  """
  folder = pathlib.Path(manager.directory)
  steps = sorted(manager.all_steps())
  if not steps:
    raise FdioError(f"{folder}: no best checkpoint yet (train first, or wait for an epoch to end)")
  args = ocp.args.Composite(state=ocp.args.StandardRestore(target))
  restored, _ = _restore_newest_readable(manager, target, args)
  if restored is None:
    raise FdioError(
      f"{folder}: no readable best checkpoint (steps {', '.join(map(str, steps))} are all "
      "damaged); evaluate a checkpoint of checkpoints/ or train again"
    )
  return restored["state"]


def recorded_config(workdir: str | os.PathLike) -> dict | None:
  """The config (``ExperimentConfig.to_dict``) that the newest checkpoint of a workdir recorded.

  Each checkpoint's metadata holds the config it was trained under, so that a workdir whose
  config.json is lost still says what experiment its checkpoints belong to.

  Returns:
    None when WORKDIR/checkpoints holds no step; {} when the newest readable step records no
    config (saved before checkpoints recorded theirs, or no step's metadata is readable).
  """
  folder = pathlib.Path(workdir) / "checkpoints"
  steps = sorted(
    (int(p.name) for p in folder.iterdir() if p.name.isdigit()) if folder.is_dir() else (),
    reverse=True,
  )
  if not steps:
    return None
  for step in steps:
    try:
      meta = ocp.JsonCheckpointHandler().restore(folder / str(step) / "meta")
    except Exception:  # a damaged step: the previous one may be intact, as when resuming
      continue
    config = meta.get("config") if isinstance(meta, dict) else None
    return config if isinstance(config, dict) else {}
  return {}


def restore_best(workdir: str | os.PathLike):
  """The best-validation model of a training workdir, in eval mode, with its resolved config.

  Returns:
    (model, config): an NNX module on the local default device and the `ExperimentConfig` read
    from ``WORKDIR/config.json``.

  Raises:
    FdioError: no config.json or no best checkpoint in `workdir`.
  """
  return restore_step(workdir, None)


def restore_step(workdir: str | os.PathLike, step: int | None):
  """The model of one kept checkpoint of a training workdir, in eval mode, with its config.

  Args:
    workdir: training workdir (config.json, checkpoints/, best/).
    step: a step kept in ``checkpoints/`` (the last few) or ``best/`` (the best two): that
      step's model; None: the newest readable best (`restore_best`).

  Returns:
    (model, config), as `restore_best`.

  Raises:
    FdioError: no config.json; no such step (the kept steps are listed); a step that is
      unreadable or of another layout than the config's model.
  """
  workdir = pathlib.Path(workdir).resolve()
  if not (workdir / "config.json").is_file():
    raise FdioError(f"{workdir}: no config.json; is this a training workdir?")
  config = read_config(workdir / "config.json")
  recorded = recorded_config(workdir)
  if recorded and (diff := trained_under_difference(trained_under(from_dict(recorded)), config)):
    raise FdioError(
      f"{workdir / 'config.json'}: is not the config its checkpoints were trained under "
      f"({'; '.join(diff)}): it would build another network; restore the run's config.json"
    )
  # The restore's target, shapes only: the model's weights and a step-0 train state are never
  # initialised (`model_to_restore`); only the RNG streams, which checkpoints do not hold, are real.
  graphdef, params, rngs, stats = nnx.split(model_to_restore(config), nnx.Param, nnx.RngState, ...)
  template = jax.eval_shape(
    lambda p, r, s: init_state(nnx.merge(graphdef, p, r, s), config.optim)[1], params, rngs, stats
  )
  target = _abstract(_saved_tree(template, jax.random.key(0)))
  if step is None:
    if not (workdir / "best").is_dir():
      raise FdioError(
        f"{workdir}: no best checkpoint yet (train first, or wait for an epoch to end)"
      )
    manager = ocp.CheckpointManager(workdir / "best", item_names=("state", "meta"))
    try:
      tree = _restore_best_tree(manager, target)
    finally:
      manager.close()
  else:
    tree = _restore_kept_step(workdir, step, target)
  # Nothing is computed from a state that holds NaN or inf (a damaged or diverged checkpoint).
  for path, leaf in jax.tree_util.tree_leaves_with_path(
    {"params": tree["params"], "stats": tree["stats"]}
  ):
    leaf = np.asarray(leaf)
    if leaf.dtype.kind == "f" and not np.isfinite(leaf).all():
      where = "best/" if step is None else f"step {step}"
      raise FdioError(
        f"{workdir}: the {where} checkpoint's {jax.tree_util.keystr(path)} holds "
        f"{int((~np.isfinite(leaf)).sum())} non-finite values; evaluate another step (--step)"
      )
  state, _ = _restored_state(tree, template)
  model = nnx.merge(graphdef, state.params, rngs, state.stats)
  model.eval()
  return model, config


def _restore_kept_step(workdir: pathlib.Path, step: int, target: dict) -> dict:
  """The saved tree of `step` from checkpoints/ or best/ (either holds the same state)."""
  kept = {}
  for name, items in (("checkpoints", ("state", "data", "meta")), ("best", ("state", "meta"))):
    if (workdir / name).is_dir():
      manager = ocp.CheckpointManager(workdir / name, item_names=items)
      kept[name] = (manager, sorted(manager.all_steps()))
  try:
    folder = next((name for name, (_, steps) in kept.items() if step in steps), None)
    if folder is None:
      listed = "; ".join(
        f"{name}/: {', '.join(map(str, steps)) or 'none'}" for name, (_, steps) in kept.items()
      )
      raise FdioError(f"{workdir}: no checkpoint of step {step} is kept ({listed or 'none'})")
    manager = kept[folder][0]
    path = workdir / folder / str(step)
    try:
      args = ocp.args.Composite(state=ocp.args.StandardRestore(target))
      restored, difference = _restore_if_same_layout(manager, step, target, args)
      if difference is None:
        return restored["state"]
    except Exception as e:
      raise FdioError(f"{path}: cannot be read ({type(e).__name__}: {e})") from e
    raise FdioError(
      f"{path}: holds a training state of another layout than the workdir's config.json "
      f"({difference})"
    )
  finally:
    for manager, _ in kept.values():
      manager.close()


def load_trained(folder: str | os.PathLike):
  """The trained model of a weights folder or of a training workdir, in eval mode, with its config.

  A weights folder holds weights.msgpack (`load_weights`); of a training workdir, its best
  checkpoint (`restore_best`).

  Raises:
    FdioError: `folder` is neither, or its model cannot be loaded (the loaders name the file).
  """
  folder = pathlib.Path(folder)
  return load_weights(folder) if (folder / WEIGHTS_FILE).is_file() else restore_best(folder)

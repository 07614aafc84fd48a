"""`train_and_evaluate(config, workdir)`: the whole training job, resumable from its workdir.

Per epoch: `steps_per_epoch` jitted train steps, a validation pass (velocity MSE over every
validation window), one reduce-on-plateau update of the learning rate, a checkpoint (and the best
state kept apart when validation improved). Training stops after `epochs` epochs or when the
effective learning rate reaches `min_lr`; the best checkpoint is then evaluated on the evaluation
split (`fdio_jax.eval`: ATE, RTE, PDE, figures) into ``WORKDIR/eval/<split>/``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import pathlib
import sys
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import nnx
from jax.experimental import multihost_utils
from tqdm import tqdm

from fdio_jax import data as fdio_data
from fdio_jax.choices import Selection
from fdio_jax.config import ExperimentConfig, build_experiment_model, save_config
from fdio_jax.data import pipeline
from fdio_jax.data.readers import check_orientation_source
from fdio_jax.data.record import RATE_HZ
from fdio_jax.data.sources import load_split, missing_sequences
from fdio_jax.errors import ConfigError, FdioError
from fdio_jax.eval.mean_train_velocity import mean_window_velocity, save_mean_velocity
from fdio_jax.eval.report import summary_line
from fdio_jax.eval.split import evaluate_model_on_split
from fdio_jax.metrics_log import METRICS_JSONL, read_metrics
from fdio_jax.train import distributed, summaries
from fdio_jax.train.checkpoint import Checkpoints, load_trained
from fdio_jax.train.state import TrainState, effective_lr, init_state
from fdio_jax.train.step import StepFns, build_steps, make_mesh
from fdio_jax.train.workdir import check_workdir_config, move_run_aside, training_lock

log = logging.getLogger(__name__)


class NonFiniteLoss(FdioError):
  """Training produced a non-finite loss or gradient; the last good checkpoint is intact."""


def _prepare_data_root(config: ExperimentConfig) -> None:
  """Generates each synthetic dataset once (by process 0, the others wait for it)."""
  data = config.data
  synthetic = [d for d in data.datasets() if d.format == "synthetic"]
  if synthetic and jax.process_index() == 0:
    for dataset in synthetic:
      fdio_data.ensure_synthetic(
        dataset.root,
        sequences=data.synthetic_walks,
        minutes=data.synthetic_minutes,
        seed=data.synthetic_seed,
      )
  if synthetic and jax.process_count() > 1:
    multihost_utils.sync_global_devices("fdio_synthetic_data")


class _Log:
  """The run's logs: metrics.jsonl, its TensorBoard event files, curves.png and progress output.

  The event files go in tensorboard/, curves.png is redrawn at each epoch end; all are written by
  process 0 only. The event files and the figure are extras: when they cannot be written, a
  warning says why and training goes on.
  """

  def __init__(self, workdir: pathlib.Path, total_steps: int, initial_step: int, config: dict):
    self.active = jax.process_index() == 0
    self.workdir = workdir
    self.file = open(workdir / METRICS_JSONL, "a") if self.active else None
    self.board = None
    if self.active:
      try:
        self.board = summaries.TensorBoardLog(workdir, initial_step, config)
      except OSError as e:
        log.warning("no TensorBoard event files for this run: %s", e)
    self.bar = None
    if self.active and sys.stderr.isatty():
      self.bar = tqdm(total=total_steps, initial=initial_step, unit="step", dynamic_ncols=True)

  def record(self, row: dict) -> None:
    if self.active:
      self.file.write(json.dumps(row) + "\n")
      self.file.flush()
      if self.board is not None:
        self.board.record(row)

  def end_epoch(self) -> None:
    """Flushes the event files and redraws curves.png from metrics.jsonl."""
    if not self.active:
      return
    if self.board is not None:
      self.board.flush()
    try:
      summaries.plot_curves(
        read_metrics(self.workdir / METRICS_JSONL), self.workdir / summaries.CURVES_PNG
      )
    except (OSError, ValueError) as e:
      log.warning("%s not drawn: %s", summaries.CURVES_PNG, e)

  def progress(self, steps: int, text: str) -> None:
    if self.bar is not None:
      self.bar.update(steps)
      self.bar.set_postfix_str(text, refresh=False)

  def line(self, text: str) -> None:
    if not self.active:
      return
    if self.bar is not None:
      self.bar.write(text)
    else:
      print(text, flush=True)

  def close(self) -> None:
    if self.bar is not None:
      self.bar.close()
    if self.board is not None:
      self.board.close()
    if self.file is not None:
      self.file.close()


def _validate(fns, state, val_sets: dict[str, list], config: ExperimentConfig) -> dict[str, float]:
  """Velocity MSE (m^2/s^2) over every validation window of each dataset: {name: MSE}.

  The mean over windows and both axes; `val_sets` is {name: sequences}. Under "selection", the
  number that drives the schedule (`selection_mse`).
  """
  per_process = config.eval.batch_size // jax.process_count()
  lo = jax.process_index() * per_process
  sums = {}
  for name, sequences in val_sets.items():
    total_sq, total_n = 0.0, 0.0
    for batch in pipeline.eval_batches(
      sequences,
      batch_size=config.eval.batch_size,
      window=config.model.window,
      stride=config.data.stride,
    ):
      local = {k: batch[k][lo : lo + per_process] for k in ("features", "targets", "mask")}
      out = fns.eval_step(state, fns.shard_batch(local))
      total_sq += float(out["sq_error_sum"])
      total_n += float(out["count"])
    sums[name] = (total_sq, total_n)
  mse = {name: sq / (2.0 * n) for name, (sq, n) in sums.items()}
  return {**mse, "selection": selection_mse(sums, config.data.selection)}


def selection_mse(sums: dict[str, tuple[float, float]], selection: Selection) -> float:
  """The validation number of a run ((m/s)^2), from each dataset's squared errors and windows.

  From each dataset's (sum of squared errors over both axes, windows): "mean", the mean of the
  datasets' MSEs; "pooled", the MSE of all their windows together (`DataConfig.selection`). One
  dataset: its MSE either way.
  """
  if selection == "mean":
    return sum(sq / (2.0 * n) for sq, n in sums.values()) / len(sums)
  return sum(sq for sq, _ in sums.values()) / (2.0 * sum(n for _, n in sums.values()))


def _check_batch_sizes(config: ExperimentConfig) -> None:
  for key, size in (
    ("train.batch_size", config.train.batch_size),
    ("eval.batch_size", config.eval.batch_size),
  ):
    if size % jax.device_count():
      raise ConfigError(
        f"{key}={size} must be a multiple of the {jax.device_count()} "
        "devices (the batch is split evenly over the data axis)"
      )


@dataclasses.dataclass
class _Run:
  """What `_set_up` builds for a run and its epochs advance.

  The compiled steps, the data, the checkpoints, and the state that changes (`state`, `rng`,
  `meta`).
  """

  config: ExperimentConfig
  workdir: pathlib.Path
  fns: StepFns
  ckpt: Checkpoints
  data_iter: Any
  val_sets: dict[str, list]
  steps_per_epoch: int
  state: TrainState
  rng: jax.Array
  meta: dict


def _refuse_a_history_without_checkpoints(workdir: pathlib.Path) -> None:
  """Raise `FdioError` if `workdir` has trained but holds no readable checkpoint.

  Trained: a non-empty metrics.jsonl. Starting again from step 0 would append a second run to the
  first one's metrics and keep its best/, silently mixing the two.
  """
  history = workdir / "metrics.jsonl"
  if history.is_file() and history.stat().st_size > 0:
    raise FdioError(
      f"{workdir}: has a training history (metrics.jsonl) but no readable checkpoint (checkpoints/ "
      "is missing or empty; unreadable ones are moved to checkpoints_unreadable/), so it cannot "
      "resume, and starting again would mix two runs: train in a new --workdir, or pass "
      "--restart to move the old run into previous/ and start afresh"
    )


def _initial_weights(state: TrainState, config: ExperimentConfig) -> TrainState:
  """`state` with the parameters and BatchNorm statistics of ``train.init_from``'s model.

  That model: a training workdir's best checkpoint, or a weights folder (it has weights.msgpack).

  The source must be the same model with parameters of the same shapes; its other model fields
  may differ (TLIO's objective, a dropout rate), and are printed. The optimizer starts afresh.

  Raises:
    ConfigError: the folder is missing or is neither a workdir nor a weights folder, or its model
      is another one or has other shapes.
  """
  folder = pathlib.Path(config.train.init_from)
  key = f"train.init_from={config.train.init_from}"
  if not folder.is_dir():
    raise ConfigError(f"{key}: not a directory")
  try:
    source, source_config = load_trained(folder)
  except FdioError as e:
    raise ConfigError(f"{key}: {e}") from e
  mine, theirs = config.model, source_config.model
  if theirs.name != mine.name:
    raise ConfigError(f"{key}: holds a {theirs.name} model, this run trains {mine.name}")
  _, params, _, stats = nnx.split(source, nnx.Param, nnx.RngState, ...)
  shapes = lambda tree: [(a.shape, a.dtype) for a in jax.tree.leaves(nnx.to_pure_dict(tree))]
  for part, ours, loaded in (
    ("parameters", state.params, params),
    ("statistics", state.stats, stats),
  ):
    if shapes(ours) != shapes(loaded):
      raise ConfigError(
        f"{key}: its {part} do not fit this run's {mine.name} (model fields differ: "
        f"{_model_diff(theirs, mine) or 'none'})"
      )
  if jax.process_index() == 0:
    diff = _model_diff(theirs, mine)
    print(
      f"initialised from the weights of {folder}" + (f" (model fields: {diff})" if diff else ""),
      flush=True,
    )
  return dataclasses.replace(state, params=params, stats=stats)


def _model_diff(old, new) -> str:
  """'field: old -> new; ...' of the fields where two model configs differ."""
  return "; ".join(
    f"{f.name}: {getattr(old, f.name)!r} -> {getattr(new, f.name)!r}"
    for f in dataclasses.fields(new)
    if getattr(old, f.name) != getattr(new, f.name)
  )


def _set_up(
  config: ExperimentConfig,
  workdir: pathlib.Path,
  restart: bool,
  on_workdir_ready: Callable[[], None] | None,
) -> _Run:
  """Checks and saves the config, loads the data, builds the steps and restores a checkpoint.

  The latest checkpoint is restored if the workdir has one (after moving the old run aside if
  `restart`).
  Calls `on_workdir_ready` on every process once the config is accepted, before anything else is
  written. The process group is joined and the workdir locked (`train_and_evaluate`).
  """
  is_main = jax.process_index() == 0
  if restart:
    if is_main and (aside := move_run_aside(workdir)) is not None:
      print(f"--restart: the previous run of {workdir} is now in {aside}", flush=True)
    if jax.process_count() > 1:
      multihost_utils.sync_global_devices("fdio_restart")
  if is_main:
    workdir.mkdir(parents=True, exist_ok=True)
    check_workdir_config(config, workdir)
    save_config(config, workdir / "config.json")
  if on_workdir_ready is not None:
    on_workdir_ready()
  _check_batch_sizes(config)
  datasets = config.data.datasets()
  for dataset in datasets:
    check_orientation_source(dataset.format, config.data.orientation)
  _prepare_data_root(config)
  train_sets = [load_split(config, "train", dataset=d) for d in datasets]
  train_seqs = [s for sequences in train_sets for s in sequences]
  source_of = [i for i, sequences in enumerate(train_sets) for _ in sequences]
  val_sets = {d.name: load_split(config, "val", dataset=d) for d in datasets}
  for dataset in datasets:  # a subset without a list fails now, not after training
    for subset in config.eval.test_subsets:
      fdio_data.sequence_names(dataset.root, dataset.format, subset)
  if is_main:
    save_mean_velocity(
      workdir,
      mean_window_velocity(train_seqs, window=config.model.window, stride=config.data.stride),
    )

  tc, dc = config.train, config.data
  num_proc = jax.process_count()
  sampling = dict(
    batch_size=tc.batch_size // num_proc,
    window=config.model.window,
    # Segments (the trajectory losses) or single windows, each with its own start spacing.
    stride=dc.segment_stride if dc.segment_windows else dc.stride,
    segment_windows=dc.segment_windows or None,
  )
  steps_per_epoch = pipeline.steps_per_epoch(train_seqs, **sampling, process_count=num_proc)
  if tc.max_steps_per_epoch is not None:
    steps_per_epoch = min(steps_per_epoch, tc.max_steps_per_epoch)
  if steps_per_epoch < 1:
    unit = "windows"
    if dc.segment_windows:
      span = pipeline.segment_samples(dc.segment_windows, dc.segment_stride, config.model.window)
      unit = f"whole segments ({span} samples, {span / RATE_HZ:.1f} s, each)"
    raise ConfigError(f"the training split has too few {unit} for one batch of {tc.batch_size}")
  dataset = pipeline.train_dataset(
    train_seqs,
    **sampling,
    seed=tc.seed,
    max_shift=dc.max_shift,
    rotate=dc.rotate,
    bias_noise=dc.bias_noise,
    gravity_tilt_noise=dc.gravity_tilt_noise,
    speed_warp=dc.speed_warp,
    acc_gain=dc.acc_gain,
    source_of=source_of,
    weights=[d.weight for d in datasets],
    process_index=jax.process_index(),
    process_count=num_proc,
    num_epochs=None,
    worker_count=dc.worker_count,
  )
  data_iter = iter(dataset)

  graphdef, state = init_state(build_experiment_model(config), config.optim)
  fns = build_steps(
    graphdef,
    state,
    config.optim,
    make_mesh(),
    loss=config.loss,
    segment_stride=dc.segment_stride,
    window=config.model.window,
    method=config.eval.method,
  )
  rng = jax.random.key(tc.seed)
  ckpt = Checkpoints(workdir, keep=tc.keep_checkpoints)
  # Every checkpoint records its config: a workdir that lost config.json still names its run's.
  recorded = {"config": config.to_dict()}
  meta = {"epoch": 0, "best_val_mse": math.inf, "best_epoch": -1, "stopped": None, **recorded}
  restored = ckpt.restore_latest(state, rng, data_iter)
  if restored is None:
    try:
      _refuse_a_history_without_checkpoints(workdir)
    except FdioError:
      ckpt.close()  # orbax's background threads would otherwise keep the process alive
      raise
    if tc.init_from is not None:
      state = _initial_weights(state, config)
  else:
    state, rng, meta = restored
    meta.update(recorded)
    if is_main:
      print(f"resuming {workdir} from step {int(state.step)} (epoch {meta['epoch']})", flush=True)
  state, rng = fns.replicate((state, rng))
  return _Run(
    config=config,
    workdir=workdir,
    fns=fns,
    ckpt=ckpt,
    data_iter=data_iter,
    val_sets=val_sets,
    steps_per_epoch=steps_per_epoch,
    state=state,
    rng=rng,
    meta=meta,
  )


def _train_epoch(run: _Run, out: _Log) -> None:
  """The train steps left in the current epoch, logged every `log_every` steps and at its end.

  With a checkpoint every `checkpoint_every` steps inside it.

  Raises:
    NonFiniteLoss: a step's loss or gradient was not finite (its update was not applied).
  """
  tc, fns, epoch = run.config.train, run.fns, run.meta["epoch"]
  total = tc.epochs * run.steps_per_epoch
  window_start, windows = time.perf_counter(), 0
  for step in range(int(run.state.step), (epoch + 1) * run.steps_per_epoch):
    batch = fns.shard_batch(next(run.data_iter))
    run.state, metrics = fns.train_step(run.state, batch, run.rng)
    if not bool(metrics["finite"]):
      run.ckpt.wait()
      raise NonFiniteLoss(
        f"non-finite loss or gradient at step {step} (epoch {epoch}): loss "
        f"{float(metrics['loss'])}, gradient norm {float(metrics['grad_norm'])}; the update "
        f"was not applied and the last good checkpoint in {run.workdir / 'checkpoints'} is "
        "intact. Check the data (`fdio data check`) or lower optim.lr."
      )
    windows += tc.batch_size * max(run.config.data.segment_windows, 1)
    done = step + 1
    if done % tc.log_every == 0 or done % run.steps_per_epoch == 0:
      rate = windows / (time.perf_counter() - window_start)
      row = {
        "type": "train",
        "step": done,
        "epoch": epoch,
        "windows_per_s": rate,
        **{k: float(v) for k, v in metrics.items() if k != "finite"},
      }
      out.record(row)
      out.progress(
        done - (out.bar.n if out.bar else 0),
        f"loss {row['loss']:.4f} lr {row['lr']:.1e} {rate:,.0f} win/s",
      )
      if out.bar is None:
        out.line(
          f"step {done}/{total} epoch {epoch} "
          f"loss {row['loss']:.5f} grad_norm {row['grad_norm']:.3f} "
          f"lr {row['lr']:.1e} {rate:,.0f} windows/s"
        )
      window_start, windows = time.perf_counter(), 0
    if done % tc.checkpoint_every == 0 and done % run.steps_per_epoch:
      run.ckpt.save(run.state, run.rng, run.data_iter, run.meta)


def _end_epoch(run: _Run, out: _Log, epoch_start: float) -> None:
  """An epoch's end: validation, the plateau and stopping rules, the checkpoints and the log row.

  Validation, one plateau update of the learning rate, the stopping rule, the checkpoints (the
  best kept apart when validation improved) and the epoch's log row, whose time runs from
  `epoch_start` (`time.perf_counter`) through validation and the checkpoint saves.
  """
  config, epoch = run.config, run.meta["epoch"]
  val = _validate(run.fns, run.state, run.val_sets, config)
  val_mse = val["selection"]
  improved = val_mse < run.meta["best_val_mse"]
  run.state = run.fns.apply_plateau(run.state, jnp.asarray(val_mse, jnp.float32))
  lr = float(effective_lr(run.state))
  meta = dict(run.meta, epoch=epoch + 1)
  if improved:
    meta.update(best_val_mse=val_mse, best_epoch=epoch)
  if lr <= config.optim.min_lr * (1 + 1e-3):
    meta["stopped"] = f"learning rate reached {lr:.1e} <= min_lr {config.optim.min_lr:.1e}"
  elif epoch + 1 >= config.train.epochs:
    meta["stopped"] = f"{config.train.epochs} epochs done"
  run.meta = meta
  if improved:
    run.ckpt.save_best(run.state, run.rng, meta)
  run.ckpt.save(run.state, run.rng, run.data_iter, meta)
  row = {
    "type": "epoch",
    "epoch": epoch,
    "step": int(run.state.step),
    "val_mse": val_mse,
    **({f"val_mse/{name}": val[name] for name in run.val_sets} if len(run.val_sets) > 1 else {}),
    "lr": lr,
    "best_val_mse": meta["best_val_mse"],
    "best_epoch": meta["best_epoch"],
    "epoch_time_s": time.perf_counter() - epoch_start,
  }
  out.record(row)
  out.end_epoch()
  out.line(
    f"epoch {epoch}: val MSE {val_mse:.5f} (best {meta['best_val_mse']:.5f} at epoch "
    f"{meta['best_epoch']}), lr {lr:.1e}, {row['epoch_time_s']:.1f} s"
  )


def train_and_evaluate(
  config: ExperimentConfig,
  workdir: str | pathlib.Path,
  *,
  restart: bool = False,
  on_workdir_ready: Callable[[], None] | None = None,
) -> dict:
  """Trains `config` in `workdir` (resuming whatever is there), then evaluates the best state.

  One run per workdir: it joins its process group (`fdio_jax.train.distributed.initialize`), then
  its process 0 locks the workdir for the whole run (`fdio_jax.train.workdir.training_lock`), so a
  second `fdio train` on it is refused before it writes anything.

  restart: first move the run the workdir holds into ``WORKDIR/previous/<UTC time>/``
  (`fdio_jax.train.workdir.move_run_aside`), so that training starts from step 0 (or
  ``train.init_from``) with nothing of the old run in the way; nothing is deleted.
  on_workdir_ready: called on every process once the workdir holds this run's accepted config,
  before training writes anything (`fdio train` enters its run.json record there:
  `fdio_jax.train.runinfo.Invocation.begin`).

  Returns:
    {"epochs": epochs done, "best_val_mse": ..., "best_epoch": ..., "stopped": reason,
     "eval": mean metrics of the final evaluation (None on processes other than 0)}.
  """
  workdir = pathlib.Path(workdir)
  distributed.initialize(config.distributed)
  with training_lock(workdir, holder=jax.process_index() == 0):
    return _train_in_locked_workdir(config, workdir, restart, on_workdir_ready)


def _train_in_locked_workdir(
  config: ExperimentConfig,
  workdir: pathlib.Path,
  restart: bool,
  on_workdir_ready: Callable[[], None] | None,
) -> dict:
  """`train_and_evaluate`'s work, in a joined process group and a workdir it holds."""
  run = _set_up(config, workdir, restart, on_workdir_ready)
  is_main = jax.process_index() == 0
  out = _Log(
    run.workdir,
    config.train.epochs * run.steps_per_epoch,
    int(run.state.step),
    config.to_dict(),
  )
  try:
    while run.meta["stopped"] is None:
      epoch_start = time.perf_counter()
      _train_epoch(run, out)
      _end_epoch(run, out, epoch_start)
    run.ckpt.wait()
    # Every process restores the best state together (orbax coordinates multi-process reads);
    # each then holds a local copy, and process 0 evaluates it.
    best = run.ckpt.restore_best_state(run.state, run.fns.replicated)
  finally:
    out.close()
    run.ckpt.close()
  meta = run.meta
  if is_main:
    print(f"training stopped: {meta['stopped']}", flush=True)
  summary = {
    "epochs": meta["epoch"],
    "best_val_mse": meta["best_val_mse"],
    "best_epoch": meta["best_epoch"],
    "stopped": meta["stopped"],
    "eval": None,
  }
  if is_main:
    summary["eval"] = final_evaluation(config, run.workdir, run.fns.eval_model(best))
  if jax.process_count() > 1:
    multihost_utils.sync_global_devices("fdio_final_evaluation")
  return summary


def final_evaluation(config: ExperimentConfig, workdir: pathlib.Path, model) -> dict:
  """Evaluates `model` (the best state) on each dataset's validation and test splits.

  On each dataset's validation split ("selection": it picked the checkpoint), its test split and
  each of ``eval.test_subsets``, each of the last when every sequence it lists is present.

  Returns:
    {"selection": mean metrics on validation, "test": mean metrics on test or None, and one entry
     per test subset (its name: mean metrics or None)} for a run of one dataset; for several,
    {dataset name: that dict}.
  """
  ev = config.eval
  by_dataset = {}
  for dataset in config.data.datasets():
    out = {"selection": None, "test": None, **dict.fromkeys(ev.test_subsets)}
    for key, split in (("selection", "val"), ("test", "test"), *((s, s) for s in ev.test_subsets)):
      if key != "selection":
        listed = dataset.test_split if key == "test" else split
        missing = missing_sequences(dataset.root, dataset.format, listed)
        if missing:
          print(
            f"{dataset.name}: test split {listed!r} not evaluated: {len(missing)} of its "
            f"sequences are not under {dataset.root} (first: {', '.join(missing[:3])})",
            flush=True,
          )
          continue
      results, outdir = evaluate_model_on_split(
        model,
        config,
        workdir,
        dataset=dataset,
        split=split,
      )
      print(summary_line(results["metrics"]) + f"; report in {outdir}", flush=True)
      out[key] = results["metrics"]["mean"]
    by_dataset[dataset.name] = out
  return next(iter(by_dataset.values())) if len(by_dataset) == 1 else by_dataset

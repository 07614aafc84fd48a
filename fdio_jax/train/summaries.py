"""TensorBoard event files and a training-curve figure of a run, both from its metrics rows.

`TensorBoardLog` writes ``WORKDIR/tensorboard/`` (tensorboardX, no TensorFlow): every numeric
field of every metrics.jsonl row as a scalar at the row's global step, under the tags of
`scalar_tags`, and, once per workdir, the resolved config as text and its scalar fields as
hyperparameters. `plot_curves` draws ``WORKDIR/curves.png`` from metrics.jsonl's rows: training
loss, validation MSE and learning rate over the step. `fdio_jax.train.loop.train_and_evaluate`
writes both, from process 0.
"""

from __future__ import annotations

import json
import logging
import pathlib
import time
from collections.abc import Iterable, Mapping

from matplotlib.figure import Figure
from tensorboardX import SummaryWriter
from tensorboardX.summary import hparams

from fdio_jax.eval.report import save_figure

log = logging.getLogger(__name__)

TENSORBOARD_DIR = "tensorboard"
CURVES_PNG = "curves.png"
# The hyperparameter plugin's metrics: it shows each one's last value in the run's scalars.
HPARAM_METRICS = ("val/mse", "val/best_mse")
_EPOCH_TAGS = {"val_mse": "val/mse", "best_val_mse": "val/best_mse", "best_epoch": "val/best_epoch"}


def _tag(kind: str, key: str) -> str:
  if kind == "epoch":
    return _EPOCH_TAGS.get(key, f"epoch/{key}")
  if kind == "train":
    if key == "grad_norm":
      return "grad_norm/model"
    for group in ("grad_norm", "traj"):
      if key.startswith(group + "_"):
        return f"{group}/{key.removeprefix(group + '_')}"
  return f"{kind}/{key}"


def scalar_tags(row: Mapping) -> dict[str, float]:
  """{TensorBoard tag: value} of one metrics.jsonl row's numbers.

  A train row's fields go under ``train/`` (loss, mse, lr, param_norm, windows_per_s, epoch...),
  except the gradient norms, under ``grad_norm/`` (``model`` for the whole model, one per group:
  ``conv_branch``, ``mamba_branch``), and the trajectory terms ``traj_<term>``, under ``traj/``.
  An epoch row's validation fields go under ``val/`` (``mse`` (m/s)^2, ``best_mse``,
  ``best_epoch``), the rest under ``epoch/`` (``lr`` after the plateau rule, ``epoch_time_s``,
  ``epoch``); a row of another type under ``<type>/``. `type` and `step` (the x axis) are not
  scalars; strings, None, booleans and nested values are left out.
  """
  kind = row["type"]
  return {
    _tag(kind, key): float(value)
    for key, value in row.items()
    if key not in ("type", "step")
    and isinstance(value, int | float)
    and not isinstance(value, bool)
  }


def flat_scalars(config: Mapping) -> dict[str, bool | int | float | str]:
  """{"section.field": value} of a config dict's (`ExperimentConfig.to_dict`) scalar fields.

  None, lists and tuples are left out (the hyperparameter plugin takes numbers, strings, booleans).
  """
  out = {}
  for section, fields in config.items():
    for key, value in fields.items():
      if isinstance(value, bool | int | float | str):
        out[f"{section}.{key}"] = value
  return out


class TensorBoardLog:
  """The event files of one training invocation in ``WORKDIR/tensorboard/``.

  Each invocation writes a new event file, named so that TensorBoard reads them in the order they
  were written. A resumed invocation starting at `initial_step` first writes a purge mark for the
  steps after it: what an earlier invocation logged past its last checkpoint and this one logs
  again is dropped by TensorBoard's readers (the Python loader on the mark, the data server when a
  tag's step goes back), so no step shows twice. The first invocation of a workdir (no event file
  there yet) also writes `config` as JSON text (tag ``config/text_summary``) and its
  `flat_scalars` as hyperparameters, with `HPARAM_METRICS` as their metrics.

  Raises:
    OSError: the folder or its event file cannot be created.
  """

  def __init__(self, workdir: pathlib.Path, initial_step: int, config: Mapping):
    folder = workdir / TENSORBOARD_DIR
    first = not any(folder.glob("events.out.tfevents.*"))
    # tensorboardX names a file by the second and the host; the nanoseconds keep two invocations
    # within one second apart, and in order.
    self.writer = SummaryWriter(
      str(folder), purge_step=initial_step + 1, filename_suffix=f".{time.time_ns()}"
    )
    if first:
      text = json.dumps(config, indent=2)
      # Indented four spaces: a Markdown code block in TensorBoard's text dashboard.
      self.writer.add_text("config", "\n".join("    " + line for line in text.splitlines()), 0)
      experiment, session_start, _ = hparams(flat_scalars(config), dict.fromkeys(HPARAM_METRICS))
      self.writer.file_writer.add_summary(experiment)
      self.writer.file_writer.add_summary(session_start)

  def record(self, row: Mapping) -> None:
    """Every `scalar_tags` scalar of `row` at its step (float32: TensorBoard's scalar type)."""
    for tag, value in scalar_tags(row).items():
      self.writer.add_scalar(tag, value, row["step"])

  def flush(self) -> None:
    self.writer.flush()

  def close(self) -> None:
    self.writer.close()


def plot_curves(rows: Iterable[Mapping], path: pathlib.Path) -> None:
  """Draws `path` (PNG) from metrics.jsonl's rows, over the global step.

  The rows as `fdio_jax.metrics_log.read_metrics` gives them: a resume's repeated steps once.
  The curves:
  the training loss of every logged step (the config's objective: (m/s)^2 for the velocity MSE),
  the velocity MSE in (m/s)^2 (of each epoch's validation, and of the logged training batches),
  and the learning rate (log scale: each logged step's, and each epoch's after the plateau rule).
  """
  rows = list(rows)
  train = [r for r in rows if r["type"] == "train"]
  epochs = [r for r in rows if r["type"] == "epoch"]
  steps = lambda rs, key: ([r["step"] for r in rs if key in r], [r[key] for r in rs if key in r])
  fig = Figure(figsize=(6.4, 8.0), layout="constrained")
  loss_ax, mse_ax, lr_ax = fig.subplots(3, 1, sharex=True)
  loss_ax.plot(*steps(train, "loss"), lw=1.0)
  loss_ax.set(ylabel="loss ((m/s)$^2$ for an MSE)", title="training loss (the objective)")
  mse_ax.plot(*steps(train, "mse"), lw=0.8, alpha=0.6, label="training batches")
  mse_ax.plot(*steps(epochs, "val_mse"), "o-", lw=1.4, label="validation (epoch end)")
  mse_ax.set(ylabel="velocity MSE ((m/s)$^2$)", title="velocity MSE")
  mse_ax.legend(loc="upper right", fontsize="small")
  lr_ax.plot(*steps(train, "lr"), drawstyle="steps-post", lw=1.0, label="train step")
  lr_ax.plot(*steps(epochs, "lr"), "o", ms=4, label="epoch end (after plateau rule)")
  lr_ax.set_yscale("log")
  lr_ax.set(xlabel="step", ylabel="learning rate", title="learning rate")
  lr_ax.legend(loc="upper right", fontsize="small")
  for ax in (loss_ax, mse_ax, lr_ax):
    ax.grid(alpha=0.3)
  save_figure(fig, path)

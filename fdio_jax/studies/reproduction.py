"""The reproduction table: committed runs grouped by model, mean and spread over seeds.

Beside the zero-velocity predictor, FDIO's improvement over RoNIN ResNet and the paper's numbers.

A results folder holds one folder per run, as `fdio train` left its workdir (config.json, run.json,
eval/<split>/results.json; results/README.md). The model and seed are read from each run's
config.json, the command and commit from its run.json (first invocation), the scores from
eval/<split>/results.json (RoNIN convention; docs/evaluation.md defines the alignments).
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure

from fdio_jax.errors import FdioError
from fdio_jax.eval.report import metric_columns, read_results, save_figure
from fdio_jax.metrics_log import METRICS_JSONL, read_metrics
from fdio_jax.models import model_config

# (ATE, RTE) in metres on OxIOD from the FDIO paper's table (Zhang et al.): scored after a global
# alignment of each trajectory, the nearest of our alignments being `rigid`.
PAPER_OXIOD = {
  "fdio": (1.568, 0.980),
  "ronin_resnet18": (3.498, 1.305),
  "fdio_conv_only": (1.844, 1.020),
  "fdio_mamba_only": (2.723, 1.167),
}
PAPER = {"oxiod": PAPER_OXIOD}
# The score columns (alignment, field, header, decimals: `fdio_jax.eval.report.METRIC_COLUMNS`).
_COLUMNS = metric_columns(
  ("start", "ate_ronin_m"),
  ("rigid", "ate_ronin_m"),
  ("frame", "ate_ronin_m"),
  ("start", "rte_ronin_m"),
  ("rigid", "rte_ronin_m"),
  ("start", "pde"),
  ("start", "heading_err_deg"),
)
_BASE, _CHALLENGER = "ronin_resnet18", "fdio"


def run_label(config: Mapping) -> str:
  """The table row a run's resolved config (config.json as a dict) belongs to.

  Its model with the fields it changed from the model's defaults ("ronin_resnet18 (dropout 0)"), and
  how it trained where that differs from the plain velocity runs: on segments with the trajectory
  terms' weights ("fdio + ate 0.02, rte 0.1", "..., running statistics" where the terms took the
  eval-mode forward) or without them ("fdio, velocity on segments"), and the folder it started from
  (`train.init_from`) with the fine-tune's learning rate (fine-tuning protocols differ in it; seeds
  of one protocol share the row), or "from scratch" with its learning rate for a segment run that
  started from nothing.
  """
  # Both through JSON, so that tuples and lists compare equal.
  model = json.loads(json.dumps(config["model"]))
  defaults = json.loads(json.dumps(dataclasses.asdict(model_config(model["name"]))))
  changed = [f"{k} {_short(v)}" for k, v in model.items() if k in defaults and v != defaults[k]]
  label = model["name"] + (f" ({', '.join(changed)})" if changed else "")
  loss = config.get("loss", {})
  on_segments = bool(config["data"].get("segment_windows"))
  if on_segments:
    terms = [f"{name} {loss[name]:g}" for name in ("ate", "rte", "drift") if loss.get(name)]
    if terms and loss.get("trajectory_statistics", "batch") != "batch":
      terms.append(f"{loss['trajectory_statistics']} statistics")
    label += " + " + ", ".join(terms) if terms else ", velocity on segments"
  if config["train"].get("init_from"):
    start = pathlib.PurePath(config["train"]["init_from"]).name
    label += f" (from {start}, lr {config['optim']['lr']:g})"
  elif on_segments:
    label += f" (from scratch, lr {config['optim']['lr']:g})"
  return label


def _short(value) -> str:
  return f"{value:g}" if isinstance(value, float) else str(value)


def load_runs(results_dir: str | os.PathLike, split: str = "val") -> list[dict]:
  """Every run folder under `results_dir` with eval/<split>/results.json, sorted by label and seed.

  Returns:
    [{"folder", "model", "label", "seed", "dataset", "command", "commit", "metrics", "val_mse",
    "grad_norms", "trajectory_terms"}], label being the run's table row (`run_label`), metrics
    the results.json of the split, val_mse the [(epoch, validation MSE (m/s)^2)] of metrics.jsonl,
    grad_norms its {epoch: {"grad_norm" or "grad_norm_<group>": median over the epoch's logged
    steps}} and trajectory_terms its {epoch: {"traj_ate", "traj_rte", "traj_drift": median in
    m^2}} (segment runs log those whatever their weights; empty without metrics.jsonl).

  Raises:
    FdioError: no run folder has that split evaluated, or a run lacks its config.json.
  """
  root = pathlib.Path(results_dir)
  runs = []
  for results in sorted(root.glob(f"*/eval/{split}/results.json")):
    folder = results.parents[2]
    config_path = folder / "config.json"
    if not config_path.is_file():
      raise FdioError(f"{folder}: no config.json beside eval/{split}/results.json")
    config = json.loads(config_path.read_text())
    run_path = folder / "run.json"
    first = json.loads(run_path.read_text())["invocations"][0] if run_path.is_file() else {}
    rows = read_metrics(folder / METRICS_JSONL)
    epochs = [row for row in rows if row.get("type") == "epoch"]
    train = [row for row in rows if row.get("type") == "train"]
    runs.append(
      {
        "folder": folder.name,
        "model": config["model"]["name"],
        "label": run_label(config),
        "seed": int(config["train"]["seed"]),
        "dataset": config["data"]["format"],
        "command": first.get("command"),
        "commit": first.get("commit"),
        "metrics": read_results(results),
        "val_mse": [(row["epoch"], row["val_mse"]) for row in epochs],
        "grad_norms": _epoch_medians(train, "grad_norm"),
        "trajectory_terms": _epoch_medians(train, "traj_"),
      }
    )
  if not runs:
    raise FdioError(f"{root}: no <run>/eval/{split}/results.json")
  return sorted(runs, key=lambda r: (r["label"], r["seed"]))


def _epoch_medians(train_rows: list[dict], prefix: str) -> dict[int, dict[str, float]]:
  """{epoch: {key: median over the epoch's logged steps}} for the keys starting with `prefix`.

  Epochs that logged none are left out.
  """
  out: dict[int, dict[str, float]] = {}
  for epoch in sorted({r["epoch"] for r in train_rows}):
    mine = [r for r in train_rows if r["epoch"] == epoch]
    keys = sorted({k for r in mine for k in r if k.startswith(prefix)})
    if keys:
      out[epoch] = {k: float(np.median([r[k] for r in mine if k in r])) for k in keys}
  return out


def _per_epoch_table(
  caption: str, medians: dict[int, dict[str, float]], columns: list[str], fmt: str
) -> list[str]:
  """Markdown lines: `caption`, then a row per epoch of `medians` with its `columns`.

  A column is n/a where absent.
  """
  lines = ["", caption, "", "| " + " | ".join(["epoch", *columns]) + " |"]
  lines.append("|" + "---|" * (len(columns) + 1))
  for epoch, values in medians.items():
    cells = [format(values[k], fmt) if k in values else "n/a" for k in columns]
    lines.append("| " + " | ".join([str(epoch), *cells]) + " |")
  return lines


def gradient_table(runs: list[dict]) -> str:
  """Markdown: per run with gradient groups, the median gradient norms per epoch.

  Per run with gradient groups (FDIO's branches), the median gradient norm of each group and of the
  whole model per epoch; empty when no run logged groups.
  """
  lines = []
  for r in runs:
    groups = sorted({k for norms in r["grad_norms"].values() for k in norms if k != "grad_norm"})
    if groups:
      caption = f"`{r['folder']}`: median gradient norm per epoch, whole model and per group"
      lines += _per_epoch_table(caption, r["grad_norms"], ["grad_norm", *groups], ".4f")
  return "\n".join(lines) + "\n" if lines else ""


def trajectory_term_table(runs: list[dict]) -> str:
  """Markdown: per segment run, the median of each logged trajectory term (m^2) per epoch.

  Per segment run, the median of each logged trajectory term (m^2, over the training forward's or,
  with running statistics, the eval-mode forward's velocities; `fdio_jax.train.step`) per epoch,
  whatever the term's weight, beside the whole model's median gradient norm (so the step the terms
  take is read next to their size for every model, groups or not); empty when no run trained on
  segments.
  """
  lines = []
  for r in runs:
    terms = sorted({k for values in r["trajectory_terms"].values() for k in values})
    if terms:
      medians = {
        epoch: {
          **values,
          **{k: v for k, v in r["grad_norms"].get(epoch, {}).items() if k == "grad_norm"},
        }
        for epoch, values in r["trajectory_terms"].items()
      }
      caption = (
        f"`{r['folder']}`: median trajectory terms per epoch (m^2, logged at any weight) and "
        "whole-model gradient norm"
      )
      lines += _per_epoch_table(caption, medians, [*terms, "grad_norm"], ".3f")
  return "\n".join(lines) + "\n" if lines else ""


def _value(mean: Mapping, alignment: str, field: str) -> float:
  """The score, NaN where absent; PDE (a fraction in results.json) in %."""
  value = (mean.get(alignment) or {}).get(field)
  if value is None:
    return np.nan
  return 100 * float(value) if field == "pde" else float(value)


def _nanmean(values: list[float]) -> float:
  """Mean of the present values; NaN (without numpy's empty-slice warning) where none is."""
  values = np.asarray(values, float)
  return float(np.mean(values[~np.isnan(values)])) if np.any(~np.isnan(values)) else np.nan


def _mean_spread(values: list[float], decimals: int) -> str:
  """The mean ± half the range of the present values (the mean alone for one, n/a for none)."""
  present = np.asarray(values, float)
  present = present[~np.isnan(present)]
  if not len(present):
    return "n/a"
  text = f"{np.mean(present):.{decimals}f}"
  if len(present) > 1:
    # Half the range: with two seeds, the distance of either from their mean.
    text += f" ± {(present.max() - present.min()) / 2:.{decimals}f}"
  return text


def model_means(runs: list[dict]) -> dict[str, dict[tuple[str, str], float]]:
  """{row label (`run_label`): {(alignment, field): mean over its seeds}} for the score columns."""
  out: dict[str, dict[tuple[str, str], float]] = {}
  for label in dict.fromkeys(r["label"] for r in runs):
    mine = [r["metrics"]["mean"] for r in runs if r["label"] == label]
    out[label] = {(a, f): _nanmean([_value(m, a, f) for m in mine]) for a, f, _, _ in _COLUMNS}
  return out


def reproduction_table(runs: list[dict]) -> str:
  """The markdown table of `load_runs`' runs.

  A row per label (`run_label`: the model, and its trajectory terms and starting point where it has
  them; mean ± half-range over seeds), the zero-velocity predictor, FDIO's improvement over RoNIN
  ResNet, the paper's numbers where the dataset has them, the per-epoch tables of `gradient_table`
  and `trajectory_term_table`, and each run's command and commit.
  """
  datasets = sorted({r["dataset"] for r in runs})
  if len(datasets) != 1:
    raise FdioError(f"runs of several datasets in one table: {datasets}")
  dataset = datasets[0]
  first = runs[0]["metrics"]
  header = ["model", "seeds", *[c.header for c in _COLUMNS], "ATE start / zero"]
  lines = [
    f"Dataset {dataset}, split {first.get('split', '?')} ({first.get('role', 'other')}), "
    f"orientation {first['orientation']}, {first['num_sequences']} sequences; mean ± half "
    "the range over seeds; RoNIN convention.",
    "",
    "| " + " | ".join(header) + " |",
    "|" + "---|" * len(header),
  ]
  for label in dict.fromkeys(r["label"] for r in runs):
    mine = [r for r in runs if r["label"] == label]
    means = [r["metrics"]["mean"] for r in mine]
    ratios = [m.get("ate_ratio_to_zero", {}).get("start") for m in means]
    lines.append(
      "| "
      + " | ".join(
        [
          label,
          ", ".join(str(r["seed"]) for r in mine),
          *[_mean_spread([_value(m, a, f) for m in means], d) for a, f, _, d in _COLUMNS],
          _mean_spread([np.nan if v is None else v for v in ratios], 2),
        ]
      )
      + " |"
    )
  zero = first["mean"]["baselines"]["zero_velocity"]
  lines.append(
    "| zero velocity (stands still) | | "
    + " | ".join(_mean_spread([_value(zero, a, f)], d) for a, f, _, d in _COLUMNS)
    + " | 1.00 |"
  )
  means = model_means(runs)
  if _BASE in means and _CHALLENGER in means:
    gains = [
      100 * (means[_BASE][(a, f)] - means[_CHALLENGER][(a, f)]) / means[_BASE][(a, f)]
      for a, f, _, _ in _COLUMNS
    ]
    lines.append(
      "| FDIO vs RoNIN ResNet (% lower) | | "
      + " | ".join("n/a" if np.isnan(g) else f"{g:+.0f} %" for g in gains)
      + " | |"
    )
  paper = PAPER.get(dataset)
  if paper and any(model in means for model in paper):  # beside runs of the paper's models
    lines += [
      "",
      f"The paper's {dataset} numbers (after a global alignment; nearest here: rigid):",
      "",
      "| model | paper ATE (m) | paper RTE (m) | ours ATE rigid (m) | ours RTE rigid (m) |",
      "|---|---|---|---|---|",
    ]
    for model, (ate, rte) in paper.items():
      ours = means.get(model)
      cells = (
        ["n/a", "n/a"]
        if ours is None
        else [f"{ours[('rigid', 'ate_ronin_m')]:.3f}", f"{ours[('rigid', 'rte_ronin_m')]:.3f}"]
      )
      lines.append(f"| {model} | {ate:.3f} | {rte:.3f} | {cells[0]} | {cells[1]} |")
  for per_epoch in (gradient_table(runs), trajectory_term_table(runs)):
    if per_epoch:
      lines.append(per_epoch.rstrip("\n"))
  lines += ["", "Runs:", ""]
  for r in runs:
    commit = (r["commit"] or "unknown")[:7]
    lines.append(f"- `{r['folder']}` (commit {commit}): `{r['command'] or 'not recorded'}`")
  return "\n".join(lines) + "\n"


def plot_validation_curves(path: str | os.PathLike, runs: list[dict]) -> None:
  """Validation MSE ((m/s)^2, log scale) against epoch, one line per run of `load_runs`."""
  fig = Figure(figsize=(6.4, 4.2))
  ax = fig.add_subplot()
  for r in runs:
    if r["val_mse"]:
      epochs, mse = zip(*r["val_mse"])
      ax.plot(epochs, mse, marker="o", ms=3, lw=1.2, label=r["folder"])
  ax.set(
    xlabel="epoch",
    ylabel="validation MSE ((m/s)$^2$)",
    yscale="log",
    title="validation (selection) MSE per epoch",
  )
  ax.grid(alpha=0.3, which="both")
  ax.legend(loc="best", fontsize="small")
  save_figure(fig, pathlib.Path(path))

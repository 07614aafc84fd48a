"""The cross-dataset table: rows (model, training data), columns each dataset's held-out split.

Each run folder is a training workdir as `fdio train` left it (config.json, eval/<label>/
results.json; results/README.md); evaluations on datasets it did not train on are added with
``fdio evaluate ... --format F --data ROOT --split S --out RUN/eval``. A results.json names its
dataset's format (older ones, of one-dataset runs, take their run's format) and the split list it
read. A cell gives, over the seeds of its row, the mean ATE (RoNIN convention, m) under the
``start`` alignment, what a user gets (docs/evaluation.md), beside the zero-velocity predictor's
(standing still) on the same walks, their ratio, and the median speed error (m/s).
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
from collections.abc import Mapping, Sequence

import numpy as np

from fdio_jax.data.config import DataConfig
from fdio_jax.errors import FdioError
from fdio_jax.eval.report import read_results

# (format, split list, header) of each column: the split a dataset is scored on. OxIOD's test list
# is not in the shared copy, so its validation split stands in (the selection split of the runs
# that trained on OxIOD: marked so in their cells).
COLUMNS = (
  ("oxiod", "val", "OxIOD val"),
  ("advio", "test", "ADVIO test"),
)


# Augmentations that make a run's training data another row than the plain runs' on the same data.
_AUGMENTATIONS = ("speed_warp", "acc_gain", "bias_noise", "gravity_tilt_noise")


def _training_data(config: Mapping) -> str:
  """What a run trained on (config.json as a dict): its datasets' names and added augmentations.

  "oxiod", "oxiod + advio", "oxiod, speed_warp 0.8-1.6, acc_gain 0.5-1.5".
  """
  data = config["data"]
  sources = data.get("sources") or [{"name": data["format"]}]
  defaults = json.loads(json.dumps(dataclasses.asdict(DataConfig())))
  added = [
    f"{key} "
    + ("-".join(f"{v:g}" for v in data[key]) if isinstance(data[key], list) else f"{data[key]:g}")
    for key in _AUGMENTATIONS
    if key in data and json.loads(json.dumps(data[key])) != defaults[key]
  ]
  return ", ".join([" + ".join(s["name"] for s in sources), *added])


def _scores(run: pathlib.Path, config: Mapping) -> dict[tuple[str, str], dict]:
  """{(format, split list): results.json} of every evaluation in run/eval."""
  own_format = None if config["data"].get("sources") else config["data"]["format"]
  out = {}
  for path in sorted(run.glob("eval/*/results.json")):
    metrics = read_results(path)
    fmt = metrics.get("format", own_format)
    if fmt is not None and "silenced_branch" not in metrics:
      out[(fmt, pathlib.PurePath(metrics.get("split_list", metrics["split"])).stem)] = metrics
  return out


def load_cross_runs(results_dirs: Sequence[str | os.PathLike]) -> list[dict]:
  """Every run folder (one holding config.json) under the given folders.

  Each as {"model", "seed", "data" (`_training_data`), "folder", "scores" (`_scores`)}.

  Raises:
    FdioError: a folder holds no run.
  """
  runs = []
  for results_dir in results_dirs:
    folders = sorted(p.parent for p in pathlib.Path(results_dir).glob("*/config.json"))
    if not folders:
      raise FdioError(f"{results_dir}: no run folder (<run>/config.json)")
    for folder in folders:
      config = json.loads((folder / "config.json").read_text())
      runs.append(
        {
          "model": config["model"]["name"],
          "seed": config["train"]["seed"],
          "data": _training_data(config),
          "folder": folder,
          "scores": _scores(folder, config),
        }
      )
  return runs


def _cell(metrics: list[dict], seeds: list[int], of: int) -> str:
  """A table cell, "ATE (zero ATE, ratio; speed err)", over the seeds evaluated.

  Means, with the spread of ATE where there are several; "(sel)" where the split picked the
  checkpoint; the seeds named where fewer than the row's `of` were evaluated.
  """
  if not metrics:
    return "-"
  ate = [m["mean"]["start"]["ate_ronin_m"] for m in metrics]
  zero = [m["mean"]["baselines"]["zero_velocity"]["start"]["ate_ronin_m"] for m in metrics]
  speed = [m["mean"]["speed_err_mps"] for m in metrics]
  spread = f" +- {np.std(ate):.2f}" if len(ate) > 1 else ""
  selected = " (sel)" if any(m.get("role") == "selection" for m in metrics) else ""
  partial = f" [seed {', '.join(map(str, seeds))}]" if len(seeds) < of else ""
  return (
    f"{np.mean(ate):.2f}{spread} ({np.mean(zero):.2f}, {np.mean(ate) / np.mean(zero):.2f}x; "
    f"{np.mean(speed):.2f} m/s){selected}{partial}"
  )


def cross_dataset_table(runs: list[dict]) -> str:
  """The markdown table of `load_cross_runs`' runs.

  A row per (model, training data) over its seeds, a column per dataset of `COLUMNS` (and a seed
  count).
  """
  rows: dict[tuple[str, str], list[dict]] = {}
  for run in sorted(runs, key=lambda r: (r["model"], r["data"], r["seed"])):
    rows.setdefault((run["model"], run["data"]), []).append(run)
  lines = [
    "| model | trained on | seeds | "
    + " | ".join(
      f"{header}: ATE start m (standing still, ratio; median speed err)" for _, _, header in COLUMNS
    )
    + " |",
    "|---|---|---|" + "---|" * len(COLUMNS),
  ]
  for (model, data), group in rows.items():
    cells = []
    for fmt, split, _ in COLUMNS:
      done = [r for r in group if (fmt, split) in r["scores"]]
      cells.append(
        _cell([r["scores"][(fmt, split)] for r in done], [r["seed"] for r in done], len(group))
      )
    seeds = ", ".join(str(r["seed"]) for r in group)
    lines.append(f"| {model} | {data} | {seeds} | " + " | ".join(cells) + " |")
  lines += [
    "",
    "ATE start: RoNIN convention (m), the track started at the true start and rotated once by the "
    "start heading, never corrected (docs/evaluation.md); standing still: the zero-velocity "
    "predictor on the same walks; (sel): that split picked the run's checkpoint, so it is not "
    "held out for that run; [seed N]: only those of the row's seeds were evaluated there; '-': "
    "not evaluated.",
  ]
  return "\n".join(lines)

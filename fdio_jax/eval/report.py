"""Reports of one evaluation (results.json, results.md, figures) and comparisons of several.

Figures follow the paper's: estimated vs true trajectory per sequence, CDFs over sequences of ATE
and RTE, a boxplot of PDE. Every axis names its unit and every ATE/RTE its convention. Each
sequence also gets a folder of the per-sequence files RoNIN's and TLIO's evaluations write and evo
reads (`write_sequence_files`: TUM trajectories, a per-window CSV, time-series plots). Plots use
matplotlib's object API (`Figure`, no pyplot), so nothing global is touched and no display is
needed.
"""

from __future__ import annotations

import collections
import hashlib
import json
import os
import pathlib
import re
from collections.abc import Mapping, Sequence
from typing import NamedTuple

import numpy as np
from matplotlib.figure import Figure

from fdio_jax.errors import FdioError
from fdio_jax.eval.align import ALIGNMENTS

RESULTS_JSON = "results.json"
TRAJECTORIES_NPZ = "trajectories.npz"
# Per-sequence files go to REPORT/SEQUENCES_DIR/<stem>/ (`write_sequence_files`, `file_stems`).
SEQUENCES_DIR = "sequences"
WINDOWS_CSV = "windows.csv"


class MetricColumn(NamedTuple):
  """A score column of the project's tables: the metric, its header and its decimals.

  The metric is `key` of the alignment's metrics (None: a per-sequence field).
  """

  alignment: str | None
  key: str
  header: str
  decimals: int


# Every score column a table shows, once; each table picks its own (`metric_columns`).
METRIC_COLUMNS = {
  (c.alignment, c.key): c
  for c in (
    MetricColumn("start", "ate_ronin_m", "ATE start (m)", 3),
    MetricColumn("start", "rte_ronin_m", "RTE start (m)", 3),
    MetricColumn("start", "pde", "PDE start (%)", 2),
    MetricColumn("start", "heading_err_deg", "heading err start (deg)", 1),
    MetricColumn("rigid", "ate_ronin_m", "ATE rigid (m)", 3),
    MetricColumn("rigid", "rte_ronin_m", "RTE rigid (m)", 3),
    MetricColumn("frame", "ate_ronin_m", "ATE frame (m)", 3),
    MetricColumn(None, "vel_rmse_mps", "vel RMSE (m/s)", 3),
    MetricColumn(None, "speed_err_mps", "speed err (m/s)", 3),
  )
}


def metric_columns(*which: tuple[str | None, str]) -> tuple[MetricColumn, ...]:
  """The `METRIC_COLUMNS` of these (alignment, key) pairs, in this order."""
  return tuple(METRIC_COLUMNS[w] for w in which)


# The headline table's columns.
_COLUMNS = metric_columns(
  ("start", "ate_ronin_m"),
  ("start", "rte_ronin_m"),
  ("start", "pde"),
  ("start", "heading_err_deg"),
  ("rigid", "ate_ronin_m"),
  ("frame", "ate_ronin_m"),
  (None, "vel_rmse_mps"),
  (None, "speed_err_mps"),
)
_PREDICTOR_LABELS = {
  "model": "model",
  "zero_velocity": "zero velocity (stands still)",
  "mean_velocity": "mean training velocity",
}
_CONVENTION_NOTE = (
  "ATE, RTE: RoNIN's convention (RMS over x and y; RTE over 1 minute with RoNIN's rule for "
  "shorter sequences); \"norm\": the vector-norm convention (evo's APE/RPE RMSE) = RoNIN's x "
  "sqrt(2), in results.json. PDE: end-point drift over true path length, in %. Alignments: "
  "**start** = the estimate started at the true start and rotated once by the orientation-to-"
  "reference yaw of the first 2 s (what a user gets, the headline); **rigid** = one rotation + "
  'translation fitted over the whole sequence (the FDIO paper\'s "after global alignment"); '
  "**frame** = network only, against the ground truth in the orientation estimate's own frame "
  "(its drift removed): not a trajectory error."
)


def _fmt(value, key: str, decimals: int) -> str:
  if value is None:
    return "n/a"
  return f"{100 * value:.{decimals}f}" if key == "pde" else f"{value:.{decimals}f}"


def file_stem(name: str) -> str:
  """A sequence name as a file-name stem: runs of other characters than [A-Za-z0-9._-] -> "_"."""
  return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_")


def printable(name: str) -> str:
  """A sequence name as text a figure or a JSON file can hold.

  A file name's bytes that are not UTF-8 reach Python as surrogate escapes, which fonts and
  encoders refuse; they are shown as U+FFFD.
  """
  return name.encode("utf-8", "surrogateescape").decode("utf-8", "replace")


def file_stems(names: Sequence[str]) -> dict[str, str]:
  """{name: a file-name stem of its own} for the sequences written into one folder.

  `file_stem`, with the first 8 hex digits of the name's SHA-1 added where two names share a stem
  ("a b" and "a_b", "sub/walk" and "sub_walk") or where nothing of the name is left ("ü"), so that
  no output overwrites another's; a hidden stem (".x") is not made.
  """
  stems = {name: file_stem(name).lstrip(".") for name in names}
  counts = collections.Counter(stems.values())
  digest = lambda name: hashlib.sha1(name.encode("utf-8", "surrogateescape")).hexdigest()[:8]
  return {
    name: stem if stem and counts[stem] == 1 else f"{stem or 'sequence'}-{digest(name)}"
    for name, stem in stems.items()
  }


def _reconstruction(metrics: Mapping) -> str:
  if metrics["placement"] == "ronin":
    return "RoNIN's (window start, cumulative sum)"
  return f"window centre, {metrics['method']}"


def _cell(row: Mapping, alignment: str | None, key: str, decimals: int) -> str:
  value = row[key] if alignment is None else (row[alignment] or {}).get(key)
  return _fmt(value, key, decimals)


def _split_words(metrics: Mapping) -> str:
  split = metrics.get("split")
  if split is None:
    return ""
  role = metrics.get("role", "other")
  words = {
    "selection": "validation: selection (it picked the checkpoint)",
    "test": "test (held out from training and selection)",
    "other": "not used in training",
  }
  return f"Split: {split} ({words[role]}). "


def _settings_line(metrics: Mapping) -> str:
  return (
    f"{_split_words(metrics)}Orientation source: {metrics['orientation']} "
    f"({metrics['orientation_meaning']}). Reconstruction: {_reconstruction(metrics)}; window "
    f"{metrics['window']}, stride {metrics['stride']} at {metrics['rate_hz']:g} Hz; "
    f"{metrics['num_sequences']} sequences."
  )


def summary_line(metrics: Mapping) -> str:
  """One line for a terminal of the split's scores.

  The split and orientation, the three alignments' mean ATE, the ratio to standing still and the
  heading error.
  """
  mean = metrics["mean"]
  zero = mean["baselines"]["zero_velocity"]
  parts = []
  for name in ALIGNMENTS:
    if mean[name] is None:
      parts.append(f"{name} n/a")
    else:
      parts.append(f"{name} {_fmt(mean[name]['ate_ronin_m'], 'ate', 3)} m")
  ratio = mean["ate_ratio_to_zero"]["start"]
  return (
    f"{metrics.get('split', 'split')} ({metrics.get('role', 'other')}, {metrics['num_sequences']} "
    f"sequences, orientation {metrics['orientation']}): mean ATE (RoNIN convention) "
    f"{', '.join(parts)}; zero-velocity ATE start {_fmt(zero['start']['ate_ronin_m'], 'ate', 3)} m "
    f"(model/zero {_fmt(ratio, 'ratio', 2)}); "
    f"RTE start {_fmt(mean['start']['rte_ronin_m'], 'rte', 3)} m, "
    f"PDE start {_fmt(mean['start']['pde'], 'pde', 2)} %, heading error start "
    f"{_fmt(mean['start']['heading_err_deg'], 'deg', 1)} deg"
  )


def _predictor_table(mean: Mapping) -> list[str]:
  """Mean ATE / RTE / PDE of the model and the trivial predictors under every alignment."""
  header = [
    "predictor",
    *(f"{h} {a}" for a in ALIGNMENTS for h in ("ATE (m)", "RTE (m)")),
    "PDE start (%)",
    "heading err start (deg)",
  ]
  lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
  for name, row in (("model", mean), *mean["baselines"].items()):
    cells = [
      _PREDICTOR_LABELS[name],
      *(_cell(row, a, k, 3) for a in ALIGNMENTS for k in ("ate_ronin_m", "rte_ronin_m")),
      _cell(row, "start", "pde", 2),
      _cell(row, "start", "heading_err_deg", 1),
    ]
    lines.append("| " + " | ".join(cells) + " |")
  return lines


def markdown_table(metrics: Mapping, title: str) -> str:
  """One run: its settings, the mean against the trivial predictors, a row per sequence."""
  mean = metrics["mean"]
  ratio = mean["ate_ratio_to_zero"]
  lines = [f"# {title}", "", _settings_line(metrics), "", _CONVENTION_NOTE, ""]
  if metrics.get("frame_note"):
    lines += [metrics["frame_note"] + ".", ""]
  lines += [
    "Mean over sequences, beside predictors a model must beat (model ATE / zero-velocity "
    f"ATE: start {_fmt(ratio['start'], 'r', 2)}, rigid {_fmt(ratio['rigid'], 'r', 2)}, "
    f"frame {_fmt(ratio['frame'], 'r', 2)}):",
    "",
    *_predictor_table(mean),
    "",
    "Per sequence:",
    "",
  ]
  header = ["sequence", "length (m)", *(h for _, _, h, _ in _COLUMNS), "ATE start / zero"]
  lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
  for row in metrics["sequences"]:
    cells = [
      row["name"],
      f"{row['length_m']:.1f}",
      *(_cell(row, a, k, d) for a, k, _, d in _COLUMNS),
      _fmt(row["ate_ratio_to_zero"]["start"], "r", 2),
    ]
    lines.append("| " + " | ".join(cells) + " |")
  total = sum(r["length_m"] for r in metrics["sequences"])
  cells = [
    "**mean**",
    f"{total:.1f} (total)",
    *(_cell(mean, a, k, d) for a, k, _, d in _COLUMNS),
    _fmt(ratio["start"], "r", 2),
  ]
  lines.append("| " + " | ".join(cells) + " |")
  return "\n".join(lines) + "\n"


def save_figure(fig: Figure, path: pathlib.Path) -> None:
  fig.savefig(path, dpi=120, bbox_inches="tight")


def plot_trajectory(
  path: pathlib.Path,
  name: str,
  gt: np.ndarray | None,
  estimates: Mapping[str, tuple[np.ndarray, str]],
) -> None:
  """Top view of the true path (where there is one) and each estimate, with a start marker.

  `gt` None: there is none. `estimates`: {label: (est (N, 2) m, legend suffix)}. The start marker
  is the true start, else the first estimate's.
  """
  fig = Figure(figsize=(6.4, 6.0))
  ax = fig.add_subplot()
  if gt is not None:
    ax.plot(gt[:, 0], gt[:, 1], color="black", lw=1.6, label="ground truth")
  for label, (est, suffix) in estimates.items():
    ax.plot(est[:, 0], est[:, 1], lw=1.2, label=f"{label} {suffix}".strip())
  start = gt[0] if gt is not None else next(iter(estimates.values()))[0][0]
  ax.plot(start[0], start[1], "o", color="black", ms=6, label="start")
  ax.set(xlabel="x (m)", ylabel="y (m)", title=printable(name))
  ax.set_aspect("equal", adjustable="datalim")
  ax.grid(alpha=0.3)
  ax.legend(loc="best", fontsize="small")
  save_figure(fig, path)


def plot_cdf(path: pathlib.Path, values: Mapping[str, np.ndarray], xlabel: str, title: str) -> None:
  """Empirical CDF over sequences of one metric, one step curve per run."""
  fig = Figure(figsize=(6.0, 4.2))
  ax = fig.add_subplot()
  for label, v in values.items():
    v = np.sort(np.asarray([x for x in v if x is not None], float))
    if len(v):
      ax.step(
        np.r_[0.0, v], np.r_[0.0, np.arange(1, len(v) + 1) / len(v)], where="post", label=label
      )
  ax.set(xlabel=xlabel, ylabel="fraction of sequences", title=title, ylim=(0, 1.02))
  ax.set_xlim(left=0)
  ax.grid(alpha=0.3)
  ax.legend(loc="lower right", fontsize="small")
  save_figure(fig, path)


def plot_box(path: pathlib.Path, values: Mapping[str, np.ndarray], ylabel: str, title: str) -> None:
  """Boxplot over sequences of one metric, one box per run."""
  fig = Figure(figsize=(max(4.0, 1.4 * len(values) + 2.0), 4.2))
  ax = fig.add_subplot()
  data = [np.asarray([x for x in v if x is not None], float) for v in values.values()]
  ax.boxplot(data, tick_labels=list(values))
  ax.set(ylabel=ylabel, title=title)
  ax.grid(alpha=0.3, axis="y")
  save_figure(fig, path)


def _summary_figures(outdir: pathlib.Path, runs: Mapping[str, Mapping]) -> None:
  """CDFs of ATE and RTE and the PDE boxplot for {label: metrics}, "start" alignment."""
  column = lambda key: {
    label: [r["start"][key] for r in m["sequences"]] for label, m in runs.items()
  }
  plot_cdf(
    outdir / "ate_cdf.png",
    column("ate_ronin_m"),
    "ATE (m), RoNIN convention, start alignment",
    "ATE over sequences",
  )
  plot_cdf(
    outdir / "rte_cdf.png",
    column("rte_ronin_m"),
    "RTE over 1 min (m), RoNIN convention, start alignment",
    "RTE over sequences",
  )
  pde_percent = {k: [None if x is None else 100 * x for x in v] for k, v in column("pde").items()}
  plot_box(
    outdir / "pde_box.png",
    pde_percent,
    "PDE (% of path length), start alignment",
    "Position drift error",
  )


def write_tum(path: pathlib.Path, t: np.ndarray, xy: np.ndarray) -> None:
  """A planar track as a TUM trajectory file (evo's ``tum`` format).

  One pose per line, "timestamp tx ty tz qx qy qz qw", space-separated, no header.

  t: (N,) s; xy: (N, 2) m. Written as 3-D poses: tz = 0 and the identity orientation
  (qx qy qz qw = 0 0 0 1): a track of positions has no heading to write.
  """
  np.savetxt(path, np.column_stack([t, xy]), fmt="%.6f %.6f %.6f 0 0 0 0 1")


def plot_velocity(
  path: pathlib.Path,
  name: str,
  t: np.ndarray,
  predicted: np.ndarray,
  target: np.ndarray,
  sigma: np.ndarray | None,
) -> None:
  """vx and vy of every window against its centre time: predicted and the target.

  The prediction has a +-1 sigma band where the model has one. t (W,) s; predicted, target, sigma
  (W, 2) m/s.
  """
  fig = Figure(figsize=(8.0, 5.0))
  axes = fig.subplots(2, 1, sharex=True)
  for k, ax in enumerate(axes):
    ax.plot(t, target[:, k], color="black", lw=1.2, label="target (true window mean)")
    ax.plot(t, predicted[:, k], lw=1.0, label="predicted")
    if sigma is not None:
      low, high = predicted[:, k] - sigma[:, k], predicted[:, k] + sigma[:, k]
      ax.fill_between(t, low, high, alpha=0.3, lw=0, label="predicted +- sigma")
    ax.set(ylabel=f"v{'xy'[k]} (m/s)")
    ax.grid(alpha=0.3)
  axes[0].set_title(f"{printable(name)}: window velocity, features' frame")
  axes[0].legend(loc="best", fontsize="small")
  axes[1].set(xlabel="window centre time (s from the first sample)")
  save_figure(fig, path)


def plot_position_error(
  path: pathlib.Path, name: str, t: np.ndarray, errors: Mapping[str, np.ndarray]
) -> None:
  """The position error's norm against time, one curve per {label: (N,) m}; t (N,) s."""
  fig = Figure(figsize=(8.0, 4.0))
  ax = fig.add_subplot()
  for label, error in errors.items():
    ax.plot(t, error, lw=1.0, label=label)
  ax.set(
    xlabel="time (s from the first sample)", ylabel="|estimate - truth| (m)", title=printable(name)
  )
  ax.set_ylim(bottom=0)
  ax.grid(alpha=0.3)
  ax.legend(loc="best", fontsize="small")
  save_figure(fig, path)


def _windows_table(results: Mapping, name: str) -> tuple[np.ndarray, list[str], list[str]]:
  """(table, header, formats) of windows.csv for one sequence (`write_sequence_files`)."""
  columns = {
    "window": np.arange(len(results["window_times"][name])),
    "t_s": results["window_times"][name],
    "vx_pred_mps": results["velocities"][name][:, 0],
    "vy_pred_mps": results["velocities"][name][:, 1],
    "vx_true_mps": results["targets"][name][:, 0],
    "vy_true_mps": results["targets"][name][:, 1],
  }
  if results["sigmas"] is not None:
    columns["sigma_x_mps"] = results["sigmas"][name][:, 0]
    columns["sigma_y_mps"] = results["sigmas"][name][:, 1]
  # %.9g writes a float32 exactly (9 significant digits round-trip it).
  formats = ["%d", "%.6f", *["%.9g"] * (len(columns) - 2)]
  return np.column_stack(list(columns.values())), list(columns), formats


def write_sequence_files(
  results: Mapping, outdir: str | os.PathLike, *, figures: bool = True
) -> None:
  """Writes OUTDIR/sequences/<stem>/ (`file_stems`) per sequence of an `evaluate_sequences` result.

  The files are described in docs/evaluation.md. Times are s from the sequence's first sample;
  positions m, in the reference track's frame except the frame files (the features' frame).

  Files:
    reference.tum, est_start.tum, est_rigid.tum: the reference track and the estimate under the
      "start" and "rigid" alignments, one pose per sample (`write_tum`); frame.tum and
      est_frame.tum likewise, where the sequence has a frame track.
    windows.csv: one row per window: window index, centre time t_s, predicted and true velocity
      (vx/vy_pred_mps, vx/vy_true_mps; m/s, features' frame) and, for a model with an uncertainty
      head only, its sigmas (sigma_x/y_mps).
    velocity.png: predicted and true vx, vy against time (`plot_velocity`).
    position_error.png: |estimate - truth| (m) against time under every alignment the sequence
      has ("frame" against the frame track, the others against the reference).
    The two figures are left out with figures False.
  """
  root = pathlib.Path(outdir) / SEQUENCES_DIR
  trajectories = results["trajectories"]
  stems = file_stems([row["name"] for row in results["metrics"]["sequences"]])
  for row in results["metrics"]["sequences"]:
    name = row["name"]
    tr = trajectories[name]
    folder = root / stems[name]
    folder.mkdir(parents=True, exist_ok=True)
    tracks = {
      "reference": tr["reference"],
      "frame": tr["frame"],
      **{f"est_{a}": tr[f"est_{a}"] for a in ALIGNMENTS},
    }
    for key, xy in tracks.items():
      if xy is not None:
        write_tum(folder / f"{key}.tum", tr["t"], xy)
    table, header, formats = _windows_table(results, name)
    np.savetxt(
      folder / WINDOWS_CSV, table, fmt=formats, delimiter=",", header=",".join(header), comments=""
    )
    if not figures:
      continue
    sigmas = results["sigmas"]
    plot_velocity(
      folder / "velocity.png",
      name,
      results["window_times"][name],
      results["velocities"][name],
      results["targets"][name],
      None if sigmas is None else sigmas[name],
    )
    errors = {}
    for alignment in ALIGNMENTS:
      if row[alignment] is not None:
        truth = "frame" if alignment == "frame" else "reference"
        ate = _fmt(row[alignment]["ate_norm_m"], "ate", 2)
        label = f"{alignment} vs the {truth} track (ATE norm {ate} m)"
        errors[label] = np.hypot(*(tr[f"est_{alignment}"] - tr[truth]).T)
    plot_position_error(folder / "position_error.png", name, tr["t"], errors)


def _to_json(metrics: Mapping) -> str:
  return json.dumps(metrics, indent=2, allow_nan=False) + "\n"


# Arrays saved per sequence in trajectories.npz (an absent frame track is not saved).
_TRACKS = ("t", "reference", "frame", *(f"est_{a}" for a in ALIGNMENTS))


def write_report(
  results: Mapping,
  outdir: str | os.PathLike,
  *,
  title: str = "Evaluation",
  figures: bool = True,
) -> None:
  """Writes an `evaluate_sequences` result into outdir.

  Files: results.json (the metrics part), results.md (tables), trajectories.npz (per sequence:
  t, the reference and frame tracks and the estimate under each alignment, for `compare`),
  traj_<sequence>.png (reference track with the start- and rigid-aligned estimates),
  ate_cdf.png, rte_cdf.png, pde_box.png ("start" alignment), and a folder per sequence under
  sequences/ (`write_sequence_files`). With figures False, the same without the .png files.
  """
  outdir = pathlib.Path(outdir)
  outdir.mkdir(parents=True, exist_ok=True)
  metrics, trajectories = results["metrics"], results["trajectories"]
  (outdir / RESULTS_JSON).write_text(_to_json(metrics))
  (outdir / "results.md").write_text(markdown_table(metrics, title))
  arrays = {"names": np.array([r["name"] for r in metrics["sequences"]])}
  stems = file_stems([r["name"] for r in metrics["sequences"]])
  for i, row in enumerate(metrics["sequences"]):
    tr = trajectories[row["name"]]
    arrays.update({f"{k}_{i}": tr[k] for k in _TRACKS if tr[k] is not None})
    if not figures:
      continue
    plot_trajectory(
      outdir / f"traj_{stems[row['name']]}.png",
      row["name"],
      tr["reference"],
      {
        "start-aligned": (
          tr["est_start"],
          f"(ATE {_fmt(row['start']['ate_ronin_m'], 'ate', 2)} m)",
        ),
        "rigid-aligned": (
          tr["est_rigid"],
          f"(ATE {_fmt(row['rigid']['ate_ronin_m'], 'ate', 2)} m)",
        ),
      },
    )
  np.savez_compressed(outdir / TRAJECTORIES_NPZ, **arrays)
  if figures:
    _summary_figures(outdir, {title: metrics})
  write_sequence_files(results, outdir, figures=figures)


def read_results(path: str | os.PathLike) -> dict:
  """A report's results.json (`write_report`), checked before anything reads it.

  An object whose ``mean`` holds the model's metrics, at least under the ``start`` alignment (the
  headline every table reads).

  Raises:
    FdioError: the file is unreadable, not JSON, or not such a report.
  """
  path = pathlib.Path(path)
  try:
    metrics = json.loads(path.read_text())
  except (OSError, ValueError) as e:
    raise FdioError(f"{path}: cannot be read as an evaluation report ({e})") from None
  mean = metrics.get("mean") if isinstance(metrics, dict) else None
  if not isinstance(mean, dict) or not isinstance(mean.get("start"), dict):
    raise FdioError(f"{path}: not an evaluation report (no 'mean' metrics under 'start')")
  return metrics


def load_report(outdir: str | os.PathLike) -> tuple[dict, dict | None]:
  """(metrics, trajectories or None) as `write_report` saved them in outdir."""
  outdir = pathlib.Path(outdir)
  metrics = read_results(outdir / RESULTS_JSON)
  npz_path = outdir / TRAJECTORIES_NPZ
  if not npz_path.exists():
    return metrics, None
  with np.load(npz_path) as npz:
    trajectories = {
      str(name): {k: npz[f"{k}_{i}"] if f"{k}_{i}" in npz else None for k in _TRACKS}
      for i, name in enumerate(npz["names"])
    }
  return metrics, trajectories


def compare_runs(
  runs: Mapping[str, tuple[Mapping, Mapping | None]], outdir: str | os.PathLike
) -> str:
  """One table and one set of figures for several evaluated runs of the same split.

  Args:
    runs: {label: (metrics, trajectories or None)}, as `load_report` returns them.
    outdir: where compare.md, ate_cdf.png, rte_cdf.png, pde_box.png and, for sequences every run
      has trajectories of, traj_<sequence>.png go.

  Returns:
    The markdown table (also written to compare.md). The zero-velocity predictor's row is the
    first run's (it depends only on the split and the orientation source).
  """
  outdir = pathlib.Path(outdir)
  outdir.mkdir(parents=True, exist_ok=True)
  header = [
    "run",
    "orientation",
    "split",
    "reconstruction",
    "sequences",
    "mean ATE start (m)",
    "ATE start / zero",
    "mean RTE start (m)",
    "mean PDE start (%)",
    "heading err start (deg)",
    "mean ATE rigid (m)",
    "mean ATE frame (m)",
  ]
  lines = [
    "# Comparison",
    "",
    _CONVENTION_NOTE + " Means are over each run's sequences.",
    "",
    "| " + " | ".join(header) + " |",
    "|" + "---|" * len(header),
  ]

  def cells(label, m, mean):
    return [
      label,
      m["orientation"],
      f"{m.get('split', '?')} ({m.get('role', 'other')})",
      _reconstruction(m),
      str(m["num_sequences"]),
      _cell(mean, "start", "ate_ronin_m", 3),
      _fmt(mean["ate_ratio_to_zero"]["start"] if "ate_ratio_to_zero" in mean else 1.0, "r", 2),
      _cell(mean, "start", "rte_ronin_m", 3),
      _cell(mean, "start", "pde", 2),
      _cell(mean, "start", "heading_err_deg", 1),
      _cell(mean, "rigid", "ate_ronin_m", 3),
      _cell(mean, "frame", "ate_ronin_m", 3),
    ]

  for label, (m, _) in runs.items():
    lines.append("| " + " | ".join(cells(label, m, m["mean"])) + " |")
  first = next(iter(runs.values()))[0]
  lines.append(
    "| "
    + " | ".join(
      cells(_PREDICTOR_LABELS["zero_velocity"], first, first["mean"]["baselines"]["zero_velocity"])
    )
    + " |"
  )
  names = [r["name"] for r in first["sequences"]]
  common = [
    n for n in names if all(n in {r["name"] for r in m["sequences"]} for m, _ in runs.values())
  ]
  if common:
    lines += [
      "",
      "ATE (m, RoNIN convention, start alignment) per sequence:",
      "",
      "| sequence | " + " | ".join(runs) + " | zero velocity |",
      "|" + "---|" * (len(runs) + 2),
    ]
    for name in common:
      rows = [next(r for r in m["sequences"] if r["name"] == name) for m, _ in runs.values()]
      zero = rows[0]["baselines"]["zero_velocity"]
      lines.append(
        f"| {name} | "
        + " | ".join(_cell(r, "start", "ate_ronin_m", 3) for r in rows)
        + f" | {_cell(zero, 'start', 'ate_ronin_m', 3)} |"
      )
  table = "\n".join(lines) + "\n"
  (outdir / "compare.md").write_text(table)
  _summary_figures(outdir, {label: m for label, (m, _) in runs.items()})
  stems = file_stems(list(common))
  for name in common:
    if all(tr is not None and name in tr for _, tr in runs.values()):
      first_tr = next(iter(runs.values()))[1][name]
      plot_trajectory(
        outdir / f"traj_{stems[name]}.png",
        name,
        first_tr["reference"],
        {label: (tr[name]["est_start"], "(start)") for label, (_, tr) in runs.items()},
      )
  return table

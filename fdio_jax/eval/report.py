"""Reports of one evaluation (results.json, results.md, figures) and comparisons of several.

Figures follow the paper's: estimated vs true trajectory per sequence, CDFs over sequences of ATE
and RTE, a boxplot of PDE. Every axis names its unit and every ATE/RTE its convention. Plots use
matplotlib's object API (`Figure`, no pyplot), so nothing global is touched and no display is needed.
"""

from __future__ import annotations

import json
import os
import pathlib
import re
from typing import Mapping

import numpy as np
from matplotlib.figure import Figure

from fdio_jax.eval.evaluate import METRIC_FIELDS

RESULTS_JSON = "results.json"
TRAJECTORIES_NPZ = "trajectories.npz"

# Columns of the markdown tables: (key in a per-sequence row or mean, header, decimals).
_COLUMNS = (
    ("ate_ronin_m", "ATE (m)", 3), ("rte_ronin_m", "RTE (m)", 3), ("pde", "PDE (%)", 2),
    ("ate_norm_m", "ATE norm (m)", 3), ("rte_norm_m", "RTE norm (m)", 3),
    ("ate_umeyama_norm_m", "ATE norm, aligned (m)", 3), ("vel_rmse_mps", "vel RMSE (m/s)", 3),
)
_CONVENTION_NOTE = (
    "ATE, RTE: RoNIN's convention (RMS over x and y, no alignment, trajectory started at the true "
    "start; RTE over 1 minute with RoNIN's rule for shorter sequences). \"norm\": vector-norm "
    "convention (evo's APE/RPE RMSE) = RoNIN's x sqrt(2). \"aligned\": after a rigid Umeyama "
    "alignment (yaw and shift). PDE: end-point drift over true path length, in %.")


def _fmt(value, key: str, decimals: int) -> str:
  if value is None:
    return "n/a"
  return f"{100 * value:.{decimals}f}" if key == "pde" else f"{value:.{decimals}f}"


def _file_stem(name: str) -> str:
  return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("_")


def _reconstruction(metrics: Mapping) -> str:
  if metrics["placement"] == "ronin":
    return "RoNIN's (window start, cumulative sum)"
  return f"window centre, {metrics['method']}"


def _settings_line(metrics: Mapping) -> str:
  return (f"Reconstruction: {_reconstruction(metrics)}; window {metrics['window']}, stride "
          f"{metrics['stride']} at {metrics['rate_hz']:g} Hz; {metrics['num_sequences']} sequences.")


def markdown_table(metrics: Mapping, title: str) -> str:
  """One run: a row per sequence and the mean over sequences."""
  header = ["sequence", "length (m)", *(h for _, h, _ in _COLUMNS)]
  lines = [f"# {title}", "", _settings_line(metrics), "", _CONVENTION_NOTE, "",
           "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
  for row in metrics["sequences"]:
    cells = [row["name"], f"{row['length_m']:.1f}", *(_fmt(row[k], k, d) for k, _, d in _COLUMNS)]
    lines.append("| " + " | ".join(cells) + " |")
  mean = metrics["mean"]
  total = sum(r["length_m"] for r in metrics["sequences"])
  cells = ["**mean**", f"{total:.1f} (total)", *(_fmt(mean[k], k, d) for k, _, d in _COLUMNS)]
  lines.append("| " + " | ".join(cells) + " |")
  return "\n".join(lines) + "\n"


def _save(fig: Figure, path: pathlib.Path) -> None:
  fig.savefig(path, dpi=120, bbox_inches="tight")


def plot_trajectory(path: pathlib.Path, name: str, gt: np.ndarray,
                    estimates: Mapping[str, tuple[np.ndarray, str]]) -> None:
  """Top view of the true path and each estimate ({label: (est (N, 2) m, legend suffix)})."""
  fig = Figure(figsize=(6.4, 6.0))
  ax = fig.add_subplot()
  ax.plot(gt[:, 0], gt[:, 1], color="black", lw=1.6, label="ground truth")
  for label, (est, suffix) in estimates.items():
    ax.plot(est[:, 0], est[:, 1], lw=1.2, label=f"{label} {suffix}".strip())
  ax.plot(gt[0, 0], gt[0, 1], "o", color="black", ms=6, label="start")
  ax.set(xlabel="x (m)", ylabel="y (m)", title=name)
  ax.set_aspect("equal", adjustable="datalim")
  ax.grid(alpha=0.3)
  ax.legend(loc="best", fontsize="small")
  _save(fig, path)


def plot_cdf(path: pathlib.Path, values: Mapping[str, np.ndarray], xlabel: str, title: str) -> None:
  """Empirical CDF over sequences of one metric, one step curve per run."""
  fig = Figure(figsize=(6.0, 4.2))
  ax = fig.add_subplot()
  for label, v in values.items():
    v = np.sort(np.asarray([x for x in v if x is not None], float))
    if len(v):
      ax.step(np.r_[0.0, v], np.r_[0.0, np.arange(1, len(v) + 1) / len(v)], where="post", label=label)
  ax.set(xlabel=xlabel, ylabel="fraction of sequences", title=title, ylim=(0, 1.02))
  ax.set_xlim(left=0)
  ax.grid(alpha=0.3)
  ax.legend(loc="lower right", fontsize="small")
  _save(fig, path)


def plot_box(path: pathlib.Path, values: Mapping[str, np.ndarray], ylabel: str, title: str) -> None:
  """Boxplot over sequences of one metric, one box per run."""
  fig = Figure(figsize=(max(4.0, 1.4 * len(values) + 2.0), 4.2))
  ax = fig.add_subplot()
  data = [np.asarray([x for x in v if x is not None], float) for v in values.values()]
  ax.boxplot(data, tick_labels=list(values))
  ax.set(ylabel=ylabel, title=title)
  ax.grid(alpha=0.3, axis="y")
  _save(fig, path)


def _summary_figures(outdir: pathlib.Path, runs: Mapping[str, Mapping]) -> None:
  """CDFs of ATE and RTE and the PDE boxplot for {label: metrics}."""
  column = lambda key: {label: [r[key] for r in m["sequences"]] for label, m in runs.items()}
  plot_cdf(outdir / "ate_cdf.png", column("ate_ronin_m"), "ATE (m), RoNIN convention",
           "ATE over sequences")
  plot_cdf(outdir / "rte_cdf.png", column("rte_ronin_m"), "RTE over 1 min (m), RoNIN convention",
           "RTE over sequences")
  pde_percent = {k: [None if x is None else 100 * x for x in v] for k, v in column("pde").items()}
  plot_box(outdir / "pde_box.png", pde_percent, "PDE (% of path length)", "Position drift error")


def _to_json(metrics: Mapping) -> str:
  return json.dumps(metrics, indent=2, allow_nan=False) + "\n"


def write_report(results: Mapping, outdir: str | os.PathLike, *, title: str = "Evaluation") -> None:
  """Writes an `evaluate_sequences` result into outdir.

  Files: results.json (the metrics part), results.md (table), trajectories.npz (t, est, gt per
  sequence, for `compare`), traj_<sequence>.png, ate_cdf.png, rte_cdf.png, pde_box.png.
  """
  outdir = pathlib.Path(outdir)
  outdir.mkdir(parents=True, exist_ok=True)
  metrics, trajectories = results["metrics"], results["trajectories"]
  (outdir / RESULTS_JSON).write_text(_to_json(metrics))
  (outdir / "results.md").write_text(markdown_table(metrics, title))
  arrays = {"names": np.array([r["name"] for r in metrics["sequences"]])}
  for i, row in enumerate(metrics["sequences"]):
    tr = trajectories[row["name"]]
    arrays.update({f"t_{i}": tr["t"], f"est_{i}": tr["est"], f"gt_{i}": tr["gt"]})
    plot_trajectory(outdir / f"traj_{_file_stem(row['name'])}.png", row["name"], tr["gt"],
                    {"estimate": (tr["est"], f"(ATE {_fmt(row['ate_ronin_m'], 'ate', 2)} m, RoNIN conv.)")})
  np.savez_compressed(outdir / TRAJECTORIES_NPZ, **arrays)
  _summary_figures(outdir, {title: metrics})


def load_report(outdir: str | os.PathLike) -> tuple[dict, dict | None]:
  """(metrics, trajectories or None) as `write_report` saved them in outdir."""
  outdir = pathlib.Path(outdir)
  metrics = json.loads((outdir / RESULTS_JSON).read_text())
  npz_path = outdir / TRAJECTORIES_NPZ
  if not npz_path.exists():
    return metrics, None
  with np.load(npz_path) as npz:
    trajectories = {str(name): {k: npz[f"{k}_{i}"] for k in ("t", "est", "gt")}
                    for i, name in enumerate(npz["names"])}
  return metrics, trajectories


def compare_runs(runs: Mapping[str, tuple[Mapping, Mapping | None]], outdir: str | os.PathLike) -> str:
  """One table and one set of figures for several evaluated runs of the same split.

  Args:
    runs: {label: (metrics, trajectories or None)}, as `load_report` returns them.
    outdir: where compare.md, ate_cdf.png, rte_cdf.png, pde_box.png and, for sequences every run
      has trajectories of, traj_<sequence>.png go.

  Returns:
    The markdown table (also written to compare.md).
  """
  outdir = pathlib.Path(outdir)
  outdir.mkdir(parents=True, exist_ok=True)
  header = ["run", "reconstruction", "sequences", *(f"mean {h}" for _, h, _ in _COLUMNS)]
  lines = ["# Comparison", "", _CONVENTION_NOTE + " Means are over each run's sequences.", "",
           "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
  for label, (m, _) in runs.items():
    cells = [label, _reconstruction(m), str(m["num_sequences"]), *(_fmt(m["mean"][k], k, d) for k, _, d in _COLUMNS)]
    lines.append("| " + " | ".join(cells) + " |")
  names = [r["name"] for r in next(iter(runs.values()))[0]["sequences"]]
  common = [n for n in names if all(n in {r["name"] for r in m["sequences"]} for m, _ in runs.values())]
  if common:
    lines += ["", "ATE (m, RoNIN convention) per sequence:", "",
              "| sequence | " + " | ".join(runs) + " |", "|" + "---|" * (len(runs) + 1)]
    for name in common:
      cells = [_fmt(next(r for r in m["sequences"] if r["name"] == name)["ate_ronin_m"], "ate", 3)
               for m, _ in runs.values()]
      lines.append(f"| {name} | " + " | ".join(cells) + " |")
  table = "\n".join(lines) + "\n"
  (outdir / "compare.md").write_text(table)
  _summary_figures(outdir, {label: m for label, (m, _) in runs.items()})
  for name in common:
    if all(tr is not None and name in tr for _, tr in runs.values()):
      first = next(iter(runs.values()))[1][name]
      plot_trajectory(outdir / f"traj_{_file_stem(name)}.png", name, first["gt"],
                      {label: (tr[name]["est"], "") for label, (_, tr) in runs.items()})
  return table

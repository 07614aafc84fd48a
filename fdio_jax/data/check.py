"""`fdio data check`: read every sequence of a dataset and summarise it, collecting every failure."""

from __future__ import annotations

import dataclasses
import os
import pathlib

import numpy as np

from fdio_jax.data import sequence_names
from fdio_jax.data.readers import reader
from fdio_jax.data.windows import prepare
from fdio_jax.errors import DataError

# Warnings flag what reads fine but looks wrong for pedestrian data.
_GRAVITY_RANGE = (9.6, 10.0)
_MAX_MEAN_HORIZONTAL_FORCE = 0.5
_SPEED_RANGE = (0.2, 2.5)


@dataclasses.dataclass
class Report:
  """Per-sequence summaries (the dicts of `--json`) and the failures (DataError messages)."""

  sequences: list[dict]
  errors: list[str]


def summarise(root: str | os.PathLike, fmt: str, split: str | os.PathLike | None = None) -> Report:
  """Read and prepare every sequence; a bad one is reported, never stops the others.

  Each summary: name, duration_s, rate_hz (after resampling), samples, path_length_m (of the
  ground-truth xy), median_speed_mps (over 1 s windows), mean_world_specific_force (xyz m/s^2 in
  the attitude frame, z up), alignment_residual (deg, OxIOD) or None, warnings (list of str).
  """
  root = pathlib.Path(root)
  mod = reader(fmt)
  names = sequence_names(root, fmt, split)
  summaries, errors = [], []
  for name in names:
    try:
      record = mod.read(root, name, fmt=fmt)
      seq = prepare(record)
    except DataError as e:
      errors.append(str(e))
      continue
    xy = seq.position
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    w = int(round(1.0 / float(np.median(np.diff(seq.t)))))
    speed = np.linalg.norm(xy[w:] - xy[:-w], axis=1) / (seq.t[w:] - seq.t[:-w])
    force = seq.features[:, 3:].astype(np.float64).mean(axis=0)
    warnings = []
    if not _GRAVITY_RANGE[0] <= force[2] <= _GRAVITY_RANGE[1]:
      warnings.append(f"mean world specific force z = {force[2]:.2f} m/s^2 outside {_GRAVITY_RANGE}")
    if np.hypot(force[0], force[1]) > _MAX_MEAN_HORIZONTAL_FORCE:
      warnings.append(f"mean horizontal specific force {np.hypot(force[0], force[1]):.2f} m/s^2")
    med = float(np.median(speed))
    if not _SPEED_RANGE[0] <= med <= _SPEED_RANGE[1]:
      warnings.append(f"median speed {med:.2f} m/s outside {_SPEED_RANGE}")
    if record.meta.get("gaps_interpolated"):
      warnings.append(f"{record.meta['gaps_interpolated']} gaps interpolated")
    summaries.append({
        "name": name, "duration_s": float(seq.t[-1] - seq.t[0]),
        "rate_hz": float(1.0 / np.median(np.diff(seq.t))), "samples": int(len(seq.t)),
        "path_length_m": float(step.sum()), "median_speed_mps": med,
        "mean_world_specific_force": [float(v) for v in force],
        "alignment_residual": seq.alignment_residual, "warnings": warnings})
  return Report(summaries, errors)


def format_table(report: Report) -> str:
  """The report as a fixed-width table, failures listed after it."""
  head = (f"{'sequence':<24} {'dur s':>7} {'Hz':>5} {'samples':>8} {'path m':>8} {'v50 m/s':>8} "
          f"{'f_world xyz m/s^2':>21} {'align deg':>9}  warnings")
  lines = [head, "-" * len(head)]
  for s in report.sequences:
    fx, fy, fz = s["mean_world_specific_force"]
    res = "-" if s["alignment_residual"] is None else f"{s['alignment_residual']:.2f}"
    lines.append(f"{s['name']:<24} {s['duration_s']:>7.1f} {s['rate_hz']:>5.0f} {s['samples']:>8d} "
                 f"{s['path_length_m']:>8.1f} {s['median_speed_mps']:>8.2f} "
                 f"{fx:>6.2f} {fy:>6.2f} {fz:>7.2f} {res:>9}  {'; '.join(s['warnings'])}")
  lines.append(f"{len(report.sequences)} sequences read, {len(report.errors)} bad")
  lines += [f"BAD {e}" for e in report.errors]
  return "\n".join(lines)

"""`fdio data check`: read every sequence of a dataset, summarise it, collect every failure.

A sequence's failure is a `DataError` from its reader, from `SequenceRecord`'s physical limits
(docs/data_limits.md), from the recording checks (`recording_checks`: gravity, sensors, time,
ground truth; with accept_warnings their findings are warnings instead) or from
`windows.prepare`; the readers turn every problem of a file into one, so one bad file never stops
the check of the others. A sequence that reads but breaks its
dataset's conventions (`ExcludedSequence`) is listed apart, as excluded, and is no failure.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
from collections.abc import Callable

import numpy as np

from fdio_jax.data import sequence_names, world_frame
from fdio_jax.data.record import SequenceRecord, rotations
from fdio_jax.data.sources import read_sequence
from fdio_jax.data.windows import PreparedSequence, prepare
from fdio_jax.errors import DataError, ExcludedSequence

# Warnings flag what reads fine but looks unusual for pedestrian data.
_SPEED_RANGE = (0.2, 2.5)


@dataclasses.dataclass
class Report:
  """Per-sequence summaries, the failures and the excluded sequences of a dataset's check.

  The summaries are the dicts of `--json`, the failures DataError messages; the excluded sequences
  read but break their dataset's conventions (`ExcludedSequence`: {name, reason}), and are not
  failures.
  """

  sequences: list[dict]
  errors: list[str]
  excluded: list[dict] = dataclasses.field(default_factory=list)


# Records handed to `summarise`'s per-record callback at a time (bounds the memory held).
_CHUNK = 16


def summarise(
  root: str | os.PathLike,
  fmt: str,
  split: str | os.PathLike | None = None,
  *,
  accept_warnings: bool = False,
  extra: Callable[[list[SequenceRecord]], list[dict]] | None = None,
) -> Report:
  """Read and prepare every sequence; a bad one is reported, never stops the others.

  Each summary: name, duration_s, rate_hz (after resampling), samples, path_length_m (of the
  training targets' track, `PreparedSequence.position`: the ground-truth xy, ARKit's for ADVIO),
  median_speed_mps (over 1 s windows), mean_world_specific_force (xyz m/s^2 in the attitude
  frame, z up), alignment_residual (deg, OxIOD) or None, start_yaw_deg (the
  orientation-to-reference yaw of the first 2 s; ADVIO: of the first 10 m), convention_checks (the
  values a reader's convention checks measured on the sequence, ADVIO's clock offset, rotated
  specific force, ARKit-IMU agreement and heading yaw; None for the other readers),
  recording_checks (every value `recording_checks.measure` compared with its limits), warnings
  (list of str: the failed recording checks accepted, and what is unusual but not refused). A
  sequence without ground truth (a user's recording, `readers.plain_csv`) is still summarised
  from its IMU and device orientation, the IMU's recording checks included; its path_length_m,
  median_speed_mps and start_yaw_deg are None and its warnings say "no ground truth".

  Args:
    root, fmt, split: the dataset (`fdio_jax.data.load_sequences`).
    accept_warnings: a sequence failing a recording check is summarised with the findings among
      its warnings, instead of being reported bad.
    extra: called with the good records, a few at a time, returning one dict per record whose
      items join its summary (the CLI adds the evaluation's floor this way: the data package does
      not import the evaluation).
  """
  root = pathlib.Path(root)
  names = sequence_names(root, fmt, split)
  summaries, errors, excluded, pending = [], [], [], []

  def flush():
    if extra is not None and pending:
      for summary, more in zip((s for s, _ in pending), extra([r for _, r in pending])):
        summary.update(more)
    pending.clear()

  for name in names:
    try:
      record = read_sequence(root, fmt, name, accept_warnings=accept_warnings)
      seq = None if record.gt_position is None else prepare(record)
    except ExcludedSequence as e:
      excluded.append({"name": e.name, "reason": e.reason})
      continue
    except DataError as e:
      errors.append(str(e))
      continue
    summaries.append(_summary(name, record, seq))
    pending.append((summaries[-1], record))
    if len(pending) == _CHUNK:
      flush()
  flush()
  return Report(summaries, errors, excluded)


def _summary(name: str, record: SequenceRecord, seq: PreparedSequence | None) -> dict:
  """One sequence's summary (`summarise`); seq is None where the record has no ground truth."""
  t = record.t
  if seq is None:
    features = world_frame.world_features(record, rotations(record.orientation))
  else:
    features = seq.features
  force = features[:, 3:].astype(np.float64).mean(axis=0)
  warnings = list(record.meta.get("recording_warnings", ()))
  path_length = med = yaw0 = None
  if seq is None:
    warnings.append("no ground truth")
  else:
    xy = seq.position
    path_length = float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())
    w = int(round(1.0 / float(np.median(np.diff(t)))))
    speed = np.linalg.norm(xy[w:] - xy[:-w], axis=1) / (t[w:] - t[:-w])
    med = float(np.median(speed))
    if not _SPEED_RANGE[0] <= med <= _SPEED_RANGE[1]:
      warnings.append(f"median speed {med:.2f} m/s outside {_SPEED_RANGE}")
    yaw0 = float(np.degrees(seq.start_yaw))
  if record.meta.get("gaps_interpolated"):
    warnings.append(f"{record.meta['gaps_interpolated']} gaps interpolated")
  if record.meta.get("gt_dropouts_interpolated"):
    warnings.append(
      f"{record.meta['gt_dropouts_interpolated']} ground-truth dropouts to (0, 0, 0) interpolated"
    )
  return {
    "name": name,
    "duration_s": float(t[-1] - t[0]),
    "rate_hz": float(1.0 / np.median(np.diff(t))),
    "samples": int(len(t)),
    "path_length_m": path_length,
    "median_speed_mps": med,
    "mean_world_specific_force": [float(v) for v in force],
    "alignment_residual": None if seq is None else seq.alignment_residual,
    "start_yaw_deg": yaw0,
    "convention_checks": record.meta.get("convention_checks"),
    "recording_checks": record.meta.get("recording_checks"),
    "warnings": warnings,
  }


# The floor's columns in the table: (orientation source, alignment, header).
_FLOOR_COLUMNS = (
  ("device", "start", "dev/start"),
  ("device", "rigid", "dev/rigid"),
  ("device", "frame", "dev/frame"),
  ("reference", "start", "ref/start"),
)


def _floor_cell(summary: dict, source: str, alignment: str) -> str:
  by_source = summary.get("floor", {}).get(source)
  value = (
    None
    if by_source is None or by_source[alignment] is None
    else by_source[alignment]["ate_ronin_m"]
  )
  return "-" if value is None else f"{value:.3f}"


def _cell(value: float | None, spec: str) -> str:
  return "-" if value is None else format(value, spec)


def format_table(report: Report) -> str:
  """The report as a fixed-width table, the excluded sequences and the failures listed after it.

  The table has the floor's ATE where summaries carry one; "-" where a value is None (no ground
  truth, no Vicon alignment, no floor).
  """
  with_floor = any("floor" in s for s in report.sequences)
  floor_head = "".join(f" {h:>9}" for _, _, h in _FLOOR_COLUMNS) if with_floor else ""
  head = (
    f"{'sequence':<24} {'dur s':>7} {'Hz':>5} {'samples':>8} {'path m':>8} {'v50 m/s':>8} "
    f"{'f_world xyz m/s^2':>21} {'align deg':>9} {'yaw0 deg':>8}{floor_head}  warnings"
  )
  lines = [head, "-" * len(head)]
  for s in report.sequences:
    fx, fy, fz = s["mean_world_specific_force"]
    floor = (
      "".join(f" {_floor_cell(s, src, a):>9}" for src, a, _ in _FLOOR_COLUMNS) if with_floor else ""
    )
    lines.append(
      f"{s['name']:<24} {s['duration_s']:>7.1f} {s['rate_hz']:>5.0f} {s['samples']:>8d} "
      f"{_cell(s['path_length_m'], '.1f'):>8} {_cell(s['median_speed_mps'], '.2f'):>8} "
      f"{fx:>6.2f} {fy:>6.2f} {fz:>7.2f} {_cell(s['alignment_residual'], '.2f'):>9} "
      f"{_cell(s['start_yaw_deg'], '.1f'):>8}{floor}  {'; '.join(s['warnings'])}"
    )
  lines.append(f"{len(report.sequences)} sequences read, {len(report.errors)} bad")
  lines += [f"EXCLUDED {e['name']}: {e['reason']}" for e in report.excluded]
  if with_floor:
    lines.append(
      "floor: ATE (m, RoNIN convention) of the true window velocities, by orientation "
      "source (dev = the device's own estimate, ref = the ground-truth orientation) and "
      "alignment (start: rotated once at the start, what a user gets; rigid: one best "
      "fit; frame: network only); '-' where that track or source does not exist"
    )
    unavailable = {
      m for s in report.sequences for m in s.get("floor", {}).get("unavailable", {}).values()
    }
    lines += [f"floor: {m}" for m in sorted(unavailable)]
  lines += [f"BAD {e}" for e in report.errors]
  return "\n".join(lines)

"""A trained model over whole recordings, with or without ground truth: `fdio predict`.

Each recording (any reader's, `fdio_jax.data.readers`, including the plain ``csv`` format for
one's own phone data) is rotated into the world frame of the orientation source the model was
trained with, cut into the training windows (`fdio_jax.data.window_starts`: 1 s every 50 ms), run
through the model's eval-mode forward, and integrated with the evaluation's own "centre"
reconstruction (`fdio_jax.eval.window_centre_positions`), read at the window centres. Nothing is
scored: a track is what the model says, in the frame it was given.

Frame of every output: the z-up, heading-agnostic world frame of the orientation source (the
phone's own attitude estimate for ``device``): x and y are horizontal, their yaw is the
estimate's own and drifts with it; the track starts at (0, 0) m at the recording's first sample.
Where the recording has ground truth, the figure also shows the track started at the true start
and rotated once by the start yaw (the evaluation's "start" alignment,
`fdio_jax.data.world_frame.start_yaw`), beside the true path.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from fdio_jax.choices import DEFAULT_METHOD, Method, OrientationSource
from fdio_jax.data import STRIDE, WINDOW, SequenceRecord, prepare, window_centres, window_starts
from fdio_jax.data.record import rotations
from fdio_jax.data.world_frame import rotate_z, world_features
from fdio_jax.errors import DataError
from fdio_jax.eval import plot_trajectory, predict_windows, window_centre_positions
from fdio_jax.eval.evaluate import Forward
from fdio_jax.eval.report import file_stems, printable

TRACK_COLUMNS = ("time_s", "x_m", "y_m", "vx_mps", "vy_mps")
SUMMARY_FILE = "summary.json"


@dataclasses.dataclass(frozen=True, eq=False)
class PredictedTrack:
  """One recording's predicted trajectory, one row per window (module docstring for the frame).

  Attributes:
    name: the sequence name.
    t: (W,) float64 s, each window's centre time on the recording's own clock.
    position: (W, 2) float64 m at those times; (0, 0) at the recording's first sample.
    velocity: (W, 2) float64 m/s, each window's predicted mean velocity.
    duration_s: first to last sample of the recording, s.
    orientation_source: "device" or "reference" (`fdio_jax.data.readers.ORIENTATION_SOURCES`).
    reference: (N, 2) float64 m, the ground-truth path in the dataset's own frame, or None.
    start_aligned: (W, 2) float64 m, `position` rotated by the start yaw and moved to the true
      start (the evaluation's "start" alignment), or None without ground truth.
    warnings: the recording checks the recording failed and the user accepted
      (`fdio_jax.data.recording_checks.verify`, ``--accept-warnings``); empty where it kept them.
  """

  name: str
  t: np.ndarray
  position: np.ndarray
  velocity: np.ndarray
  duration_s: float
  orientation_source: str
  reference: np.ndarray | None = None
  start_aligned: np.ndarray | None = None
  warnings: tuple[str, ...] = ()

  @property
  def path_length_m(self) -> float:
    """Length of the predicted path through the window centres, m."""
    return float(np.linalg.norm(np.diff(self.position, axis=0), axis=1).sum())

  def summary(self) -> dict:
    return {
      "name": printable(self.name),  # the file beside it ("file") is the exact reference
      "duration_s": self.duration_s,
      "path_length_m": self.path_length_m,
      "windows": len(self.t),
      "end_xy_m": [float(v) for v in self.position[-1]],
      "orientation": self.orientation_source,
      "has_ground_truth": self.reference is not None,
      "warnings": list(self.warnings),
    }


def predict_record(
  forward: Forward,
  record: SequenceRecord,
  *,
  orientation: OrientationSource = "device",
  method: Method = DEFAULT_METHOD,
  batch_size: int = 1024,
  window: int = WINDOW,
  stride: int = STRIDE,
) -> PredictedTrack:
  """Predicts one recording's trajectory (module docstring).

  Args:
    forward: the model, (batch_size, window, 6) float32 -> (batch_size, 2) m/s
      (`fdio_jax.models.base.eval_forward`).
    record: a 200 Hz `SequenceRecord`; ground truth optional.
    orientation: the source the model was trained with (``config.data.orientation``);
      "reference" needs the record's ground-truth orientation of the IMU.
    method: integration between window centres ("trapezoid" or "euler").
    batch_size: windows per forward call; window, stride: samples, as in training.

  Raises:
    DataError: fewer than two windows, or "reference" without a ground-truth orientation.
  """
  path = record.meta.get("path", record.name)
  starts = window_starts(len(record.t), window=window, stride=stride)
  if len(starts) < 2:
    raise DataError(
      path,
      "t",
      f"{len(record.t)} samples make {len(starts)} windows of {window} at stride {stride}; "
      "a track needs at least 2",
    )
  prepared = None if record.gt_position is None else prepare(record, orientation=orientation)
  if prepared is not None:
    features = prepared.features
  elif orientation == "device":
    features = world_features(record, rotations(record.orientation))
  else:
    raise DataError(
      path,
      "gt_orientation",
      "missing: this model was trained on features rotated by the ground-truth orientation "
      "(data.orientation='reference'), which a recording without ground truth does not have",
    )
  velocity = predict_windows(forward, [features], [starts], batch_size=batch_size, window=window)
  position = window_centre_positions(
    jnp.asarray(velocity[0]),
    jnp.asarray(record.t - record.t[0], jnp.float32),
    jnp.zeros(2, jnp.float32),
    stride=stride,
    window=window,
    method=method,
  )
  position = np.asarray(position, np.float64)
  aligned = None
  if prepared is not None:
    aligned = rotate_z(position, prepared.start_yaw) + prepared.reference_position[0]
  return PredictedTrack(
    name=record.name,
    t=window_centres(record.t, starts, window=window),
    position=position,
    velocity=np.asarray(velocity[0], np.float64),
    duration_s=float(record.t[-1] - record.t[0]),
    orientation_source=orientation,
    reference=None if prepared is None else prepared.reference_position,
    start_aligned=aligned,
    warnings=tuple(record.meta.get("recording_warnings", ())),
  )


def write_track_csv(path: str | os.PathLike, track: PredictedTrack) -> pathlib.Path:
  """Writes `TRACK_COLUMNS` (time s, x m, y m, vx m/s, vy m/s), one row per window, header first."""
  path = pathlib.Path(path)
  rows = np.column_stack([track.t, track.position, track.velocity])
  np.savetxt(path, rows, delimiter=",", fmt="%.9g", header=",".join(TRACK_COLUMNS), comments="")
  return path


def plot_track(path: str | os.PathLike, track: PredictedTrack) -> pathlib.Path:
  """Top view of the track; with ground truth, the true path and the start-aligned track."""
  path = pathlib.Path(path)
  if track.reference is None:
    estimates = {"predicted": (track.position, f"({track.orientation_source} frame)")}
  else:
    estimates = {"predicted": (track.start_aligned, "(started at the true start, not scored)")}
  plot_trajectory(path, track.name, track.reference, estimates)
  return path


def predict_to_folder(
  forward: Forward,
  records: Sequence[SequenceRecord],
  out: str | os.PathLike,
  **options,
) -> list[PredictedTrack]:
  """`predict_record` on each record (`options` are its keywords), the tracks written into `out`.

  Writes into `out`, per sequence, ``<stem>.csv`` (`write_track_csv`) and ``<stem>.png``
  (`plot_track`), the stem being its name's own (`fdio_jax.eval.report.file_stems`: two names
  never share one), and `SUMMARY_FILE` (every track's `summary`, with its file's stem).
  """
  out = pathlib.Path(out)
  out.mkdir(parents=True, exist_ok=True)
  tracks = []
  stems = file_stems([record.name for record in records])
  for record in records:
    track = predict_record(forward, record, **options)
    stem = stems[record.name]
    write_track_csv(out / f"{stem}.csv", track)
    plot_track(out / f"{stem}.png", track)
    tracks.append(track)
  summary = {
    "columns": {
      "time_s": "window centre time on the recording's clock, s",
      "x_m, y_m": "position, m, in the z-up heading-agnostic world frame of the orientation "
      "source; (0, 0) at the recording's first sample",
      "vx_mps, vy_mps": "the window's predicted mean velocity, m/s, same frame",
    },
    "sequences": [{**t.summary(), "file": f"{stems[t.name]}.csv"} for t in tracks],
  }
  (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=1) + "\n")
  return tracks

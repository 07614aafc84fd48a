"""Run a model over every window of a split, reconstruct the trajectories and score them.

The trajectories are scored under every alignment (`align`) beside the trivial predictors that a
model must beat.

The forward pass is one jitted function of a fixed batch shape (the last batch is padded by
repeating its last window), so a split costs one compilation; the reconstruction and the metrics run
as `batch.evaluate_batch` on a few batches of sequences of similar length (`batch.length_buckets`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from fdio_jax.data import (
  STRIDE,
  WINDOW,
  window_centres,
  window_index,
  window_starts,
  window_targets,
)
from fdio_jax.data.record import RATE_HZ
from fdio_jax.data.world_frame import rotate_z
from fdio_jax.errors import FdioError
from fdio_jax.eval.align import ALIGNMENTS, Transform2D, place
from fdio_jax.eval.batch import evaluate_batch, length_buckets, pad_batch
from fdio_jax.eval.config import EvalConfig
from fdio_jax.models.losses import mse

# A model as evaluation sees it: IMU windows (b, window, 6) -> velocities (b, 2) m/s.
Forward = Callable[[jax.Array], jax.Array]
# A model with an uncertainty head: windows (b, window, 6) -> (velocities, sigmas), (b, 2) m/s each
# (`fdio_jax.models.base.eval_forward_with_sigma`).
SigmaForward = Callable[[jax.Array], tuple[jax.Array, jax.Array]]

# Per-sequence metrics of each alignment as written to results.json:
# key -> (key in `trajectory_metrics`, meaning).
METRIC_FIELDS = {
  "ate_ronin_m": ("ate_ronin", "ATE, RoNIN convention (RMS over x and y), m"),
  "rte_ronin_m": ("rte_ronin", "RTE over 1 minute, RoNIN convention and short-sequence rule, m"),
  "ate_norm_m": ("ate_norm", "ATE, vector-norm convention (evo APE RMSE), m"),
  "rte_norm_m": ("rte_norm", "RTE over 1 minute, vector-norm convention, m"),
  "pde": ("pde", "end-point drift / true path length (unitless)"),
}
# Where the person moves faster than this (m/s over the 1 s window), the heading and speed errors
# are taken: standing still scores nothing there.
MOVING_SPEED_MPS = 0.3
# Fields beside METRIC_FIELDS: per alignment (heading) and per sequence (the others).
EXTRA_FIELDS = {
  "heading_err_deg": "median |heading error| (deg) of the 1 s displacement over windows where the "
  f"true speed exceeds {MOVING_SPEED_MPS} m/s, under the alignment's rotation; "
  "an estimate that does not move counts 180",
  "vel_rmse_mps": "RMS over windows and axes of predicted - true window velocity, m/s, in the "
  "features' frame (network only)",
  "speed_err_mps": "median |predicted speed - true speed| (m/s) over windows where the true speed "
  f"exceeds {MOVING_SPEED_MPS} m/s",
}
ALIGNMENT_MEANINGS = {
  "start": "estimate started at the reference's start, rotated once by the orientation-to-"
  "reference yaw of the first 2 s, never corrected: what a user gets",
  "rigid": "one rotation about z + translation fitted over the whole sequence (Umeyama), the FDIO "
  "paper's 'after global alignment'",
  "frame": "network only: against the ground truth expressed in the orientation estimate's own "
  "frame (its yaw drift removed); not a trajectory error",
}
NO_FRAME_NOTE = (
  "'frame' is null: this dataset's reader has no ground-truth track in the "
  "orientation estimate's own frame (it aligns the orientation to the ground truth "
  "at the start only)"
)
ORIENTATION_MEANINGS = {
  "device": "the phone's own orientation estimate (its yaw drifts against the ground truth)",
  "reference": "the ground-truth orientation of the IMU device (no drift)",
}
BASELINES = {
  "zero_velocity": "predicts 0 m/s: holds the start position",
  "mean_velocity": "predicts the mean training-window velocity (features' frame) everywhere",
}

# Padded lengths are rounded up to these, so that splits of similar size share compilations (the
# sample multiple is one of the stride too: the per-sample pass then has no partial block).
_SAMPLE_MULTIPLE = 5120
_WINDOW_MULTIPLE = 512
# Batches of sequences of similar length per split: less padding, at one compilation each.
_BUCKETS = 4


def _window_outputs(
  forward: Callable[[jax.Array], tuple[jax.Array, ...]],
  features: Sequence[np.ndarray],
  starts: Sequence[np.ndarray],
  *,
  batch_size: int,
  window: int,
) -> list[list[np.ndarray]]:
  """`forward`'s outputs for every window: per output of its tuple, one (W_i, k) array per sequence.

  The arguments are `predict_windows`'.
  """
  index = window_index(starts)
  flat_features = np.concatenate(features).astype(np.float32)
  offset = np.concatenate([[0], np.cumsum([len(f) for f in features])[:-1]]).astype(np.int64)
  batches = []
  for lo in range(0, len(index), batch_size):
    chunk = index[lo : lo + batch_size]
    real = len(chunk)
    chunk = np.concatenate([chunk, np.repeat(chunk[-1:], batch_size - real, axis=0)])
    x = flat_features[(offset[chunk[:, 0]] + chunk[:, 1])[:, None] + np.arange(window)]
    batches.append([np.asarray(out)[:real] for out in forward(jnp.asarray(x))])
  bounds = np.cumsum([len(s) for s in starts])[:-1]
  return [np.split(np.concatenate(column), bounds) for column in zip(*batches)]


def predict_windows(
  forward: Forward,
  features: Sequence[np.ndarray],
  starts: Sequence[np.ndarray],
  *,
  batch_size: int = 1024,
  window: int = WINDOW,
) -> list[np.ndarray]:
  """`forward`'s velocity for every window: one (W_i, 2) float32 array (m/s) per sequence.

  forward: (batch_size, window, 6) float32 windows -> (batch_size, 2) m/s, e.g.
    `fdio_jax.models.base.eval_forward(model)`; always called at that one shape (the last batch
    is padded by repeating its last window), so a jitted forward compiles once.
  features: one (N_i, 6) float32 array per sequence, [gyro rad/s, specific force m/s^2] in the
    orientation source's z-up frame (`fdio_jax.data.PreparedSequence.features`); no ground truth
    is needed. starts: one (W_i,) array of window starts each (`fdio_jax.data.window_starts`).
  """
  return _window_outputs(
    lambda x: (forward(x),), features, starts, batch_size=batch_size, window=window
  )[0]


def predict_windows_with_sigma(
  forward: SigmaForward,
  features: Sequence[np.ndarray],
  starts: Sequence[np.ndarray],
  *,
  batch_size: int = 1024,
  window: int = WINDOW,
) -> tuple[list[np.ndarray], list[np.ndarray]]:
  """As `predict_windows` for a model with an uncertainty head: (velocities, sigmas).

  Each is one (W_i, 2) float32 array (m/s, the features' frame) per sequence.

  forward: (batch_size, window, 6) float32 windows -> ((batch_size, 2) velocities, (batch_size, 2)
    sigmas), m/s (`fdio_jax.models.base.eval_forward_with_sigma`).
  """
  velocities, sigmas = _window_outputs(
    forward, features, starts, batch_size=batch_size, window=window
  )
  return velocities, sigmas


def _finite_or_none(x: float) -> float | None:
  return float(x) if math.isfinite(x) else None


def _heading_error_deg(pred: np.ndarray, true: np.ndarray, moving: np.ndarray) -> float | None:
  """Median |angle| (deg) between (W, 2) predicted and true velocities over the moving windows."""
  if not moving.any():
    return None
  p, q = pred[moving], true[moving]
  angle = np.degrees(
    np.abs(np.arctan2(p[:, 0] * q[:, 1] - p[:, 1] * q[:, 0], np.sum(p * q, axis=1)))
  )
  still = np.hypot(p[:, 0], p[:, 1]) < 1e-6
  return float(np.median(np.where(still, 180.0, angle)))


def score_velocities(
  sequences: Sequence,
  velocities: Sequence[np.ndarray],
  *,
  window: int = WINDOW,
  stride: int = STRIDE,
  evaluation: EvalConfig | None = None,
) -> tuple[list[dict], dict[str, dict]]:
  """Integrates window velocities and scores them against each sequence's tracks, every alignment.

  Args:
    sequences: `fdio_jax.data.PreparedSequence`s.
    velocities: one (W_i, 2) array per sequence, m/s in the sequence's features' frame, for its
      windows `window_starts(len(t), window, stride)`.
    window, stride, evaluation: as `evaluate_sequences`.

  Returns:
    (rows, trajectories): per sequence {alignment: {METRIC_FIELDS key: value, "heading_err_deg"}
    or None (no frame track), "vel_rmse_mps", "speed_err_mps", "length_m", "rigid_yaw_deg"};
    trajectories {name: {"t" (N,) float64 s from the first sample, "reference" (N, 2) m,
    "frame" (N, 2) m or None, "est_<alignment>" (N, 2) m or None}}.
  """
  evaluation = EvalConfig() if evaluation is None else evaluation
  starts = [window_starts(len(s.t), window=window, stride=stride) for s in sequences]
  rte_delta = int(round(evaluation.rte_seconds * RATE_HZ))
  est = [None] * len(sequences)
  metrics: dict[str, dict[str, np.ndarray]] = {}
  num_samples = np.zeros(len(sequences), np.int64)
  rigid_yaw = np.zeros(len(sequences))
  for group in length_buckets([len(s.t) for s in sequences], _BUCKETS):
    seqs = [sequences[b] for b in group]
    # Relative time in float64 before the float32 cast: absolute clocks would lose milliseconds.
    t, n_samples = pad_batch([s.t - s.t[0] for s in seqs], multiple=_SAMPLE_MULTIPLE)
    ref, _ = pad_batch([s.reference_position for s in seqs], multiple=_SAMPLE_MULTIPLE)
    frame, _ = pad_batch([s.position for s in seqs], multiple=_SAMPLE_MULTIPLE)
    vel, num_windows = pad_batch([velocities[b] for b in group], multiple=_WINDOW_MULTIPLE)
    est_g, transforms_g, metrics_g = evaluate_batch(
      jnp.asarray(vel, jnp.float32),
      jnp.asarray(t, jnp.float32),
      jnp.asarray(num_windows),
      jnp.asarray(ref, jnp.float32),
      jnp.asarray(n_samples),
      frame=jnp.asarray(frame, jnp.float32),
      start_yaw=jnp.asarray([s.start_yaw for s in seqs], jnp.float32),
      stride=stride,
      window=window,
      placement=evaluation.placement,
      method=evaluation.method,
      rte_delta=rte_delta,
    )
    est_g = np.asarray(est_g)
    transforms_g = {k: Transform2D(*map(np.asarray, v)) for k, v in transforms_g.items()}
    rigid_yaw[group] = transforms_g["rigid"].angle
    for j, b in enumerate(group):
      num_samples[b] = n_samples[j]
      # The placed tracks, for the files: the batch returns one track and the transforms.
      est[b] = {
        k: np.asarray(place(est_g[j, : n_samples[j]], Transform2D(v.angle[j], v.shift[j])))
        for k, v in transforms_g.items()
      }
    for name, values in metrics_g.items():
      for key, value in values.items():
        metrics.setdefault(name, {}).setdefault(key, np.zeros(len(sequences)))[group] = value

  rows, trajectories = [], {}
  for b, seq in enumerate(sequences):
    pred = np.asarray(velocities[b], np.float64)
    true = {
      "reference": window_targets(
        seq, starts[b], window=window, track=seq.reference_position
      ).astype(np.float64),
      "frame": window_targets(seq, starts[b], window=window).astype(np.float64),
    }
    has_frame = seq.frame_position is not None
    row = {
      "length_m": float(metrics["start"]["length_m"][b]),
      "rigid_yaw_deg": float(np.degrees(rigid_yaw[b])),
    }
    for name, angle in (("start", seq.start_yaw), ("rigid", rigid_yaw[b]), ("frame", 0.0)):
      if name == "frame" and not has_frame:
        row[name] = None
        continue
      target = true["frame" if name == "frame" else "reference"]
      moving = np.hypot(target[:, 0], target[:, 1]) > MOVING_SPEED_MPS
      row[name] = {
        key: _finite_or_none(metrics[name][src][b]) for key, (src, _) in METRIC_FIELDS.items()
      }
      row[name]["heading_err_deg"] = _heading_error_deg(rotate_z(pred, angle), target, moving)
    target = true["frame"]
    speed = np.hypot(target[:, 0], target[:, 1])
    moving = speed > MOVING_SPEED_MPS
    row["vel_rmse_mps"] = float(np.sqrt(mse(pred, target)))
    row["speed_err_mps"] = (
      float(np.median(np.abs(np.hypot(pred[:, 0], pred[:, 1]) - speed)[moving]))
      if moving.any()
      else None
    )
    rows.append(row)
    n = int(num_samples[b])
    trajectories[seq.name] = {
      "t": (seq.t - seq.t[0]).astype(np.float64),
      "reference": seq.reference_position.astype(np.float32),
      "frame": seq.frame_position.astype(np.float32) if has_frame else None,
      **{f"est_{k}": (v[:n] if k != "frame" or has_frame else None) for k, v in est[b].items()},
    }
  return rows, trajectories


def _mean(values: list) -> float | None:
  """Mean of the non-None values; None if any is None or there are none.

  A partial mean would compare unlike sets of sequences.
  """
  if not values or any(v is None for v in values):
    return None
  return _finite_or_none(float(np.mean(values)))


def _mean_row(rows: list[dict]) -> dict:
  """The mean over sequences of the nested per-sequence rows of `score_velocities`."""
  out = {}
  for name in ALIGNMENTS:
    present = [r[name] for r in rows]
    out[name] = (
      None
      if any(p is None for p in present)
      else {k: _mean([p[k] for p in present]) for k in present[0]}
    )
  for key in ("vel_rmse_mps", "speed_err_mps"):
    out[key] = _mean([r[key] for r in rows])
  return out


def _ratio(model: dict | None, zero: dict | None) -> float | None:
  if model is None or zero is None or model["ate_ronin_m"] is None or not zero["ate_ronin_m"]:
    return None
  return model["ate_ronin_m"] / zero["ate_ronin_m"]


def _scored(row: dict) -> dict:
  return {k: row[k] for k in (*ALIGNMENTS, "vel_rmse_mps", "speed_err_mps")}


def evaluate_predictions(
  sequences: Sequence,
  predictions: Sequence[np.ndarray],
  *,
  mean_velocity: np.ndarray,
  sigmas: Sequence[np.ndarray] | None = None,
  window: int = WINDOW,
  stride: int = STRIDE,
  evaluation: EvalConfig | None = None,
) -> dict:
  """Scores a model's window velocities beside the trivial predictors (`BASELINES`).

  Args:
    sequences: `fdio_jax.data.PreparedSequence`s, all of one orientation source.
    predictions: the model's (W_i, 2) velocities, m/s, features' frame, one array per sequence.
    mean_velocity: (2,) m/s, the mean training-window velocity (the "mean_velocity" predictor).
    sigmas: the model's (W_i, 2) predicted sigmas of `predictions`, m/s, one array per sequence,
      or None for a model without an uncertainty head.
    window, stride, evaluation: as `evaluate_sequences` (its batch_size is not used).

  Returns:
    As `evaluate_sequences`; "velocities" are `predictions`, "sigmas" are `sigmas`.
  """
  if not sequences:
    raise ValueError("evaluate_predictions needs at least one sequence")
  sources = sorted({s.orientation_source for s in sequences})
  if len(sources) != 1:
    raise ValueError(f"sequences mix orientation sources {sources}")
  evaluation = EvalConfig() if evaluation is None else evaluation
  opts = dict(window=window, stride=stride, evaluation=evaluation)
  mean_velocity = np.asarray(mean_velocity, np.float32).reshape(2)
  starts = [window_starts(len(s.t), window=window, stride=stride) for s in sequences]
  rows, trajectories = score_velocities(sequences, predictions, **opts)
  baselines = {
    "zero_velocity": score_velocities(sequences, [np.zeros_like(p) for p in predictions], **opts)[
      0
    ],
    "mean_velocity": score_velocities(
      sequences, [np.broadcast_to(mean_velocity, p.shape) for p in predictions], **opts
    )[0],
  }
  out_rows = []
  for b, (seq, row) in enumerate(zip(sequences, rows)):
    zero = baselines["zero_velocity"][b]
    out_rows.append(
      {
        "name": seq.name,
        "num_samples": len(seq.t),
        "num_windows": len(predictions[b]),
        "duration_s": float(seq.t[-1] - seq.t[0]),
        "length_m": row["length_m"],
        "start_yaw_deg": float(np.degrees(seq.start_yaw)),
        "rigid_yaw_deg": row["rigid_yaw_deg"],
        **_scored(row),
        "ate_ratio_to_zero": {k: _ratio(row[k], zero[k]) for k in ALIGNMENTS},
        "baselines": {name: _scored(r[b]) for name, r in baselines.items()},
      }
    )
  mean = _mean_row(out_rows)
  mean["baselines"] = {name: _mean_row(r) for name, r in baselines.items()}
  mean["ate_ratio_to_zero"] = {
    k: _ratio(mean[k], mean["baselines"]["zero_velocity"][k]) for k in ALIGNMENTS
  }
  fields = {k: meaning for k, (_, meaning) in METRIC_FIELDS.items()}
  fields.update(EXTRA_FIELDS)
  fields["ate_ratio_to_zero"] = (
    "model ATE (RoNIN convention) / the zero-velocity predictor's, per "
    "alignment; in the mean, the ratio of the mean ATEs"
  )
  has_frame = all(s.frame_position is not None for s in sequences)
  return {
    "metrics": {
      "orientation": sources[0],
      "orientation_meaning": ORIENTATION_MEANINGS[sources[0]],
      "placement": evaluation.placement,
      "method": evaluation.method,
      "window": window,
      "stride": stride,
      "rate_hz": RATE_HZ,
      "rte_delta_samples": int(round(evaluation.rte_seconds * RATE_HZ)),
      "num_sequences": len(out_rows),
      "alignments": dict(ALIGNMENT_MEANINGS),
      "frame_note": None if has_frame else NO_FRAME_NOTE,
      "baselines": dict(BASELINES),
      "mean_velocity_mps": [float(v) for v in mean_velocity],
      "fields": fields,
      "mean": mean,
      "sequences": out_rows,
    },
    "trajectories": trajectories,
    "velocities": {seq.name: pred for seq, pred in zip(sequences, predictions)},
    "sigmas": None
    if sigmas is None
    else {seq.name: sigma for seq, sigma in zip(sequences, sigmas)},
    "targets": {
      seq.name: window_targets(seq, st, window=window) for seq, st in zip(sequences, starts)
    },
    "window_times": {
      seq.name: window_centres(seq.t - seq.t[0], st, window=window)
      for seq, st in zip(sequences, starts)
    },
  }


def evaluate_sequences(
  forward: Forward | SigmaForward,
  sequences: Sequence,
  *,
  mean_velocity: np.ndarray,
  with_sigma: bool = False,
  window: int = WINDOW,
  stride: int = STRIDE,
  evaluation: EvalConfig | None = None,
) -> dict:
  """Evaluates a velocity model on prepared sequences, beside the trivial predictors.

  Args:
    forward: the model as a function of (batch_size, window, 6) IMU windows in the features'
      frame -> (batch_size, 2) velocities, m/s (`predict_windows`); this module never builds or
      trains a model. With `with_sigma`, it returns (velocities, sigmas) pairs instead
      (`SigmaForward`, `fdio_jax.models.base.eval_forward_with_sigma`).
    sequences: `fdio_jax.data.PreparedSequence`s (t (N,) s at 200 Hz, the data package's
      contract; features (N, 6), the reference track (N, 2) m, the frame track where the reader
      has one, the start yaw).
    mean_velocity: (2,) m/s, mean training-window velocity (the "mean_velocity" predictor).
    with_sigma: whether `forward` is a `SigmaForward` (its sigmas go to "sigmas").
    window, stride: window length and spacing in samples, as in training.
    evaluation: how to score (`EvalConfig`, default its defaults): ``batch_size``, windows per
      forward pass (fixed: the last batch is padded); ``placement`` and ``method``, the
      reconstruction (`integrate_velocities`; placement "centre" unless numbers must be
      comparable with RoNIN's own reconstruction, "ronin"); ``rte_seconds``, the RTE interval
      (RoNIN: one minute).

  Returns:
    {"metrics": JSON-serialisable dict: settings, the orientation source, what each alignment,
     field and baseline means, "sequences" (per-sequence rows: every metric nested under its
     alignment, ``row["start"]["ate_ronin_m"]``, with the baselines' under ``row["baselines"]``
     and ``row["ate_ratio_to_zero"]``) and "mean" (the same shape, means over sequences);
     "trajectories": {name: {"t", "reference", "frame", "est_start", "est_rigid", "est_frame"}},
     "velocities": {name: the model's (W, 2) window velocities, m/s, features' frame},
     "sigmas": {name: the model's (W, 2) predicted sigmas of them, m/s} or None (`with_sigma`
     False), "targets": {name: the (W, 2) true window velocities, m/s, features' frame
     (`fdio_jax.data.window_targets`, the training targets)}, "window_times": {name: (W,) float64
     window centre times (`fdio_jax.data.window_centres`), s from the sequence's first sample}}.

  Examples:
    Standing still (the zero-velocity predictor, as a forward) on the test walks of a small
    simulated dataset: its ATE, and its ratio to the standing-still baseline, 1 by definition.

    >>> import tempfile
    >>> import numpy as np
    >>> from fdio_jax.data import ensure_synthetic, load_sequences, prepare
    >>> from fdio_jax.eval import evaluate_sequences
    >>> root = ensure_synthetic(tempfile.mkdtemp() + "/walks", sequences=3, minutes=0.5)
    >>> walks = [prepare(r) for r in load_sequences(root, "synthetic", "test")]
    >>> standing_still = lambda x: np.zeros((len(x), 2), np.float32)
    >>> report = evaluate_sequences(standing_still, walks, mean_velocity=np.zeros(2))
    >>> mean = report["metrics"]["mean"]
    >>> round(mean["start"]["ate_ronin_m"], 2), mean["ate_ratio_to_zero"]["start"]
    (8.36, 1.0)
  """
  if not sequences:
    raise ValueError("evaluate_sequences needs at least one sequence")
  starts = [window_starts(len(s.t), window=window, stride=stride) for s in sequences]
  for s, st in zip(sequences, starts):
    if len(st) < 2:
      raise ValueError(
        f"sequence {s.name!r} has {len(s.t)} samples: fewer than 2 windows of "
        f"{window} at stride {stride}"
      )
  evaluation = EvalConfig() if evaluation is None else evaluation
  batch_size = evaluation.batch_size
  features = [s.features for s in sequences]
  if with_sigma:
    preds, sigmas = predict_windows_with_sigma(
      forward, features, starts, batch_size=batch_size, window=window
    )
  else:
    preds = predict_windows(forward, features, starts, batch_size=batch_size, window=window)
    sigmas = None
  for s, pred in zip(sequences, preds):
    if bad := int((~np.isfinite(pred)).any(axis=-1).sum()):
      raise FdioError(
        f"{s.name}: the model's velocity is not finite on {bad} of {len(pred)} windows (its "
        "weights or its input hold NaN or inf); nothing was scored"
      )
  return evaluate_predictions(
    sequences,
    preds,
    mean_velocity=mean_velocity,
    sigmas=sigmas,
    window=window,
    stride=stride,
    evaluation=evaluation,
  )

"""Run a model over every window of a split, reconstruct the trajectories, compute the metrics.

The forward pass is one jitted function of a fixed batch shape (the last batch is padded by
repeating its last window), so a split costs one compilation; the reconstruction and the metrics run
as `batch.evaluate_batch` on a few batches of sequences of similar length (`batch.length_buckets`).
"""

from __future__ import annotations

import math
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from fdio_jax.eval.batch import evaluate_batch, length_buckets, pad_batch

# Per-sequence metrics as written to results.json: key -> (key in `trajectory_metrics`, meaning).
METRIC_FIELDS = {
    "ate_ronin_m": ("ate_ronin", "ATE, RoNIN convention (RMS over x and y), no alignment, m"),
    "rte_ronin_m": ("rte_ronin", "RTE over 1 minute, RoNIN convention and short-sequence rule, m"),
    "ate_norm_m": ("ate_norm", "ATE, vector-norm convention (evo APE RMSE), no alignment, m"),
    "rte_norm_m": ("rte_norm", "RTE over 1 minute, vector-norm convention, m"),
    "ate_umeyama_norm_m": ("ate_umeyama_norm",
                           "ATE, vector-norm convention, after rigid Umeyama alignment (yaw + shift), m"),
    "pde": ("pde", "end-point drift / true path length (unitless)"),
}

# Padded lengths are rounded up to these, so that splits of similar size share compilations (the
# sample multiple is one of the stride too: the per-sample pass then has no partial block).
_SAMPLE_MULTIPLE = 5120
_WINDOW_MULTIPLE = 512
# Batches of sequences of similar length per split: less padding, at one compilation each.
_BUCKETS = 4


def _forward_fn(model: nnx.Module):
  """A jitted `x (b, window, 6) -> (b, 2) float32` of the model in eval mode; `model` is untouched."""
  # merge() builds new module objects, so switching them to eval mode leaves the caller's in train.
  graphdef, state = nnx.split(model)
  eval_model = nnx.merge(graphdef, state)
  eval_model.eval()
  graphdef, state = nnx.split(eval_model)

  @jax.jit
  def forward(state, x):
    return nnx.merge(graphdef, state)(x).astype(jnp.float32)

  return lambda x: forward(state, x)


def predict_windows(model: nnx.Module, sequences: Sequence, starts: Sequence[np.ndarray], *,
                    batch_size: int = 1024, window: int = 200) -> list[np.ndarray]:
  """The model's velocity for every window: one (W_i, 2) float32 array (m/s) per sequence."""
  forward = _forward_fn(model)
  index = np.concatenate([np.stack([np.full(len(s), i), s], axis=1)
                          for i, s in enumerate(starts)]).astype(np.int64)
  offsets = np.arange(window)
  preds = []
  for lo in range(0, len(index), batch_size):
    chunk = index[lo:lo + batch_size]
    real = len(chunk)
    chunk = np.concatenate([chunk, np.repeat(chunk[-1:], batch_size - real, axis=0)])
    x = np.stack([sequences[i].features[s + offsets] for i, s in chunk]).astype(np.float32)
    preds.append(np.asarray(forward(jnp.asarray(x)))[:real])
  flat = np.concatenate(preds)
  return np.split(flat, np.cumsum([len(s) for s in starts])[:-1])


def _finite_or_none(x: float) -> float | None:
  return float(x) if math.isfinite(x) else None


def evaluate_sequences(model: nnx.Module, sequences: Sequence, *, batch_size: int = 1024,
                       window: int = 200, stride: int = 10, placement: str = "centre",
                       method: str = "trapezoid", rate_hz: float = 200.0,
                       rte_seconds: float = 60.0) -> dict:
  """Evaluates a velocity model on prepared sequences.

  Args:
    model: NNX module, (b, window, 6) world-frame IMU windows -> (b, 2) velocities, m/s.
    sequences: `fdio_jax.data.PreparedSequence`s (t (N,) s at rate_hz, features (N, 6),
      position (N, 2) m in the features' frame).
    batch_size: windows per forward pass (fixed: the last batch is padded).
    window, stride: window length and spacing in samples, as in training.
    placement, method: reconstruction (`integrate_velocities`); "centre" unless numbers must be
      comparable with RoNIN's own reconstruction ("ronin").
    rate_hz: sample rate of the sequences (200 Hz by the data package's contract).
    rte_seconds: RTE interval (RoNIN: one minute).

  Returns:
    {"metrics": JSON-serialisable dict: settings, "fields" (what each metric key means, with its
     convention), "sequences" (per-sequence rows) and "mean" (mean over sequences of each metric);
     "trajectories": {name: {"t" (N,) s from the start, "est" (N, 2) m, "gt" (N, 2) m}} for plots}.
  """
  # Window helpers live with the data package, which defines what a window and its target are.
  from fdio_jax.data import window_starts, window_targets

  if not sequences:
    raise ValueError("evaluate_sequences needs at least one sequence")
  starts = [window_starts(len(s.t), window=window, stride=stride) for s in sequences]
  for s, st in zip(sequences, starts):
    if len(st) < 2:
      raise ValueError(f"sequence {s.name!r} has {len(s.t)} samples: fewer than 2 windows of "
                       f"{window} at stride {stride}")
  preds = predict_windows(model, sequences, starts, batch_size=batch_size, window=window)
  targets = [window_targets(s, st, window=window) for s, st in zip(sequences, starts)]

  rte_delta = int(round(rte_seconds * rate_hz))
  est, metrics, num_samples = [None] * len(sequences), {}, np.zeros(len(sequences), np.int64)
  for group in length_buckets([len(s.t) for s in sequences], _BUCKETS):
    # Relative time in float64 before the float32 cast: absolute clocks would lose milliseconds.
    t, n_samples = pad_batch([sequences[b].t - sequences[b].t[0] for b in group],
                             multiple=_SAMPLE_MULTIPLE)
    gt, _ = pad_batch([sequences[b].position for b in group], multiple=_SAMPLE_MULTIPLE)
    vel, num_windows = pad_batch([preds[b] for b in group], multiple=_WINDOW_MULTIPLE)
    est_g, metrics_g = evaluate_batch(
        jnp.asarray(vel), jnp.asarray(t, jnp.float32), jnp.asarray(num_windows),
        jnp.asarray(gt, jnp.float32), jnp.asarray(n_samples), stride=stride, window=window,
        placement=placement, method=method, rte_delta=rte_delta)
    est_g = np.asarray(est_g)
    for j, b in enumerate(group):
      est[b], num_samples[b] = est_g[j, :n_samples[j]], n_samples[j]
    for key, value in metrics_g.items():
      metrics.setdefault(key, np.zeros(len(sequences), value.dtype))[group] = np.asarray(value)

  rows, trajectories = [], {}
  for b, seq in enumerate(sequences):
    n = int(num_samples[b])
    row = {"name": seq.name, "num_samples": n, "num_windows": len(starts[b]),
           "duration_s": float(seq.t[-1] - seq.t[0]), "length_m": float(metrics["length_m"][b])}
    row.update({key: _finite_or_none(metrics[src][b]) for key, (src, _) in METRIC_FIELDS.items()})
    row["vel_rmse_mps"] = float(np.sqrt(np.mean(np.square(preds[b] - targets[b]))))
    rows.append(row)
    trajectories[seq.name] = {"t": (seq.t - seq.t[0]).astype(np.float32), "est": est[b],
                              "gt": seq.position.astype(np.float32)}
  mean_keys = [*METRIC_FIELDS, "vel_rmse_mps"]
  mean = {k: _finite_or_none(np.mean([r[k] if r[k] is not None else np.nan for r in rows]))
          for k in mean_keys}
  fields = {k: meaning for k, (_, meaning) in METRIC_FIELDS.items()}
  fields["vel_rmse_mps"] = "RMS over windows and axes of predicted - true window velocity, m/s"
  return {
      "metrics": {
          "placement": placement, "method": method, "window": window, "stride": stride,
          "rate_hz": rate_hz, "rte_delta_samples": rte_delta, "num_sequences": len(rows),
          "fields": fields, "mean": mean, "sequences": rows,
      },
      "trajectories": trajectories,
  }

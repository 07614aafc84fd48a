"""Plain float64 NumPy references of the evaluation, written apart from the package's kernels."""

from __future__ import annotations

import numpy as np


def centre_trapezoid_positions(
  t: np.ndarray, vel: np.ndarray, *, stride: int = 10, window: int = 200
) -> np.ndarray:
  """Positions (N, 2) m from the origin at t[0] of window velocities (W, 2) m/s, integrated exactly.

  The velocities are placed at the centres of their target intervals t[s] .. t[s + window] (the
  middle sample, or the mean of the two middle ones), linear between centres, held before the first
  and after the last.
  """
  t = np.asarray(t, np.float64) - t[0]
  vel = np.asarray(vel, np.float64)
  starts = np.arange(len(vel)) * stride
  centre = 0.5 * (t[starts + window // 2] + t[starts + (window + 1) // 2])
  # Position at each centre: hold v_0 from t[0], then the exact integral of the linear pieces.
  knots = np.concatenate(
    [
      [vel[0] * centre[0]],
      vel[0] * centre[0] + np.cumsum(0.5 * (vel[1:] + vel[:-1]) * np.diff(centre)[:, None], axis=0),
    ]
  )
  k = np.clip(np.searchsorted(centre, t, side="right") - 1, 0, len(vel) - 1)
  tau = t - centre[k]
  nxt = np.minimum(k + 1, len(vel) - 1)
  gap = np.where(nxt > k, centre[nxt] - centre[k], 1.0)
  slope = np.where((nxt > k)[:, None], (vel[nxt] - vel[k]) / gap[:, None], 0.0)
  before = t < centre[0]
  tau_in = np.where(before, 0.0, np.minimum(tau, np.where(nxt > k, gap, np.inf)))
  return knots[k] + vel[k] * tau[:, None] + 0.5 * slope * (tau_in**2)[:, None]


def ate_ronin(est: np.ndarray, gt: np.ndarray) -> float:
  """ATE, RoNIN convention: RMS over all N x 2 coordinates of est - gt, m."""
  return float(np.sqrt(np.mean(np.square(np.asarray(est, np.float64) - gt))))


def circular_mean(angles: np.ndarray) -> float:
  return float(np.arctan2(np.mean(np.sin(angles)), np.mean(np.cos(angles))))


def rotate(xy: np.ndarray, angle: float) -> np.ndarray:
  c, s = np.cos(angle), np.sin(angle)
  return np.stack([c * xy[:, 0] - s * xy[:, 1], s * xy[:, 0] + c * xy[:, 1]], axis=1)

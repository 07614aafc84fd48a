"""One IMU sequence as every reader returns it, validated when built, and the shared resampler.

Axis names and array aliases: `fdio_jax.array_types` (N = samples, 200 Hz after `resample`).
Frames: "body" is the IMU's axes; "world" is a z-up, gravity-aligned frame whose yaw is the
orientation source's own. Quaternions are (w, x, y, z) and rotate body -> world:
v_world = q (0, v_body) q*.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from fdio_jax.errors import DataError

RATE_HZ = 200.0
# Samples per model input window (1 s at RATE_HZ); `fdio_jax.data.windows` indexes windows of it.
WINDOW = 200
# Samples between consecutive window starts (10 = 20 windows per second at 200 Hz).
STRIDE = 10
# Standard gravity (m/s^2) of the readers' unit conversions, the simulator and the Vicon alignment.
GRAVITY = 9.81
# A sequence must hold at least one window plus the sample at its end (targets use pos[s + window]).
MIN_SAMPLES = WINDOW + 1
# Quaternions further than this from unit norm are refused as corrupt rather than renormalised.
QUAT_NORM_TOL = 0.05
# Gap policy: a step up to MAX_GAP_S between samples is interpolated over (and counted); a larger
# one refuses the sequence. Refusing (not splitting) keeps one file = one sequence, which is what
# every split list names; the peers' sequences have no gaps that large.
MAX_GAP_S = 0.5


def _source(meta: Mapping[str, Any], name: str) -> str:
  return str(meta.get("path", name))


def check_finite(path: str | os.PathLike, field: str, values: np.ndarray) -> None:
  """Raise `DataError` naming the first row of `values` (N, ...) holding NaN or inf."""
  bad = ~np.isfinite(values)
  if bad.any():
    rows = np.nonzero(bad.reshape(len(values), -1).any(axis=1))[0]
    raise DataError(path, field, f"{int(bad.sum())} non-finite values (first at row {rows[0]})")


def check_times(path: str | os.PathLike, field: str, t: np.ndarray) -> None:
  """Raise `DataError` unless t (N,) s is finite and strictly increasing.

  The error names the first bad row.
  """
  check_finite(path, field, t)
  dt = np.diff(t)
  if (dt == 0).any():
    i = int(np.nonzero(dt == 0)[0][0]) + 1
    raise DataError(path, field, f"duplicated timestamp at row {i} (t={t[i]!r})")
  if (dt < 0).any():
    i = int(np.nonzero(dt < 0)[0][0]) + 1
    raise DataError(
      path, field, f"timestamps not increasing at row {i} ({t[i - 1]!r} then {t[i]!r})"
    )


def check_quaternions(path: str | os.PathLike, field: str, q: np.ndarray) -> np.ndarray:
  """Refuse quaternions (N, 4) far from unit norm; return them renormalised (same order)."""
  check_finite(path, field, q)
  norm = np.linalg.norm(q, axis=1)
  bad = np.abs(norm - 1.0) > QUAT_NORM_TOL
  if bad.any():
    i = int(np.nonzero(bad)[0][0])
    raise DataError(
      path,
      field,
      f"{int(bad.sum())} quaternions far from unit norm (first at row {i}: |q| = {norm[i]:.3f})",
    )
  return q / norm[:, None]


def rotations(q_wxyz: np.ndarray) -> Rotation:
  """scipy Rotation from quaternions (N, 4) in (w, x, y, z) order."""
  return Rotation.from_quat(q_wxyz, scalar_first=True)


def as_wxyz(r: Rotation) -> np.ndarray:
  """Quaternions (N, 4) (w, x, y, z) of a scipy Rotation, sign fixed to w >= 0.

  The sign is fixed for reproducibility.
  """
  q = r.as_quat(scalar_first=True)
  return np.where(q[..., :1] < 0, -q, q)


@dataclasses.dataclass(frozen=True, eq=False)
class SequenceRecord:
  """One sequence of one device, after the reader's calibration and resampling.

  Attributes:
    name: the sequence's name as split lists give it (e.g. ``a000_1``, ``handheld/data1/4``).
    t: (N,) float64 s, strictly increasing (200 Hz from every reader).
    gyro: (N, 3) float64 rad/s, body frame, bias-corrected as the dataset's peers do.
    acc: (N, 3) float64 m/s^2, body frame, specific force including gravity in Android's sign
      (a device at rest reads +9.81 along world up).
    orientation: (N, 4) float64 unit quaternions (w, x, y, z), body -> world of the device's own
      attitude estimate (game-rotation-vector-like: z up, yaw drifts).
    gt_position: (N, 3) float64 m in the ground-truth world frame, or None where the dataset has
      none.
    gt_orientation: (N, 4) float64 (w, x, y, z) ground-truth body -> world, or None.
    meta: free-form facts (``path``: the file read; ``format``; ``source_rate_hz``;
      ``gaps_interpolated``; ``gt_frame``: ``"orientation"`` when gt_position is already in the
      orientation's world frame, ``"vicon"`` when it must be aligned, see `frames`).

  Raises:
    DataError: on wrong shapes, non-finite values, non-increasing t, non-unit quaternions or fewer
      than `MIN_SAMPLES` samples; the message names ``meta["path"]`` (else the name).
  """

  name: str
  t: np.ndarray
  gyro: np.ndarray
  acc: np.ndarray
  orientation: np.ndarray
  gt_position: np.ndarray | None = None
  gt_orientation: np.ndarray | None = None
  meta: dict = dataclasses.field(default_factory=dict)

  def __post_init__(self):
    src = _source(self.meta, self.name)
    t = np.asarray(self.t, np.float64)
    if t.ndim != 1:
      raise DataError(src, "t", f"expected shape (N,), got {t.shape}")
    n = len(t)
    if n < MIN_SAMPLES:
      raise DataError(
        src,
        "t",
        f"{n} samples ({n / RATE_HZ:.2f} s at 200 Hz) is shorter than one "
        f"window ({MIN_SAMPLES} samples needed)",
      )
    check_times(src, "t", t)
    fields = {"t": t}
    for field, width in (
      ("gyro", 3),
      ("acc", 3),
      ("orientation", 4),
      ("gt_position", 3),
      ("gt_orientation", 4),
    ):
      value = getattr(self, field)
      if value is None:
        if field in ("gyro", "acc", "orientation"):
          raise DataError(src, field, "missing")
        continue
      value = np.asarray(value, np.float64)
      if value.shape != (n, width):
        raise DataError(src, field, f"expected shape ({n}, {width}), got {value.shape}")
      check_finite(src, field, value)
      if width == 4:
        value = check_quaternions(src, field, value)
      fields[field] = value
    for field, value in fields.items():
      object.__setattr__(self, field, value)

  @property
  def num_samples(self) -> int:
    return len(self.t)


def resample(
  path: str | os.PathLike,
  t: np.ndarray,
  vectors: Mapping[str, np.ndarray],
  quaternions: Mapping[str, np.ndarray],
  *,
  rate: float = RATE_HZ,
  max_gap: float = MAX_GAP_S,
) -> tuple[np.ndarray, dict[str, np.ndarray], dict]:
  """Resample one sequence onto a uniform grid: vectors linearly, quaternions by slerp.

  Args:
    path: the file the arrays came from (for error messages).
    t: (M,) s source timestamps; checked finite and strictly increasing.
    vectors: name -> (M, k) arrays (any units), interpolated per column.
    quaternions: name -> (M, 4) (w, x, y, z), checked near unit norm, slerped.
    rate: output rate in Hz; the grid is t[0] + i / rate for every i with t <= t[-1].
    max_gap: largest source step in s that is interpolated over; larger refuses (`MAX_GAP_S`).

  Returns:
    (t_new (N,), arrays by name (N, k) float64, info) where info has ``source_rate_hz`` (median)
    and ``gaps_interpolated`` (source steps longer than 1.5 median steps).
  """
  t = np.asarray(t, np.float64)
  check_times(path, "time", t)
  dt = np.diff(t)
  step = float(np.median(dt))
  if dt.max() > max_gap:
    i = int(np.argmax(dt))
    raise DataError(
      path,
      "time",
      f"gap of {dt[i]:.3f} s after row {i} (t={t[i]!r}); gaps over {max_gap} s are refused",
    )
  info = {"source_rate_hz": 1.0 / step, "gaps_interpolated": int((dt > 1.5 * step).sum())}
  # Round the sample count so a 200 Hz source maps onto itself without losing its last sample.
  n = int(np.floor((t[-1] - t[0]) * rate + 1e-6)) + 1
  t_new = t[0] + np.arange(n) / rate
  t_new = np.minimum(t_new, t[-1])
  out = {}
  for name, v in vectors.items():
    v = np.asarray(v, np.float64)
    check_finite(path, name, v)
    out[name] = np.stack([np.interp(t_new, t, v[:, j]) for j in range(v.shape[1])], axis=1)
  for name, q in quaternions.items():
    q = check_quaternions(path, name, np.asarray(q, np.float64))
    out[name] = as_wxyz(Slerp(t, rotations(q))(t_new))
  return t_new, out, info

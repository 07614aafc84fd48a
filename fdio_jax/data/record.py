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

# Physical plausibility limits (docs/data_limits.md): what no phone IMU or motion-capture system
# produces is refused with a `DataError`, never trained on. `SequenceRecord.__post_init__` applies
# them to the 200 Hz arrays and `resample` handles ground-truth dropouts on the source rows, so
# every reader has them. Measured on the 12 real OxIOD sequences: |acc| <= 26.4 m/s^2, |gyro| <=
# 4.1 rad/s, the 1 s mean speed of the Vicon track <= 1.6 m/s, |position| <= 3.3 m.
#
# |acc| in m/s^2: the largest specific force a +-16 g accelerometer (the widest full scale of the
# phone IMUs behind Android's TYPE_ACCELEROMETER and CoreMotion's accelerometer stream, e.g. Bosch
# BMI160, ST LSM6DS3 / LSM6DSL, InvenSense ICM-206xx: +-2 to +-16 g) can report, with all three
# axes saturated: 16 g * sqrt(3) = 272 m/s^2. It also keeps the float32 features finite.
MAX_ACC = 16.0 * GRAVITY * np.sqrt(3.0)
# |gyro| in rad/s: likewise for the +-2000 deg/s full scale of those IMUs' gyroscopes, all three
# axes saturated: 34.9 rad/s * sqrt(3) = 60.5 rad/s.
MAX_GYRO = np.radians(2000.0) * np.sqrt(3.0)
# Ground-truth speed in m/s, averaged over `WINDOW` samples (1 s: the interval of every training
# target, which it thus bounds): faster than any person moves (a sprinter's peak is 12.4 m/s) with
# room for the ~1.2 m single-sample Vicon glitches of real OxIOD sequences. Not between consecutive
# samples: those glitches move 1.24 m in one 10 ms OxIOD step (124 m/s, handheld/data1/2), in
# sequences that are fine to train on.
MAX_SPEED = 15.0
# |gt_position| in m: no walk recorded in one frame goes 100 km from its origin; this also refuses
# a track offset by a huge constant, which the speed limit cannot see.
MAX_POSITION = 1e5
# Ground-truth dropouts: a run of source rows at exactly (0, 0, 0) m entered or left by a step of
# more than DROPOUT_STEP m is lost tracking (OxIOD's Vicon reports it so), not a position: up to
# MAX_GAP_S long it is interpolated over (held at the nearest sample at either end) and counted in
# meta["gt_dropouts_interpolated"]; longer refuses the sequence, as a time gap does. A track that
# starts at, or passes through, the origin continuously (Tango, VIO and the simulator start there)
# moves by millimetres per step and is left as it is.
DROPOUT_STEP = 0.1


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
    raise DataError(path, field, f"duplicated timestamp at row {i} (t={float(t[i])!r})")
  if (dt < 0).any():
    i = int(np.nonzero(dt < 0)[0][0]) + 1
    raise DataError(
      path,
      field,
      f"timestamps not increasing at row {i} ({float(t[i - 1])!r} then {float(t[i])!r})",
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
    frame_position: (N, 3) float64 m, or None: the walk's track in the world frame of
      `orientation` (z up), where the reader has one that is not the ground truth (ADVIO: ARKit's
      own positions). `windows.prepare` trains on it and fits the start yaw from it against
      gt_position, which stays the reference of every score.
    meta: free-form facts (``path``: the file read; ``format``; ``source_rate_hz``;
      ``gaps_interpolated``; ``gt_dropouts_interpolated``; ``gt_frame``: ``"orientation"`` when
      gt_position is already in the orientation's world frame, ``"vicon"`` when it must be
      aligned, see `frames`, ``"own"`` when it stays in its own frame and frame_position holds
      the track in the orientation's).

  Raises:
    DataError: on wrong shapes, non-finite values, non-increasing t, non-unit quaternions, fewer
      than `MIN_SAMPLES` samples, or values beyond the physical limits (`MAX_ACC`, `MAX_GYRO`,
      accelerometer rows of exactly zero, `MAX_POSITION`, `MAX_SPEED`); the message names
      ``meta["path"]`` (else the name; ``meta["gt_path"]`` for the ground truth where given).
  """

  name: str
  t: np.ndarray
  gyro: np.ndarray
  acc: np.ndarray
  orientation: np.ndarray
  gt_position: np.ndarray | None = None
  gt_orientation: np.ndarray | None = None
  frame_position: np.ndarray | None = None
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
      ("frame_position", 3),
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
    check_limits(src, str(self.meta.get("gt_path", src)), fields)
    for field, value in fields.items():
      object.__setattr__(self, field, value)

  @property
  def num_samples(self) -> int:
    return len(self.t)


def _first(mask: np.ndarray) -> int:
  return int(np.nonzero(mask)[0][0])


def check_limits(src: str, gt_src: str, fields: dict[str, np.ndarray]) -> None:
  """Refuse arrays beyond the physical limits (the table above).

  Fields "t" (N,) s, "gyro" (N, 3) rad/s, "acc" (N, 3) m/s^2 and optionally "gt_position" (N, 3) m,
  the last at 200 Hz (its speed is taken over `WINDOW` samples); errors name src, those of the
  ground truth gt_src.
  """
  t = fields["t"]
  for field, limit, unit in (("acc", MAX_ACC, "m/s^2"), ("gyro", MAX_GYRO, "rad/s")):
    with np.errstate(over="ignore"):  # a norm overflowing to inf is beyond the limit all the same
      norm = np.linalg.norm(fields[field], axis=1)
    if (norm > limit).any():
      i = _first(norm > limit)
      raise DataError(
        src,
        field,
        f"{int((norm > limit).sum())} samples beyond |{field}| = {limit:.1f} {unit}, no phone "
        f"sensor's range (first at t = {t[i]:.3f} s: {norm[i]:.4g} {unit})",
      )
  dead = (fields["acc"] == 0).all(axis=1)
  if dead.all():
    raise DataError(src, "acc", "all zero (dead sensor)")
  if dead.any():
    raise DataError(
      src,
      "acc",
      f"{int(dead.sum())} samples of exactly (0, 0, 0) (first at t = {t[_first(dead)]:.3f} s): "
      "a dead sensor or a logging dropout, never a reading (gravity and noise are always there)",
    )
  p = fields.get("gt_position")
  if p is None:
    return
  with np.errstate(over="ignore"):  # as for acc: inf is beyond the limits all the same
    far = np.linalg.norm(p, axis=1) > MAX_POSITION
  if far.any():
    i = _first(far)
    raise DataError(
      gt_src,
      "gt_position",
      f"{int(far.sum())} samples further than {MAX_POSITION:.0f} m from the origin (first at "
      f"t = {t[i]:.3f} s: {p[i].tolist()})",
    )
  speed = np.linalg.norm(p[WINDOW:] - p[:-WINDOW], axis=1) / (t[WINDOW:] - t[:-WINDOW])
  fast = speed > MAX_SPEED
  if fast.any():
    i = _first(fast)
    raise DataError(
      gt_src,
      "gt_position",
      f"moves faster than {MAX_SPEED} m/s, faster than a person, over the 1 s from t = "
      f"{t[i]:.3f} s ({speed[i]:.4g} m/s): a jump in the ground truth",
    )


def _dropouts(path: str | os.PathLike, field: str, t: np.ndarray, p: np.ndarray):
  """The rows of a ground-truth position that are not dropouts, their number and longest (s).

  p (M, 3) m at times t (M,) s; dropouts per `DROPOUT_STEP`; the rows as a (M,) bool mask. A
  dropout longer than `MAX_GAP_S` raises `DataError`.
  """
  at_origin = (p == 0).all(axis=1)
  keep = np.ones(len(p), bool)
  edges = np.diff(np.concatenate([[0], at_origin.astype(np.int8), [0]]))
  count, longest = 0, 0.0
  for start, end in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]):
    before, after = max(start - 1, 0), min(end, len(p) - 1)
    if max(np.linalg.norm(p[before]), np.linalg.norm(p[after])) <= DROPOUT_STEP:
      continue  # the track is at its origin, not lost
    duration = t[after] - t[before]
    if duration > MAX_GAP_S:
      raise DataError(
        path,
        field,
        f"dropout to (0, 0, 0) over rows {start}-{end - 1} (t = {t[start]:.3f} s, "
        f"{duration:.3f} s): tracking lost; dropouts up to {MAX_GAP_S} s are interpolated, "
        "longer ones refused",
      )
    keep[start:end] = False
    count += 1
    longest = max(longest, float(duration))
  return keep, count, longest


def resample(
  path: str | os.PathLike,
  t: np.ndarray,
  vectors: Mapping[str, np.ndarray],
  quaternions: Mapping[str, np.ndarray],
  *,
  rate: float = RATE_HZ,
  max_gap: float = MAX_GAP_S,
  time_field: str = "time",
  position: str | None = None,
  grid: np.ndarray | None = None,
) -> tuple[np.ndarray, dict[str, np.ndarray], dict]:
  """Resample one sequence onto a uniform grid: vectors linearly, quaternions by slerp.

  Args:
    path: the file the arrays came from (for error messages).
    t: (M,) s source timestamps; checked finite and strictly increasing, M >= 2.
    vectors: name -> (M, k) arrays (any units), interpolated per column.
    quaternions: name -> (M, 4) (w, x, y, z), checked near unit norm, slerped.
    rate: output rate in Hz; the grid is t[0] + i / rate for every i with t <= t[-1].
    max_gap: largest source step in s that is interpolated over; larger refuses (`MAX_GAP_S`).
    time_field: the name of t in error messages (the file's own column name).
    position: the name in vectors of the ground-truth position (M, 3) m, if any: its dropouts to
      exactly (0, 0, 0) are interpolated over or refused (`DROPOUT_STEP`).
    grid: (N,) s output times within [t[0], t[-1]] instead of the uniform grid of rate: how a
      reader puts streams with clocks of their own (ADVIO's) onto one stream's grid.

  Returns:
    (t_new (N,), arrays by name (N, k) float64, info) where info has ``source_rate_hz`` (median),
    ``gaps_interpolated`` (source steps longer than 1.5 median steps) and, where position is
    given, ``gt_dropouts_interpolated``.
  """
  t = np.asarray(t, np.float64)
  if len(t) < 2:
    raise DataError(
      path,
      time_field,
      f"{len(t)} row(s): shorter than one window ({MIN_SAMPLES} samples at 200 Hz needed)",
    )
  check_times(path, time_field, t)
  dt = np.diff(t)
  step = float(np.median(dt))
  if dt.max() > max_gap:
    i = int(np.argmax(dt))
    raise DataError(
      path,
      time_field,
      f"gap of {dt[i]:.3f} s after row {i} (t={float(t[i])!r}); gaps over {max_gap} s are refused",
    )
  gaps = dt[dt > 1.5 * step]
  info = {
    "source_rate_hz": 1.0 / step,
    "gaps_interpolated": len(gaps),
    "max_gap_s": float(gaps.max()) if len(gaps) else 0.0,
    "gap_fraction": float(gaps.sum() / (t[-1] - t[0])),
  }
  # Round the sample count so a 200 Hz source maps onto itself without losing its last sample.
  if grid is None:
    n = int(np.floor((t[-1] - t[0]) * rate + 1e-6)) + 1
    t_new = np.minimum(t[0] + np.arange(n) / rate, t[-1])
  else:
    t_new = np.asarray(grid, np.float64)
    if t_new[0] < t[0] or t_new[-1] > t[-1]:
      raise DataError(
        path,
        time_field,
        f"covers {t[0]:.3f}-{t[-1]:.3f} s, not the {t_new[0]:.3f}-{t_new[-1]:.3f} s of the other "
        "streams",
      )
  out = {}
  for name, v in vectors.items():
    v = np.asarray(v, np.float64)
    check_finite(path, name, v)
    keep = np.ones(len(t), bool)
    if name == position:
      keep, info["gt_dropouts_interpolated"], info["gt_dropout_max_s"] = _dropouts(path, name, t, v)
    out[name] = np.stack([np.interp(t_new, t[keep], v[keep, j]) for j in range(v.shape[1])], axis=1)
  for name, q in quaternions.items():
    q = check_quaternions(path, name, np.asarray(q, np.float64))
    out[name] = as_wxyz(Slerp(t, rotations(q))(t_new))
  return t_new, out, info

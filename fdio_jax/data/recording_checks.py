"""Recording checks: the conventions a recording must keep, measured on it, refused by name.

A file can hold finite, plausible numbers and still be the wrong recording: an accelerometer in g,
in iOS's sign or in the gyro's columns, a quaternion in another order or direction, time stamps
that are not seconds, an IMU interpolated up from a few hertz, a dead or frozen sensor, a ground
truth that is mirrored, turned or scaled against the IMU. Each check below measures one such
convention on the 200 Hz `SequenceRecord` and compares it with a limit (docs/data_limits.md gives
each limit beside the values measured on every shared OxIOD and ADVIO walk, so that no real walk is
refused). `verify` runs them all; every command that reads data calls it through
`fdio_jax.data.sources.read_sequence`, so `fdio data check`, `predict`, `evaluate` and `train`
refuse the same recordings, and `fdio_jax.inference.streaming.Streamer` runs the IMU checks over
its first seconds.

The checks, by name:
- ``gravity``: the mean specific force rotated into the world frame is gravity, 9.81 m/s^2 up.
  A failure is diagnosed by trying the usual mistakes (g units, the sign, swapped columns, the
  quaternion's order or direction) and naming the one that passes.
- ``sensors``: no channel stuck at one value (a dead gyro reads exact zeros, a frozen one a
  constant), and an orientation that turns when the gyro does.
- ``time``: the file's time stamps give a rate from which a 200-sample, 1 s window can honestly
  be built, the IMU's content was not interpolated up from a lower rate, and gaps are rare.
- ``ground_truth``: the training targets' track, at path scale (the change between consecutive
  1 s window velocities), is what the IMU felt in the same frame: scale near 1, no mirror, no turn;
  its dropouts short.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from fdio_jax.data import world_frame
from fdio_jax.data.record import GRAVITY, RATE_HZ, SequenceRecord, rotations
from fdio_jax.data.windows import prepare
from fdio_jax.errors import DataError

# The lowest IMU rate a 200-sample, 1 s window is built from honestly: a walking phone's specific
# force carries the step's impacts up to about 20 Hz, which sampling must resolve (Nyquist: 40 Hz);
# 50 Hz is the rate below which the phone APIs' "game" and "UI" rates lie, and RIDI's and
# RoNIN's recordings (200 Hz) and OxIOD's and ADVIO's (100 Hz) are all well above it.
MIN_RATE_HZ = 50.0
# Above this, time stamps are not seconds: phone IMUs stream at most at 500 Hz.
MAX_RATE_HZ = 1000.0
# A sample whose second difference is below this fraction of the channel's median first
# difference lies on the straight line through its neighbours: the mark of linear (or hold)
# interpolation, which a sensor's own noise never leaves on many samples running.
INTERPOLATED_TOLERANCE = 0.01
# The span of a stream's first samples the IMU checks run over before it returns positions
# (`fdio_jax.inference.streaming.Streamer`): every 5 s span of the shared walks passes them.
STREAM_CHECK_S = 5.0


@dataclasses.dataclass(frozen=True)
class Finding:
  """One convention a recording breaks.

  Attributes:
    check: "gravity", "sensors", "time" or "ground_truth".
    field: the record's field it was measured on ("acc", "gyro", "orientation", "t",
      "gt_position").
    measured: the measured value, with its unit.
    limit: what the check accepts.
    advice: the likely cause and how to fix the file.
  """

  check: str
  field: str
  measured: str
  limit: str
  advice: str

  def message(self) -> str:
    """One line: the check, the measured value, the limit and the likely cause."""
    return f"{self.check} check: {self.measured} (limit: {self.limit}): {self.advice}"


class RecordingRefused(DataError):
  """A recording that breaks one or more conventions (`Finding`s); `--accept-warnings` goes on.

  The message names the file, the field of the first finding, and every finding's check, measured
  value, limit and likely cause.
  """

  def __init__(self, path: str, findings: list[Finding]):
    self.findings = findings
    problem = "; ".join(f.message() for f in findings)
    super().__init__(
      path,
      findings[0].field,
      f"{problem} (refused; --accept-warnings, or data.accept_warnings=True, goes on with a "
      "warning)",
    )


def mean_world_force(acc: np.ndarray, orientation: np.ndarray) -> np.ndarray:
  """(3,) m/s^2: the mean of acc (N, 3) body m/s^2 rotated by orientation (N, 4) (w, x, y, z)."""
  return rotations(orientation).apply(acc).mean(axis=0)


def _longest_constant_run(x: np.ndarray) -> int:
  """The most consecutive samples of x (N,) holding exactly one value."""
  same = np.concatenate([[False], x[1:] == x[:-1], [False]])
  edges = np.diff(same.astype(np.int8))
  runs = np.nonzero(edges == -1)[0] - np.nonzero(edges == 1)[0]
  return int(runs.max()) + 1 if len(runs) else 1


def content_rate(x: np.ndarray, rate: float = RATE_HZ) -> float:
  """Hz: the rate the samples x (N, 3) at `rate` carry information at.

  rate times the fraction of samples that do not lie on the straight line through their two
  neighbours (`INTERPOLATED_TOLERANCE`) on every axis: a sensor's own samples each carry noise,
  so a recording at the grid's rate measures about `rate`, and one interpolated up from r Hz
  measures r to 2r (2r where its samples fall between the grid's).
  """
  d1 = np.abs(np.diff(x, axis=0))
  d2 = np.abs(np.diff(x, n=2, axis=0))
  tol = INTERPOLATED_TOLERANCE * np.maximum(np.median(d1, axis=0), 1e-12)
  on_line = (d2 <= tol).all(axis=1)
  return float(rate * (1.0 - on_line.mean()))


def _rotation_speed_ratio(record: SequenceRecord) -> float | None:
  """The orientation's median turn rate over 0.1 s against the gyro's, or None if it never turns.

  About 1 for an orientation estimated from this gyro; 0 for one that stands still. None where
  the gyro's median rate is under 0.05 rad/s (a device that does not turn says nothing).
  """
  k = int(round(0.1 * RATE_HZ))
  gyro_rate = np.linalg.norm(record.gyro, axis=1)
  window = np.convolve(gyro_rate, np.ones(k) / k, mode="valid")[:-1]
  if np.median(window) < 0.05:
    return None
  r = rotations(record.orientation)
  turned = (r[:-k].inv() * r[k:]).magnitude() / (k / RATE_HZ)
  return float(np.median(turned) / np.median(window))


# The ground-truth check needs the IMU to have felt a walk: an RMS velocity change over 1 s of at
# least this (m/s), over at least MIN_TRACK_S. A phone lying still feels noise only, and a few
# seconds hold too few steps, for a track to be judged against (2.5 s simulated walks measure a
# scale of 3.0-3.5, 12 s ones 1.03-1.12).
MIN_FELT_MOTION = 0.05
MIN_TRACK_S = 10.0


def track_agreement(xy: np.ndarray, world_force: np.ndarray, t: np.ndarray) -> dict | None:
  """How a track relates to what the IMU felt, at path scale: scale, turn and mirror.

  Both sides as the changes between consecutive 1 s window velocities (free of integration
  constants and of the specific force's bias): the track's, and those of the horizontal specific
  force integrated twice. The best 2-D rotation and the best reflection onto the track
  (orthogonal Procrustes) give the turn and whether the track is mirrored; the scale is the
  track's RMS change over the felt one's.

  Args:
    xy: (N, 2) m, the track in the world frame of the specific force. world_force: (N, 3) m/s^2,
      z up. t: (N,) s at 200 Hz.

  Returns:
    {"scale", "turn_deg", "mirror_gain"} or None for a recording shorter than `MIN_TRACK_S` or
    where the IMU felt less than `MIN_FELT_MOTION`:
    mirror_gain is the best rotation's residual over the best reflection's (above 1 where a
    mirror fits better).
  """
  if t[-1] - t[0] < MIN_TRACK_S:
    return None
  felt = world_frame.velocity_changes(world_frame.felt_track(world_force, t))
  track = world_frame.velocity_changes(xy)
  felt_rms = float(np.sqrt((felt**2).sum(axis=1).mean()))
  if felt_rms < MIN_FELT_MOTION:
    return None
  u, _, vt = np.linalg.svd(track.T @ felt)
  best = u @ vt
  flip = np.diag([1.0, -1.0])
  proper = best if np.linalg.det(best) > 0 else u @ flip @ vt
  mirror = u @ flip @ vt if np.linalg.det(best) > 0 else best
  track_rms = float(np.sqrt((track**2).sum(axis=1).mean()))

  def residual(m):
    return float(np.linalg.norm(track - felt @ m.T))

  return {
    "scale": track_rms / felt_rms,
    "turn_deg": float(np.degrees(np.arctan2(proper[1, 0], proper[0, 0]))),
    "mirror_gain": residual(proper) / max(residual(mirror), 1e-12),
  }


def measure(record: SequenceRecord) -> dict:
  """Every value the checks compare with their limits, measured on one record.

  Returns a dict (floats, None where a value cannot be measured): ``world_force`` [x, y, z] m/s^2;
  ``stuck_s`` {channel: s}, the longest stretch of one exact value per channel (acc_x .. gyro_z);
  ``rotation_speed_ratio`` (`_rotation_speed_ratio`); ``file_rate_hz`` (the time stamps' median
  rate, before resampling); ``acc_rate_hz``, ``gyro_rate_hz`` (`content_rate`); ``gaps``,
  ``max_gap_s``, ``gap_fraction`` (source steps over 1.5 median steps, interpolated); and where a
  ground truth exists ``gt_dropout_max_s`` and ``track`` (`track_agreement` of the training
  targets' track, `windows.prepare`'s ``position`` with the device orientation).
  """
  world_force = mean_world_force(record.acc, record.orientation)
  stuck = {}
  for sensor in ("acc", "gyro"):
    values = getattr(record, sensor)
    for axis, label in enumerate("xyz"):
      stuck[f"{sensor}_{label}"] = _longest_constant_run(values[:, axis]) / RATE_HZ
  meta = record.meta
  values = {
    "world_force": [float(v) for v in world_force],
    "stuck_s": stuck,
    "rotation_speed_ratio": _rotation_speed_ratio(record),
    "file_rate_hz": meta.get("source_rate_hz"),
    "acc_rate_hz": content_rate(record.acc),
    "gyro_rate_hz": content_rate(record.gyro),
    "gaps": meta.get("gaps_interpolated", 0),
    "max_gap_s": meta.get("max_gap_s", 0.0),
    "gap_fraction": meta.get("gap_fraction", 0.0),
    "gt_dropout_max_s": None,
    "track": None,
  }
  if record.gt_position is not None:
    values["gt_dropout_max_s"] = meta.get("gt_dropout_max_s", 0.0)
    seq = prepare(record)
    values["track"] = track_agreement(seq.position, seq.features[:, 3:].astype(np.float64), seq.t)
  return values


# The limits, each measured on the shared walks (docs/data_limits.md, "Recording checks"): 12
# OxIOD sequences, 14 ADVIO walks and the simulator's, against the mistakes of
# tests/recording_variants.py.
# |mean world specific force - 9.81 up|: real walks 9.77-9.88 m/s^2 vertical, at most 0.38
# horizontal over a whole walk and 1.55 over any 5 s (`STREAM_CHECK_S`; OxIOD's multi-user walks);
# g units read 1.0, a flipped sign -9.8, swapped columns 0.3, a quaternion in the wrong order or
# direction 1.0-7.8 vertical.
MAX_VERTICAL_ERROR = 0.5
MAX_HORIZONTAL_FORCE = 2.0
# One exact value held by a channel: real walks at most 0.035 s.
MAX_STUCK_S = 1.0
# The orientation's turn rate against the gyro's (`_rotation_speed_ratio`): real walks 0.70-1.00;
# a constant quaternion 0, swapped columns 0.04, time stamps in deciseconds 0.10.
MIN_ROTATION_SPEED_RATIO = 0.3
# Gaps interpolated over: none in the shared walks. A longer gap or dropout fills a fifth of a
# window with a straight line.
MAX_GAP_S = 0.2
MAX_GAP_FRACTION = 0.02
# The training targets' track against what the IMU felt (`track_agreement`): real walks scale
# 0.50-1.70, turn within 33 deg, mirror_gain at most 0.76 (the simulator's straight walks up to
# 0.98: a straight walk is its own mirror image, so a mirror needs a clear margin to be told).
SCALE_RANGE = (0.3, 3.0)
MAX_TURN_DEG = 45.0
MAX_MIRROR_GAIN = 1.25

_GRAVITY_FIXES = (
  (
    "the accelerometer is in g: multiply acc_* by 9.80665",
    lambda r: (r.acc * GRAVITY, r.orientation),
  ),
  (
    "the accelerometer has iOS's sign (gravity reads -9.81 up): negate acc_*",
    lambda r: (-r.acc, r.orientation),
  ),
  (
    "the gyro's and the accelerometer's columns are swapped",
    lambda r: (r.gyro, r.orientation),
  ),
  (
    "the quaternion is in (x, y, z, w) order: the columns want (w, x, y, z)",
    lambda r: (r.acc, r.orientation[:, [3, 0, 1, 2]]),
  ),
  (
    "the quaternion rotates world -> device: write its conjugate (w, -x, -y, -z)",
    lambda r: (r.acc, r.orientation * [1.0, -1.0, -1.0, -1.0]),
  ),
)


def _gravity_holds(force: np.ndarray) -> bool:
  return abs(force[2] - GRAVITY) <= MAX_VERTICAL_ERROR and np.hypot(*force[:2]) <= (
    MAX_HORIZONTAL_FORCE
  )


def _gravity_advice(record: SequenceRecord) -> str:
  for advice, fix in _GRAVITY_FIXES:
    if _gravity_holds(mean_world_force(*fix(record))):
      return f"{advice} (that gives gravity)"
  return (
    "not gravity under any one usual mistake: check the accelerometer's units (m/s^2) and sign "
    "(+9.81 up at rest), its columns, and the quaternion's order (w, x, y, z) and direction "
    "(device -> world)"
  )


def findings(record: SequenceRecord, values: dict | None = None) -> list[Finding]:
  """The conventions record breaks, by the limits above; values: `measure(record)`, if known."""
  v = measure(record) if values is None else values
  out = []
  force = np.asarray(v["world_force"])
  if not _gravity_holds(force):
    out.append(
      Finding(
        "gravity",
        "acc",
        f"mean world specific force ({force[0]:.2f}, {force[1]:.2f}, {force[2]:.2f}) m/s^2",
        f"within {MAX_VERTICAL_ERROR} of {GRAVITY:.2f} up, under {MAX_HORIZONTAL_FORCE} horizontal",
        _gravity_advice(record),
      )
    )
  for channel, seconds in v["stuck_s"].items():
    if seconds >= MAX_STUCK_S:
      sensor = channel.split("_")[0]
      dead = not getattr(record, sensor)[:, "xyz".index(channel[-1])].any()
      out.append(
        Finding(
          "sensors",
          sensor,
          f"{channel} holds one value for {seconds:.1f} s" + (" (all zero)" if dead else ""),
          f"under {MAX_STUCK_S} s",
          "a dead or frozen sensor, or a logger that repeats its last sample",
        )
      )
  ratio = v["rotation_speed_ratio"]
  if ratio is not None and ratio < MIN_ROTATION_SPEED_RATIO:
    out.append(
      Finding(
        "sensors",
        "orientation",
        f"the orientation turns at {ratio:.2f}x the gyro's rate",
        f"at least {MIN_ROTATION_SPEED_RATIO}x",
        "the orientation does not follow the device (a constant or stale quaternion, or the "
        "gyro's columns hold another signal)",
      )
    )
  out += _time_findings(v)
  out += _truth_findings(v)
  return out


def _time_findings(v: dict) -> list[Finding]:
  out = []
  file_rate = v["file_rate_hz"]
  if file_rate is not None and not MIN_RATE_HZ <= file_rate <= MAX_RATE_HZ:
    slow = file_rate < MIN_RATE_HZ
    out.append(
      Finding(
        "time",
        "t",
        f"the time stamps give {file_rate:.3g} Hz",
        f"{MIN_RATE_HZ:.0f}-{MAX_RATE_HZ:.0f} Hz",
        (
          "too slow for a 1 s window of the step's dynamics; if the phone logged faster, the "
          "time column is not in seconds (in deciseconds it would read 10x slow)"
          if slow
          else "faster than any phone IMU: the time column is not in seconds (ms? us?)"
        ),
      )
    )
  for sensor in ("acc", "gyro"):
    rate = v[f"{sensor}_rate_hz"]
    if rate < MIN_RATE_HZ:
      out.append(
        Finding(
          "time",
          sensor,
          f"{sensor} carries new samples at about {rate:.0f} Hz (the rest lie on straight lines "
          "between them)",
          f"at least {MIN_RATE_HZ:.0f} Hz",
          "the IMU was recorded slower and interpolated up; record at 50 Hz or more",
        )
      )
  if v["max_gap_s"] > MAX_GAP_S or v["gap_fraction"] > MAX_GAP_FRACTION:
    out.append(
      Finding(
        "time",
        "t",
        f"{v['gaps']} gaps, the longest {v['max_gap_s']:.2f} s, "
        f"{100 * v['gap_fraction']:.1f} % of the recording",
        f"none over {MAX_GAP_S} s and under {100 * MAX_GAP_FRACTION:.0f} % in all",
        "the logger dropped samples; the gaps would be straight lines in the windows",
      )
    )
  return out


def _truth_findings(v: dict) -> list[Finding]:
  out = []
  dropout = v["gt_dropout_max_s"]
  if dropout is not None and dropout > MAX_GAP_S:
    out.append(
      Finding(
        "ground_truth",
        "gt_position",
        f"a dropout to (0, 0, 0) of {dropout:.2f} s",
        f"none over {MAX_GAP_S} s",
        "the tracker lost the device; the targets across it would be a straight line",
      )
    )
  track = v["track"]
  if track is None:
    return out
  scale, turn, gain = track["scale"], track["turn_deg"], track["mirror_gain"]
  if not SCALE_RANGE[0] <= scale <= SCALE_RANGE[1]:
    out.append(
      Finding(
        "ground_truth",
        "gt_position",
        f"the track's 1 s velocity changes are {scale:.2f}x what the IMU felt",
        f"{SCALE_RANGE[0]}-{SCALE_RANGE[1]}x",
        "the ground truth is in other units (cm, feet) or stands still while the IMU walks",
      )
    )
  elif gain > MAX_MIRROR_GAIN:
    out.append(
      Finding(
        "ground_truth",
        "gt_position",
        f"a mirror image fits the IMU {gain:.2f}x better than any rotation",
        f"at most {MAX_MIRROR_GAIN}x",
        "the ground truth is mirrored (x and y swapped, or one negated): a left-handed frame",
      )
    )
  elif abs(turn) > MAX_TURN_DEG:
    out.append(
      Finding(
        "ground_truth",
        "gt_position",
        f"the track is turned {turn:.0f} deg from the orientation's frame",
        f"within {MAX_TURN_DEG:.0f} deg",
        "the ground truth is in another frame than the orientation's world frame",
      )
    )
  return out


def verify(record: SequenceRecord, *, accept_warnings: bool = False) -> SequenceRecord:
  """Run every check on record: refuse it, or with accept_warnings keep it and note why.

  Returns the record, its ``meta["recording_warnings"]`` the findings' messages (empty where it
  keeps every convention) and ``meta["recording_checks"]`` the measured values (`measure`).

  Raises:
    RecordingRefused: where a check fails and accept_warnings is False.
  """
  values = measure(record)
  found = findings(record, values)
  if found and not accept_warnings:
    raise RecordingRefused(str(record.meta.get("path", record.name)), found)
  record.meta["recording_checks"] = values
  record.meta["recording_warnings"] = [f.message() for f in found]
  return record

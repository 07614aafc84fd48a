"""Frames: body -> world rotation of the IMU, yaw rotations and OxIOD's Vicon-to-attitude alignment.

Quaternions are (w, x, y, z), body -> world; a vector rotates as v_world = q (0, v_body) q*, which
is scipy's ``Rotation.apply``. "Attitude frame" = the world frame of the device's own orientation
estimate (z up, yaw its own). Features and training targets are both expressed in the frame of the
chosen orientation source (`fdio_jax.data.windows.prepare`); the ground-truth track stays in its own
world frame for scoring (docs/evaluation.md).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.integrate import cumulative_trapezoid
from scipy.ndimage import gaussian_filter1d
from scipy.signal import savgol_filter
from scipy.spatial.transform import Rotation

from fdio_jax.data.record import GRAVITY, RATE_HZ, STRIDE, WINDOW, SequenceRecord, rotations

# Width (s) of the Gaussian that smooths the Vicon -> attitude yaw: long against gait and turns
# (so the attitude's high-frequency errors and Vicon glitches average out), short against the
# drift (measured on OxIOD's handheld/data1/4: 1.2 deg/s on average, up to 6.5 deg/s over 10 s, so
# a 2 s Gaussian lags it by well under a degree).
YAW_SMOOTHING_S = 2.0
# The evaluation's "start" alignment: the orientation-to-reference yaw averaged over this first
# interval of a sequence (long against gait sway, short against drift).
START_YAW_S = 2.0
# The "start" alignment from positions (`start_yaw_from_track`, ADVIO): the rigid fit of the two
# tracks over a user's first metres. A fixed number of metres, not seconds: walkers stand still
# for up to 10 s at the start (advio-05 covers 1 m in its first 10 s, and a 10 s fit is 139 deg
# off there); over 10 m the fit is within 2.4 deg (median; 16.6 at most) of the fit over the first
# 60 s on the 14 usable shared ADVIO walks (docs/advio.md).
START_TRACK_M = 10.0
# Samples whose instantaneous alignment is further than this from the smoothed one are Vicon
# glitches (single-sample quaternion flips in the data), excluded from the fit and the residual.
OUTLIER_DEG = 20.0


def world_features(record: SequenceRecord, orientation: Rotation) -> np.ndarray:
  """[gyro_world rad/s, acc_world m/s^2] (N, 6) float32: the record's IMU rotated by orientation.

  `orientation`: N rotations, body -> a z-up world.
  """
  return np.concatenate(
    [orientation.apply(record.gyro), orientation.apply(record.acc)], axis=1
  ).astype(np.float32)


def rotate_z(xy: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
  """Rotate (..., 2) vectors by angle (rad, broadcast against xy[..., 0]) about +z."""
  c, s = np.cos(angle), np.sin(angle)
  return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], axis=-1)


def yaw_rotation(angle: np.ndarray | float) -> Rotation:
  """Rotations about +z by angle (rad): one per element of `angle` ((N,) -> N rotations)."""
  return Rotation.from_euler("z", np.asarray(angle)[..., None])


@dataclasses.dataclass(frozen=True)
class ViconAlignment:
  """Result of `align_vicon`.

  Attributes:
    position_xy: (N, 2) float64 m, the Vicon track expressed in the attitude frame.
    yaw: (N,) float64 rad, smoothed yaw of the Vicon -> attitude rotation.
    residual_deg: RMS angle (deg) between the attitude and the aligned Vicon orientation of the IMU,
      over inlier samples: what the smoothed-yaw model does not explain (attitude tilt and yaw
      error, yaw wander faster than the smoothing, marker calibration error).
    yaw_residual_deg: RMS of the yaw part alone (deg).
    yaw_drift_deg: max - min of the smoothed yaw over the sequence (deg).
    outlier_fraction: fraction of samples excluded as Vicon glitches.
  """

  position_xy: np.ndarray
  yaw: np.ndarray
  residual_deg: float
  yaw_residual_deg: float
  yaw_drift_deg: float
  outlier_fraction: float


def _smoothed_yaw(psi: np.ndarray, weights: np.ndarray, sigma: float) -> np.ndarray:
  """Weighted Gaussian smoothing of angles (N,) rad via their unit vectors, unwrapped."""
  c = gaussian_filter1d(weights * np.cos(psi), sigma, mode="nearest")
  s = gaussian_filter1d(weights * np.sin(psi), sigma, mode="nearest")
  return np.unwrap(np.arctan2(s, c))


def marker_to_imu(record: SequenceRecord) -> Rotation:
  """The constant rotation M taking IMU-axis vectors to the axes of the Vicon marker body.

  Solved as a Wahba problem (`Rotation.align_vectors`) from two vector pairs per sample: specific
  force (IMU: acc; marker: R_vicon^-1 (d2p/dt2 + g z)) and angular rate (IMU: gyro; marker: from
  consecutive Vicon quaternions), both low-passed alike; each set is weighted by its mean square so
  neither dominates; a second solve drops the worst 5 % pairs (Vicon glitches).

  Args:
    record: a record with gt_position (N, 3) m and gt_orientation (N, 4) (w, x, y, z), marker body
      -> a z-up Vicon world, 200 Hz.
  """
  rate = 1.0 / float(np.median(np.diff(record.t)))
  r_vm = rotations(record.gt_orientation)
  p = record.gt_position
  # Savitzky-Golay of 0.5 s: differentiates positions twice without amplifying Vicon jitter.
  k = int(0.5 * rate) | 1
  acc_vicon = savgol_filter(p, k, 3, deriv=2, delta=1.0 / rate, axis=0)
  f_marker = r_vm.inv().apply(acc_vicon + [0.0, 0.0, GRAVITY])
  f_imu = savgol_filter(record.acc, k, 3, axis=0)
  w_marker = np.zeros_like(p)
  w_marker[1:-1] = (r_vm[:-2].inv() * r_vm[2:]).as_rotvec() * (rate / 2.0)
  w_marker = savgol_filter(w_marker, k, 3, axis=0)
  w_imu = savgol_filter(record.gyro, k, 3, axis=0)
  a = np.concatenate([f_marker, w_marker])
  b = np.concatenate([f_imu, w_imu])
  n = len(p)
  weights = np.concatenate(
    [
      np.full(n, 1.0 / np.mean(np.sum(f_imu**2, 1))),
      np.full(n, 1.0 / max(np.mean(np.sum(w_imu**2, 1)), 1e-6)),
    ]
  )
  m, _ = Rotation.align_vectors(a, b, weights=weights)
  err = np.linalg.norm(a - m.apply(b), axis=1) * np.sqrt(weights)
  keep = err <= np.quantile(err, 0.95)
  m, _ = Rotation.align_vectors(a[keep], b[keep], weights=weights[keep])
  return m


def yaw_of(r: Rotation) -> np.ndarray:
  """(N,) rad: the yaw (first angle of the intrinsic Z-Y-X decomposition) of rotations r."""
  return r.as_euler("ZYX")[..., 0]


def start_yaw(
  orientation: Rotation, reference: Rotation, t: np.ndarray, *, seconds: float = START_YAW_S
) -> float:
  """The yaw (rad) taking the orientation's world frame onto the reference's, fixed at the start.

  The circular mean over t <= t[0] + seconds of the yaw of reference(t) orientation(t)^-1, where
  both rotate the same IMU body's axes into their world frames (z up): v_ref = Rz(yaw) v_ori.
  This is what a user can know at the start of a walk; it is never corrected later, so the
  orientation estimate's later yaw drift stays in a trajectory rotated by it.

  Args:
    orientation, reference: N rotations each, body -> world. t: (N,) s.
    seconds: length of the averaging interval, s.
  """
  head = t <= t[0] + seconds
  psi = yaw_of(reference[head] * orientation[head].inv())
  return float(np.arctan2(np.mean(np.sin(psi)), np.mean(np.cos(psi))))


def yaw_fit(target: np.ndarray, source: np.ndarray) -> float:
  """The yaw (rad) about +z best taking 3-D vectors source (N, 3) onto target (N, 3).

  A Wahba solve (`Rotation.align_vectors`) whose primary pair (+z, +z) is held exactly, so the
  solution is a rotation about z, never a reflection of the plane (a half turn about a horizontal
  axis, which an unconstrained solve returns for planar vectors that a mirror fits better).
  """
  z = np.array([[0.0, 0.0, 1.0]])
  weights = np.concatenate([[np.inf], np.ones(len(source))])
  r, _ = Rotation.align_vectors(
    np.concatenate([z, target]), np.concatenate([z, source]), weights=weights
  )
  return float(yaw_of(r))


def track_fit(target_xy: np.ndarray, source_xy: np.ndarray) -> tuple[float, float]:
  """(yaw rad, RMS residual m) of the rigid 2-D fit of the track source_xy onto target_xy.

  The fit is a rotation about +z and a translation, target ~ Rz(yaw) source + c; source_xy and
  target_xy are (N, 2) m.
  """
  a = np.pad(target_xy - target_xy.mean(axis=0), ((0, 0), (0, 1)))
  b = np.pad(source_xy - source_xy.mean(axis=0), ((0, 0), (0, 1)))
  yaw = yaw_fit(a, b)
  err = a[:, :2] - rotate_z(b[:, :2], yaw)
  return yaw, float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def start_yaw_from_track(
  frame_xy: np.ndarray, reference_xy: np.ndarray, *, metres: float = START_TRACK_M
) -> float:
  """The start yaw (rad) from positions, where no ground-truth orientation of the IMU exists.

  The rigid 2-D fit (`track_fit`) of the track in the features' frame onto the reference over the
  samples until the reference has covered `metres` of path (the whole walk if it never does),
  v_ref = Rz(yaw) v_frame, never corrected later.

  Args:
    frame_xy, reference_xy: (N, 2) m, the same walk in the features' frame and the reference's.
    metres: path length (m) of the fitted start.
  """
  step = np.linalg.norm(np.diff(reference_xy, axis=0), axis=1)
  head = np.concatenate([[0.0], np.cumsum(step)]) <= metres
  return track_fit(reference_xy[head], frame_xy[head])[0]


def align_vicon(
  record: SequenceRecord, marker: Rotation, *, smoothing_s: float = YAW_SMOOTHING_S
) -> ViconAlignment:
  """Express a Vicon ground truth in the attitude frame of the record's orientation estimate.

  Method (why: the features' frame is the attitude frame, whose yaw drifts against Vicon's, so a
  single fixed rotation leaves a growing heading error in the targets):
  1. The IMU's Vicon orientation is R_vicon(t) M, with M = `marker_to_imu(record)`.
  2. D(t) = R_att(t) (R_vicon(t) M)^-1 maps the Vicon world to the attitude world; both are z-up,
     so D is nearly a yaw. Its yaw psi(t) is smoothed by a Gaussian of `smoothing_s` on the unit
     circle, with glitch samples (> `OUTLIER_DEG` from the first smoothing) given zero weight.
  3. Vicon displacements are rotated by the smoothed yaw at their midpoints and re-integrated from
     the rotated first position, so that a window's target (displacement / duration) is the Vicon
     velocity seen in the attitude frame at that time.

  The result follows the attitude estimate's yaw drift: it is the right training target for
  features in the attitude frame, and the "frame" alignment of the evaluation (network error
  only), never the user's trajectory error.

  Args:
    record: a record with gt_position (N, 3) m and gt_orientation (N, 4) (w, x, y, z) in a z-up
      Vicon frame, 200 Hz.
    marker: M, the marker-to-IMU rotation (`marker_to_imu`).
    smoothing_s: Gaussian sigma in s for the yaw.

  Returns:
    `ViconAlignment`.
  """
  rate = 1.0 / float(np.median(np.diff(record.t)))
  d = rotations(record.orientation) * (rotations(record.gt_orientation) * marker).inv()
  psi = yaw_of(d)
  n = len(psi)
  sigma = smoothing_s * rate
  yaw = _smoothed_yaw(psi, np.ones(n), sigma)
  inlier = np.abs(np.angle(np.exp(1j * (psi - yaw)))) <= np.radians(OUTLIER_DEG)
  yaw = _smoothed_yaw(psi, inlier.astype(np.float64), sigma)

  rest = yaw_rotation(yaw).inv() * d
  angle = np.degrees(rest.magnitude())
  yaw_err = np.degrees(np.angle(np.exp(1j * (psi - yaw))))
  p = record.gt_position
  dp = np.diff(p[:, :2], axis=0)
  mid_yaw = 0.5 * (yaw[1:] + yaw[:-1])
  xy = np.concatenate([rotate_z(p[:1, :2], yaw[0]), rotate_z(dp, mid_yaw)]).cumsum(axis=0)
  return ViconAlignment(
    position_xy=xy,
    yaw=yaw,
    residual_deg=float(np.sqrt(np.mean(angle[inlier] ** 2))),
    yaw_residual_deg=float(np.sqrt(np.mean(yaw_err[inlier] ** 2))),
    yaw_drift_deg=float(np.degrees(yaw.max() - yaw.min())),
    outlier_fraction=float(1.0 - inlier.mean()),
  )


def velocity_changes(xy: np.ndarray, window: int = WINDOW, stride: int = STRIDE) -> np.ndarray:
  """(W, 2) m/s: the change between two consecutive 1 s training targets of a track, every stride.

  v(s + window) - v(s) for the window-mean velocities v of a track xy (N, 2) m at 200 Hz, every
  stride samples.
  """
  s = np.arange(0, len(xy) - 2 * window, stride)
  return (xy[s + 2 * window] - 2 * xy[s + window] + xy[s]) * (RATE_HZ / window)


def felt_track(world_force: np.ndarray, t: np.ndarray) -> np.ndarray:
  """(N, 2) m: the track the IMU felt, its horizontal specific force integrated twice from rest.

  The horizontal specific force (N, 3) m/s^2 in a z-up frame at times t (N,) s, less its mean
  (gravity's share and biases), integrated twice from rest; the track's `velocity_changes` are
  free of the unknown integration constants.
  """
  a = world_force[:, :2] - world_force[:, :2].mean(axis=0)
  return cumulative_trapezoid(cumulative_trapezoid(a, t, axis=0, initial=0), t, axis=0, initial=0)

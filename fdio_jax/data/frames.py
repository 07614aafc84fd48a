"""Frames: body -> world rotation of the IMU, yaw rotations, and OxIOD's Vicon-to-attitude alignment.

Quaternions are (w, x, y, z), body -> world; a vector rotates as v_world = q (0, v_body) q*, which is
scipy's ``Rotation.apply``. "Attitude frame" = the world frame of the device's own orientation
estimate (z up, yaw its own); features and targets are both expressed in it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import savgol_filter
from scipy.spatial.transform import Rotation

from fdio_jax.data.record import SequenceRecord, rotations

GRAVITY = 9.81
# Width (s) of the Gaussian that smooths the Vicon -> attitude yaw: long against gait and turns
# (so the attitude's high-frequency errors and Vicon glitches average out), short against the
# drift, which measures at most ~0.5 deg/s on OxIOD.
YAW_SMOOTHING_S = 2.0
# Samples whose instantaneous alignment is further than this from the smoothed one are Vicon
# glitches (single-sample quaternion flips in the data), excluded from the fit and the residual.
OUTLIER_DEG = 20.0


def to_world(orientation: np.ndarray, v_body: np.ndarray) -> np.ndarray:
  """Rotate body-frame vectors (N, 3) into the world frame of orientation (N, 4) (w, x, y, z)."""
  return rotations(orientation).apply(v_body)


def world_features(record: SequenceRecord) -> np.ndarray:
  """[gyro_world rad/s, acc_world m/s^2] (N, 6) float32 in the record's attitude frame (z up)."""
  r = rotations(record.orientation)
  return np.concatenate([r.apply(record.gyro), r.apply(record.acc)], axis=1).astype(np.float32)


def rotate_z(xy: np.ndarray, angle: np.ndarray | float) -> np.ndarray:
  """Rotate (..., 2) vectors by angle (rad, broadcast against xy[..., 0]) about +z."""
  c, s = np.cos(angle), np.sin(angle)
  return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], axis=-1)


@dataclasses.dataclass(frozen=True)
class ViconAlignment:
  """Result of `align_vicon`.

  Attributes:
    position_xy: (N, 2) float64 m, the Vicon track expressed in the attitude frame.
    yaw: (N,) float64 rad, smoothed yaw of the Vicon -> attitude rotation.
    marker_to_imu: Rotation, the fixed rotation taking IMU-axis vectors to marker axes.
    residual_deg: RMS angle (deg) between the attitude and the aligned Vicon orientation of the IMU,
      over inlier samples: what the smoothed-yaw model does not explain (attitude tilt and yaw error,
      yaw wander faster than the smoothing, marker calibration error).
    yaw_residual_deg: RMS of the yaw part alone (deg).
    yaw_drift_deg: max - min of the smoothed yaw over the sequence (deg).
    outlier_fraction: fraction of samples excluded as Vicon glitches.
  """

  position_xy: np.ndarray
  yaw: np.ndarray
  marker_to_imu: Rotation
  residual_deg: float
  yaw_residual_deg: float
  yaw_drift_deg: float
  outlier_fraction: float


def _smoothed_yaw(psi: np.ndarray, weights: np.ndarray, sigma: float) -> np.ndarray:
  """Weighted Gaussian smoothing of angles (N,) rad via their unit vectors, unwrapped."""
  c = gaussian_filter1d(weights * np.cos(psi), sigma, mode="nearest")
  s = gaussian_filter1d(weights * np.sin(psi), sigma, mode="nearest")
  return np.unwrap(np.arctan2(s, c))


def align_vicon(record: SequenceRecord, *, smoothing_s: float = YAW_SMOOTHING_S) -> ViconAlignment:
  """Express a Vicon ground truth in the attitude frame of the record's orientation estimate.

  Method (why: the features' frame is the attitude frame, whose yaw drifts against Vicon's, so a
  single fixed rotation leaves a growing heading error in the targets):
  1. The marker-to-IMU rotation M (constant) is solved as a Wahba problem
     (`Rotation.align_vectors`) from two vector pairs per sample: specific force (IMU: acc;
     marker: R_vicon^-1 (d2p/dt2 + g z)) and angular rate (IMU: gyro; marker: from consecutive
     Vicon quaternions), both low-passed alike; each set is weighted by its mean square so neither
     dominates; a second solve drops the worst 5 % pairs (Vicon glitches).
  2. D(t) = R_att(t) (R_vicon(t) M)^-1 maps the Vicon world to the attitude world; both are z-up,
     so D is nearly a yaw. Its yaw psi(t) is smoothed by a Gaussian of `smoothing_s` on the unit
     circle, with glitch samples (> `OUTLIER_DEG` from the first smoothing) given zero weight.
  3. Vicon displacements are rotated by the smoothed yaw at their midpoints and re-integrated from
     the rotated first position, so that a window's target (displacement / duration) is the Vicon
     velocity seen in the attitude frame at that time.

  Args:
    record: a record with gt_position (N, 3) m and gt_orientation (N, 4) (w, x, y, z) in a z-up
      Vicon frame, 200 Hz.
    smoothing_s: Gaussian sigma in s for the yaw.

  Returns:
    `ViconAlignment`.
  """
  rate = 1.0 / float(np.median(np.diff(record.t)))
  r_att = rotations(record.orientation)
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
  weights = np.concatenate([np.full(n, 1.0 / np.mean(np.sum(f_imu**2, 1))),
                            np.full(n, 1.0 / max(np.mean(np.sum(w_imu**2, 1)), 1e-6))])
  m, _ = Rotation.align_vectors(a, b, weights=weights)
  err = np.linalg.norm(a - m.apply(b), axis=1) * np.sqrt(weights)
  keep = err <= np.quantile(err, 0.95)
  m, _ = Rotation.align_vectors(a[keep], b[keep], weights=weights[keep])

  d = r_att * (r_vm * m).inv()
  psi = d.as_euler("ZYX")[:, 0]
  sigma = smoothing_s * rate
  yaw = _smoothed_yaw(psi, np.ones(n), sigma)
  inlier = np.abs(np.angle(np.exp(1j * (psi - yaw)))) <= np.radians(OUTLIER_DEG)
  yaw = _smoothed_yaw(psi, inlier.astype(np.float64), sigma)

  rest = Rotation.from_euler("z", yaw[:, None]).inv() * d
  angle = np.degrees(rest.magnitude())
  yaw_err = np.degrees(np.angle(np.exp(1j * (psi - yaw))))
  dp = np.diff(p[:, :2], axis=0)
  mid_yaw = 0.5 * (yaw[1:] + yaw[:-1])
  xy = np.concatenate([rotate_z(p[:1, :2], yaw[0]), rotate_z(dp, mid_yaw)]).cumsum(axis=0)
  return ViconAlignment(
      position_xy=xy, yaw=yaw, marker_to_imu=m,
      residual_deg=float(np.sqrt(np.mean(angle[inlier] ** 2))),
      yaw_residual_deg=float(np.sqrt(np.mean(yaw_err[inlier] ** 2))),
      yaw_drift_deg=float(np.degrees(yaw.max() - yaw.min())),
      outlier_fraction=float(1.0 - inlier.mean()))

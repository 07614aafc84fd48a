"""A plain float64 NumPy twin of `fdio_jax.filter.run_filter`, written from docs/filter.md.

Written apart from the JAX code, the way TLIO's own filter is: one loop over the samples, scipy's
rotations, the clones in a list that grows by one at each clone and loses its oldest at each
update (the covariance growing and shrinking with it, clones in the order they were taken), full
matrices everywhere (the Joseph form as (I - K H) P (I - K H)^T + K R K^T, no structure used).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def hat(v):
  return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def right_jacobian(phi):
  theta = np.linalg.norm(phi)
  k = hat(phi)
  if theta < 1e-8:
    return np.eye(3) - 0.5 * k
  return np.eye(3) - (1 - np.cos(theta)) / theta**2 * k + (theta - np.sin(theta)) / theta**3 * k @ k


def run_reference(measure, gyro, acc, t, q0, tuning, *, window, update_every):
  """The filter over one sequence; `tuning` a dict of `FilterTuning`'s fields (floats).

  Returns a dict: per sample (N, ...) q (w, x, y, z), v, p, gyro_bias, acc_bias (each before the
  sample propagates it); per block "cov" (15, 15) after its update (None where none ran); the
  final covariance "final_cov" and "final_clone_blocks", the block each of its clones was taken
  at, in their order.
  """
  n = len(t)
  slots = window // update_every
  g = np.array([0.0, 0.0, -tuning["gravity"]])
  rot = Rotation.from_quat(q0, scalar_first=True)
  v, p, bg, ba = np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)
  sig = [tuning["init_tilt_sigma"]] * 2 + [tuning["init_yaw_sigma"]]
  for name in ("init_vel_sigma", "init_pos_sigma", "init_gyro_bias_sigma", "init_acc_bias_sigma"):
    sig += [tuning[name]] * 3
  cov = np.diag(np.square(sig))
  clones = []  # (rotation, position, time, block), oldest first
  features = []
  out = {k: [] for k in ("q", "v", "p", "gyro_bias", "acc_bias")}
  block_cov = []
  rel = t - t[0]
  for i in range(n):
    if i % update_every == 0:
      b = i // update_every
      if b >= slots:
        c_rot, c_p, c_t, _ = clones[0]
        velocity, log_sigma = measure(np.array(features[-window:]), b - slots)
        duration = rel[i] - c_t
        d = p - c_p
        z = np.array([velocity[0] * duration, velocity[1] * duration, 0.0])
        h = np.zeros((3, len(cov)))
        h[:, 6:9] = np.eye(3)
        h[:, 18:21] = -np.eye(3)  # the oldest clone's position (its rotation at 15:18)
        h[0, 17], h[1, 17] = d[1], -d[0]
        sigma = np.exp(log_sigma) * duration
        r = np.diag(
          [
            tuning["meas_cov_scale"] * sigma[0] ** 2,
            tuning["meas_cov_scale"] * sigma[1] ** 2,
            tuning["vertical_sigma"] ** 2,
          ]
        )
        s = h @ cov @ h.T + r
        k = cov @ h.T @ np.linalg.inv(s)
        dx = k @ (z - d)
        lk = np.eye(len(cov)) - k @ h
        cov = lk @ cov @ lk.T + k @ r @ k.T
        cov = 0.5 * (cov + cov.T)
        block_cov.append(cov[:15, :15].copy())
        rot = Rotation.from_rotvec(dx[0:3]) * rot
        v, p, bg, ba = v + dx[3:6], p + dx[6:9], bg + dx[9:12], ba + dx[12:15]
        for j, (c_rot, c_p, c_t, c_b) in enumerate(clones):
          e = dx[15 + 6 * j : 21 + 6 * j]
          clones[j] = (Rotation.from_rotvec(e[:3]) * c_rot, c_p + e[3:], c_t, c_b)
        # The used clone is marginalised: its rows and columns go.
        keep = np.r_[0:15, 21 : len(cov)]
        cov = cov[np.ix_(keep, keep)]
        clones.pop(0)
      else:
        block_cov.append(None)
      pose = [0, 1, 2, 6, 7, 8]
      cov = np.block([[cov, cov[:, pose]], [cov[pose, :], cov[np.ix_(pose, pose)]]])
      clones.append((rot, p.copy(), rel[i], b))
    m = rot.as_matrix()
    features.append(np.concatenate([m @ (gyro[i] - bg), m @ (acc[i] - ba)]))
    for name, value in (("v", v), ("p", p), ("gyro_bias", bg), ("acc_bias", ba)):
      out[name].append(value.copy())
    out["q"].append(rot.as_quat(scalar_first=True))
    if i + 1 == n:
      break
    dt = rel[i + 1] - rel[i]
    w, a = gyro[i] - bg, acc[i] - ba
    rot_next = rot * Rotation.from_rotvec(w * dt)
    dv = m @ a * dt
    big_a = np.eye(15)
    big_a[0:3, 9:12] = -rot_next.as_matrix() @ right_jacobian(w * dt) * dt
    big_a[3:6, 0:3] = -hat(dv)
    big_a[6:9, 0:3] = -hat(0.5 * dv * dt)
    big_a[6:9, 3:6] = np.eye(3) * dt
    big_a[3:6, 12:15] = -m * dt
    big_a[6:9, 12:15] = -0.5 * m * dt * dt
    big_b = np.zeros((15, 6))
    big_b[0:3, 0:3] = -big_a[0:3, 9:12]
    big_b[3:6, 3:6] = m * dt
    big_b[6:9, 3:6] = 0.5 * m * dt * dt
    white = np.diag([tuning["gyro_noise"] ** 2] * 3 + [tuning["acc_noise"] ** 2] * 3)
    walk = np.diag(
      [0.0] * 9 + [tuning["gyro_bias_walk"] ** 2] * 3 + [tuning["acc_bias_walk"] ** 2] * 3
    )
    full_a = np.eye(len(cov))
    full_a[:15, :15] = big_a
    full_b = np.zeros((len(cov), 6))
    full_b[:15] = big_b
    full_walk = np.zeros_like(cov)
    full_walk[:15, :15] = walk * dt
    cov = full_a @ cov @ full_a.T + full_b @ white @ full_b.T + full_walk
    cov = 0.5 * (cov + cov.T)
    p = p + v * dt + 0.5 * dv * dt + 0.5 * g * dt * dt
    v = v + dv + g * dt
    rot = rot_next
  result = {k: np.array(x) for k, x in out.items()}
  result["cov"] = block_cov
  result["final_cov"] = cov
  result["final_clone_blocks"] = [c[3] for c in clones]
  return result

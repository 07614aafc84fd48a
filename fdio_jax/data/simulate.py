"""Synthetic dual-device walks: a chest-fixed (FD) and a freely carried device (MD) on one torso.

The torso walks at 0.5-1.8 m/s with turns and stops, bouncing at the step frequency. FD rides the
chest; MD switches between carrying modes (hand swing, pocket, bag, held in front, calling), each
moving with the limbs at gait harmonics. The IMU signals are the kinematics of each device's pose
(specific force and angular rate, body frame), computed by high-order central differences of
closed-form poses (splines and sinusoids, error far below 1e-3 m/s^2), plus white noise and a
constant bias; the device's orientation estimate (game_rv) drifts slowly in yaw.

Layout written (RoNIN's, so `readers.ronin` reads it): one folder per device per walk,
``walkNNN_fd/`` and ``walkNNN_md/``, each with ``data.hdf5`` (synced/time, gyro, gyro_uncalib,
acce, game_rv; pose/tango_pos and tango_ori = the device's true pose, pose/torso_pos) and
``info.json`` (RoNIN's calibration keys, plus ``device``, ``walk`` and for MD ``mode_schedule``).
``train.txt``, ``val.txt``, ``test.txt`` split the walks 8:1:1 (both devices of a walk together),
and ``synthetic.json`` records the arguments. Same arguments, same bytes.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import shutil
import tempfile
from collections.abc import Callable

import h5py
import numpy as np
from scipy.interpolate import make_interp_spline
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from fdio_jax.data.readers import synthetic_split_list
from fdio_jax.data.record import GRAVITY, RATE_HZ, as_wxyz
from fdio_jax.data.world_frame import yaw_rotation
from fdio_jax.errors import DataError

MODES = ("swing", "pocket", "bag", "front", "calling")
_KNOT_HZ = 10.0  # control points of speed, heading and step frequency
_H_ACC = 2e-3  # s, step of the 4th-order second difference for acceleration
_H_GYRO = 1e-4  # s, step of the central difference for angular rate
GYRO_NOISE = 0.003  # rad/s per sample
ACC_NOISE = 0.03  # m/s^2 per sample


class Walk:
  """The closed-form pose of a torso and of its two devices; all methods take t (N,) s.

  Frames: world is z up (gravity -z); the torso's heading frame is x forward, y left, z up.
  """

  def __init__(self, rng: np.random.Generator, duration: float):
    self.duration = duration
    tk = np.arange(0.0, duration + 4.0, 1.0 / _KNOT_HZ)
    speed = np.zeros_like(tk)
    heading = np.zeros_like(tk)
    t, h = 0.0, rng.uniform(-np.pi, np.pi)
    while t < tk[-1]:
      if t > 2.0 and rng.uniform() < 0.2:  # a stop
        length, v = rng.uniform(1.5, 4.0), 0.0
      else:
        length, v = rng.uniform(4.0, 15.0), rng.uniform(0.5, 1.8)
      seg = (tk >= t) & (tk < t + length)
      speed[seg] = v
      turn = rng.uniform(-np.pi, np.pi) if t > 2.0 and rng.uniform() < 0.7 else 0.0
      ramp = np.clip((tk[seg] - t) / rng.uniform(1.5, 3.0), 0.0, 1.0)
      heading[seg] = h + turn * ramp
      h += turn
      t += length
    heading[tk >= t] = h
    # Gaussian smoothing makes the control signals gait-like; the quintic splines make them smooth.
    # The walker stands still for the first second (a rest to calibrate against), then sets off.
    ramp = np.clip((tk - 1.0) / 2.0, 0.0, 1.0)
    speed = gaussian_filter1d(speed, 0.8 * _KNOT_HZ, mode="nearest") * ramp * ramp * (3 - 2 * ramp)
    heading = gaussian_filter1d(heading, 0.4 * _KNOT_HZ, mode="nearest")
    self._speed = make_interp_spline(tk, speed, k=5)
    self._heading = make_interp_spline(tk, heading, k=5)
    self._x = make_interp_spline(tk, speed * np.cos(heading), k=5).antiderivative()
    self._y = make_interp_spline(tk, speed * np.sin(heading), k=5).antiderivative()
    step_hz = 1.2 + 0.45 * speed  # cadence grows with speed (about 1.8 Hz at 1.3 m/s)
    self._phase = make_interp_spline(tk, 2 * np.pi * step_hz, k=5).antiderivative()
    self.origin = rng.uniform(-5.0, 5.0, size=2)
    self.md_schedule = self._schedule(rng, duration)

  @staticmethod
  def _schedule(rng: np.random.Generator, duration: float) -> list[tuple[float, str]]:
    """MD carrying modes as (start time s, mode), each held 15-40 s."""
    out, t, mode = [], 0.0, str(rng.choice(MODES))
    while t < duration:
      out.append((t, mode))
      t += rng.uniform(15.0, 40.0)
      mode = str(rng.choice([m for m in MODES if m != mode]))
    return out

  def gait(self, t):
    """(phase rad of the step cycle, amplitude 0..~1.3 that fades when the walker stops)."""
    return self._phase(t), np.clip(self._speed(t) / 1.2, 0.0, 1.5)

  def torso(self, t) -> tuple[np.ndarray, Rotation]:
    """Torso position (N, 3) m (bounce at the step frequency, sway at the stride), yaw rotation."""
    phi, a = self.gait(t)
    psi = self._heading(t) + 0.04 * a * np.sin(phi / 2)
    local = np.stack(
      [
        0.015 * a * np.sin(phi),
        0.02 * a * np.sin(phi / 2),
        1.3 + 0.025 * a * np.cos(phi) + 0.005 * a * np.cos(2 * phi),
      ],
      axis=1,
    )
    base = np.stack([self._x(t) + self.origin[0], self._y(t) + self.origin[1], np.zeros_like(t)], 1)
    return base + yaw_rotation(self._heading(t)).apply(local), yaw_rotation(psi)

  def fd(self, t) -> tuple[np.ndarray, Rotation]:
    """Chest-fixed device: (position (N, 3) m, body -> world Rotation)."""
    p, yaw = self.torso(t)
    phi, a = self.gait(t)
    # Screen facing forward, device y up: body z -> world -x_heading, body y -> +z.
    mount = Rotation.from_euler("xz", [90, -90], degrees=True)
    wobble = Rotation.from_euler(
      "yx", np.stack([0.03 * a * np.sin(phi), 0.02 * a * np.sin(phi / 2)], 1)
    )
    return p + yaw.apply([0.12, 0.0, 0.15]), yaw * wobble * mount

  @staticmethod
  def _mode_pose(mode: str, phi, a) -> tuple[np.ndarray, Rotation]:
    """MD offset in the torso's heading frame and rotation relative to the torso's yaw, in `mode`.

    The offset is (N, 3) m, at gait phase `phi` (N,) rad and amplitude `a` (N,) (`gait`).
    """
    z = np.zeros_like(phi)
    if mode == "swing":  # arm pendulum at the stride frequency, elbow/wrist at harmonics
      th = a * (
        0.45 * np.sin(phi / 2)
        + 0.08 * np.sin(phi + 0.3)
        + 0.05 * np.sin(1.5 * phi)
        + 0.04 * np.sin(2 * phi + 1.0)
      )
      off = np.stack([0.65 * np.sin(th), z - 0.25, 0.35 - 0.65 * np.cos(th)], 1)
      rot = Rotation.from_euler("y", th[:, None]) * Rotation.from_euler("x", [90], degrees=True)
    elif mode == "pocket":  # rides the thigh
      th = a * (
        0.35 * np.sin(phi / 2)
        + 0.12 * np.sin(phi + 0.5)
        + 0.06 * np.sin(1.5 * phi)
        + 0.05 * np.sin(2 * phi)
      )
      off = np.stack([0.25 * np.sin(th), z - 0.15, -0.35 - 0.25 * np.cos(th)], 1)
      rot = Rotation.from_euler("y", th[:, None]) * Rotation.from_euler(
        "yz", [90, 90], degrees=True
      )
    elif mode == "bag":  # hangs from the shoulder, swinging and knocked at each step
      th = a * (0.15 * np.sin(phi / 2 + 1.0) + 0.06 * np.sin(2 * phi) + 0.03 * np.sin(3 * phi))
      off = np.stack(
        [
          0.05 + 0.02 * a * np.sin(phi),
          0.3 * np.cos(th) - 0.3 - 0.25 + z,
          -0.2 + 0.3 * np.sin(th) * 0.3,
        ],
        1,
      )
      rot = Rotation.from_euler("x", th[:, None]) * Rotation.from_euler(
        "zx", [30, 80], degrees=True
      )
    elif mode == "front":  # held in front, screen up and tilted towards the face
      jitter = a * (0.03 * np.sin(phi) + 0.015 * np.sin(2 * phi + 0.4) + 0.01 * np.sin(3 * phi))
      off = np.stack([0.3 + 0.01 * a * np.sin(phi), z, -0.15 + 0.01 * a * np.cos(2 * phi)], 1)
      rot = Rotation.from_euler("xy", np.stack([jitter, -0.6 + jitter], 1)) * Rotation.from_euler(
        "z", [-90], degrees=True
      )
    elif mode == "calling":  # at the ear
      jitter = a * (0.02 * np.sin(phi) + 0.015 * np.sin(2 * phi) + 0.01 * np.sin(3 * phi + 1))
      off = np.stack(
        [0.05 + 0.005 * np.sin(2 * phi), z - 0.12, 0.25 + 0.01 * a * np.cos(2 * phi)], 1
      )
      rot = Rotation.from_euler("yz", np.stack([jitter, jitter], 1)) * Rotation.from_euler(
        "xz", [80, 180], degrees=True
      )
    else:
      raise ValueError(f"unknown mode {mode!r}")
    return off, rot

  def md(self, t) -> tuple[np.ndarray, Rotation]:
    """Freely carried device: (position (N, 3) m, body -> world Rotation); modes blend over 2 s."""
    p, yaw = self.torso(t)
    phi, a = self.gait(t)
    starts = np.array([s for s, _ in self.md_schedule])
    idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
    off = np.zeros((len(t), 3))
    quat = np.zeros((len(t), 4))
    for k, (start, mode) in enumerate(self.md_schedule):
      sel = idx == k
      if not sel.any():
        continue
      o, r = self._mode_pose(mode, phi[sel], a[sel])
      if k > 0:
        # From the previous mode into this one over its first 2 s, smoothstep weight w:
        # offset lerp, rotation R_prev * exp(w log(R_prev^-1 R_cur)).
        u = np.clip((t[sel] - start) / 2.0, 0.0, 1.0)
        w = u * u * (3 - 2 * u)
        prev = self.md_schedule[k - 1][1]
        o_prev, r_prev = self._mode_pose(prev, phi[sel], a[sel])
        o = o_prev + w[:, None] * (o - o_prev)
        # The log's branch is the one at the transition's start, one per transition: the
        # principal log flips sides wherever the relative rotation's angle crosses pi, and such
        # a jump mid-blend is a 1e4 rad/s gyro spike.
        phi0, a0 = self.gait(np.array([start]))
        rel0 = self._mode_pose(prev, phi0, a0)[1].inv() * self._mode_pose(mode, phi0, a0)[1]
        r = r_prev * Rotation.from_rotvec(w[:, None] * _log_near(r_prev.inv() * r, rel0))
      off[sel] = o
      quat[sel] = r.as_quat()
    return p + yaw.apply(off), yaw * Rotation.from_quat(quat)


def _log_near(rotations: Rotation, reference: Rotation) -> np.ndarray:
  """Rotation vectors (N, 3) rad of `rotations`, each on the branch of the log nearer `reference`.

  `reference` is one rotation, taken the short way round. The branch: scipy's principal log
  (angle <= pi) unless the quaternion's other sign lies in the reference's hemisphere, then the
  same rotation the other way round (angle 2 pi - angle). Continuous in time wherever the rotations
  stay within pi of the reference, also where their angle crosses pi.
  """
  principal = rotations.as_rotvec()
  flip = rotations.as_quat(canonical=True) @ reference.as_quat(canonical=True).reshape(4) < 0
  angle = np.linalg.norm(principal, axis=1, keepdims=True)
  other = principal * (1.0 - 2 * np.pi / np.maximum(angle, 1e-12))
  return np.where(flip[:, None], other, principal)


def kinematics(pose, t: np.ndarray) -> dict[str, np.ndarray]:
  """Exact IMU kinematics of a pose function at times t (N,) s.

  Args:
    pose: t -> (position (N, 3) m world, body -> world Rotation).
    t: sample times.

  Returns:
    dict with position (N, 3) m, orientation (N, 4) (w, x, y, z), velocity (N, 3) m/s world,
    gyro (N, 3) rad/s body, acc (N, 3) m/s^2 body specific force incl. gravity (+9.81 up at rest).
  """
  h = _H_ACC
  p = {k: pose(t + k * h)[0] for k in (-2, -1, 1, 2)}
  p0, r0 = pose(t)
  # 4th-order central differences: truncation error ~h^4 |p^(6)|, far below the IMU noise.
  acc_world = (-p[2] + 16 * p[1] - 30 * p0 + 16 * p[-1] - p[-2]) / (12 * h * h)
  vel = (-p[2] + 8 * p[1] - 8 * p[-1] + p[-2]) / (12 * h)
  r_minus, r_plus = pose(t - _H_GYRO)[1], pose(t + _H_GYRO)[1]
  gyro = (r_minus.inv() * r_plus).as_rotvec() / (2 * _H_GYRO)
  acc = r0.inv().apply(acc_world + [0.0, 0.0, GRAVITY])
  return {"position": p0, "orientation": as_wxyz(r0), "velocity": vel, "gyro": gyro, "acc": acc}


def _yaw_drift(rng: np.random.Generator, t: np.ndarray) -> np.ndarray:
  """Slow yaw error (N,) rad of the orientation estimate: a rate of up to 2 deg/min plus wander."""
  rate = np.radians(rng.uniform(-2.0, 2.0)) / 60.0
  wander = gaussian_filter1d(rng.normal(0.0, 1.0, len(t)).cumsum(), 10 * RATE_HZ, mode="nearest")
  return rate * (t - t[0]) + np.radians(0.02) * (wander - wander[0])


def _write_sequence(
  folder: pathlib.Path,
  rng: np.random.Generator,
  t: np.ndarray,
  kin: dict,
  torso: np.ndarray,
  info_extra: dict,
) -> None:
  """One device of one walk in RoNIN's layout, noise and calibration drawn from rng."""
  n = len(t)
  gyro_bias = rng.normal(0.0, 0.003, 3)
  acc_bias = rng.normal(0.0, 0.05, 3)
  acc_scale = 1.0 + rng.normal(0.0, 0.005, 3)
  gyro = kin["gyro"] + rng.normal(0.0, GYRO_NOISE, (n, 3))
  # Stored raw so that RoNIN's calibration, scale * (acce - bias), recovers the specific force.
  acce = (kin["acc"] + rng.normal(0.0, ACC_NOISE, (n, 3))) / acc_scale + acc_bias
  yaw0 = rng.uniform(-np.pi, np.pi)
  game_rv = as_wxyz(
    yaw_rotation(yaw0 + _yaw_drift(rng, t))
    * Rotation.from_quat(kin["orientation"], scalar_first=True)
  )
  folder.mkdir(parents=True)
  with h5py.File(folder / "data.hdf5", "w", track_times=False) as f:
    for key, value in (
      ("synced/time", t),
      ("synced/gyro", gyro),
      ("synced/gyro_uncalib", gyro + gyro_bias),
      ("synced/acce", acce),
      ("synced/game_rv", game_rv),
      ("pose/tango_pos", kin["position"]),
      ("pose/tango_ori", kin["orientation"]),
      ("pose/torso_pos", torso),
    ):
      f.create_dataset(key, data=value, track_times=False)
  info = {
    "imu_init_gyro_bias": gyro_bias.tolist(),
    "imu_acce_bias": acc_bias.tolist(),
    "imu_acce_scale": acc_scale.tolist(),
    "start_calibration": [1.0, 0.0, 0.0, 0.0],
    "start_frame": 0,
    "grv_ori_error": 0.0,
    "ekf_ori_error": 0.0,
    "gyro_integration_error": 0.0,
    **info_extra,
  }
  (folder / "info.json").write_text(json.dumps(info, indent=1, sort_keys=True) + "\n")


# Bounds of one simulation: the walks' three-digit names, a day's walk, and the disk (measured:
# about 4.6 MB of HDF5 per walk-minute, both devices, and about 1 s of CPU per walk-minute).
MAX_SEQUENCES = 999
MAX_MINUTES = 600.0
BYTES_PER_WALK_MINUTE = 5_000_000


def simulate(
  out: str | os.PathLike,
  *,
  sequences: int = 10,
  minutes: float = 2.0,
  seed: int = 0,
  on_walk: Callable[[int], None] | None = None,
) -> pathlib.Path:
  """Write `sequences` walks of `minutes` each, two devices per walk, into the folder out.

  Args:
    out: a folder that does not exist yet or is empty.
    sequences: number of walks (each gives ``walkNNN_fd`` and ``walkNNN_md``); 3 (so that every
      split holds a walk) to `MAX_SEQUENCES`.
    minutes: duration of each walk, at most `MAX_MINUTES`.
    seed: everything random derives from it: the same arguments give the same bytes; >= 0.
    on_walk: called with the number of walks written after each one (progress).

  Returns:
    The folder.

  Raises:
    DataError: an argument out of its range, a folder that is not empty, or a simulation larger
      than the free disk space (estimated before anything is written).
  """
  out = pathlib.Path(out)
  if not 3 <= sequences <= MAX_SEQUENCES:
    raise DataError(
      out, "sequences", f"{sequences} walks: need 3 (one per split) to {MAX_SEQUENCES}"
    )
  if not (math.isfinite(minutes) and 2.0 <= minutes * 60.0 and minutes <= MAX_MINUTES):
    raise DataError(
      out,
      "minutes",
      f"{minutes} min per walk: need 2 s (one 1 s window plus margin) to {MAX_MINUTES:.0f} min",
    )
  if seed < 0:
    raise DataError(out, "seed", f"{seed}: must be >= 0")
  if out.exists() and (not out.is_dir() or any(out.iterdir())):
    raise DataError(out, "folder", "exists and is not an empty folder")
  needed = sequences * minutes * BYTES_PER_WALK_MINUTE
  existing = next(p for p in (out, *out.parents) if p.exists())
  if not existing.is_dir():
    raise DataError(out, "folder", f"cannot be made: {existing} is a file")
  free = shutil.disk_usage(existing).free
  if needed > free:
    raise DataError(
      out,
      "size",
      f"{sequences} walks of {minutes} min take about {needed / 1e9:.1f} GB, and "
      f"{existing} has {free / 1e9:.1f} GB free",
    )
  try:
    out.mkdir(parents=True, exist_ok=True)
  except OSError as e:
    raise DataError(out, "folder", f"cannot be made ({e.strerror or e})") from None
  root_rng = np.random.default_rng(seed)
  walk_seeds = root_rng.integers(0, 2**63, size=sequences)
  t = np.arange(int(round(minutes * 60.0 * RATE_HZ))) / RATE_HZ
  for i, ws in enumerate(walk_seeds):
    rng = np.random.default_rng(int(ws))
    walk = Walk(rng, t[-1])
    torso = walk.torso(t)[0]
    name = f"walk{i:03d}"
    _write_sequence(
      out / f"{name}_fd", rng, t, kinematics(walk.fd, t), torso, {"device": "fd", "walk": name}
    )
    _write_sequence(
      out / f"{name}_md",
      rng,
      t,
      kinematics(walk.md, t),
      torso,
      {
        "device": "md",
        "walk": name,
        "mode_schedule": [[round(s, 3), m] for s, m in walk.md_schedule],
      },
    )
    if on_walk is not None:
      on_walk(i + 1)
  order = root_rng.permutation(sequences)
  n_val = n_test = max(1, int(round(sequences / 10)))
  parts = {
    "test": order[:n_test],
    "val": order[n_test : n_test + n_val],
    "train": order[n_test + n_val :],
  }
  for split, walks in parts.items():
    lines = [f"walk{w:03d}_{d}" for w in sorted(walks) for d in ("fd", "md")]
    synthetic_split_list(out, split).write_text("\n".join(lines) + "\n")
  (out / "synthetic.json").write_text(
    json.dumps({"sequences": sequences, "minutes": minutes, "seed": seed}, sort_keys=True) + "\n"
  )
  return out


def ensure_synthetic(
  root: str | os.PathLike, *, sequences: int = 10, minutes: float = 2.0, seed: int = 0
) -> pathlib.Path:
  """Generate the synthetic dataset at root unless it is already there with these arguments.

  Written into a temporary sibling folder and renamed, so an interrupted run leaves no half
  dataset. An existing root made with other arguments raises `DataError`.
  """
  root = pathlib.Path(root)
  marker = root / "synthetic.json"
  wanted = {"sequences": sequences, "minutes": minutes, "seed": seed}
  if marker.is_file():
    have = json.loads(marker.read_text())
    if have != wanted:
      raise DataError(marker, "arguments", f"made with {have}, asked for {wanted}")
    return root
  if root.exists() and any(root.iterdir()):
    raise DataError(root, "folder", "exists, is not empty and holds no synthetic.json")
  root.parent.mkdir(parents=True, exist_ok=True)
  tmp = pathlib.Path(tempfile.mkdtemp(prefix=f".{root.name}.", dir=root.parent))
  try:
    simulate(tmp / "data", sequences=sequences, minutes=minutes, seed=seed)
    if root.exists():
      root.rmdir()
    os.replace(tmp / "data", root)
  finally:
    shutil.rmtree(tmp, ignore_errors=True)
  return root

"""Which ADVIO track the IMU can predict: the measurement behind the reader's training target.

Two candidate targets exist for a window's velocity in the features' frame (docs/advio.md): ADVIO's
ground truth (after its mirror) turned into the features' frame by the one yaw fitted over the
first 60 s of the two position tracks, or ARKit's own positions. A network sees only the IMU, so a
target helps as far as its changes are what the IMU felt. For each walk this prints, for both
tracks, how their 1 s window-velocity changes v(s + 1 s) - v(s) (m/s, every 50 ms) agree with
those of the rotated specific force minus gravity integrated twice: the correlation (x and y
pooled) and the RMS difference; beside them the exclusion checks (`advio.Checks`) and the RMS
residual of the rigid 2-D fit of ARKit's track onto the ground truth over the whole walk, per metre
of the ground truth's path. A measurement, not a timing.

Usage:
  python benchmarks/advio_targets.py ROOT   # ROOT: the folder of the advio-NN walks
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

from fdio_jax.data import world_frame
from fdio_jax.data.readers import advio
from fdio_jax.data.record import rotations


def _agreement(track_xy: np.ndarray, felt_changes: np.ndarray) -> tuple[float, float]:
  """(correlation, RMS m/s) of a track's 1 s velocity changes against the IMU's."""
  changes = world_frame.velocity_changes(track_xy)
  corr = float(np.corrcoef(changes.ravel(), felt_changes.ravel())[0, 1])
  rms = float(np.sqrt(np.mean(np.sum((changes - felt_changes) ** 2, axis=1))))
  return corr, rms


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("root", type=pathlib.Path)
  root = parser.parse_args().root
  print(
    f"{'walk':<9} {'|f| m/s^2':>9} {'IMU rms':>8} {'GT60 r':>7} {'GT60 rms':>8} {'ARKit r':>7} "
    f"{'ARKit rms':>9} {'fit m/m':>8}  excluded"
  )
  kept = []
  for name in advio.discover(root):
    record, checks = advio.measure(root, name)
    force = rotations(record.orientation).apply(record.acc)
    felt = world_frame.velocity_changes(world_frame.felt_track(force, record.t))
    truth = record.gt_position[:, :2]
    gt60 = _agreement(world_frame.rotate_z(truth, -checks.heading_yaw), felt)
    arkit = _agreement(record.frame_position[:, :2], felt)
    _, residual = world_frame.track_fit(truth, record.frame_position[:, :2])
    path = float(np.linalg.norm(np.diff(truth, axis=0), axis=1).sum())
    imu_rms = float(np.sqrt(np.mean(np.sum(felt**2, axis=1))))
    reason = checks.exclusion()
    print(
      f"{name:<9} {checks.vertical_force:>9.2f} {imu_rms:>8.3f} {gt60[0]:>7.3f} {gt60[1]:>8.3f} "
      f"{arkit[0]:>7.3f} {arkit[1]:>9.3f} {residual / path:>8.3f}  {'yes' if reason else ''}"
    )
    if reason is None:
      kept.append((gt60, arkit))
  gt60s = np.array([g for g, _ in kept])
  arkits = np.array([a for _, a in kept])
  print(
    f"{len(kept)} walks kept: correlation GT60 {gt60s[:, 0].min():.2f}-{gt60s[:, 0].max():.2f} "
    f"(median {np.median(gt60s[:, 0]):.2f}), ARKit {arkits[:, 0].min():.2f}-"
    f"{arkits[:, 0].max():.2f} (median {np.median(arkits[:, 0]):.2f}); ARKit higher on "
    f"{int((arkits[:, 0] > gt60s[:, 0]).sum())} of {len(kept)}"
  )


if __name__ == "__main__":
  main()

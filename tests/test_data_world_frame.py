"""Frames: world rotation keeps norms and sends gravity to +z; yaw augmentation is consistent."""

import numpy as np

from fdio_jax.data import PreparedSequence, SequenceRecord, prepare
from fdio_jax.data.pipeline import train_dataset
from fdio_jax.data.simulate import Walk, kinematics
from fdio_jax.data.world_frame import rotate_z, rotations


def _record(seconds=20.0, seed=0):
  walk = Walk(np.random.default_rng(seed), seconds + 1.0)
  t = np.arange(int(seconds * 200)) / 200.0
  k = kinematics(walk.md, t)
  return SequenceRecord(
    name="walk",
    t=t,
    gyro=k["gyro"],
    acc=k["acc"],
    orientation=k["orientation"],
    gt_position=k["position"],
    gt_orientation=k["orientation"],
    meta={"gt_frame": "orientation"},
  )


def test_rotation_keeps_norms_and_sends_gravity_up():
  rec = _record()
  world = rotations(rec.orientation).apply(rec.acc)  # body -> world, (w, x, y, z) quaternions
  np.testing.assert_allclose(
    np.linalg.norm(world, axis=1), np.linalg.norm(rec.acc, axis=1), rtol=1e-12
  )
  # At rest (the walk starts standing), the specific force is +g along world z.
  np.testing.assert_allclose(world[:50], np.tile([0.0, 0.0, 9.81], (50, 1)), atol=5e-3)
  seq = prepare(rec)
  assert abs(seq.features[:, 5].mean() - 9.81) < 0.05


def test_rotate_z_is_a_rotation():
  xy = np.random.default_rng(0).normal(size=(10, 2))
  out = rotate_z(xy, np.pi / 2)
  np.testing.assert_allclose(out, np.stack([-xy[:, 1], xy[:, 0]], 1), atol=1e-12)


def test_yaw_augmentation_rotates_features_and_target_together():
  seq = prepare(_record(seconds=30.0))
  kw = dict(batch_size=32, seed=5, max_shift=0, num_epochs=1)
  plain = next(iter(train_dataset([seq], rotate=False, **kw)))
  rotated = next(iter(train_dataset([seq], rotate=True, **kw)))
  f0 = plain["features"].reshape(32, 200, 2, 3)
  f1 = rotated["features"].reshape(32, 200, 2, 3)
  np.testing.assert_allclose(f0[..., 2], f1[..., 2])  # z untouched
  # Recover each window's angle from its acc xy and check the target turned by the same angle.
  a0, a1 = f0[:, :, 1, :2].astype(np.float64), f1[:, :, 1, :2].astype(np.float64)
  cross = (a0[..., 0] * a1[..., 1] - a0[..., 1] * a1[..., 0]).sum(1)
  dot = (a0 * a1).sum((1, 2))
  angle = np.arctan2(cross, dot)
  np.testing.assert_allclose(rotated["targets"], rotate_z(plain["targets"], angle), atol=1e-5)
  # Physically: the rotated window's integrated horizontal acceleration is the rotated velocity.
  dv0 = a0.sum(1) / 200.0
  np.testing.assert_allclose(a1.sum(1) / 200.0, rotate_z(dv0, angle), atol=1e-4)
  assert np.linalg.norm(rotated["features"], axis=2).shape == (32, 200)
  np.testing.assert_allclose(np.linalg.norm(f1, axis=3), np.linalg.norm(f0, axis=3), rtol=1e-5)
  assert isinstance(seq, PreparedSequence)

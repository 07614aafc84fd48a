"""Pipeline: exact restore, seeds, disjoint process shards, ordered padded evaluation batches."""

import grain
import numpy as np
import pytest

from fdio_jax.data import PreparedSequence, window_starts
from fdio_jax.data.config import DataConfig
from fdio_jax.data.pipeline import _TrainBatch, eval_batches, steps_per_epoch, train_dataset
from fdio_jax.data.record import GRAVITY
from fdio_jax.errors import ConfigError


def _seqs():
  rng = np.random.default_rng(0)
  out = []
  for i, n in enumerate((1500, 2300)):
    t = np.arange(n) / 200.0
    out.append(
      PreparedSequence(
        name=f"s{i}",
        t=t,
        features=rng.normal(size=(n, 6)).astype(np.float32),
        reference_position=np.cumsum(rng.normal(size=(n, 2)) * 0.01, axis=0),
      )
    )
  return out


def test_restore_yields_exactly_the_next_batch():
  ds = train_dataset(_seqs(), batch_size=16, seed=3)
  it = iter(ds)
  for _ in range(5):
    next(it)
  state = it.get_state()
  expected = next(it)
  again = iter(train_dataset(_seqs(), batch_size=16, seed=3))
  again.set_state(state)
  got = next(again)
  for k in expected:
    np.testing.assert_array_equal(got[k], expected[k])


def test_seeds_differ_and_repeat():
  a = next(iter(train_dataset(_seqs(), batch_size=16, seed=0)))
  b = next(iter(train_dataset(_seqs(), batch_size=16, seed=0)))
  c = next(iter(train_dataset(_seqs(), batch_size=16, seed=1)))
  np.testing.assert_array_equal(a["features"], b["features"])
  assert not np.array_equal(a["features"], c["features"])


def test_epochs_are_fresh_permutations_and_shards_disjoint():
  seqs = _seqs()
  steps = steps_per_epoch(seqs, batch_size=8, process_count=2)
  kw = dict(batch_size=8, seed=0, max_shift=0, rotate=False, process_count=2, num_epochs=2)
  shards = [list(train_dataset(seqs, process_index=p, **kw)) for p in range(2)]
  assert all(len(s) == 2 * steps for s in shards)
  firsts = [np.concatenate([b["features"][:, 0, 0] for b in s[:steps]]) for s in shards]
  assert not set(firsts[0].tolist()) & set(firsts[1].tolist())
  epoch2 = np.concatenate([b["features"][:, 0, 0] for b in shards[0][steps:]])
  assert not np.array_equal(firsts[0], epoch2)


def test_process_shards_together_are_the_single_process_batch():
  seqs = _seqs()
  kw = dict(seed=5, max_shift=5, rotate=True, bias_noise=0.1, gravity_tilt_noise=0.05)
  whole = next(iter(train_dataset(seqs, batch_size=8, **kw)))
  shards = [
    next(iter(train_dataset(seqs, batch_size=4, process_index=p, process_count=2, **kw)))
    for p in range(2)
  ]
  for key in ("features", "targets"):
    np.testing.assert_array_equal(np.concatenate([s[key] for s in shards]), whole[key])


def test_grain_checkpoint_handler_round_trip(tmp_path):
  ocp = pytest.importorskip("orbax.checkpoint")
  it = iter(train_dataset(_seqs(), batch_size=8, seed=2))
  next(it)
  with ocp.CheckpointManager(tmp_path, item_names=("data",)) as mngr:
    mngr.save(1, args=ocp.args.Composite(data=grain.checkpoint.CheckpointSave(it)))
    mngr.wait_until_finished()
    expected = next(it)
    fresh = iter(train_dataset(_seqs(), batch_size=8, seed=2))
    mngr.restore(1, args=ocp.args.Composite(data=grain.checkpoint.CheckpointRestore(fresh)))
  np.testing.assert_array_equal(next(fresh)["targets"], expected["targets"])


def test_eval_batches_cover_every_window_in_order():
  seqs = _seqs()
  batches = list(eval_batches(seqs, batch_size=64))
  assert all(b["features"].shape == (64, 200, 6) for b in batches)
  mask = np.concatenate([b["mask"] for b in batches])
  seq = np.concatenate([b["sequence"] for b in batches])[mask]
  start = np.concatenate([b["start"] for b in batches])[mask]
  expected = [(i, s) for i, q in enumerate(seqs) for s in window_starts(len(q.t))]
  assert list(zip(seq.tolist(), start.tolist())) == [(i, int(s)) for i, s in expected]
  last = batches[-1]
  assert not last["features"][~last["mask"]].any()
  i, s = int(seq[3]), int(start[3])
  p = seqs[i].position
  flat_targets = np.concatenate([b["targets"] for b in batches])[mask]
  np.testing.assert_allclose(flat_targets[3], (p[s + 200] - p[s]) / 1.0, rtol=1e-5)


def _walk(n=2000):
  """A sequence of known signals: gyro and the specific force's motion sines, a curved track."""
  t = np.arange(n) / 200.0
  two_pi = 2.0 * np.pi
  gyro = np.stack([np.sin(two_pi * 1.7 * t), np.cos(two_pi * 0.9 * t), 0.3 * np.sin(two_pi * t)], 1)
  motion = np.stack([2.0 * np.sin(two_pi * 1.9 * t), 1.5 * np.cos(two_pi * 1.1 * t), 0 * t], 1)
  acc = motion + [0.0, 0.0, GRAVITY]
  position = np.stack([0.9 * t + 0.1 * np.sin(0.5 * t), -0.4 * t], 1)
  features = np.concatenate([gyro, acc], axis=1).astype(np.float32)
  return PreparedSequence(name="w", t=t, features=features, reference_position=position)


def _warp_reference(seq, start, speed, window=200):
  """Float64 NumPy: the window of `window * speed` samples from start, resampled and scaled."""
  n = len(seq.t)
  start = min(start, n - 2 - int(np.ceil(window * speed)))
  samples = np.arange(n)
  pos = start + np.arange(window) * speed
  f = np.stack(
    [np.interp(pos, samples, seq.features[:, c].astype(np.float64)) for c in range(6)], 1
  )
  f[:, :3] *= speed
  f[:, 3:] = [0.0, 0.0, GRAVITY] + speed**2 * (f[:, 3:] - [0.0, 0.0, GRAVITY])
  end = start + window * speed
  p = [np.interp([start, end], samples, seq.position[:, c]) for c in range(2)]
  dt = np.interp(end, samples, seq.t) - seq.t[start]
  return f, speed * np.array([pc[1] - pc[0] for pc in p]) / dt, start


def test_speed_warp_plays_the_walk_faster_as_a_float64_reference_does():
  seq = _walk()
  make = _TrainBatch(
    [seq],
    [],
    batch_size=3,
    segment_windows=1,
    segment_stride=10,
    window=200,
    max_shift=0,
    rotate=False,
    bias_noise=0.0,
    gravity_tilt_noise=0.0,
    speed_warp=(0.8, 1.6),
    acc_gain=(1.0, 1.0),
    process_index=0,
    process_count=1,
    seed=0,
    squeeze=True,
  )
  # The last window would run past the end: it moves earlier.
  speed, start = np.array([0.8, 1.25, 1.6]), np.array([0, 333, 1790])
  features, targets = make._warped(np.zeros(3, np.int64), start, speed)
  assert features.shape == (3, 1, 200, 6) and targets.shape == (3, 1, 2)
  for i in range(3):
    f, v, s0 = _warp_reference(seq, start[i], speed[i])
    np.testing.assert_allclose(features[i, 0], f, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(targets[i, 0], v, rtol=1e-5)
    # And the walk itself, played faster: gyro x k and motion x k^2 at t0 + j k / 200 s, the
    # target the track's displacement over k s per (new) second.
    t = (s0 + np.arange(200) * speed[i]) / 200.0
    np.testing.assert_allclose(
      features[i, 0, :, 0], speed[i] * np.sin(2 * np.pi * 1.7 * t), atol=2e-3
    )
    motion = speed[i] ** 2 * 2.0 * np.sin(2 * np.pi * 1.9 * t)
    np.testing.assert_allclose(features[i, 0, :, 3], motion, atol=1e-2)
    t0, t1 = s0 / 200.0, s0 / 200.0 + speed[i]
    np.testing.assert_allclose(
      targets[i, 0, 0], 0.9 * speed[i] + 0.1 * (np.sin(0.5 * t1) - np.sin(0.5 * t0)), rtol=1e-5
    )
  assert s0 == 2000 - 2 - 320


def test_acc_gain_scales_the_motion_and_keeps_gravity_and_the_targets():
  seqs = [_walk(), _walk(1500)]
  plain = dict(batch_size=8, seed=3, max_shift=0, rotate=False)
  base = next(iter(train_dataset(seqs, **plain)))
  scaled = next(iter(train_dataset(seqs, **plain, acc_gain=(2.0, 2.0))))
  np.testing.assert_array_equal(scaled["targets"], base["targets"])
  np.testing.assert_array_equal(scaled["features"][..., :3], base["features"][..., :3])
  gravity = np.array([0.0, 0.0, GRAVITY], np.float32)
  expected = gravity + 2.0 * (base["features"][..., 3:] - gravity)
  np.testing.assert_allclose(scaled["features"][..., 3:], expected, rtol=1e-6, atol=1e-5)


def test_speed_warp_refuses_segments_and_bad_bounds():
  for data in (
    {"speed_warp": (1.0, 1.5), "segment_windows": 60},
    {"speed_warp": (1.5, 1.0)},
    {"acc_gain": (0.0, 1.0)},
    {"speed_warp": (1.0,)},
  ):
    config = DataConfig(**data)
    with pytest.raises(ConfigError, match="data.(speed_warp|acc_gain)"):
      config.check()

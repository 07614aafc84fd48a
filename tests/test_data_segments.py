"""Segment pipeline: whole segments of one sequence, per-segment augmentation, shards, restore."""

import numpy as np
import pytest

from fdio_jax.data import PreparedSequence
from fdio_jax.data.pipeline import steps_per_epoch, train_dataset

K, STRIDE, WINDOW = 5, 40, 50
SPAN = (K - 1) * STRIDE + WINDOW  # N = SPAN + 1 samples per segment
LENGTHS = (1000, 700, 150, SPAN + 1)  # 20, 13, 0 (too short) and exactly 1 segment
SEG = dict(segment_windows=K, stride=STRIDE, window=WINDOW)
ALL_AUG = dict(max_shift=5, rotate=True, bias_noise=0.2, gravity_tilt_noise=0.05)
NO_AUG = dict(max_shift=0, rotate=False)


def _seqs(lengths=LENGTHS):
  """Features [seq id, sample, 0 | 0, 0, 0] plus noise on the untouched channels."""
  rng = np.random.default_rng(0)
  out = []
  for i, n in enumerate(lengths):
    # Uneven steps far from 0: "t" must be relative, computed in float64.
    t = 1e5 + np.cumsum(rng.uniform(0.004, 0.006, n))
    features = rng.normal(size=(n, 6)).astype(np.float32)
    features[:, 0], features[:, 1] = i, np.arange(n)
    heading = np.cumsum(rng.normal(size=n) * 0.01)
    step = np.stack([np.cos(heading), np.sin(heading)], axis=1) * 0.007
    out.append(
      PreparedSequence(
        name=f"s{i}", t=t, features=features, reference_position=np.cumsum(step, axis=0)
      )
    )
  return out


def _grid(seqs):
  return {(i, s) for i, q in enumerate(seqs) for s in range(0, len(q.t) - SPAN, STRIDE)}


def _rows(batch):
  """(B,) sequence ids and (B, K) window starts, read from unaugmented features."""
  f = batch["features"]
  return f[:, 0, 0, 0].astype(int), f[:, :, 0, 1].astype(int)


def _epoch(seqs, batch_size=4, **kw):
  kw = {**NO_AUG, **kw}
  return list(train_dataset(seqs, batch_size=batch_size, seed=0, num_epochs=1, **SEG, **kw))


def test_segments_are_whole_time_ordered_windows_of_one_sequence():
  seqs = _seqs()
  max_shift = 7
  batch = next(iter(train_dataset(seqs, batch_size=16, seed=1, max_shift=max_shift, **SEG)))
  n = SPAN + 1
  assert batch["features"].shape == (16, K, WINDOW, 6) and batch["features"].dtype == np.float32
  assert batch["targets"].shape == (16, K, 2) and batch["t"].shape == (16, n)
  assert batch["t"].dtype == np.float32
  np.testing.assert_array_equal(batch["num_windows"], np.full(16, K, np.int32))
  plain = next(
    iter(train_dataset(seqs, batch_size=16, seed=1, max_shift=max_shift, rotate=False, **SEG))
  )
  seq, starts = _rows(plain)
  f = plain["features"]
  # Every sample of a segment from one sequence, each window contiguous, windows STRIDE apart.
  np.testing.assert_array_equal(f[..., 0], np.broadcast_to(seq[:, None, None], f.shape[:3]))
  expected = starts[:, :1, None] + STRIDE * np.arange(K)[None, :, None] + np.arange(WINDOW)
  np.testing.assert_array_equal(f[..., 1], expected)
  shifted = False
  for i, s0 in zip(seq, starts[:, 0]):
    q = seqs[i]
    assert 0 <= s0 and s0 + SPAN <= len(q.t) - 1
    off = min(s0 % STRIDE, STRIDE - s0 % STRIDE)
    assert off <= max_shift
    shifted |= off > 0
  assert shifted
  for b, (i, s0) in enumerate(zip(seq, starts[:, 0])):
    q = seqs[i]
    s = s0 + STRIDE * np.arange(K)
    want = (q.position[s + WINDOW] - q.position[s]) / (q.t[s + WINDOW] - q.t[s])[:, None]
    np.testing.assert_allclose(plain["targets"][b], want, rtol=1e-5, atol=1e-6)
    t = q.t[s0 : s0 + SPAN + 1]
    np.testing.assert_array_equal(plain["t"][b], (t - t[0]).astype(np.float32))
  # The yaw augmentation leaves the rows as they are (the shift is drawn first).
  np.testing.assert_array_equal(batch["t"], plain["t"])


def test_the_shift_keeps_the_segment_inside_its_sequence():
  seqs = _seqs((SPAN + 1, SPAN + 1, 2 * SPAN))  # one segment each, then two
  it = iter(train_dataset(seqs, batch_size=4, seed=0, max_shift=STRIDE - 1, rotate=False, **SEG))
  for _ in range(10):
    seq, starts = _rows(next(it))
    np.testing.assert_array_equal(starts[seq < 2, 0], 0)
    assert starts.min() >= 0
    assert (starts[:, -1] + WINDOW <= np.array([len(q.t) for q in seqs])[seq] - 1).all()


def test_one_yaw_per_segment():
  seqs = _seqs()
  kw = dict(batch_size=16, seed=2, max_shift=3, **SEG)
  rotated = next(iter(train_dataset(seqs, rotate=True, **kw)))
  plain = next(iter(train_dataset(seqs, rotate=False, **kw)))
  a, p = rotated["targets"].astype(np.float64), plain["targets"].astype(np.float64)
  angle = np.arctan2(p[..., 0] * a[..., 1] - p[..., 1] * a[..., 0], (p * a).sum(-1))  # (B, K)
  assert np.ptp(angle[:, 0]) > 1.0  # the segments got different yaws
  d = np.angle(np.exp(1j * (angle - angle[:, :1])))
  np.testing.assert_allclose(d, 0.0, atol=1e-4)
  # The features' xy, gyro and acc, turned by the same angle at every sample of the segment.
  for xy in (slice(0, 2), slice(3, 5)):
    fa = rotated["features"][..., xy].astype(np.float64)
    fp = plain["features"][..., xy].astype(np.float64)
    c, s = np.cos(angle[:, :1, None]), np.sin(angle[:, :1, None])
    want = np.stack([c * fp[..., 0] - s * fp[..., 1], s * fp[..., 0] + c * fp[..., 1]], -1)
    np.testing.assert_allclose(fa, want, rtol=1e-5, atol=1e-3)
  np.testing.assert_array_equal(rotated["features"][..., 2], plain["features"][..., 2])


def test_bias_and_tilt_are_one_per_segment():
  seqs = _seqs()
  kw = dict(batch_size=8, seed=3, **NO_AUG, **SEG)
  plain = next(iter(train_dataset(seqs, **kw)))["features"].astype(np.float64)
  biased = next(iter(train_dataset(seqs, bias_noise=0.2, **kw)))["features"]
  offset = biased - plain  # (B, K, window, 6): one constant per segment and channel
  np.testing.assert_allclose(offset, np.broadcast_to(offset[:, :1, :1], offset.shape), atol=2e-4)
  assert np.abs(offset[:, 0, 0, 3:]).max() > 0.05
  tilted = next(iter(train_dataset(seqs, gravity_tilt_noise=0.05, **kw)))["features"]
  for b in range(len(plain)):
    g, g2 = plain[b, ..., 3:6].reshape(-1, 3), tilted[b, ..., 3:6].reshape(-1, 3)
    r = np.linalg.lstsq(g, g2, rcond=None)[0]  # one matrix explains the whole segment
    np.testing.assert_allclose(g @ r, g2, atol=1e-4)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-4)


def test_processes_share_the_global_batch_and_get_disjoint_segments():
  seqs = _seqs()
  kw = dict(seed=5, **ALL_AUG, **SEG)
  whole = next(iter(train_dataset(seqs, batch_size=8, **kw)))
  shards = [
    next(iter(train_dataset(seqs, batch_size=4, process_index=p, process_count=2, **kw)))
    for p in range(2)
  ]
  for key in ("features", "targets", "t", "num_windows"):
    np.testing.assert_array_equal(np.concatenate([s[key] for s in shards]), whole[key])
  drawn = []
  for p in range(2):
    rows = set()
    for b in _epoch(seqs, batch_size=4, process_index=p, process_count=2):
      seq, starts = _rows(b)
      rows |= set(zip(seq.tolist(), starts[:, 0].tolist()))
    drawn.append(rows)
  assert (
    len(drawn[0])
    == len(drawn[1])
    == 4 * steps_per_epoch(seqs, batch_size=4, process_count=2, **SEG)
  )
  assert not drawn[0] & drawn[1]


def test_restore_yields_exactly_the_next_batches():
  seqs = _seqs()
  it = iter(train_dataset(seqs, batch_size=4, seed=3, **ALL_AUG, **SEG))
  for _ in range(3):
    next(it)
  state = it.get_state()
  expected = [next(it) for _ in range(2)]
  again = iter(train_dataset(seqs, batch_size=4, seed=3, **ALL_AUG, **SEG))
  again.set_state(state)
  for want in expected:
    got = next(again)
    for key in want:
      np.testing.assert_array_equal(got[key], want[key])


def test_one_epoch_draws_every_step_once_skipping_short_sequences():
  seqs = _seqs()
  steps = steps_per_epoch(seqs, batch_size=4, **SEG)
  assert steps == (20 + 13 + 0 + 1) // 4
  batches = _epoch(seqs, batch_size=4)
  assert len(batches) == steps
  rows = [r for b in batches for r in zip(*(x.tolist() for x in (_rows(b)[0], _rows(b)[1][:, 0])))]
  assert len(set(rows)) == len(rows) == steps * 4
  assert set(rows) <= _grid(seqs)
  assert 2 not in {i for i, _ in _grid(seqs)} and (3, 0) in _grid(seqs)


def test_no_whole_segment_raises_with_the_length_needed():
  with pytest.raises(ValueError, match=r"needs 211 samples \(1.05 s at 200 Hz\).*longest.* 210"):
    train_dataset(_seqs((150, SPAN)), batch_size=1, seed=0, **SEG)
  assert steps_per_epoch(_seqs((150,)), batch_size=1, **SEG) == 0


def test_the_window_pipeline_is_the_single_window_case():
  seqs = _seqs()
  kw = dict(seed=4, window=WINDOW, **ALL_AUG)
  windows = next(iter(train_dataset(seqs, batch_size=8, stride=7, **kw)))
  segments = next(iter(train_dataset(seqs, batch_size=8, segment_windows=1, stride=7, **kw)))
  np.testing.assert_array_equal(windows["features"], segments["features"][:, 0])
  np.testing.assert_array_equal(windows["targets"], segments["targets"][:, 0])
  assert set(windows) == {"features", "targets"}

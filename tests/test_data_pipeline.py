"""Pipeline: exact restore, seeds, disjoint process shards, ordered padded evaluation batches."""

import grain
import numpy as np
import pytest

from fdio_jax.data import PreparedSequence, window_starts
from fdio_jax.data.pipeline import eval_batches, steps_per_epoch, train_dataset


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

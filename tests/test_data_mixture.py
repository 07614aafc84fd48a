"""Mixtures of datasets in the training pipeline, and `data.sources` in the config.

Quotas, passes, the one-source case against the single-index formula, process shards, exact restore.
"""

import grain
import numpy as np
import pytest

from fdio_jax.config import DataSource, apply_overrides, default_config, from_dict
from fdio_jax.data import PreparedSequence, window_index, window_starts
from fdio_jax.data.pipeline import (
  mixture_quotas,
  steps_per_epoch,
  train_dataset,
)
from fdio_jax.errors import ConfigError

PLAIN = dict(max_shift=0, rotate=False)


def _seqs(lengths, tag0=0.0):
  """Sequences whose feature channel 0 holds (sequence tag) * 1e4 + sample index.

  A window's first feature tells its sequence and start exactly.
  """
  out = []
  for i, n in enumerate(lengths):
    t = np.arange(n) / 200.0
    features = np.zeros((n, 6), np.float32)
    features[:, 0] = (tag0 + i) * 1e4 + np.arange(n)
    out.append(
      PreparedSequence(
        name=f"s{tag0 + i:g}",
        t=t,
        features=features,
        reference_position=np.stack([t, 0.5 * t], axis=1),
      )
    )
  return out


def _window_ids(batch):
  """(B,) (sequence tag, start) of each window of a batch, from its first feature."""
  first = batch["features"][:, 0, 0].astype(np.int64)
  return np.stack([first // 10_000, first % 10_000], axis=1)


def test_quotas_round_by_largest_remainder_and_refuse_an_empty_share():
  assert mixture_quotas([1.0], 8) == [8]
  assert mixture_quotas([1.0, 1.0], 7) == [4, 3]
  assert mixture_quotas([3.0, 1.0], 8) == [6, 2]
  assert mixture_quotas([1.0, 1.0, 1.0], 10) == [4, 3, 3]
  with pytest.raises(ValueError, match="no row"):
    mixture_quotas([1000.0, 1.0], 8)
  with pytest.raises(ValueError, match="> 0"):
    mixture_quotas([1.0, 0.0], 8)


def test_one_source_is_the_single_index_formula():
  """A one-source mixture yields the rows order[epoch * L + j * G + i] of the single shuffled index.

  It does so step after step: the pipeline as it was before mixtures.
  """
  seqs = _seqs((700, 1100))
  index = window_index([window_starts(len(s.t)) for s in seqs])
  batch, seed = 16, 4
  steps = steps_per_epoch(seqs, batch_size=batch)
  order = grain.MapDataset.range(len(index)).shuffle(seed=seed).repeat(None)
  it = iter(train_dataset(seqs, batch_size=batch, seed=seed, **PLAIN))
  mixed = iter(
    train_dataset(seqs, batch_size=batch, seed=seed, source_of=[0, 0], weights=[2.5], **PLAIN)
  )
  for step in range(2 * steps + 1):
    epoch, j = divmod(step, steps)
    first = epoch * len(index) + j * batch
    expected = index[[order[i] for i in range(first, first + batch)]]
    got, got_mixed = next(it), next(mixed)
    np.testing.assert_array_equal(_window_ids(got), expected)
    for key in got:
      np.testing.assert_array_equal(got_mixed[key], got[key])


def test_each_batch_holds_each_source_by_its_weight_and_each_source_cycles_alone():
  small, large = _seqs((400,)), _seqs((900, 1300), tag0=1)
  seqs = small + large
  source_of = [0, 1, 1]
  batch = 8
  quotas = mixture_quotas([1.0, 3.0], batch)  # [2, 6]
  it = iter(
    train_dataset(seqs, batch_size=batch, seed=0, source_of=source_of, weights=[1.0, 3.0], **PLAIN)
  )
  windows = [len(window_starts(len(s.t))) for s in seqs]
  small_rows, large_rows = windows[0], windows[1] + windows[2]
  passes = [small_rows // quotas[0], large_rows // quotas[1]]
  seen = [[], []]
  for _ in range(2 * passes[0]):
    ids = _window_ids(next(it))
    # The sources' blocks in order: quota[0] rows of source 0, then quota[1] of source 1.
    assert (ids[: quotas[0], 0] == 0).all() and (ids[quotas[0] :, 0] >= 1).all()
    seen[0].append(ids[: quotas[0]])
    seen[1].append(ids[quotas[0] :])
  # Source 0 goes through every one of its windows once per pass, a fresh order each pass.
  for p in range(2):
    rows = np.concatenate(seen[0][p * passes[0] : (p + 1) * passes[0]])
    assert len({tuple(r) for r in rows.tolist()}) == len(rows) == passes[0] * quotas[0]
  assert not np.array_equal(
    np.concatenate(seen[0][: passes[0]]), np.concatenate(seen[0][passes[0] :])
  )
  # Source 1 (larger) has not finished one pass yet: no window twice.
  rows = np.concatenate(seen[1])
  assert len(rows) < large_rows and len({tuple(r) for r in rows.tolist()}) == len(rows)
  # One epoch of the mixture: as many rows as the sources hold together.
  assert steps_per_epoch(seqs, batch_size=batch) == (small_rows + large_rows) // batch


def test_mixture_process_shards_together_are_the_global_batch():
  seqs = _seqs((600,)) + _seqs((800, 900), tag0=1)
  kw = dict(
    seed=7,
    source_of=[0, 1, 1],
    weights=[1.0, 1.0],
    max_shift=5,
    rotate=True,
    bias_noise=0.1,
    gravity_tilt_noise=0.05,
  )
  whole = iter(train_dataset(seqs, batch_size=12, **kw))
  shards = [
    iter(train_dataset(seqs, batch_size=4, process_index=p, process_count=3, **kw))
    for p in range(3)
  ]
  for _ in range(3):
    expected = next(whole)
    parts = [next(s) for s in shards]
    for key in ("features", "targets"):
      np.testing.assert_array_equal(np.concatenate([p[key] for p in parts]), expected[key])


def test_mixture_restores_exactly_and_segments_mix_too():
  seqs = _seqs((1500,)) + _seqs((2300,), tag0=1)
  kw = dict(batch_size=4, seed=3, source_of=[0, 1], weights=[1.0, 2.0])
  for extra in ({}, dict(segment_windows=3, stride=200)):
    it = iter(train_dataset(seqs, **kw, **extra))
    for _ in range(4):
      next(it)
    state = it.get_state()
    expected = next(it)
    again = iter(train_dataset(seqs, **kw, **extra))
    again.set_state(state)
    got = next(again)
    for key in expected:
      np.testing.assert_array_equal(got[key], expected[key])


def test_a_source_without_enough_windows_for_its_quota_is_refused():
  seqs = _seqs((260,)) + _seqs((3000,), tag0=1)  # 6 windows in source 0
  with pytest.raises(ValueError, match="source 0 has 6 windows, fewer than its 8"):
    train_dataset(seqs, batch_size=16, seed=0, source_of=[0, 1], weights=[1.0, 1.0])


def test_sources_from_the_command_line_round_trip_and_replace_the_single_dataset():
  config = apply_overrides(
    default_config(),
    [
      "--config.data.sources=({'name': 'oxiod', 'format': 'oxiod', 'root': 'a'}, "
      "{'name': 'ridi', 'format': 'ridi', 'root': 'b', 'weight': 2, 'val_split': 'v.txt'})"
    ],
  )
  oxiod, ridi = config.data.datasets()
  assert oxiod == DataSource(name="oxiod", format="oxiod", root="a")
  assert ridi.weight == 2.0 and isinstance(ridi.weight, float) and ridi.val_split == "v.txt"
  assert from_dict(config.to_dict()).data.sources == config.data.sources
  # Without sources, the one dataset of format, root and splits, named by its format.
  (single,) = default_config().data.datasets()
  assert (single.name, single.format, single.root) == (
    "synthetic",
    "synthetic",
    "runs/data/synthetic",
  )


@pytest.mark.parametrize(
  "sources, message",
  [
    ("({'name': 'a', 'format': 'nope', 'root': 'r'},)", "expected one of"),
    ("({'name': 'a', 'format': 'oxiod', 'root': 'r', 'wieght': 1},)", "no field 'wieght'"),
    ("({'name': 'a', 'format': 'oxiod'},)", "root"),
    ("({'name': 'a', 'format': 'oxiod', 'root': 'r', 'weight': 0},)", "must be > 0"),
    (
      "({'name': 'a', 'format': 'oxiod', 'root': 'r'}, "
      "{'name': 'a', 'format': 'ridi', 'root': 'q'})",
      "names must differ",
    ),
    ("('oxiod',)", "expected a DataSource"),
    ("({'name': 'selection', 'format': 'oxiod', 'root': 'r'},)", "names the run's validation"),
  ],
)
def test_bad_sources_are_one_line_config_errors(sources, message):
  with pytest.raises(ConfigError, match=message):
    apply_overrides(default_config(), [f"--config.data.sources={sources}"])

"""grain pipelines: shuffled, augmented training batches and ordered evaluation batches.

Axis names and array aliases: `fdio_jax.array_types` (B = batch, this process's share). Inputs
are (B, T, 6) [gyro_world xyz rad/s, acc_world xyz m/s^2] in the attitude frame (z up); targets
(B, 2) m/s.

Training (`train_dataset`): a `grain.MapDataset` over the global (sequence, start) index, shuffled
per epoch by grain from the seed (``shuffle(seed).repeat(epochs)``: epoch e uses a permutation
derived from (seed, e)); each epoch's first ``steps * process_count * B`` shuffled windows are cut
into steps of ``process_count * B``, of which process p takes the p-th block of B (disjoint shards,
remainder dropped). A step is assembled in one vectorised gather (per-window Python work would cap
the throughput far below what a model consumes on CPU), with the step's randomness drawn from
(seed, step) for the whole global batch: every batch is a pure function of its index, so the
iterator's state is that index and restoring it restores the stream exactly, and the global batch
is the same whatever the number of processes.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import grain
import numpy as np
from scipy.spatial.transform import Rotation

from fdio_jax.data.frames import rotate_z
from fdio_jax.data.windows import (
  STRIDE,
  WINDOW,
  PreparedSequence,
  WindowGather,
  window_index,
  window_starts,
)

# TLIO's augmentation ranges in the ratio gyro : acc bias = 0.05 rad/s : 0.2 m/s^2.
_GYRO_PER_ACC_BIAS = 0.25


def _window_index(sequences: Sequence[PreparedSequence], window: int, stride: int) -> np.ndarray:
  """(W, 2) int64 rows (sequence index, start) of every window of every sequence, in order."""
  return window_index([window_starts(len(s.t), window=window, stride=stride) for s in sequences])


def steps_per_epoch(
  sequences: Sequence[PreparedSequence],
  *,
  batch_size: int,
  window: int = WINDOW,
  stride: int = STRIDE,
  process_count: int = 1,
) -> int:
  """Training steps per epoch: windows // (batch_size * process_count), remainder dropped."""
  return len(_window_index(sequences, window, stride)) // (batch_size * process_count)


class _TrainBatch:
  """Step index -> one augmented batch for this process (picklable for grain's worker processes)."""

  def __init__(
    self,
    sequences,
    index,
    order,
    *,
    batch_size,
    window,
    max_shift,
    rotate,
    bias_noise,
    gravity_tilt_noise,
    process_index,
    process_count,
    steps,
    seed,
  ):
    self.arrays = WindowGather.of(sequences)
    self.index = index
    self.order = order
    self.batch_size = batch_size
    self.window = window
    self.max_shift = max_shift
    self.rotate = rotate
    self.bias_noise = bias_noise
    self.gravity_tilt_noise = gravity_tilt_noise
    self.process_index = process_index
    self.process_count = process_count
    self.steps = steps
    self.seed = seed

  def __call__(self, step: int, _) -> dict[str, np.ndarray]:
    epoch, j = divmod(int(step), self.steps)
    b = self.batch_size
    first = epoch * len(self.index) + (j * self.process_count + self.process_index) * b
    rows = self.index[[self.order[k] for k in range(first, first + b)]]
    seq, start = rows[:, 0], rows[:, 1]
    # The step's randomness is drawn for the whole global batch (every process's rows) and this
    # process keeps its rows: the global batch is then the same for any number of processes.
    rng = np.random.default_rng([self.seed, int(step)])
    mine = slice(self.process_index * b, (self.process_index + 1) * b)
    draw = lambda sample, *shape: sample(size=(self.process_count * b,) + shape)[mine]
    if self.max_shift:
      # RoNIN's random shift, kept inside the sequence (s + window must index a sample).
      shift = draw(lambda size: rng.integers(-self.max_shift, self.max_shift + 1, size=size))
      start = np.clip(start + shift, 0, self.arrays.length[seq] - 1 - self.window)
    features = self.arrays.window_features(seq, start, self.window)
    targets = self.arrays.targets(seq, start, self.window)
    if self.rotate:
      # RoNIN's yaw augmentation: one angle per window applied to gyro xy, acc xy and the target.
      angle = draw(lambda size: rng.uniform(0.0, 2.0 * np.pi, size=size))
      f = features.reshape(b, self.window, 2, 3)
      f[..., :2] = rotate_z(f[..., :2], angle[:, None, None])
      targets = rotate_z(targets, angle).astype(np.float32)
    if self.gravity_tilt_noise:
      # TLIO's gravity perturbation: the whole window tilted about a random horizontal axis, as an
      # error of the attitude estimate would; the target stays (it is a horizontal displacement).
      heading = draw(lambda size: rng.uniform(0.0, 2.0 * np.pi, size=size))
      tilt = draw(lambda size: rng.uniform(0.0, self.gravity_tilt_noise, size=size))
      axis = np.stack([np.cos(heading), np.sin(heading), np.zeros(b)], axis=1)
      mats = Rotation.from_rotvec(axis * tilt[:, None]).as_matrix().astype(np.float32)
      f = features.reshape(b, self.window, 2, 3)
      features = np.einsum("bij,btkj->btki", mats, f).reshape(b, self.window, 6)
    if self.bias_noise:
      # TLIO's bias perturbation: a constant offset per window, acc U(+-bias_noise) m/s^2 and gyro
      # a quarter of it in rad/s.
      acc_bias = draw(lambda size: rng.uniform(-self.bias_noise, self.bias_noise, size=size), 1, 3)
      gyro_bias = _GYRO_PER_ACC_BIAS * draw(
        lambda size: rng.uniform(-self.bias_noise, self.bias_noise, size=size), 1, 3
      )
      features = features + np.concatenate([gyro_bias, acc_bias], axis=2).astype(np.float32)
    return {"features": np.ascontiguousarray(features, np.float32), "targets": targets}


def train_dataset(
  sequences: Sequence[PreparedSequence],
  *,
  batch_size: int,
  seed: int,
  window: int = WINDOW,
  stride: int = STRIDE,
  max_shift: int = 5,
  rotate: bool = True,
  bias_noise: float = 0.0,
  gravity_tilt_noise: float = 0.0,
  process_index: int = 0,
  process_count: int = 1,
  num_epochs: int | None = None,
  worker_count: int = 0,
) -> grain.IterDataset:
  """Shuffled, augmented training batches for this process (see the module docstring).

  Args:
    sequences: prepared sequences (200 Hz).
    batch_size: windows per batch on this process (global batch / process_count).
    seed: shuffling and augmentation seed; the same seed gives the same stream.
    window, stride: window length and start spacing in samples.
    max_shift: random shift of each start, uniform in [-max_shift, max_shift] samples.
    rotate: RoNIN's random rotation about z, U[0, 2 pi), of gyro xy, acc xy and target.
    bias_noise: TLIO-style constant bias per window: acc U(+-bias_noise) m/s^2, gyro
      U(+-bias_noise / 4) rad/s; 0 = off.
    gravity_tilt_noise: TLIO-style tilt of the window about a random horizontal axis by
      U(0, gravity_tilt_noise) rad; 0 = off.
    process_index, process_count: this JAX process and how many there are (disjoint shards).
    num_epochs: epochs before the iterator ends; None = forever.
    worker_count: grain worker processes (0 = assemble batches in this process).

  Returns:
    A `grain.IterDataset` of dicts {"features": (B, window, 6) float32, "targets": (B, 2) float32};
    its iterators have ``get_state``/``set_state`` and save with ``grain.checkpoint``.
  """
  if not 0 <= process_index < process_count:
    raise ValueError(f"process_index {process_index} outside [0, {process_count})")
  index = _window_index(sequences, window, stride)
  steps = steps_per_epoch(
    sequences, batch_size=batch_size, window=window, stride=stride, process_count=process_count
  )
  if steps == 0:
    raise ValueError(f"{len(index)} windows cannot fill one step of {process_count} x {batch_size}")
  order = grain.MapDataset.range(len(index)).shuffle(seed=seed).repeat(num_epochs)
  make = _TrainBatch(
    sequences,
    index,
    order,
    batch_size=batch_size,
    window=window,
    max_shift=max_shift,
    rotate=rotate,
    bias_noise=bias_noise,
    gravity_tilt_noise=gravity_tilt_noise,
    process_index=process_index,
    process_count=process_count,
    steps=steps,
    seed=seed,
  )
  step_ids = (
    grain.MapDataset.range(steps).repeat(None)
    if num_epochs is None
    else grain.MapDataset.range(steps * num_epochs)
  )
  # map_with_index sees the global step number, which is all a batch depends on.
  it = step_ids.map_with_index(make).to_iter_dataset()
  if worker_count > 0:
    it = it.mp_prefetch(grain.MultiprocessingOptions(num_workers=worker_count))
  return it


def eval_batches(
  sequences: Sequence[PreparedSequence],
  *,
  batch_size: int,
  window: int = WINDOW,
  stride: int = STRIDE,
) -> Iterator[dict[str, np.ndarray]]:
  """Every window of every sequence in order, no augmentation, fixed shapes.

  Yields dicts {"features": (B, window, 6) float32, "targets": (B, 2) float32 m/s,
  "mask": (B,) bool, "sequence": (B,) int32 index into sequences, "start": (B,) int32}; the last
  batch is zero-padded to B with mask False, so a jitted step never retraces.
  """
  index = _window_index(sequences, window, stride)
  arrays = WindowGather.of(sequences)
  for first in range(0, len(index), batch_size):
    rows = index[first : first + batch_size]
    n = len(rows)
    features = np.zeros((batch_size, window, 6), np.float32)
    targets = np.zeros((batch_size, 2), np.float32)
    features[:n] = arrays.window_features(rows[:, 0], rows[:, 1], window)
    targets[:n] = arrays.targets(rows[:, 0], rows[:, 1], window)
    pad = np.zeros((batch_size - n, 2), np.int64)
    rows = np.concatenate([rows, pad])
    yield {
      "features": features,
      "targets": targets,
      "mask": np.arange(batch_size) < n,
      "sequence": rows[:, 0].astype(np.int32),
      "start": rows[:, 1].astype(np.int32),
    }

"""grain pipelines: shuffled, augmented training batches and ordered evaluation batches.

Axis names and array aliases: `fdio_jax.array_types` (B = batch, this process's share; K =
windows of a segment; N = samples of a segment). Windows are (window, 6) [gyro_world xyz rad/s,
acc_world xyz m/s^2] in the attitude frame (z up); each window's target is its mean velocity, (2,)
m/s, by `fdio_jax.data.windows`'s index convention.

Training draws rows of a global index, each (sequence, first start s0) of a *segment*: K windows of
one sequence, window k starting at sample s0 + k * segment_stride (segment_stride 200: windows 1 s
apart at 200 Hz). Segments are whole: the starts s0 of a sequence run 0, segment_stride, ... while
the last window's target sample s0 + (K - 1) * segment_stride + window exists, and a sequence too
short for one contributes none. `train_dataset` yields them for the trajectory losses
(`fdio_jax.eval.trajectory_loss`) with segment_windows K; the window pipeline is the case K = 1
(segment_windows None), the starts spaced `stride`, its batches squeezed to (B, window, 6) windows
and (B, 2) targets.

The index is a `grain.MapDataset`, shuffled per epoch by grain from the seed
(``shuffle(seed).repeat(epochs)``: epoch e uses a permutation derived from (seed, e)); each epoch's
first ``steps * process_count * B`` shuffled rows are cut into steps of ``process_count * B``, of
which process p takes the p-th block of B (disjoint shards, remainder dropped). A step is assembled
in one vectorised gather of its B * K windows (per-window Python work would cap the throughput far
below what a model consumes on CPU), with the step's randomness drawn from (seed, step) for the
whole global batch: every batch is a pure function of its index, so the iterator's state is that
index and restoring it restores the stream exactly, and the global batch is the same whatever the
number of processes. The augmentation is drawn once per segment and applied to all its windows
alike (one shift of s0, one yaw, one tilt, one bias pair), so that the K windows stay one
consistent stretch of trajectory.

Several datasets train together as a *mixture* (`source_of`: the source of each sequence, with a
sampling weight per source): every global batch of G = process_count * B rows holds a fixed quota
of each source, G * weight / sum(weights) rounded by largest remainder (each source at least one
row), the sources' rows one block after the other. Each source runs through its own shuffled index
on its own: at global step g, source s (L_s rows, quota n_s) takes the rows
``j * n_s .. (j + 1) * n_s - 1`` of its permutation number g // (L_s // n_s), j = g % (L_s // n_s),
so a small source is seen more often than a large one at equal weights, and each pass of a source
drops its remainder as an epoch does. One epoch of a mixture is ``(sum of L_s) // G`` steps: as
many rows as the sources hold together. With one source this is the single index above, batch for
batch (source 0 keeps the run's seed; source s > 0 shuffles with a seed derived from (seed, s)).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import grain
import numpy as np
from scipy.spatial.transform import Rotation

from fdio_jax.data.record import GRAVITY, RATE_HZ
from fdio_jax.data.windows import (
  STRIDE,
  WINDOW,
  PreparedSequence,
  WindowGather,
  window_index,
  window_starts,
)
from fdio_jax.data.world_frame import rotate_z

# TLIO's augmentation ranges in the ratio gyro : acc bias = 0.05 rad/s : 0.2 m/s^2.
_GYRO_PER_ACC_BIAS = 0.25
# Gravity in the features' z-up frame (m/s^2): what the speed and gain augmentations keep.
_GRAVITY_UP = np.array([0.0, 0.0, GRAVITY])


def segment_samples(segment_windows: int, segment_stride: int, window: int = WINDOW) -> int:
  """Samples a segment covers, N = (K - 1) * segment_stride + window + 1.

  From its first sample through its last window's target sample: the length of a segment batch's
  "t".
  """
  return _segment_span(segment_windows, segment_stride, window) + 1


def _segment_span(segment_windows: int, segment_stride: int, window: int) -> int:
  """Samples from a segment's first sample to its last window's target sample, exclusive of it."""
  return (segment_windows - 1) * segment_stride + window


def _segment_index(
  sequences: Sequence[PreparedSequence], segment_windows: int, segment_stride: int, window: int
) -> np.ndarray:
  """(S, 2) int64 rows (sequence index, first start s0) of every whole segment, in order.

  With segment_windows 1 these are the rows (sequence index, start) of every window, spaced
  segment_stride: a segment is a window of `_segment_span` samples as far as its starts go.
  """
  if segment_windows < 1 or segment_stride < 1:
    raise ValueError(
      f"segment_windows and segment_stride must be >= 1, got {segment_windows}, {segment_stride}"
    )
  span = _segment_span(segment_windows, segment_stride, window)
  return window_index(
    [window_starts(len(s.t), window=span, stride=segment_stride) for s in sequences]
  )


def steps_per_epoch(
  sequences: Sequence[PreparedSequence],
  *,
  batch_size: int,
  window: int = WINDOW,
  stride: int = STRIDE,
  segment_windows: int | None = None,
  process_count: int = 1,
) -> int:
  """Training steps per epoch of `train_dataset`: its rows // (batch_size * process_count).

  The rows are the windows (segment_windows None) or the whole segments of segment_windows
  windows, starts spaced stride samples; an epoch's remainder is dropped.
  """
  index = _segment_index(sequences, segment_windows or 1, stride, window)
  return len(index) // (batch_size * process_count)


class _TrainBatch:
  """Step index -> one augmented batch of B segments of K windows for this process.

  Picklable for grain's worker processes. Returns {"features": (B, K, window, 6) float32,
  "targets": (B, K, 2) float32 m/s, "t": (B, N) float32 s, "num_windows": (B,) int32}, or with
  `squeeze` (the window pipeline, K = 1) {"features": (B, window, 6), "targets": (B, 2)}.
  """

  def __init__(
    self,
    sequences,
    sources,
    *,
    batch_size,
    segment_windows,
    segment_stride,
    window,
    max_shift,
    rotate,
    bias_noise,
    gravity_tilt_noise,
    speed_warp,
    acc_gain,
    process_index,
    process_count,
    seed,
    squeeze,
  ):
    if squeeze and segment_windows != 1:
      raise ValueError(f"only single-window segments squeeze, got {segment_windows} windows")
    self.arrays = WindowGather.of(sequences)
    self.sources = sources
    self.batch_size = batch_size
    self.segment_windows = segment_windows
    self.window = window
    self.span = _segment_span(segment_windows, segment_stride, window)
    # (K,) sample offsets of the windows' starts from the segment's s0.
    self.window_offsets = segment_stride * np.arange(segment_windows, dtype=np.int64)
    self.max_shift = max_shift
    self.rotate = rotate
    self.bias_noise = bias_noise
    self.gravity_tilt_noise = gravity_tilt_noise
    if tuple(speed_warp) != (1.0, 1.0) and not squeeze:
      raise ValueError("speed_warp applies to single windows, not to segments")
    self.speed_warp = tuple(speed_warp)
    self.acc_gain = tuple(acc_gain)
    self.process_index = process_index
    self.process_count = process_count
    self.seed = seed
    self.squeeze = squeeze

  def _warped(self, seq, start, speed):
    """(B, 1, window, 6) features and (B, 1, 2) targets of windows walked `speed` times faster.

    Window i covers window * speed[i] source samples from start[i] (moved earlier where that
    runs past its sequence's end), resampled linearly onto `window` samples: the same walk
    played speed times faster, so the gyro reads speed x, the motion's share of the specific
    force speed^2 x (gravity kept) and the target, the mean velocity over the window, speed x.
    """
    w = self.window
    length = self.arrays.length[seq]
    speed = np.minimum(speed, (length - 2) / w)
    span = w * speed
    start = np.clip(start, 0, length - 2 - np.ceil(span).astype(np.int64))
    pos = start[:, None] + np.arange(w)[None] * speed[:, None]  # fractional samples
    lo = np.floor(pos).astype(np.int64)
    frac = (pos - lo)[..., None]
    rows = self.arrays.offset[seq][:, None] + lo
    f = self.arrays.features[rows] * (1.0 - frac) + self.arrays.features[rows + 1] * frac
    f[..., :3] *= speed[:, None, None]
    f[..., 3:] = _GRAVITY_UP + speed[:, None, None] ** 2 * (f[..., 3:] - _GRAVITY_UP)
    first = self.arrays.offset[seq] + start
    end = first + span
    end_lo = np.floor(end).astype(np.int64)
    end_frac = (end - end_lo)[:, None]
    p_end = (
      self.arrays.position[end_lo] * (1.0 - end_frac) + self.arrays.position[end_lo + 1] * end_frac
    )
    t = self.arrays.t
    t_end = t[end_lo] * (1.0 - end_frac[:, 0]) + t[end_lo + 1] * end_frac[:, 0]
    v = speed[:, None] * (p_end - self.arrays.position[first]) / (t_end - t[first])[:, None]
    return f.astype(np.float32)[:, None], v.astype(np.float32)[:, None]

  def __call__(self, step: int, _) -> dict[str, np.ndarray]:
    b, k, w = self.batch_size, self.segment_windows, self.window
    lo = self.process_index * b
    rows = np.concatenate([source.rows(int(step), lo, lo + b) for source in self.sources])
    seq, start = rows[:, 0], rows[:, 1]
    # The step's randomness is drawn for the whole global batch (every process's rows) and this
    # process keeps its rows: the global batch is then the same for any number of processes. Every
    # draw is one per segment, shared by its K windows.
    rng = np.random.default_rng([self.seed, int(step)])
    mine = slice(self.process_index * b, (self.process_index + 1) * b)
    draw = lambda sample, *shape: sample(size=(self.process_count * b,) + shape)[mine]
    if self.max_shift:
      # RoNIN's random shift of the segment's start, kept inside the sequence (the last window's
      # s + window must index a sample).
      shift = draw(lambda size: rng.integers(-self.max_shift, self.max_shift + 1, size=size))
      start = np.clip(start + shift, 0, self.arrays.length[seq] - 1 - self.span)
    if self.speed_warp != (1.0, 1.0):
      speed = draw(lambda size: rng.uniform(*self.speed_warp, size=size))
      features, targets = self._warped(seq, start, speed)
    else:
      # One gather of the B * K windows, segment after segment.
      starts = (start[:, None] + self.window_offsets).reshape(-1)
      seqs = np.repeat(seq, k)
      features = self.arrays.window_features(seqs, starts, w).reshape(b, k, w, 6)
      targets = self.arrays.targets(seqs, starts, w).reshape(b, k, 2)
    if self.acc_gain != (1.0, 1.0):
      # The phone's shaking at a given speed differs with how it is held: the motion's share of
      # the specific force scaled by one gain per row, gravity and the target kept.
      gain = draw(lambda size: rng.uniform(*self.acc_gain, size=size))
      acc = features[..., 3:]
      features[..., 3:] = _GRAVITY_UP + gain[:, None, None, None] * (acc - _GRAVITY_UP)
    if self.rotate:
      # RoNIN's yaw augmentation: one angle per segment applied to gyro xy, acc xy and the targets.
      angle = draw(lambda size: rng.uniform(0.0, 2.0 * np.pi, size=size))
      f = features.reshape(b, k, w, 2, 3)
      f[..., :2] = rotate_z(f[..., :2], angle[:, None, None, None])
      targets = rotate_z(targets, angle[:, None]).astype(np.float32)
    if self.gravity_tilt_noise:
      # TLIO's gravity perturbation: the whole segment tilted about a random horizontal axis, as an
      # error of the attitude estimate would; the targets stay (they are horizontal displacements).
      heading = draw(lambda size: rng.uniform(0.0, 2.0 * np.pi, size=size))
      tilt = draw(lambda size: rng.uniform(0.0, self.gravity_tilt_noise, size=size))
      axis = np.stack([np.cos(heading), np.sin(heading), np.zeros(b)], axis=1)
      mats = Rotation.from_rotvec(axis * tilt[:, None]).as_matrix().astype(np.float32)
      f = features.reshape(b, k * w, 2, 3)
      features = np.einsum("bij,btkj->btki", mats, f).reshape(b, k, w, 6)
    if self.bias_noise:
      # TLIO's bias perturbation: a constant offset per segment, acc U(+-bias_noise) m/s^2 and gyro
      # a quarter of it in rad/s.
      acc_bias = draw(lambda size: rng.uniform(-self.bias_noise, self.bias_noise, size=size), 1, 3)
      gyro_bias = _GYRO_PER_ACC_BIAS * draw(
        lambda size: rng.uniform(-self.bias_noise, self.bias_noise, size=size), 1, 3
      )
      bias = np.concatenate([gyro_bias, acc_bias], axis=2).astype(np.float32)
      features = features + bias[:, None]
    features = np.ascontiguousarray(features, np.float32)
    if self.squeeze:
      return {"features": features[:, 0], "targets": np.ascontiguousarray(targets[:, 0])}
    # The samples s0 .. s0 + span the trajectory losses integrate over, relative to s0 (in float64:
    # the absolute times would lose the 5 ms steps in float32 after a few hours).
    rows = (self.arrays.offset[seq] + start)[:, None] + np.arange(self.span + 1)
    t = self.arrays.t[rows]
    return {
      "features": features,
      "targets": targets,
      "t": (t - t[:, :1]).astype(np.float32),
      "num_windows": np.full(b, k, np.int32),
    }


class _Source:
  """One source of a mixture: its rows of the global index, its shuffled order and its quota.

  ``rows(step, lo, hi)`` gives the rows (sequence, start) this source puts at positions lo .. hi - 1
  of the global batch of `step` (its block is positions ``first .. first + quota - 1``): row i of
  its block is its order's element ``(step // pass_steps) * L + (step % pass_steps) * quota +
  i``, L = len(index), pass_steps = L // quota (the module docstring).
  """

  def __init__(self, index: np.ndarray, order, quota: int, first: int):
    self.index, self.order, self.quota, self.first = index, order, quota, first
    self.pass_steps = len(index) // quota

  def rows(self, step: int, lo: int, hi: int) -> np.ndarray:
    a, b = max(lo, self.first) - self.first, min(hi, self.first + self.quota) - self.first
    if a >= b:
      return np.zeros((0, 2), np.int64)
    epoch, j = divmod(step, self.pass_steps)
    base = epoch * len(self.index) + j * self.quota
    return self.index[[self.order[i] for i in range(base + a, base + b)]]


def mixture_quotas(weights: Sequence[float], global_batch: int) -> list[int]:
  """Rows of each source in a global batch: global_batch * w / sum(w), by largest remainder.

  Ties go to the earlier source, so that the quotas sum to global_batch.

  Raises:
    ValueError: a weight is not > 0, or a source's quota would be 0 rows.
  """
  w = np.asarray(weights, np.float64)
  if not len(w) or (w <= 0).any() or not np.isfinite(w).all():
    raise ValueError(f"source weights must be finite and > 0, got {list(weights)}")
  exact = global_batch * w / w.sum()
  quotas = np.floor(exact).astype(np.int64)
  for i in np.argsort(-(exact - quotas), kind="stable")[: global_batch - int(quotas.sum())]:
    quotas[i] += 1
  if (quotas == 0).any():
    i = int(np.argmin(quotas))
    raise ValueError(
      f"source {i}'s weight {w[i]:g} of {w.sum():g} gives it no row of a global batch of "
      f"{global_batch}: raise its weight or the batch size"
    )
  return [int(q) for q in quotas]


def _source_seed(seed: int, source: int) -> int:
  """The shuffling seed of a source: the run's seed for source 0, one derived for the others.

  Source 0 keeps the run's seed (one source is then the plain pipeline); the others shuffle with a
  seed derived from (seed, source), so that no two sources share a permutation.
  """
  if source == 0:
    return seed
  return int(np.random.SeedSequence([seed, source]).generate_state(1)[0])


def _source_rows(
  index: np.ndarray, source_of: Sequence[int] | None, num_sequences: int
) -> list[np.ndarray]:
  """The rows of index (sequence, start) of each source, sources numbered 0 .. max(source_of)."""
  if source_of is None:
    return [index]
  source_of = np.asarray(source_of, np.int64)
  if source_of.shape != (num_sequences,) or (source_of < 0).any():
    raise ValueError(
      f"source_of must give a source >= 0 for each of the {num_sequences} sequences, got "
      f"shape {source_of.shape}"
    )
  of_row = source_of[index[:, 0]]
  rows = [index[of_row == s] for s in range(int(source_of.max()) + 1)]
  empty = [s for s, r in enumerate(rows) if not len(r)]
  if empty:
    raise ValueError(f"source {empty[0]} has no whole window or segment")
  return rows


def _check_process(process_index: int, process_count: int) -> None:
  if not 0 <= process_index < process_count:
    raise ValueError(f"process_index {process_index} outside [0, {process_count})")


def train_dataset(
  sequences: Sequence[PreparedSequence],
  *,
  batch_size: int,
  seed: int,
  window: int = WINDOW,
  stride: int = STRIDE,
  segment_windows: int | None = None,
  max_shift: int = 5,
  rotate: bool = True,
  bias_noise: float = 0.0,
  gravity_tilt_noise: float = 0.0,
  speed_warp: tuple[float, float] = (1.0, 1.0),
  acc_gain: tuple[float, float] = (1.0, 1.0),
  source_of: Sequence[int] | None = None,
  weights: Sequence[float] | None = None,
  process_index: int = 0,
  process_count: int = 1,
  num_epochs: int | None = None,
  worker_count: int = 0,
) -> grain.IterDataset:
  """Shuffled, augmented training batches of windows or segments for this process.

  With segment_windows None, batches of single windows, their starts spaced stride (the
  velocity-regression pipeline). With segment_windows K, batches of segments for the trajectory
  losses: K consecutive windows of one sequence, window k starting at sample s0 + k * stride, the
  segment starts s0 on a grid spaced stride from 0 as long as the whole segment fits (sequences
  too short for one contribute none). Every random draw is one per row (window or segment), applied
  identically to a segment's K windows. Sharding, shuffling and mixtures: the module docstring.

  Args:
    sequences: prepared sequences (200 Hz).
    batch_size: rows (windows or segments) per batch on this process (global batch /
      process_count).
    seed: shuffling and augmentation seed; the same seed gives the same stream.
    window: window length in samples.
    stride: samples between consecutive window starts, or with segments between consecutive
      segment starts s0 and between the windows of a segment (200: windows 1 s apart).
    segment_windows: K, windows per segment (>= 1), or None for single windows.
    max_shift: random shift of each row's start, uniform in [-max_shift, max_shift] samples,
      clipped so that the row stays inside its sequence.
    rotate: RoNIN's random rotation about z, U[0, 2 pi), one per row, of gyro xy, acc xy and the
      target(s).
    bias_noise: TLIO-style constant bias per row: acc U(+-bias_noise) m/s^2, gyro
      U(+-bias_noise / 4) rad/s; 0 = off.
    gravity_tilt_noise: TLIO-style tilt of the row about a random horizontal axis by
      U(0, gravity_tilt_noise) rad; 0 = off.
    speed_warp: (lo, hi): each window the walk played k ~ U(lo, hi) times faster
      (`_TrainBatch._warped`: gyro x k, the specific force's motion x k^2, the target x k);
      single windows only; (1, 1) = off.
    acc_gain: (lo, hi): the specific force's motion (less gravity, (0, 0, 9.81) m/s^2 in the
      z-up frame) scaled by g ~ U(lo, hi) per row, the target kept; (1, 1) = off.
    source_of, weights: a mixture of datasets (the module docstring): the source (0, 1, ...) of
      each sequence, (S,) ints, and one sampling weight > 0 per source; None: one source.
    process_index, process_count: this JAX process and how many there are (disjoint shards).
    num_epochs: epochs before the iterator ends; None = forever.
    worker_count: grain worker processes (0 = assemble batches in this process).

  Returns:
    A `grain.IterDataset` of dicts; its iterators have ``get_state``/``set_state`` and save with
    ``grain.checkpoint``. Single windows: {"features": (B, window, 6) float32, "targets": (B, 2)
    float32 m/s}. Segments, N = (K - 1) * stride + window + 1 (`segment_samples`):
    - "features": (B, K, window, 6) float32 [gyro_world xyz rad/s, acc_world xyz m/s^2], the
      attitude frame (z up) after the segment's augmentation;
    - "targets": (B, K, 2) float32 m/s, each window's mean velocity (pos[s + window] - pos[s]) /
      (t[s + window] - t[s]) in the features' frame (rotated with them);
    - "t": (B, N) float32 s, the segment's samples s0 .. s0 + N - 1, relative to its first
      (t[s0 + i] - t[s0], computed in float64);
    - "num_windows": (B,) int32, K for every segment (segments are whole; the trajectory losses
      accept padded ones).

  Raises:
    ValueError: if no sequence holds one whole segment (the message says how long one is), the
      rows cannot fill one step, a source cannot fill its quota, or process_index is outside
      [0, process_count).
  """
  _check_process(process_index, process_count)
  k = segment_windows or 1
  index = _segment_index(sequences, k, stride, window)
  what = "windows" if segment_windows is None else "segments"
  if segment_windows is not None and not len(index):
    need = segment_samples(segment_windows, stride, window)
    longest = max((len(s.t) for s in sequences), default=0)
    raise ValueError(
      f"no sequence holds one segment of {segment_windows} windows of {window} samples spaced "
      f"{stride}: a segment needs {need} samples ({need / RATE_HZ:.2f} s at 200 Hz), "
      f"the longest sequence has {longest} ({longest / RATE_HZ:.2f} s)"
    )
  global_batch = batch_size * process_count
  steps = len(index) // global_batch
  if steps == 0:
    raise ValueError(f"{len(index)} {what} cannot fill one step of {process_count} x {batch_size}")
  source_rows = _source_rows(index, source_of, len(sequences))
  weights = [1.0] * len(source_rows) if weights is None else list(weights)
  if len(weights) != len(source_rows):
    raise ValueError(f"{len(weights)} weights for {len(source_rows)} sources")
  sources, first = [], 0
  for s, (rows, quota) in enumerate(zip(source_rows, mixture_quotas(weights, global_batch))):
    if len(rows) < quota:
      raise ValueError(
        f"source {s} has {len(rows)} {what}, fewer than its {quota} rows of each global batch"
      )
    order = grain.MapDataset.range(len(rows)).shuffle(seed=_source_seed(seed, s)).repeat(None)
    sources.append(_Source(rows, order, quota, first))
    first += quota
  make = _TrainBatch(
    sequences,
    sources,
    batch_size=batch_size,
    segment_windows=k,
    segment_stride=stride,
    window=window,
    max_shift=max_shift,
    rotate=rotate,
    bias_noise=bias_noise,
    gravity_tilt_noise=gravity_tilt_noise,
    speed_warp=speed_warp,
    acc_gain=acc_gain,
    process_index=process_index,
    process_count=process_count,
    seed=seed,
    squeeze=segment_windows is None,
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
  index = _segment_index(sequences, 1, stride, window)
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

"""Evaluation of a split: batched jitted calls vs a per-sequence NumPy loop doing the same work.

Work per sequence, in both: place the window velocities at the windows' middle samples, interpolate
them linearly to the 200 Hz timestamps, integrate with the trapezoid rule, place the trajectory
under the three alignments (start: rotated once by a start yaw from the reference's start; rigid:
Umeyama rotation + translation onto the reference; frame: from the start of a second track in the
features' frame), and for each: ATE (RoNIN convention and vector norm), RTE over 1 minute (both
conventions, RoNIN's rule for short sequences), PDE and the path length. The NumPy loop is the
natural vectorised-per-sequence code (np.interp, np.cumsum, slicing); its results are checked
against the batched call before timing. The batched side evaluates the split as a few padded batches
of sequences of similar length (`length_buckets`, as `evaluate_sequences` does). Synthetic walks
stand in for a test split (the cost does not depend on where the numbers came from). Compilation is
timed on its own; then the median of repeats.

  python benchmarks/bench_eval.py [--sequences 100] [--minutes-min 2] [--minutes-max 10] \
      [--repeats 7] [--buckets 4]
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import numpy as np
from timing import cpu_name, median_time

from fdio_jax.eval.batch import evaluate_batch, length_buckets, pad_batch

RATE_HZ, WINDOW, STRIDE, RTE_DELTA = 200.0, 200, 10, 12000


def _rotate(xy: np.ndarray, angle) -> np.ndarray:
  c, s = np.cos(angle), np.sin(angle)
  return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], -1)


def _split(count: int, minutes_min: float, minutes_max: float, seed: int = 0):
  """Sequences of random length, each a walk in a reference frame and in the features' frame.

  Each: (t (N,) s, starts (W,), vel (W, 2) m/s in the features' frame, reference (N, 2) m,
  frame (N, 2) m: the walk in the features' frame, start yaw rad).
  """
  rng = np.random.default_rng(seed)
  seqs = []
  for n in rng.integers(int(minutes_min * 60 * RATE_HZ), int(minutes_max * 60 * RATE_HZ), count):
    t = np.arange(n) / RATE_HZ + rng.uniform(-0.2, 0.2, n) / RATE_HZ
    t -= t[0]
    heading = np.cumsum(rng.normal(0.0, 0.01, n))
    ref = np.cumsum(np.stack([np.cos(heading), np.sin(heading)], -1), axis=0) / RATE_HZ
    yaw0 = rng.uniform(-np.pi, np.pi)
    # The features' frame: start_yaw away from the reference, drifting at up to 1 deg/s.
    yaw = yaw0 + np.radians(rng.uniform(-1.0, 1.0)) * t
    frame = np.concatenate(
      [np.zeros((1, 2)), np.cumsum(_rotate(np.diff(ref, axis=0), -yaw[1:]), axis=0)]
    )
    starts = np.arange(0, n - WINDOW, STRIDE)
    vel = (frame[starts + WINDOW] - frame[starts]) / (t[starts + WINDOW] - t[starts])[:, None]
    vel += rng.normal(0.0, 0.1, vel.shape)
    seqs.append(
      (
        t.astype(np.float32),
        starts,
        vel.astype(np.float32),
        ref.astype(np.float32),
        frame.astype(np.float32),
        np.float32(yaw0),
      )
    )
  return seqs


def _numpy_metrics(est, gt) -> dict[str, float]:
  err = est - gt
  n = len(gt)
  d, scale = (n - 1, RTE_DELTA / n) if n <= RTE_DELTA else (RTE_DELTA, 1.0)
  rel = (est[d:] - est[:-d]) - (gt[d:] - gt[:-d])
  length = np.sum(np.linalg.norm(np.diff(gt, axis=0), axis=-1))
  return {
    "ate_ronin": np.sqrt(np.mean(err**2)),
    "ate_norm": np.sqrt(np.mean(np.sum(err**2, -1))),
    "rte_ronin": np.sqrt(np.mean(rel**2)) * scale,
    "rte_norm": np.sqrt(np.mean(np.sum(rel**2, -1))) * scale,
    "pde": np.linalg.norm(err[-1]) / length,
    "length_m": length,
  }


def numpy_one_sequence(t, starts, vel, ref, frame, yaw0) -> dict[str, dict[str, float]]:
  """`evaluate_batch`'s reconstruction, alignments and metrics for one sequence, in NumPy."""
  centre = t[starts + WINDOW // 2]  # the middle sample of each window's target interval
  u = np.stack([np.interp(t, centre, vel[:, a]) for a in range(2)], axis=-1)
  steps = 0.5 * (u[1:] + u[:-1]) * np.diff(t)[:, None]
  est = np.concatenate([np.zeros((1, 2), u.dtype), np.cumsum(steps, axis=0)])
  # Rigid Umeyama in the plane: rotation angle from the centred cross and dot sums.
  ec, gc = est - est.mean(0), ref - ref.mean(0)
  angle = np.arctan2(np.sum(ec[:, 0] * gc[:, 1] - ec[:, 1] * gc[:, 0]), np.sum(ec * gc))
  return {
    "start": _numpy_metrics(ref[0] + _rotate(est, yaw0), ref),
    "rigid": _numpy_metrics(_rotate(ec, angle) + ref.mean(0), ref),
    "frame": _numpy_metrics(frame[0] + est, frame),
  }


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--sequences", type=int, default=100)
  parser.add_argument("--minutes-min", type=float, default=2.0)
  parser.add_argument("--minutes-max", type=float, default=10.0)
  parser.add_argument("--repeats", type=int, default=7)
  parser.add_argument(
    "--buckets",
    type=int,
    default=4,
    help="batches of sequences of similar length (1: one padded batch)",
  )
  args = parser.parse_args()
  seqs = _split(args.sequences, args.minutes_min, args.minutes_max)
  groups = length_buckets([len(s[0]) for s in seqs], args.buckets)
  batches = []
  for group in groups:
    # Padded to a multiple of the stride, as evaluate_sequences does (its multiple is 5120).
    t, num_samples = pad_batch([seqs[b][0] for b in group], multiple=STRIDE)
    vel, num_windows = pad_batch([seqs[b][2] for b in group])
    ref, _ = pad_batch([seqs[b][3] for b in group], multiple=STRIDE)
    frame, _ = pad_batch([seqs[b][4] for b in group], multiple=STRIDE)
    yaw0 = np.array([seqs[b][5] for b in group])
    batches.append(
      [jax.device_put(a) for a in (vel, t, num_windows, ref, num_samples, frame, yaw0)]
    )

  def batched():
    # Dispatch is asynchronous: the buckets' calls queue up, one wait at the end.
    return jax.block_until_ready(
      [
        evaluate_batch(vel, t, nw, ref, ns, frame=frame, start_yaw=yaw0, rte_delta=RTE_DELTA)
        for vel, t, nw, ref, ns, frame, yaw0 in batches
      ]
    )

  def loop():
    return [numpy_one_sequence(*s) for s in seqs]

  start = time.perf_counter()
  results = batched()
  compile_s = time.perf_counter() - start
  reference = loop()
  for alignment, keys in reference[0].items():
    for key in keys:
      value = np.zeros(len(seqs))
      for group, (_, _, metrics) in zip(groups, results):
        value[group] = np.asarray(metrics[alignment][key])
      np.testing.assert_allclose(
        value, [r[alignment][key] for r in reference], rtol=2e-3, err_msg=f"{alignment} {key}"
      )
  jax_s = median_time(batched, args.repeats)
  numpy_s = median_time(loop, args.repeats)
  samples = sum(int(b[4].sum()) for b in batches)
  padded = sum(b[1].size for b in batches)
  shapes = ", ".join(f"{b[1].shape[0]} x {b[1].shape[1]:,}" for b in batches)
  print(
    f"machine: {cpu_name()}, load average "
    f"{os.getloadavg()[0]:.1f}; jax {jax.__version__} on {jax.devices()[0].platform}, "
    f"numpy {np.__version__}"
  )
  print(
    f"split: {len(seqs)} sequences, {samples / RATE_HZ / 3600:.1f} h at 200 Hz "
    f"({samples:,} samples), in {len(batches)} length buckets padded to {shapes} "
    f"({100 * (1 - samples / padded):.0f} % padding)"
  )
  print(
    f"batched JAX (integration, 3 alignments + metrics, two jitted calls per bucket): first call "
    f"{compile_s:.2f} s "
    f"(compilation), median {1e3 * jax_s:.1f} ms"
  )
  print(f"per-sequence NumPy loop, same work: median {1e3 * numpy_s:.1f} ms")
  print(f"speed-up: {numpy_s / jax_s:.1f}x (median of {args.repeats} repeats each)")


if __name__ == "__main__":
  main()

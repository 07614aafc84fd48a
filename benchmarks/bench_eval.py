"""Evaluation of a split: batched jitted calls vs a per-sequence NumPy loop doing the same work.

Work per sequence, in both: place the window velocities at the windows' middle samples, interpolate them
linearly to the 200 Hz timestamps, integrate with the trapezoid rule from the true start, then ATE
(RoNIN convention, vector norm, and after rigid Umeyama alignment), RTE over 1 minute (both
conventions, RoNIN's rule for short sequences), PDE and the path length. The NumPy loop is the
natural vectorised-per-sequence code (np.interp, np.cumsum, slicing); its results are checked against
the batched call before timing. The batched side evaluates the split as a few padded batches of
sequences of similar length (`length_buckets`, as `evaluate_sequences` does). Synthetic walks stand
in for a test split (the cost does not depend on where the numbers came from). Compilation is timed on its own; then the median of repeats.

  python benchmarks/bench_eval.py [--sequences 100] [--minutes-min 2] [--minutes-max 10] \
      [--repeats 7] [--buckets 4]
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from timing import cpu_name, median_time

from fdio_jax.eval import evaluate_batch, length_buckets, pad_batch

RATE_HZ, WINDOW, STRIDE, RTE_DELTA = 200.0, 200, 10, 12000


def _split(count: int, minutes_min: float, minutes_max: float, seed: int = 0):
  """Sequences of random length: (t (N,) s, starts (W,), vel (W, 2) m/s, gt (N, 2) m)."""
  rng = np.random.default_rng(seed)
  seqs = []
  for n in rng.integers(int(minutes_min * 60 * RATE_HZ), int(minutes_max * 60 * RATE_HZ), count):
    t = np.arange(n) / RATE_HZ + rng.uniform(-0.2, 0.2, n) / RATE_HZ
    t -= t[0]
    heading = np.cumsum(rng.normal(0.0, 0.01, n))
    gt = np.cumsum(np.stack([np.cos(heading), np.sin(heading)], -1), axis=0) / RATE_HZ
    starts = np.arange(0, n - WINDOW, STRIDE)
    vel = (gt[starts + WINDOW] - gt[starts]) / (t[starts + WINDOW] - t[starts])[:, None]
    vel += rng.normal(0.0, 0.1, vel.shape)
    seqs.append((t.astype(np.float32), starts, vel.astype(np.float32), gt.astype(np.float32)))
  return seqs


def numpy_one_sequence(t, starts, vel, gt) -> dict[str, float]:
  """The same reconstruction and metrics as `evaluate_batch`, for one sequence, in NumPy."""
  centre = t[starts + WINDOW // 2]  # the middle sample of each (even) window
  u = np.stack([np.interp(t, centre, vel[:, a]) for a in range(2)], axis=-1)
  steps = 0.5 * (u[1:] + u[:-1]) * np.diff(t)[:, None]
  est = gt[0] + np.concatenate([np.zeros((1, 2), u.dtype), np.cumsum(steps, axis=0)])
  err = est - gt
  n = len(t)
  # Rigid Umeyama in the plane: rotation angle from the centred cross and dot sums.
  ec, gc = est - est.mean(0), gt - gt.mean(0)
  angle = np.arctan2(np.sum(ec[:, 0] * gc[:, 1] - ec[:, 1] * gc[:, 0]), np.sum(ec * gc))
  rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
  aligned = ec @ rot.T + gt.mean(0) - gt
  d, scale = (n - 1, RTE_DELTA / n) if n <= RTE_DELTA else (RTE_DELTA, 1.0)
  rel = (est[d:] - est[:-d]) - (gt[d:] - gt[:-d])
  length = np.sum(np.linalg.norm(np.diff(gt, axis=0), axis=-1))
  return {
      "ate_ronin": np.sqrt(np.mean(err**2)),
      "ate_norm": np.sqrt(np.mean(np.sum(err**2, -1))),
      "ate_umeyama_norm": np.sqrt(np.mean(np.sum(aligned**2, -1))),
      "rte_ronin": np.sqrt(np.mean(rel**2)) * scale,
      "rte_norm": np.sqrt(np.mean(np.sum(rel**2, -1))) * scale,
      "pde": np.linalg.norm(err[-1]) / length,
      "length_m": length,
  }


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--sequences", type=int, default=100)
  parser.add_argument("--minutes-min", type=float, default=2.0)
  parser.add_argument("--minutes-max", type=float, default=10.0)
  parser.add_argument("--repeats", type=int, default=7)
  parser.add_argument("--buckets", type=int, default=4,
                      help="batches of sequences of similar length (1: one padded batch)")
  args = parser.parse_args()
  seqs = _split(args.sequences, args.minutes_min, args.minutes_max)
  groups = length_buckets([len(s[0]) for s in seqs], args.buckets)
  batches = []
  for group in groups:
    # Padded to a multiple of the stride, as evaluate_sequences does (its multiple is 5120).
    t, num_samples = pad_batch([seqs[b][0] for b in group], multiple=STRIDE)
    vel, num_windows = pad_batch([seqs[b][2] for b in group])
    gt, _ = pad_batch([seqs[b][3] for b in group], multiple=STRIDE)
    batches.append([jax.device_put(a) for a in (vel, t, num_windows, gt, num_samples)])

  def batched():
    # Dispatch is asynchronous: the buckets' calls queue up, one wait at the end.
    return jax.block_until_ready([evaluate_batch(*b, rte_delta=RTE_DELTA) for b in batches])

  def loop():
    return [numpy_one_sequence(*s) for s in seqs]

  start = time.perf_counter()
  results = batched()
  compile_s = time.perf_counter() - start
  reference = loop()
  for key in reference[0]:
    value = np.zeros(len(seqs))
    for group, (_, metrics) in zip(groups, results):
      value[group] = np.asarray(metrics[key])
    np.testing.assert_allclose(value, [r[key] for r in reference], rtol=2e-3, err_msg=key)
  jax_s = median_time(batched, args.repeats)
  numpy_s = median_time(loop, args.repeats)
  samples = sum(int(b[4].sum()) for b in batches)
  padded = sum(b[1].size for b in batches)
  shapes = ", ".join(f"{b[1].shape[0]} x {b[1].shape[1]:,}" for b in batches)
  print(f"machine: {cpu_name()}, load average "
        f"{os.getloadavg()[0]:.1f}; jax {jax.__version__} on {jax.devices()[0].platform}, "
        f"numpy {np.__version__}")
  print(f"split: {len(seqs)} sequences, {samples / RATE_HZ / 3600:.1f} h at 200 Hz "
        f"({samples:,} samples), in {len(batches)} length buckets padded to {shapes} "
        f"({100 * (1 - samples / padded):.0f} % padding)")
  print(f"batched JAX (integration + metrics, two jitted calls per bucket): first call "
        f"{compile_s:.2f} s "
        f"(compilation), median {1e3 * jax_s:.1f} ms")
  print(f"per-sequence NumPy loop, same work: median {1e3 * numpy_s:.1f} ms")
  print(f"speed-up: {numpy_s / jax_s:.1f}x (median of {args.repeats} repeats each)")


if __name__ == "__main__":
  main()

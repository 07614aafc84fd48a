"""Training-pipeline throughput: windows/s of `train_dataset` batches on this machine.

Synthetic sequences in memory (the pipeline's cost does not depend on where they came from), full
augmentation (shift and yaw rotation). Warms up, then reports the median of repeated timings.

  python benchmarks/bench_pipeline.py [--batch-size 128] [--steps 200] [--repeats 5]
"""

from __future__ import annotations

import argparse
import platform

import numpy as np
from timing import cpu_name, median_time

from fdio_jax.data import PreparedSequence
from fdio_jax.data.pipeline import train_dataset


def _sequences(count: int, minutes: float) -> list[PreparedSequence]:
  rng = np.random.default_rng(0)
  n = int(minutes * 60 * 200)
  t = np.arange(n) / 200.0
  return [
    PreparedSequence(
      name=f"s{i}",
      t=t,
      features=rng.normal(size=(n, 6)).astype(np.float32),
      reference_position=np.cumsum(rng.normal(size=(n, 2)) * 0.005, axis=0),
    )
    for i in range(count)
  ]


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--batch-size", type=int, default=128)
  parser.add_argument("--steps", type=int, default=200)
  parser.add_argument("--repeats", type=int, default=5)
  parser.add_argument("--workers", type=int, default=0)
  args = parser.parse_args()
  seqs = _sequences(20, 5.0)  # 100 minutes, about 120,000 windows
  it = iter(train_dataset(seqs, batch_size=args.batch_size, seed=0, worker_count=args.workers))
  for _ in range(20):  # warm-up
    next(it)

  def steps():
    for _ in range(args.steps):
      next(it)

  rate = args.steps * args.batch_size / median_time(steps, args.repeats)
  print(f"machine: {cpu_name()}, python {platform.python_version()}")
  print(
    f"batch {args.batch_size}, workers {args.workers}: {rate:,.0f} windows/s "
    f"(median of {args.repeats} x {args.steps} steps)"
  )


if __name__ == "__main__":
  main()

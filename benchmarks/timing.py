"""What every benchmark script here shares: the machine's name and a median of repeated timings."""

from __future__ import annotations

import os
import platform
import statistics
import time
from typing import Callable


def cpu_name() -> str:
  """The CPU model (from /proc/cpuinfo on Linux) and the number of CPUs."""
  try:
    with open("/proc/cpuinfo") as f:
      name = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
  except (OSError, StopIteration):
    name = platform.processor() or platform.machine()
  return f"{name}, {os.cpu_count()} CPUs"


def median_time(fn: Callable[[], object], repeats: int) -> float:
  """Median wall time (s) of `repeats` calls of `fn`, which must block until its work is done."""
  times = []
  for _ in range(repeats):
    start = time.perf_counter()
    fn()
    times.append(time.perf_counter() - start)
  return statistics.median(times)

"""What every benchmark script here shares: the machine's name and a median of repeated timings."""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable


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


def compiled_memory(compiled) -> dict[str, int | None]:
  """Memory XLA assigned to a compiled executable, in bytes, from its memory analysis.

  `compiled` is ``jax.jit(f).lower(*args).compile()``; nothing is run. Keys:
    argument, output, temp, alias (output buffers that reuse argument buffers, by donation),
    generated_code: XLA's own figures;
    peak = argument + output + temp - alias: every buffer the executable owns counted as live at
      once. This is the figure the benchmarks report as "peak": an upper bound on the executable's
      footprint that needs no liveness information, so it reads the same on every backend;
    xla_peak: XLA's own `peak_memory_in_bytes` where the backend reports one, else None. Not used
      as the peak: on XLA:CPU (jax 0.10.2) it has measured equal to argument + output for every
      scan benchmarked, leaving out a temp allocation up to 15x larger.
  """
  stats = compiled.memory_analysis()
  # Some backends return a list (one entry per executable) or nothing at all.
  if isinstance(stats, (list, tuple)):
    stats = stats[0] if stats else None
  if stats is None:
    return dict(
      argument=None,
      output=None,
      temp=None,
      alias=None,
      generated_code=None,
      peak=None,
      xla_peak=None,
    )
  out = dict(
    argument=stats.argument_size_in_bytes,
    output=stats.output_size_in_bytes,
    temp=stats.temp_size_in_bytes,
    alias=stats.alias_size_in_bytes,
    generated_code=stats.generated_code_size_in_bytes,
  )
  out["peak"] = out["argument"] + out["output"] + out["temp"] - out["alias"]
  out["xla_peak"] = getattr(stats, "peak_memory_in_bytes", None) or None
  return out


def memory_bandwidth(nbytes: int = 256 * 2**20, repeats: int = 10) -> float:
  """This machine's memory bandwidth as XLA streams it, in bytes/s (read + write counted).

  Median time of a jitted ``x + 1`` over a float32 array of `nbytes` (default 256 MiB, far past
  any cache), the buffer donated so that each call reads and writes the same memory in place: a
  fresh output per call adds page-fault time and understates the limit (measured on this
  project's 2-core CPU: 4.6 GB/s without donation, 24 GB/s with). Bytes moved per call are
  2 * nbytes (one read, one write). It is the limit for XLA-generated code: NumPy's `copyto`
  (memcpy) reached about 1.4x more on the same machine. Run it in the same process as the kernels
  it is compared with, on the same default device.
  """
  # Imported here so that benchmarks which never touch jax do not pay for importing it.
  import jax
  import jax.numpy as jnp

  step = jax.jit(lambda a: a + 1, donate_argnums=0)
  buf = [jax.block_until_ready(step(jnp.zeros(nbytes // 4, jnp.float32)))]

  def run():
    buf[0] = jax.block_until_ready(step(buf[0]))

  return 2 * (nbytes // 4) * 4 / median_time(run, repeats)


def torch_device() -> str:
  """Where a benchmark's PyTorch baseline runs: the GPU when JAX's default backend is one too.

  "cuda" when JAX runs on a GPU and torch sees one, else "cpu": both frameworks are then timed on
  the same device. Imports jax and torch.
  """
  import jax
  import torch

  return "cuda" if jax.default_backend() == "gpu" and torch.cuda.is_available() else "cpu"


def torch_synced(fn: Callable[[], object], device: str) -> Callable[[], object]:
  """`fn` that returns only once its CUDA kernels are done on "cuda" (they run asynchronously)."""
  if device == "cpu":
    return fn
  import torch

  def synced():
    out = fn()
    torch.cuda.synchronize()
    return out

  return synced

"""Selective scan: every form of `fdio_jax.ops.selective_scan`, forward and forward+backward.

Compiles first (timed on its own), then reports the median of repeated `block_until_ready` timings
and each form's ratio to the sequential form measured in the same run, with the device.

    python benchmarks/bench_scan.py [--batch 64 --length 100 --channels 256 --state 16 --repeats 10]
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from timing import cpu_name, median_time

from fdio_jax.ops import resolve_impl, selective_scan


def inputs(b, l, d, n, seed=0):
  rng = np.random.default_rng(seed)
  f = lambda *shape: jnp.asarray(rng.normal(size=shape), jnp.float32)
  return dict(u=f(b, l, d), delta=f(b, l, d), A=-jnp.exp(f(d, n)), B=f(b, l, n), C=f(b, l, n),
              D=f(d), z=f(b, l, d))


def timed(fn, args, repeats):
  """(first call's time, compilation included; median time of the compiled calls), in s."""
  run = lambda: jax.block_until_ready(fn(*args))
  start = time.perf_counter()
  run()
  return time.perf_counter() - start, median_time(run, repeats)


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--batch", type=int, default=64)
  parser.add_argument("--length", type=int, default=100)
  parser.add_argument("--channels", type=int, default=256)
  parser.add_argument("--state", type=int, default=16)
  parser.add_argument("--repeats", type=int, default=10)
  parser.add_argument("--chunks", type=int, nargs="+", default=[10, 25, 50])
  args = parser.parse_args()
  x = inputs(args.batch, args.length, args.channels, args.state)
  names = ("u", "delta", "A", "B", "C", "D")
  forms = [("sequential", None), ("associative", None)] + [("chunked", c) for c in args.chunks]

  device = jax.devices()[0]
  print(f"device: {device.platform} ({device.device_kind}), {jax.device_count()} device(s); "
        f"host: {cpu_name()}, jax {jax.__version__}; "
        f"'auto' resolves to {resolve_impl('auto')!r} here")
  print(f"shape: b={args.batch} l={args.length} d={args.channels} n={args.state}, float32, "
        f"softplus delta, D and z; medians of {args.repeats}")
  rows = []
  for impl, chunk in forms:
    opts = dict(impl=impl, chunk_size=chunk or 32, delta_softplus=True)
    fwd = jax.jit(lambda *a, opts=opts: selective_scan(*a, z=x["z"], **opts))
    loss = lambda *a, opts=opts: jnp.sum(selective_scan(*a, z=x["z"], **opts))
    bwd = jax.jit(jax.grad(loss, argnums=tuple(range(len(names)))))
    args_ = [x[k] for k in names]
    c_fwd, t_fwd = timed(fwd, args_, args.repeats)
    c_bwd, t_bwd = timed(bwd, args_, args.repeats)
    rows.append((impl if chunk is None else f"chunked({chunk})", t_fwd, t_bwd, c_fwd, c_bwd))
  base_fwd, base_bwd = rows[0][1], rows[0][2]
  print(f"{'form':<16} {'forward ms':>11} {'x seq':>6} {'fwd+bwd ms':>11} {'x seq':>6} "
        f"{'compile s (fwd, grad)':>22}")
  for name, t_fwd, t_bwd, c_fwd, c_bwd in rows:
    print(f"{name:<16} {1e3 * t_fwd:>11.2f} {t_fwd / base_fwd:>6.2f} {1e3 * t_bwd:>11.2f} "
          f"{t_bwd / base_bwd:>6.2f} {c_fwd:>10.2f}, {c_bwd:.2f}")


if __name__ == "__main__":
  main()

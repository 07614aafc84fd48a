"""The filter's cost: `fdio_jax.filter.run_filter`, jitted, on one simulated walk.

One device of a simulated walk (`fdio_jax.data.simulate`: the chest-fixed one) with the
simulator's IMU noise and biases added, its windows measured by a lookup of the true window
velocities (no network: the figure is the filter's own cost), TLIO's default tuning. Compilation is
timed on its own, then the median of repeated runs, for each `update_every` asked for (10: TLIO's
20 Hz and 20 clones, a 135 x 135 covariance; 20: 10 Hz and 10 clones, 75 x 75). The final error
printed (the last position's distance from the truth's) is a check that the run worked, not a
score: the lookup has no noise, and is in the true frame rather than the features'.

  python benchmarks/bench_filter.py [--minutes 10] [--update-every 10 20] [--repeats 3]
"""

from __future__ import annotations

import argparse
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np
from timing import cpu_name, median_time

from fdio_jax.data.record import RATE_HZ, WINDOW
from fdio_jax.data.simulate import ACC_NOISE, GYRO_NOISE, Walk, kinematics
from fdio_jax.filter import FilterConfig, FilterTuning, initial_state, run_filter


def _walk(minutes: float, seed: int = 0):
  """(t (N,) s, gyro (N, 3) rad/s, acc (N, 3) m/s^2 raw, orientation (N, 4), position (N, 3) m)."""
  rng = np.random.default_rng(seed)
  t = np.arange(int(minutes * 60 * RATE_HZ)) / RATE_HZ
  truth = kinematics(Walk(rng, t[-1] + 1.0).fd, t)
  gyro = (
    truth["gyro"] + rng.normal(0.0, 0.003, 3) + rng.normal(0.0, GYRO_NOISE, truth["gyro"].shape)
  )
  acc = truth["acc"] + rng.normal(0.0, 0.05, 3) + rng.normal(0.0, ACC_NOISE, truth["acc"].shape)
  return t, gyro, acc, truth["orientation"], truth["position"]


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--minutes", type=float, default=10.0)
  parser.add_argument("--update-every", type=int, nargs="+", default=[10, 20])
  parser.add_argument("--repeats", type=int, default=3)
  args = parser.parse_args()
  t, gyro, acc, orientation, position = _walk(args.minutes)
  print(f"{cpu_name()}; jax {jax.__version__}; {args.minutes} min walk, {len(t)} samples")

  def measure(table, features, k):
    del features  # the true velocities, looked up: the filter's own cost is measured
    return table[jnp.clip(k, 0, len(table) - 1)], jnp.log(jnp.full(2, 0.1, table.dtype))

  run = jax.jit(run_filter, static_argnums=0)
  for every in args.update_every:
    tuning = FilterTuning.from_config(FilterConfig(update_every=every))
    starts = np.arange(0, len(t) - WINDOW, every)
    table = (position[starts + WINDOW, :2] - position[starts, :2]) / (WINDOW / RATE_HZ)
    inputs = [jnp.asarray(x, jnp.float32) for x in (table, gyro, acc, t)]
    state = initial_state(
      inputs[2], tuning, orientation=jnp.asarray(orientation[0], jnp.float32), update_every=every
    )
    call = functools.partial(
      lambda *args: jax.block_until_ready(run(measure, *args)), *inputs, state, tuning
    )
    start = time.perf_counter()
    out = call()
    compiled = time.perf_counter() - start
    seconds = median_time(call, args.repeats)
    error = np.linalg.norm(np.asarray(out.nominal.p[-1, :2]) - (position[-1, :2] - position[0, :2]))
    size = out.state.cov.shape[0]
    print(
      f"update_every {every} ({RATE_HZ / every:.0f} Hz, {WINDOW // every} clones, covariance "
      f"{size} x {size}): first call (compile + run) {compiled:.2f} s, run {seconds:.2f} s "
      f"(median of {args.repeats}), {int(out.updated.sum())} updates, final error {error:.2f} m"
    )


if __name__ == "__main__":
  main()

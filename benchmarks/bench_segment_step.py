"""Memory and speed of the trajectory-loss training step: segments against the window step.

For each model and segment shape (B segments of K windows), one fresh worker subprocess builds the
training step of `fdio_jax.train.step` (Adam, the model's own objective plus the ATE, RTE and drift
terms of `fdio_jax.eval.trajectory_losses` through the integrator, configs/trajloss_oxiod.py's
weights) and reports
- XLA's compiled memory plan of the step (`Compiled.memory_analysis()`): temporaries, arguments,
  outputs, in GB; the peak of the step itself is about temporaries + arguments;
- the worker's peak resident memory (``ru_maxrss``) after compiling and running the step, and
  before building anything (Python, JAX and the model zoo imported), in GB;
- the median time of a step over rounds and its windows/s, beside the window step (independent
  windows, the velocity loss alone) on the same B * K windows measured in the same worker, and
  their ratio: what segments and the trajectory terms cost;
- the same for the step whose trajectory terms take an eval-mode forward
  (``loss.trajectory_statistics="running"``: a second forward and backward), and its time over the
  default segment step's.
The inputs are random (the step's cost does not depend on the values). Writes
``bench_segment_step.json`` and ``.md`` to --out.

  python benchmarks/bench_segment_step.py [--models fdio ronin_resnet18] [--shapes 8x60 16x60]
      [--rounds 5] [--out benchmarks/results]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import pathlib
import platform
import resource
import statistics
import subprocess
import sys
import time

from timing import cpu_name

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]


def _max_rss_gb() -> float:
  return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # KiB on Linux


def _worker(model_name: str, segments: int, windows: int, rounds: int) -> dict:
  import jax
  import jax.numpy as jnp
  import numpy as np

  from fdio_jax.config import build_experiment_model, load_config
  from fdio_jax.models import model_config
  from fdio_jax.train.state import init_state
  from fdio_jax.train.step import build_steps, make_mesh

  rss_before = _max_rss_gb()
  config = load_config(REPO_ROOT / "configs" / "trajloss_oxiod.py")
  config.model = model_config(model_name)
  stride, window = config.data.segment_stride, config.model.window
  num_samples = (windows - 1) * stride + window + 1
  rng = np.random.default_rng(0)
  segment_batch = {
    "features": rng.normal(0, 1, (segments, windows, window, 6)).astype(np.float32),
    "targets": rng.normal(0, 1, (segments, windows, 2)).astype(np.float32),
    "t": np.broadcast_to(np.arange(num_samples, dtype=np.float32) / 200.0, (segments, num_samples)),
    "num_windows": np.full(segments, windows, np.int32),
  }
  window_batch = {
    "features": segment_batch["features"].reshape(segments * windows, window, 6),
    "targets": segment_batch["targets"].reshape(segments * windows, 2),
  }
  graphdef, state = init_state(build_experiment_model(config), config.optim)

  def steps(trajectory_statistics: str):
    loss = dataclasses.replace(config.loss, trajectory_statistics=trajectory_statistics)
    return build_steps(
      graphdef,
      state,
      config.optim,
      make_mesh(jax.devices()[:1]),
      loss=loss,
      segment_stride=stride,
      window=window,
      method=config.eval.method,
    )

  batch_statistics = steps("batch")
  key = jax.random.key(0)
  out = {"rss_before_gb": rss_before}
  for name, fns, batch in (
    ("segments", batch_statistics, segment_batch),
    ("segments_running", steps("running"), segment_batch),
    ("windows", batch_statistics, window_batch),
  ):
    batch = fns.shard_batch({k: np.ascontiguousarray(v) for k, v in batch.items()})
    current = fns.replicate(state)
    memory = fns.train_step.lower(current, batch, key).compile().memory_analysis()
    current, metrics = fns.train_step(current, batch, key)  # compile and warm up
    jax.block_until_ready(metrics)
    times = []
    for _ in range(rounds):
      start = time.perf_counter()
      current, metrics = fns.train_step(current, batch, key)
      jax.block_until_ready(metrics)
      times.append(time.perf_counter() - start)
    assert bool(jnp.isfinite(metrics["loss"])), name
    median = statistics.median(times)
    out[name] = {
      "temp_gb": memory.temp_size_in_bytes / 1e9,
      "argument_gb": memory.argument_size_in_bytes / 1e9,
      "output_gb": memory.output_size_in_bytes / 1e9,
      "step_s": median,
      "windows_per_s": segments * windows / median,
    }
    if name.startswith("segments"):
      out[f"rss_after_{name}_gb"] = _max_rss_gb()  # the peak so far: after both steps for running
  return out


def _markdown(result: dict) -> str:
  lines = [
    "# Trajectory-loss training step: memory and speed",
    "",
    f"Command: `{result['command']}`; {result['cpu']}, {result['devices']}; "
    f"medians of {result['rounds']} steps after a warm-up.",
    "",
    "| model | segments x windows | XLA temp GB | XLA args GB | peak RSS GB (before build) "
    "| step s | windows/s | window step windows/s | segment / window time "
    "| running statistics: XLA temp GB | peak RSS GB | step s | / segment step time |",
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
  ]
  for row in result["rows"]:
    seg, win, running = row["segments"], row["windows"], row["segments_running"]
    lines.append(
      f"| {row['model']} | {row['shape']} | {seg['temp_gb']:.2f} | {seg['argument_gb']:.2f} | "
      f"{row['rss_after_segments_gb']:.2f} ({row['rss_before_gb']:.2f}) | {seg['step_s']:.2f} | "
      f"{seg['windows_per_s']:.0f} | {win['windows_per_s']:.0f} | "
      f"{seg['step_s'] / win['step_s']:.2f} | {running['temp_gb']:.2f} | "
      f"{row['rss_after_segments_running_gb']:.2f} | "
      f"{running['step_s']:.2f} | {running['step_s'] / seg['step_s']:.2f} |"
    )
  return "\n".join(lines) + "\n"


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--models", nargs="+", default=["fdio", "ronin_resnet18"])
  parser.add_argument("--shapes", nargs="+", default=["8x60"], help="SEGMENTSxWINDOWS")
  parser.add_argument("--rounds", type=int, default=5)
  parser.add_argument("--out", type=pathlib.Path, default=REPO_ROOT / "benchmarks" / "results")
  parser.add_argument("--worker", nargs=4, help=argparse.SUPPRESS)
  args = parser.parse_args()
  if args.worker:
    name, segments, windows, rounds = args.worker
    print(json.dumps(_worker(name, int(segments), int(windows), int(rounds))))
    return
  import jax

  rows = []
  for model in args.models:
    for shape in args.shapes:
      segments, windows = (int(v) for v in shape.split("x"))
      worker = [sys.executable, __file__, "--worker", model, str(segments), str(windows)]
      done = subprocess.run(
        [*worker, str(args.rounds)], capture_output=True, text=True, check=True, cwd=REPO_ROOT
      )
      row = json.loads(done.stdout.strip().splitlines()[-1])
      rows.append({"model": model, "shape": shape, **row})
      print(f"{model} {shape}: {json.dumps(row)}", flush=True)
  result = {
    "command": "python benchmarks/bench_segment_step.py " + " ".join(sys.argv[1:]),
    "cpu": cpu_name(),
    "devices": f"{jax.device_count()} {jax.default_backend()} device(s)",
    "platform": platform.platform(),
    "rounds": args.rounds,
    "rows": rows,
  }
  args.out.mkdir(parents=True, exist_ok=True)
  (args.out / "bench_segment_step.json").write_text(json.dumps(result, indent=2) + "\n")
  (args.out / "bench_segment_step.md").write_text(_markdown(result))
  print(_markdown(result))


if __name__ == "__main__":
  main()

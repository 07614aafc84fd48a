"""Where a training step's time goes: JAX profiler trace of the real jitted step, by op family.

The step is the project's own (`fdio_jax.train.step.build_steps`: forward, backward, Adam) at batch
B on one device. Its compiled HLO names every top-level instruction and carries each one's JAX
scope (`op_name` metadata); a `jax.profiler` trace of a few steps times each instruction (the CPU
runtime's thunks). Instructions are grouped by the scopes the ops and the model set:

- scan: inside `selective_scan` (the while loops and what XLA fuses with them);
- depthwise convs: inside `depthwise_conv` (MSC's k = 1, 3, 7, the mixer's convs, the LP average);
- dense (matmuls, convs): every other dot or dense convolution (linear layers, stem, downsampling,
  fusion, SE);
- normalisation: inside a `norm` scope (BatchNorm / LayerNorm, forward and backward);
- the rest: elementwise activations, concatenations, the optimiser update, copies.

A fusion is attributed by the scope of its root instruction, so the split is approximate where XLA
fuses across families (it says how much of the step the instructions it could name cover).

    python benchmarks/profile_train_step.py [--model fdio] [--batch 128] [--steps 3] [--json FILE]
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import tempfile
import time

import jax
import numpy as np
from timing import cpu_name

from fdio_jax.config import OptimConfig
from fdio_jax.models import build_model
from fdio_jax.train.state import init_state
from fdio_jax.train.step import build_steps, make_mesh

FAMILIES = ("scan", "depthwise convs", "dense (matmuls, convs)", "normalisation", "rest")
_ENTRY = re.compile(r"^ENTRY ")
_INSTRUCTION = re.compile(r"^\s+(?:ROOT )?%?([\w.\-]+) = (\S+) .*?metadata=\{op_name=\"([^\"]*)\"")


def family(op_name: str) -> str:
  """The op family of an instruction from its JAX scope path (`FAMILIES`)."""
  if "selective_scan" in op_name:
    return "scan"
  if "depthwise_conv" in op_name:
    return "depthwise convs"
  last = op_name.rsplit("/", 1)[-1]
  if last.startswith(("dot_general", "conv_general_dilated")):
    return "dense (matmuls, convs)"
  if re.search(r"(^|[/(])norm([/)]|$)", op_name):
    return "normalisation"
  return "rest"


def entry_instructions(hlo_text: str) -> dict[str, tuple[str, str]]:
  """{instruction name: (op_name, result shape)} of the ENTRY computation of an optimised HLO.

  `hlo_text` is the optimised HLO module's text.
  """
  out, inside = {}, False
  for line in hlo_text.splitlines():
    if _ENTRY.match(line):
      inside = True
      continue
    if inside:
      if line.startswith("}"):
        break
      m = _INSTRUCTION.match(line)
      if m:
        out[m.group(1)] = (m.group(3), m.group(2))
  return out


def thunk_times(trace_dir: str) -> tuple[collections.Counter, float]:
  """Total duration (s) per event name in the profiler trace, and the traced span (s)."""
  (path,) = glob.glob(os.path.join(trace_dir, "plugins", "profile", "*", "*.trace.json.gz"))
  with gzip.open(path) as f:
    events = json.load(f)["traceEvents"]
  totals = collections.Counter()
  for e in events:
    if e.get("ph") == "X":
      totals[e["name"]] += e.get("dur", 0) * 1e-6
  return totals


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--model", default="fdio")
  parser.add_argument("--batch", type=int, default=128)
  parser.add_argument("--steps", type=int, default=3)
  parser.add_argument(
    "--top", type=int, default=0, help="also list the N most expensive instructions"
  )
  parser.add_argument("--json", default=None, help="also write the table as JSON to this file")
  args = parser.parse_args()

  model = build_model(args.model, seed=0)
  optim = OptimConfig()
  graphdef, state = init_state(model, optim)
  fns = build_steps(graphdef, state, optim, make_mesh(jax.devices()[:1]))
  rng = np.random.default_rng(0)
  batch = fns.shard_batch(
    {
      "features": rng.normal(size=(args.batch, 200, 6)).astype(np.float32),
      "targets": rng.normal(size=(args.batch, 2)).astype(np.float32),
    }
  )
  state, key = fns.replicate((state, jax.random.key(0)))
  names = entry_instructions(fns.train_step.lower(state, batch, key).compile().as_text())
  state, metrics = fns.train_step(state, batch, key)  # compile and warm up
  jax.block_until_ready(metrics)

  with tempfile.TemporaryDirectory() as trace_dir:
    start = time.perf_counter()
    with jax.profiler.trace(trace_dir):
      for _ in range(args.steps):
        state, metrics = fns.train_step(state, batch, key)
        jax.block_until_ready(metrics)
    wall = (time.perf_counter() - start) / args.steps
    totals = thunk_times(trace_dir)

  per_family = collections.Counter()
  for name, (op_name, _) in names.items():
    per_family[family(op_name)] += totals.get(name, 0.0) / args.steps
  named = sum(per_family.values())
  print(f"machine: {cpu_name()}, load average {os.getloadavg()[0]:.1f}; jax {jax.__version__}")
  print(
    f"{args.model} training step, batch {args.batch}: mean over "
    f"{args.steps} traced steps: {1e3 * wall:.0f} ms wall per step (profiling on), "
    f"{1e3 * named:.0f} ms in top-level instructions"
  )
  print("| op family | ms per step | share |\n|---|---|---|")
  rows = []
  for fam in FAMILIES:
    rows.append({"family": fam, "ms": 1e3 * per_family[fam], "share": per_family[fam] / named})
    print(f"| {fam} | {1e3 * per_family[fam]:.0f} | {100 * per_family[fam] / named:.0f} % |")
  if args.top:
    print(
      f"\nthe {args.top} most expensive top-level instructions (ms per step, family, name, "
      "result shape, JAX scope):"
    )
    for name in sorted(names, key=lambda n: -totals.get(n, 0.0))[: args.top]:
      op_name, shape = names[name]
      print(
        f"{1e3 * totals.get(name, 0.0) / args.steps:8.1f}  {family(op_name):<22} "
        f"{name:<28} {shape[:40]:<40} {op_name}"
      )
  if args.json:
    with open(args.json, "w") as f:
      json.dump(
        {
          "model": args.model,
          "batch": args.batch,
          "wall_ms": 1e3 * wall,
          "machine": cpu_name(),
          "load_average": os.getloadavg()[0],
          "families": rows,
        },
        f,
        indent=1,
      )


if __name__ == "__main__":
  main()

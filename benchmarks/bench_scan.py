"""Selective scan: every form of `fdio_jax.ops.selective_scan`, at FDIO's shapes and on a sweep.

What is timed is the call FDIO's mixer makes (`fdio_jax.models.mamba.MambaVisionMixer`):
``selective_scan(u, delta, A, B, C, D, delta_softplus=True, impl=..., chunk_size=..., unroll=...)``
with u, delta (b, l, d), A (d, n), B, C (b, l, n), D (d,), no z gate and no delta_bias (the
intended form of the mixer passes neither), float32. Two sets of shapes:

- FDIO: the (b, l, d, n) of every stage's scan for a (128, 200, 6) batch, read from the model
  itself (`build_model("fdio")`, traced abstractly while the mixer's `ops.selective_scan` is
  wrapped to record its arguments), plus their sum (one training step's scans).
- sweep at batch 4: l in 50..4096, d in 64..1024, n in 8 and 16 (a small subset with --quick).
  A row whose (b, l, d, n) float32 state would pass --max-state-gb is skipped and says so; a form
  whose compiled peak memory would pass --max-peak-gb is not run and says so (it is compiled, for
  the memory analysis); where PyTorch's autograd graph (about 6 states) would pass it, the
  baseline is not run and the forms are checked against the first form that runs (sequential).

Forms: sequential (`lax.scan`, several `unroll` values), associative (`lax.associative_scan`),
chunked (several chunk sizes); which one ``impl="auto"`` resolves to is printed. Each is timed
forward (y) and forward+backward (y and the vector-Jacobian product of a fixed output cotangent g
with respect to u, delta, A, B, C, D, i.e. what a training step needs), jitted and compiled ahead of
time (the compile, lower + compile, is timed apart), then the median of repeated
`block_until_ready` calls (fewer repeats when one call is slow: --budget-s per measurement).

Peak memory is `timing.compiled_memory`'s "peak" (argument + output + temp - alias bytes of the
compiled executable). Bytes moved are the minimal traffic: every input read once and every output
written once, never the (b, l, d, n) state:
  forward:          u, delta, A, B, C, D in; y out          = 4 (3 bld + 2 bln + dn + d) bytes;
  forward+backward: the same plus g in, and du, ddelta, dA, dB, dC, dD out = twice that.
Achieved GB/s is bytes / median time; its fraction of the bandwidth limit divides by this
machine's memory bandwidth measured in the same run (`timing.memory_bandwidth`, a donated jitted
``x + 1`` over 256 MiB, read + write counted). The scan is not purely memory-bound (exp and the
d n products per step), so the fraction says how far a form is from the bound, not that it could
reach 1.

Baseline, in the same run: `tests/torch_twins.py`'s `selective_scan`, PyTorch eager (one Python
step per time step), forward under `torch.no_grad` and forward+backward by autograd with the same
g. It is timed with torch.set_num_threads(os.cpu_count()) and with 1 thread (--torch-threads), and
each row's baseline is the faster of the two (the table says which), with OMP_WAIT_POLICY=PASSIVE
unless the environment sets it: on a loaded machine PyTorch's default spinning OpenMP threads made
2 threads many times slower than 1, which would flatter every ratio against it. Every JAX form's
y and gradients are checked equal to the baseline's (rtol 1e-4, atol 1e-4 x the array's largest
magnitude) before that form is timed; a mismatch stops the script.

Writes bench_scan.json (every row, the machine, versions, load average, date), bench_scan.md (the
goal's line, the fastest form per shape, every row) and bench_scan_time_vs_length.png (time
against l per form, one panel per (d, n)) to --out; --render rewrites the last two from a saved
bench_scan.json without measuring.

    python benchmarks/bench_scan.py --quick        # FDIO's shapes, 2 sweep rows, fewer forms
    python benchmarks/bench_scan.py                # FDIO's shapes and the full sweep
    python benchmarks/bench_scan.py --render SAVED/bench_scan.json --out DIR   # tables, plot only
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import pathlib
import platform
import sys
import time

# PyTorch's OpenMP threads busy-wait between parallel regions by default. On a loaded machine that
# made 2 threads up to 60x slower than 1 here (the eager scan is thousands of tiny parallel regions,
# and spinning threads fight other processes for the 2 cores); passive waiting removed it (2 threads
# then as fast as 1, 18 vs 1,168 ms for one forward at FDIO's first stage). Set before torch loads
# its OpenMP runtime; an OMP_WAIT_POLICY already in the environment is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import jax
import jax.numpy as jnp
import numpy as np
import torch
from flax import nnx
from matplotlib.figure import Figure
from timing import (
  compiled_memory,
  cpu_name,
  median_time,
  memory_bandwidth,
  torch_device,
  torch_synced,
)

from fdio_jax import ops
from fdio_jax.models import build_model

# The PyTorch twins live beside the tests that check them against our models.
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
import torch_twins  # noqa: E402

ARG_NAMES = ("u", "delta", "A", "B", "C", "D")
FDIO_INPUT = (128, 200, 6)
RTOL, ATOL_SCALE = 1e-4, 1e-4
TORCH = "torch eager"
# PyTorch's autograd graph of the eager scan, in units of the (b, l, d, n) float32 state: measured
# 5.0x after the forward and 5.8x after the backward at (4, 1024, 256, 16) (peak RSS growth).
TORCH_STATES_KEPT = 6


def fdio_scan_calls(batch_shape=FDIO_INPUT):
  """The (b, l, d, n) and keyword arguments of each mixer's scan in FDIO for one input batch.

  Builds the paper-width model abstractly (`nnx.eval_shape`: no parameter is computed) and traces
  its forward with `jax.eval_shape` while `fdio_jax.ops.selective_scan`, the name the mixer calls,
  is a wrapper that records its arguments; the original is restored afterwards. Eval mode, so
  that batch norm does not update statistics inside the trace (shapes are the same as in training).
  """
  calls = []
  original = ops.selective_scan

  def recording(u, delta, A, B, C, D=None, **kwargs):
    calls.append(
      dict(
        shape=(*u.shape, A.shape[1]),
        D=D is not None,
        kwargs={k: v for k, v in kwargs.items() if not hasattr(v, "shape")},
        arrays=[k for k, v in kwargs.items() if hasattr(v, "shape")],
      )
    )
    return original(u, delta, A, B, C, D, **kwargs)

  ops.selective_scan = recording
  try:
    model = nnx.eval_shape(lambda: build_model("fdio"))
    model.eval()
    graphdef, state = nnx.split(model)
    jax.eval_shape(
      lambda s, x: nnx.merge(graphdef, s)(x), state, jax.ShapeDtypeStruct(batch_shape, jnp.float32)
    )
  finally:
    ops.selective_scan = original
  return calls


def inputs(b, l, d, n, seed=0):
  """Host float32 arrays as the mixer feeds the scan: A is its S4D-real init -(1..n) per channel."""
  rng = np.random.default_rng(seed)
  f = lambda *shape: rng.normal(size=shape).astype(np.float32)
  A = -np.tile(np.arange(1, n + 1, dtype=np.float32), (d, 1))
  return dict(u=f(b, l, d), delta=f(b, l, d), A=A, B=f(b, l, n), C=f(b, l, n), D=f(d), g=f(b, l, d))


def minimal_bytes(b, l, d, n):
  """(forward, forward+backward) bytes: inputs read once, outputs written once, float32.

  Forward reads u, delta (b, l, d), A (d, n), B, C (b, l, n), D (d,) and writes y (b, l, d).
  Forward+backward also reads the cotangent g (b, l, d) and writes a gradient of each input's
  shape, so it moves exactly twice the forward's bytes.
  """
  fwd = 4 * (3 * b * l * d + 2 * b * l * n + d * n + d)
  return fwd, 2 * fwd


def jax_functions(opts):
  """Forward (u, delta, A, B, C, D) -> y and forward+backward (..., g) -> (y, grads)."""
  scan = lambda u, delta, A, B, C, D: ops.selective_scan(u, delta, A, B, C, D, **opts)

  def fwd_bwd(u, delta, A, B, C, D, g):
    y, vjp = jax.vjp(scan, u, delta, A, B, C, D)
    return y, vjp(g)

  return scan, fwd_bwd


def compile_timed(fn, args):
  start = time.perf_counter()
  compiled = jax.jit(fn).lower(*args).compile()
  return compiled, time.perf_counter() - start


def budgeted_median(run, repeats, budget_s, min_repeats=3):
  """Median time (s) of `run` after one warm-up call; fewer repeats when one call is slow."""
  start = time.perf_counter()
  run()
  first = time.perf_counter() - start
  n = max(min_repeats, min(repeats, int(budget_s / max(first, 1e-9))))
  return median_time(run, n), n


def torch_reference(x, opts_kwargs):
  """Torch eager y and gradients (numpy), and its forward and forward+backward run closures.

  On `timing.torch_device` (the GPU where JAX runs on one), each closure waiting for its kernels.
  """
  device = torch_device()
  t = {k: torch.from_numpy(v).to(device) for k, v in x.items()}
  leaves = [t[k].clone().requires_grad_(True) for k in ARG_NAMES]
  call = lambda *a: torch_twins.selective_scan(*a, **opts_kwargs)

  def fwd():
    with torch.no_grad():
      return call(*(t[k] for k in ARG_NAMES))

  def fwd_bwd():
    y = call(*leaves)
    return y, torch.autograd.grad(y, leaves, t["g"])

  y, grads = fwd_bwd()
  fwd, fwd_bwd = torch_synced(fwd, device), torch_synced(fwd_bwd, device)
  return y.detach().cpu().numpy(), [g.cpu().numpy() for g in grads], fwd, fwd_bwd


def check_equal(label, ours, ref, ref_label):
  for name, a, r in zip(("y",) + tuple("d" + k for k in ARG_NAMES), ours, ref):
    a = np.asarray(a)
    atol = ATOL_SCALE * float(np.max(np.abs(r)))
    if not np.allclose(a, r, rtol=RTOL, atol=atol):
      err = float(np.max(np.abs(a - r)))
      raise AssertionError(
        f"{label}: {name} differs from {ref_label} (max |diff| {err:.3g}, "
        f"atol {atol:.3g}, rtol {RTOL})"
      )


def bench_shape(shape, forms, args, bandwidth, section, stage=None):
  """Rows for one (b, l, d, n): the torch baseline, then every form (or why it was skipped)."""
  b, l, d, n = shape
  base = dict(section=section, stage=stage, b=b, l=l, d=d, n=n)
  state_bytes = 4 * b * l * d * n
  if state_bytes > args.max_state_gb * 1e9:
    reason = (
      f"skipped: (b, l, d, n) float32 state {state_bytes / 1e9:.3g} GB > {args.max_state_gb:g} GB"
    )
    print(f"  b={b} l={l} d={d} n={n}: {reason}")
    return [dict(base, form="(all)", skipped=reason)]
  x = inputs(b, l, d, n)
  bytes_fwd, bytes_bwd = minimal_bytes(b, l, d, n)
  traffic = lambda t_fwd, t_bwd: dict(
    bytes_fwd=bytes_fwd,
    bytes_fwdbwd=bytes_bwd,
    gbps_fwd=bytes_fwd / t_fwd / 1e9,
    gbps_fwdbwd=bytes_bwd / t_bwd / 1e9,
    frac_bw_fwd=bytes_fwd / t_fwd / bandwidth,
    frac_bw_fwdbwd=bytes_bwd / t_bwd / bandwidth,
  )

  torch_bytes = TORCH_STATES_KEPT * state_bytes
  rows, torch_row, reference, reference_label = [], None, None, None
  if torch_bytes > args.max_peak_gb * 1e9:
    # Too large for the eager baseline: its autograd graph would pass the memory limit. The forms
    # are then checked against the first one that runs (sequential, unless it too is over the
    # limit), itself checked against PyTorch on every smaller row.
    reason = (
      f"not run: PyTorch autograd would keep about {torch_bytes / 1e9:.3g} GB "
      f"(> {args.max_peak_gb:g} GB); forms checked against the first form that runs"
    )
    rows.append(dict(base, form=TORCH, skipped=reason))
    print(f"  b={b} l={l} d={d} n={n}  {TORCH:<18} {reason}")
  else:
    y_ref, grads_ref, torch_fwd, torch_bwd = torch_reference(x, dict(delta_softplus=True))
    reference, reference_label = [y_ref, *grads_ref], TORCH
    by_threads = {}
    for threads in args.torch_threads:
      torch.set_num_threads(threads)
      t_fwd, r_fwd = budgeted_median(torch_fwd, args.repeats, args.budget_s)
      t_bwd, r_bwd = budgeted_median(torch_bwd, args.repeats, args.budget_s)
      by_threads[threads] = dict(fwd_ms=1e3 * t_fwd, fwdbwd_ms=1e3 * t_bwd, repeats=[r_fwd, r_bwd])
    # The baseline is PyTorch at its faster thread count for each kind: even with passive OpenMP
    # waiting, on a loaded machine one thread can beat two.
    best = {
      kind: min(by_threads, key=lambda th: by_threads[th][kind]) for kind in ("fwd_ms", "fwdbwd_ms")
    }
    t_fwd = by_threads[best["fwd_ms"]]["fwd_ms"] / 1e3
    t_bwd = by_threads[best["fwdbwd_ms"]]["fwdbwd_ms"] / 1e3
    torch_row = dict(
      base,
      form=TORCH,
      fwd_ms=1e3 * t_fwd,
      fwdbwd_ms=1e3 * t_bwd,
      torch_threads_fwd=best["fwd_ms"],
      torch_threads_fwdbwd=best["fwdbwd_ms"],
      by_threads=by_threads,
      **traffic(t_fwd, t_bwd),
    )
    rows.append(torch_row)
    timings = ", ".join(
      f"{th} thread(s) fwd {v['fwd_ms']:.2f} ms fwd+bwd {v['fwdbwd_ms']:.2f} ms"
      for th, v in by_threads.items()
    )
    print(f"  b={b} l={l} d={d} n={n}  {TORCH:<18} {timings}")

  device_x = {k: jnp.asarray(v) for k, v in x.items()}
  scan_args = [device_x[k] for k in ARG_NAMES]
  for label, opts in forms:
    row = dict(
      base,
      form=label,
      impl=opts["impl"],
      chunk_size=opts.get("chunk_size"),
      unroll=opts.get("unroll"),
    )
    scan, fwd_bwd = jax_functions(dict(opts, delta_softplus=True))
    c_fwd, s_fwd = compile_timed(scan, scan_args)
    c_bwd, s_bwd = compile_timed(fwd_bwd, scan_args + [device_x["g"]])
    mem_fwd, mem_bwd = compiled_memory(c_fwd), compiled_memory(c_bwd)
    row.update(
      compile_fwd_s=s_fwd,
      compile_fwdbwd_s=s_bwd,
      memory_fwd=mem_fwd,
      memory_fwdbwd=mem_bwd,
      peak_fwd_bytes=mem_fwd["peak"],
      peak_fwdbwd_bytes=mem_bwd["peak"],
    )
    peak = max(p for p in (mem_fwd["peak"], mem_bwd["peak"]) if p is not None)
    if peak > args.max_peak_gb * 1e9:
      row["skipped"] = f"not run: compiled peak {peak / 1e9:.3g} GB > {args.max_peak_gb:g} GB"
      print(f"  b={b} l={l} d={d} n={n}  {label:<18} {row['skipped']}")
      rows.append(row)
      continue
    y, grads = c_bwd(*scan_args, device_x["g"])
    row["checked_against"] = reference_label
    if reference is None:
      reference, reference_label = [np.asarray(a) for a in (y, *grads)], label
    else:
      check_equal(f"{label} at b={b} l={l} d={d} n={n}", [y, *grads], reference, reference_label)
    check_equal(
      f"{label} forward at b={b} l={l} d={d} n={n}",
      [c_fwd(*scan_args)],
      reference[:1],
      reference_label,
    )
    t_fwd, r_fwd = budgeted_median(
      lambda c_fwd=c_fwd: jax.block_until_ready(c_fwd(*scan_args)), args.repeats, args.budget_s
    )
    t_bwd, r_bwd = budgeted_median(
      lambda c_bwd=c_bwd: jax.block_until_ready(c_bwd(*scan_args, device_x["g"])),
      args.repeats,
      args.budget_s,
    )
    row.update(
      fwd_ms=1e3 * t_fwd, fwdbwd_ms=1e3 * t_bwd, repeats=[r_fwd, r_bwd], **traffic(t_fwd, t_bwd)
    )
    if torch_row is not None:
      row.update(
        x_torch_fwd=1e3 * t_fwd / torch_row["fwd_ms"],
        x_torch_fwdbwd=1e3 * t_bwd / torch_row["fwdbwd_ms"],
      )
    rows.append(row)
    ratio = f"{row['x_torch_fwdbwd']:.2f}" if torch_row is not None else "-"
    print(
      f"  b={b} l={l} d={d} n={n}  {label:<18} fwd {row['fwd_ms']:9.2f} ms  "
      f"fwd+bwd {row['fwdbwd_ms']:9.2f} ms  x torch {ratio}  "
      f"{100 * row['frac_bw_fwdbwd']:.1f} % of bw  compile {s_fwd:.1f}+{s_bwd:.1f} s  "
      f"peak {mem_bwd['peak'] / 1e6:.1f} MB"
    )
  return rows


def fdio_totals(rows, bandwidth):
  """Per form, the sum over FDIO's stages (one training step's scans), as rows of their own."""
  totals = []
  stages = sorted({r["stage"] for r in rows})
  for form in dict.fromkeys(r["form"] for r in rows):
    mine = [r for r in rows if r["form"] == form and "fwd_ms" in r]
    if len(mine) != len(stages):
      continue
    total = dict(
      section="fdio",
      stage="sum",
      b=mine[0]["b"],
      l=None,
      d=None,
      n=None,
      form=form,
      impl=mine[0].get("impl"),
      chunk_size=mine[0].get("chunk_size"),
      unroll=mine[0].get("unroll"),
    )
    for key in (
      "fwd_ms",
      "fwdbwd_ms",
      "bytes_fwd",
      "bytes_fwdbwd",
      "compile_fwd_s",
      "compile_fwdbwd_s",
    ):
      if key in mine[0]:
        total[key] = sum(r[key] for r in mine)
    for kind in ("fwd", "fwdbwd"):
      seconds = total[f"{kind}_ms"] / 1e3
      total[f"gbps_{kind}"] = total[f"bytes_{kind}"] / seconds / 1e9
      total[f"frac_bw_{kind}"] = total[f"bytes_{kind}"] / seconds / bandwidth
    totals.append(total)
  base = next((t for t in totals if t["form"] == TORCH), None)
  for t in totals:
    if base is not None and t["form"] != TORCH:
      t["x_torch_fwd"] = t["fwd_ms"] / base["fwd_ms"]
      t["x_torch_fwdbwd"] = t["fwdbwd_ms"] / base["fwdbwd_ms"]
  return totals


def table_head(head):
  """A markdown table's header line and its separator."""
  return [head, "|" + "---|" * head.count(" | ") + "---|"]


def markdown_table(rows):
  head = (
    "| stage | b, l, d, n | form | fwd ms | fwd+bwd ms | x torch (fwd / fwd+bwd) | "
    "compile s (fwd / fwd+bwd) | peak MB (fwd / fwd+bwd) | MB moved (fwd / fwd+bwd) | "
    "GB/s fwd+bwd | % of bw (fwd / fwd+bwd) |"
  )
  lines = table_head(head)
  mb = lambda v: "" if v is None else f"{v / 1e6:.1f}"
  for r in rows:
    shape = (
      "sum of stages" if r.get("stage") == "sum" else f"{r['b']}, {r['l']}, {r['d']}, {r['n']}"
    )
    stage = r["stage"] if r.get("stage") is not None else r["section"]
    if r.get("skipped") and "fwd_ms" not in r:
      lines.append(f"| {stage} | {shape} | {r['form']} | {r['skipped']} |" + " |" * 7)
      continue
    if "x_torch_fwd" in r:
      ratio = f"{r['x_torch_fwd']:.2f} / {r['x_torch_fwdbwd']:.2f}"
    elif "torch_threads_fwd" in r:
      ratio = f"baseline ({r['torch_threads_fwd']} / {r['torch_threads_fwdbwd']} threads)"
    elif r["form"] == TORCH:
      ratio = "baseline (sum)"
    else:
      ratio = "no baseline"
    compile_s = (
      f"{r['compile_fwd_s']:.2f} / {r['compile_fwdbwd_s']:.2f}" if "compile_fwd_s" in r else ""
    )
    peak = (
      f"{mb(r['peak_fwd_bytes'])} / {mb(r['peak_fwdbwd_bytes'])}" if "peak_fwd_bytes" in r else ""
    )
    lines.append(
      f"| {stage} | {shape} | {r['form']} | {r['fwd_ms']:.3g} | {r['fwdbwd_ms']:.3g} | {ratio} | "
      f"{compile_s} | {peak} | {mb(r['bytes_fwd'])} / {mb(r['bytes_fwdbwd'])} | "
      f"{r['gbps_fwdbwd']:.2f} | {100 * r['frac_bw_fwd']:.1f} / "
      f"{100 * r['frac_bw_fwdbwd']:.1f} |"
    )
  return "\n".join(lines)


def plot_time_vs_length(rows, path):
  """Time against l per form (log axes), forward on top, forward+backward below, per (d, n)."""
  sweep = [r for r in rows if r["section"] == "sweep" and "fwd_ms" in r]
  panels = sorted({(r["d"], r["n"]) for r in sweep})
  if not panels:
    return
  forms = list(dict.fromkeys(r["form"] for r in sweep))
  fig = Figure(figsize=(4 * len(panels), 7), layout="constrained")
  axes = fig.subplots(2, len(panels), squeeze=False)
  for col, (d, n) in enumerate(panels):
    for row_i, (key, what) in enumerate((("fwd_ms", "forward"), ("fwdbwd_ms", "forward+backward"))):
      ax = axes[row_i][col]
      for form in forms:
        pts = sorted(
          (r["l"], r[key]) for r in sweep if r["form"] == form and r["d"] == d and r["n"] == n
        )
        if pts:
          style = dict(color="black", linewidth=2) if form == TORCH else {}
          ax.plot(*zip(*pts), marker="o", markersize=3, label=form, **style)
      ax.set_xscale("log")
      ax.set_yscale("log")
      ax.set_title(f"{what}, b={sweep[0]['b']} d={d} n={n}", fontsize=9)
      ax.set_xlabel("l (time steps)")
      ax.set_ylabel("median ms")
      ax.grid(True, which="both", alpha=0.3)
  axes[0][0].legend(fontsize=7)
  fig.savefig(path, dpi=110)


def load_average():
  try:
    return [round(v, 2) for v in os.getloadavg()]
  except OSError:
    return None


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument(
    "--quick", action="store_true", help="fewer forms, a 2-row sweep, fewer repeats (a few minutes)"
  )
  parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
  parser.add_argument("--repeats", type=int, default=None, help="10 (full) or 5 (--quick)")
  parser.add_argument(
    "--budget-s",
    type=float,
    default=None,
    help="time per measurement before repeats are cut (10 full, 1 --quick)",
  )
  parser.add_argument("--sweep-batch", type=int, default=4)
  parser.add_argument("--lengths", type=int, nargs="+", default=None)
  parser.add_argument("--channels", type=int, nargs="+", default=None)
  parser.add_argument("--states", type=int, nargs="+", default=None)
  parser.add_argument("--unrolls", type=int, nargs="+", default=None)
  parser.add_argument("--chunks", type=int, nargs="+", default=None)
  parser.add_argument("--max-state-gb", type=float, default=4.0)
  parser.add_argument("--max-peak-gb", type=float, default=4.0)
  parser.add_argument(
    "--torch-threads",
    type=int,
    nargs="+",
    default=None,
    help="PyTorch thread counts to time, the faster is the baseline "
    "(default: os.cpu_count() and 1)",
  )
  parser.add_argument("--no-sweep", action="store_true", help="FDIO's shapes only")
  parser.add_argument(
    "--render",
    metavar="JSON",
    help="measure nothing: write the tables and plot of a saved bench_scan.json into --out",
  )
  args = parser.parse_args()
  if args.render:
    with open(args.render) as f:
      saved = json.load(f)
    write_report(saved["meta"], saved["rows"], args.out)
    return
  quick = args.quick
  pick = lambda given, full, short: given if given is not None else (short if quick else full)
  args.repeats = pick(args.repeats, 10, 5)
  args.budget_s = pick(args.budget_s, 10.0, 1.0)
  args.torch_threads = list(dict.fromkeys(args.torch_threads or [os.cpu_count(), 1]))
  lengths = pick(args.lengths, [50, 100, 200, 400, 1024, 4096], [100, 1024])
  channels = pick(args.channels, [64, 256, 1024], [256])
  states = pick(args.states, [8, 16], [8])
  unrolls = pick(args.unrolls, [1, 2, 4, 8], [1])
  chunks = pick(args.chunks, [8, 16, 32], [16])
  forms = (
    [(f"sequential(u={u})", dict(impl="sequential", unroll=u)) for u in unrolls]
    + [("associative", dict(impl="associative"))]
    + [(f"chunked({c})", dict(impl="chunked", chunk_size=c)) for c in chunks]
  )

  started = time.perf_counter()
  device = jax.devices()[0]
  auto = ops.resolve_impl("auto")
  bandwidth = memory_bandwidth()
  meta = dict(
    date=datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
    host=cpu_name(),
    platform=platform.platform(),
    python=platform.python_version(),
    jax=jax.__version__,
    torch=torch.__version__,
    device=f"{device.platform} ({device.device_kind})",
    torch_device=torch_device(),
    torch_threads=args.torch_threads,
    omp_wait_policy=os.environ.get("OMP_WAIT_POLICY"),
    load_average_start=load_average(),
    quick=quick,
    auto_impl=auto,
    bandwidth_bytes_per_s=bandwidth,
    repeats=args.repeats,
    budget_s=args.budget_s,
    rtol=RTOL,
    atol_scale=ATOL_SCALE,
    max_state_gb=args.max_state_gb,
    max_peak_gb=args.max_peak_gb,
  )
  print(
    f"device: {meta['device']}; host: {meta['host']}; jax {jax.__version__}, torch "
    f"{torch.__version__} (timed at {args.torch_threads} threads, OMP_WAIT_POLICY="
    f"{meta['omp_wait_policy']}); load average "
    f"{meta['load_average_start']}"
  )
  print(
    f"'auto' resolves to {auto!r} here; memory bandwidth (donated jitted x + 1, 256 MiB, "
    f"read + write): {bandwidth / 1e9:.1f} GB/s"
  )

  calls = fdio_scan_calls()
  print(f"FDIO's scans for a {FDIO_INPUT} batch (from the model):")
  for i, c in enumerate(calls):
    print(
      f"  stage {i + 1}: (b, l, d, n) = {c['shape']}, D passed: {c['D']}, arrays passed by "
      f"keyword: {c['arrays'] or 'none'}, {c['kwargs']}"
    )
  meta["fdio_scans"] = [
    dict(stage=i + 1, shape=c["shape"], D=c["D"], arrays=c["arrays"], kwargs=c["kwargs"])
    for i, c in enumerate(calls)
  ]
  # The benchmarked call is the mixer's: D, softplus delta, nothing else. Stop if that changes.
  if any(c["arrays"] or not c["D"] or not c["kwargs"].get("delta_softplus") for c in calls):
    raise SystemExit(
      "the mixer's scan call is no longer (u, delta, A, B, C, D, softplus delta): "
      "update this benchmark's call to match it"
    )

  rows = []
  print("FDIO's shapes:")
  for i, c in enumerate(calls):
    rows += bench_shape(c["shape"], forms, args, bandwidth, "fdio", stage=i + 1)
  totals = fdio_totals([r for r in rows if r["section"] == "fdio"], bandwidth)
  rows += totals
  if not args.no_sweep:
    print(f"sweep at batch {args.sweep_batch}:")
    for n in states:
      for d in channels:
        for l in lengths:
          rows += bench_shape((args.sweep_batch, l, d, n), forms, args, bandwidth, "sweep")

  # Measured again at the end only to show how far the limit drifted under load while the rows
  # ran; every fraction uses the measurement from the start.
  meta.update(
    load_average_end=load_average(),
    bandwidth_end_bytes_per_s=memory_bandwidth(),
    wall_s=time.perf_counter() - started,
  )
  write_report(meta, rows, args.out)
  with open(os.path.join(args.out, "bench_scan.json"), "w") as f:
    json.dump(dict(meta=meta, rows=rows), f, indent=1)
  print(f"wrote bench_scan.json to {args.out}")


def fdio_summary(rows, auto):
  """The goal's figures from FDIO's "sum" rows: the best form against PyTorch, and 'auto's form."""
  totals = [r for r in rows if r["section"] == "fdio" and r.get("stage") == "sum"]
  jax_totals = [t for t in totals if t["form"] != TORCH]
  best = min(jax_totals, key=lambda t: t["fwdbwd_ms"])
  torch_total = next(t for t in totals if t["form"] == TORCH)
  auto_total = next(
    (
      t
      for t in jax_totals
      if t["impl"] == auto and t.get("unroll", 1) in (1, None) and t.get("chunk_size") in (None, 32)
    ),
    None,
  )
  return dict(
    best_form=best["form"],
    best_fwdbwd_ms=best["fwdbwd_ms"],
    torch_fwdbwd_ms=torch_total["fwdbwd_ms"],
    speedup_vs_torch_fwdbwd=torch_total["fwdbwd_ms"] / best["fwdbwd_ms"],
    best_frac_bw_fwdbwd=best["frac_bw_fwdbwd"],
    goal_speedup=1.5,
    auto_form=auto_total["form"] if auto_total else None,
  )


def best_forms_table(rows):
  """One line per shape: the fastest form forward and forward+backward, against PyTorch eager."""
  head = (
    "| stage | b, l, d, n | fastest fwd (ms) | fastest fwd+bwd (ms) | sequential(u=1) fwd+bwd ms "
    "| PyTorch eager fwd+bwd ms | PyTorch / fastest (fwd / fwd+bwd) | fastest's % of bw "
    "(fwd / fwd+bwd) | not run |"
  )
  lines = table_head(head)
  key = lambda r: (r["section"], r.get("stage"), r["b"], r["l"], r["d"], r["n"])
  for shape_key in dict.fromkeys(key(r) for r in rows):
    mine = [r for r in rows if key(r) == shape_key]
    r0 = mine[0]
    stage = r0["stage"] if r0.get("stage") is not None else r0["section"]
    shape = "sum of stages" if stage == "sum" else f"{r0['b']}, {r0['l']}, {r0['d']}, {r0['n']}"
    ours = [r for r in mine if r["form"] != TORCH and "fwd_ms" in r]
    skipped = "; ".join(f"{r['form']}: {r['skipped']}" for r in mine if r.get("skipped"))
    if not ours:
      lines.append(f"| {stage} | {shape} |" + " |" * 6 + f" {skipped} |")
      continue
    fwd = min(ours, key=lambda r: r["fwd_ms"])
    bwd = min(ours, key=lambda r: r["fwdbwd_ms"])
    plain = next((f"{r['fwdbwd_ms']:.3g}" for r in ours if r["form"] == "sequential(u=1)"), "")
    base = next((r for r in mine if r["form"] == TORCH and "fwd_ms" in r), None)
    lines.append(
      f"| {stage} | {shape} | {fwd['form']} {fwd['fwd_ms']:.3g} | {bwd['form']} "
      f"{bwd['fwdbwd_ms']:.3g} | {plain} | "
      + (
        f"{base['fwdbwd_ms']:.3g} | {base['fwd_ms'] / fwd['fwd_ms']:.2f} / "
        f"{base['fwdbwd_ms'] / bwd['fwdbwd_ms']:.2f} | "
        if base
        else "not run | | "
      )
      + f"{100 * fwd['frac_bw_fwd']:.1f} / {100 * bwd['frac_bw_fwdbwd']:.1f} | {skipped} |"
    )
  return "\n".join(lines)


def write_report(meta, rows, out):
  """Write bench_scan.md and the plot into `out`; sets meta["summary"] (`fdio_summary`).

  bench_scan.md holds the goal's line, the fastest forms and every row.
  """
  summary = fdio_summary(rows, meta["auto_impl"])
  meta["summary"] = summary
  bandwidth = meta["bandwidth_bytes_per_s"]
  speedup = summary["speedup_vs_torch_fwdbwd"]
  stages = len(meta["fdio_scans"])
  line = (
    f"FDIO's scans, forward+backward, sum of the {stages} stages at batch "
    f"{meta['fdio_scans'][0]['shape'][0]}: best form {summary['best_form']} "
    f"{summary['best_fwdbwd_ms']:.1f} ms, PyTorch eager {summary['torch_fwdbwd_ms']:.1f} ms: "
    f"PyTorch time / ours = {speedup:.2f} (goal 1.5, {'met' if speedup >= 1.5 else 'not met'} "
    f"in this run); {100 * summary['best_frac_bw_fwdbwd']:.1f} % of the "
    f"{bandwidth / 1e9:.1f} GB/s bandwidth limit; the model's default form ('auto') is "
    f"{summary['auto_form']}"
  )
  print(line)
  kind = "--quick" if meta["quick"] else "full"
  os.makedirs(out, exist_ok=True)
  with open(os.path.join(out, "bench_scan.md"), "w") as f:
    f.write(
      f"# Selective scan ({kind}), {meta['date']}\n\n"
      f"{meta['host']}; {meta['device']}; jax {meta['jax']}, torch {meta['torch']} "
      f"(timed at {meta['torch_threads']} threads, the faster per row is the baseline; "
      f"OMP_WAIT_POLICY={meta['omp_wait_policy']}); load average "
      f"{meta['load_average_start']} at start, {meta['load_average_end']} at end; memory "
      f"bandwidth {bandwidth / 1e9:.1f} GB/s (the limit used; "
      f"{meta['bandwidth_end_bytes_per_s'] / 1e9:.1f} GB/s at the end); "
      f"'auto' = {meta['auto_impl']}; wall {meta['wall_s']:.0f} s.\n\n{line}.\n\n"
      f"## The fastest form per shape\n\n{best_forms_table(rows)}\n\n"
      f"## Every row\n\n{markdown_table(rows)}\n"
    )
  plot_time_vs_length(rows, os.path.join(out, "bench_scan_time_vs_length.png"))
  print(f"wrote bench_scan.md, bench_scan_time_vs_length.png to {out}")


if __name__ == "__main__":
  main()

"""Training-step and inference speed of FDIO and RoNIN ResNet-18: JAX against PyTorch twins.

For each model: windows/s of a full training step (forward, backward, Adam) at batch 128,
inference windows/s at batch 1024 and the median latency of one window (batch 1), JAX against the
PyTorch twin of the same architecture (`tests/torch_twins.py`, FDIO's built from the same
config). JAX runs the project's own code paths: the jitted, state-donating train step of
`fdio_jax.train.step` (Adam, the model's MSE loss, a one-device mesh) and the jitted eval-mode
forward that `fdio_jax.eval` runs over a split. PyTorch runs the twin eagerly: train mode with
``loss.backward(); opt.step()`` (Adam, MSE on velocity), eval mode under ``torch.inference_mode()``.
Each framework gets its natural input layout, prepared outside the timings (FDIO's twin takes
channels-last windows as the JAX model does; RoNIN's twin RoNIN's channels-first ones). Before any
timing the twin is given the JAX model's weights (FDIO: JAX -> torch, BatchNorm statistics
randomised first; RoNIN: torch -> JAX) and both eval-mode forwards are checked equal on the
batch-1024 input.

JAX also gets the latency a real-time user sees per window: one `fdio_jax.inference.Streamer`
step, a push of one stride (10 samples, 50 ms) of 200 Hz IMU samples that completes one window
(resampling, rotation into the world frame, the batch-1 forward, the position update); "-" for
PyTorch, which has no streamer, and for a --baseline-tree that predates it.

Also reported: achieved GFLOP/s, forward MFLOPs per window (`fdio models`, i.e.
`fdio_jax.models.summary.mflops_per_window`) x windows/s, a training step counted as 3 forwards,
as a fraction of a large jitted float32 matmul's rate measured in the same run; JAX compile times
apart (a first call less a steady one); medians over rounds.

--baseline-tree DIR also times the JAX side of a second checkout of the repository (a git worktree
of an earlier commit), in the same run, interleaved round by round with this tree's (ABBA order),
so that load drift touches both; each row then has a current/baseline speed ratio.

Every measurement runs in a worker subprocess of this script (``--worker``, one JSON line per
request): one for this tree (JAX, PyTorch, the check, the matmul) and, with --baseline-tree, one
for DIR (JAX only, with PYTHONPATH and cwd set to DIR so that DIR's fdio_jax is the one imported);
a third counts the MFLOPs (alone before the others start, or with --quick beside their
compilations). The parent only orders the rounds, one worker busy at a time, and writes
``bench_train_step.json`` and ``bench_train_step.md`` to --out.

  python benchmarks/bench_train_step.py --quick
  python benchmarks/bench_train_step.py [--models fdio ronin_resnet18] [--out benchmarks/results]
      [--baseline-tree DIR] [--rounds 5] [--train-steps 5] [--infer-calls 3] [--latency-calls 20]
      [--torch-threads N] [--matmul 4096]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import pathlib
import platform
import statistics
import subprocess
import sys
import time
import traceback

from timing import cpu_name, torch_device, torch_synced

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
MODELS_WITH_TWINS = ("fdio", "fdio_conv_only", "fdio_mamba_only", "ronin_resnet18")
_REPLY = "@@bench_train_step "  # prefix of the workers' JSON lines; any other stdout is ignored


@dataclasses.dataclass
class Settings:
  models: list[str]
  rounds: int
  train_steps: int  # training steps per round, timed together (async dispatch as in training)
  infer_calls: int  # batch-1024 forwards per round
  latency_calls: int  # batch-1 forwards per round, each timed alone
  matmul: int  # n of the n x n float32 matmul that stands for the machine's peak
  torch_threads: int | None  # None: PyTorch's default
  train_batch: int = 128
  infer_batch: int = 1024
  window: int = 200


QUICK = dict(rounds=3, train_steps=1, infer_calls=1, latency_calls=5, matmul=2048)
FULL = dict(rounds=5, train_steps=5, infer_calls=3, latency_calls=20, matmul=4096)


# --- worker side -----------------------------------------------------------------------------


def _reply(obj) -> None:
  sys.stdout.write(_REPLY + json.dumps(obj) + "\n")
  sys.stdout.flush()


def _data(s: Settings) -> dict:
  """The same random inputs in every worker (a fixed seed): timing does not depend on values."""
  import numpy as np

  rng = np.random.default_rng(0)
  f32 = lambda *shape: rng.normal(size=shape).astype(np.float32)
  return dict(
    x_train=f32(s.train_batch, s.window, 6),
    y_train=f32(s.train_batch, 2),
    x_infer=f32(s.infer_batch, s.window, 6),
    x_one=f32(1, s.window, 6),
  )


def _timed(fn) -> float:
  start = time.perf_counter()
  fn()
  return time.perf_counter() - start


class _JaxModel:
  """One model's JAX side: the project's train step and eval forward, each compiled once."""

  def __init__(self, model, data: dict, s: Settings):
    import jax
    import jax.numpy as jnp

    from fdio_jax.config import OptimConfig

    # The jitted eval-mode forward that evaluation runs (`predict_windows` calls it per batch).
    from fdio_jax.models.base import eval_forward
    from fdio_jax.train.state import init_state
    from fdio_jax.train.step import build_steps, make_mesh

    self.s = s
    self.forward = eval_forward(model)
    self.x_infer, self.x_one = jnp.asarray(data["x_infer"]), jnp.asarray(data["x_one"])
    self.first = {}
    out = []
    self.first["infer_s"] = _timed(
      lambda: out.append(jax.block_until_ready(self.forward(self.x_infer)))
    )
    self.infer_out = out[0]
    self.first["latency_s"] = _timed(lambda: jax.block_until_ready(self.forward(self.x_one)))
    self.stream = _StreamDriver.of(self.forward, s)
    # Exactly what `fdio train` does with a model, on one device.
    model.train()
    optim = OptimConfig()
    graphdef, state = init_state(model, optim)
    fns = build_steps(graphdef, state, optim, make_mesh(jax.devices()[:1]))
    self.step = fns.train_step
    self.state, self.rng = fns.replicate((state, jax.random.key(0)))
    self.batch = fns.shard_batch({"features": data["x_train"], "targets": data["y_train"]})
    self.first["train_s"] = _timed(lambda: self._train(1))

  def _train(self, steps: int) -> None:
    import jax

    for _ in range(steps):
      # The state is donated: each step consumes the last one's buffers, as in training.
      self.state, metrics = self.step(self.state, self.batch, self.rng)
    jax.block_until_ready((self.state, metrics))

  def round(self) -> dict:
    import jax

    s = self.s
    train = _timed(lambda: self._train(s.train_steps)) / s.train_steps

    def infer():
      for _ in range(s.infer_calls):
        jax.block_until_ready(self.forward(self.x_infer))

    latency = [
      _timed(lambda: jax.block_until_ready(self.forward(self.x_one)))
      for _ in range(s.latency_calls)
    ]
    stream = None
    if self.stream is not None:
      stream = statistics.median(self.stream.step() for _ in range(s.latency_calls))
    return dict(
      train_s=train,
      infer_s=_timed(infer) / s.infer_calls,
      latency_s=statistics.median(latency),
      stream_s=stream,
    )


class _StreamDriver:
  """A `Streamer` fed a still phone at 200 Hz, primed so that each `step` completes one window.

  The phone lies still: identity orientation, gravity up, noise on every axis; a `step` is one push
  of a stride of samples.
  """

  def __init__(self, streamer, stride: int, s: Settings):
    import numpy as np

    try:
      from fdio_jax.data.recording_checks import STREAM_CHECK_S
    except ImportError:  # a --baseline-tree from before the stream's opening checks
      STREAM_CHECK_S = 0.0

    self.streamer, self.stride, self.rng, self.next = streamer, stride, np.random.default_rng(2), 0
    # Window k completes with sample k * stride + window; the stream returns windows only once its
    # first STREAM_CHECK_S seconds have passed the recording checks. Primed past both, each later
    # push of one stride completes exactly one window.
    opening = stride * math.ceil(STREAM_CHECK_S * 200.0 / stride)
    self._push(opening + s.window + 1)

  @classmethod
  def of(cls, forward, s: Settings):
    from fdio_jax.data import STRIDE

    try:
      from fdio_jax.inference import Streamer
    except ImportError:  # a --baseline-tree from before the streamer
      return None
    return cls(Streamer(forward, window=s.window, stride=STRIDE), STRIDE, s)

  def _samples(self, n: int) -> tuple:
    import numpy as np

    t = (self.next + np.arange(n)) / 200.0
    self.next += n
    gyro = 0.01 * self.rng.normal(size=(n, 3))
    acc = 0.1 * self.rng.normal(size=(n, 3)) + [0.0, 0.0, 9.81]
    return t, gyro, acc, np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))

  def _push(self, n: int):
    return self.streamer.push(*self._samples(n))

  def step(self) -> float:
    """Seconds of one push that completes one window (the samples are made before the clock)."""
    samples = self._samples(self.stride)
    out = []
    seconds = _timed(lambda: out.append(self.streamer.push(*samples)))
    if len(out[0]) != 1:
      raise RuntimeError(f"a push of one stride completed {len(out[0])} windows, not 1")
    return seconds


class _TorchModel:
  """One model's PyTorch twin: an Adam training step in train mode, forwards in inference mode."""

  def __init__(self, twin, channels_first: bool, data: dict, s: Settings, device: str):
    import torch

    from fdio_jax.config import OptimConfig

    self.s, self.twin, self.device = s, twin.to(device), device
    layout = (lambda a: a.transpose(0, 2, 1).copy()) if channels_first else (lambda a: a)
    self.x_train, self.x_infer, self.x_one = (
      torch.from_numpy(layout(data[k])).to(device) for k in ("x_train", "x_infer", "x_one")
    )
    self.y_train = torch.from_numpy(data["y_train"]).to(device)
    self.opt = torch.optim.Adam(twin.parameters(), lr=OptimConfig().lr)
    twin.eval()
    with torch.inference_mode():
      # Also the warm-up of the batch-1024 forward.
      self.infer_out = twin(self.x_infer).cpu().numpy()
    self.first = dict(latency_s=self._latency(), train_s=self._timed(lambda: self._train(1)))

  def _timed(self, fn) -> float:
    return _timed(torch_synced(fn, self.device))

  def _train(self, steps: int) -> None:
    import torch.nn.functional as F

    self.twin.train()
    for _ in range(steps):
      self.opt.zero_grad(set_to_none=True)
      loss = F.mse_loss(self.twin(self.x_train), self.y_train)
      loss.backward()
      self.opt.step()

  def _latency(self) -> float:
    import torch

    self.twin.eval()
    with torch.inference_mode():
      return self._timed(lambda: self.twin(self.x_one))

  def round(self) -> dict:
    import torch

    s = self.s
    train = self._timed(lambda: self._train(s.train_steps)) / s.train_steps
    self.twin.eval()
    with torch.inference_mode():
      infer = self._timed(lambda: [self.twin(self.x_infer) for _ in range(s.infer_calls)])
    latency = [self._latency() for _ in range(s.latency_calls)]
    return dict(train_s=train, infer_s=infer / s.infer_calls, latency_s=statistics.median(latency))


def _shared_twin(name: str, model):
  """(PyTorch twin holding `model`'s weights, whether it takes channels-first input).

  `model` is changed too: FDIO's BatchNorm statistics are randomised (fresh ones are the identity,
  under which the check could not see them mixed up); RoNIN's weights are replaced by the twin's.
  """
  from fdio_jax.models.fdio import FDIOConfig
  from fdio_jax.models.torch_interop import load_torch_state_dict

  # The PyTorch twins live beside the tests that check them against our models.
  sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "tests"))
  import torch_twins

  if isinstance(getattr(model, "config", None), FDIOConfig):
    torch_twins.randomize_norms(model, seed=1)
    return torch_twins.copy_fdio_params(model, torch_twins.fdio(model.config)), False
  if name == "ronin_resnet18":
    twin = torch_twins.ronin_resnet1d(seed=0)  # random BatchNorm statistics of its own
    load_torch_state_dict(name, model, twin.state_dict())
    return twin, True
  raise ValueError(f"no PyTorch twin for {name!r}; models with one: {MODELS_WITH_TWINS}")


class _Matmul:
  """The n x n float32 matmul that stands for the machine's peak: jitted JAX and torch.mm."""

  def __init__(self, n: int, device: str):
    import jax
    import jax.numpy as jnp
    import numpy as np
    import torch

    rng = np.random.default_rng(1)
    a, b = (rng.normal(size=(n, n)).astype(np.float32) for _ in range(2))
    self.flop = 2.0 * n**3
    mm = jax.jit(jnp.matmul)
    ja, jb = jnp.asarray(a), jnp.asarray(b)
    self.jax = lambda: jax.block_until_ready(mm(ja, jb))
    ta, tb = torch.from_numpy(a).to(device), torch.from_numpy(b).to(device)
    self.torch = torch_synced(lambda: torch.mm(ta, tb), device)
    self.jax(), self.torch()  # compile / warm up

  def round(self) -> dict:
    return dict(jax_s=_timed(self.jax), torch_s=_timed(self.torch))


def _count_flops(s: Settings) -> None:
  """Replies with each model's forward MFLOPs per window, as `fdio models` counts them."""
  from fdio_jax.models.summary import mflops_per_window

  _reply(dict(mflops={name: mflops_per_window(name, window=s.window) for name in s.models}))


def _worker(label: str, s: Settings, with_torch: bool) -> None:
  """Builds and compiles everything, replies once ("ready"), then one reply per "round" line."""
  import jax
  import numpy as np

  import fdio_jax
  from fdio_jax.models import build_model

  # Python finds fdio_jax on PYTHONPATH before the venv's editable install: check it did.
  tree = pathlib.Path.cwd().resolve()
  where = pathlib.Path(fdio_jax.__file__).resolve()
  if tree not in where.parents:
    raise RuntimeError(f"worker {label}: fdio_jax imported from {where}, not from {tree}")
  data = _data(s)
  ready = dict(
    label=label,
    fdio_jax=str(where.parent),
    jax=jax.__version__,
    devices=[str(d) for d in jax.devices()[:1]],
    compile={},
    check={},
    torch_first={},
  )
  jax_side, torch_side = {}, {}
  if with_torch:
    import torch

    if s.torch_threads:
      torch.set_num_threads(s.torch_threads)
    device = torch_device()
    # On a GPU both sides take float32 matmuls and convolutions in TF32, JAX's default there.
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = True
    ready.update(
      torch=torch.__version__, torch_threads=torch.get_num_threads(), torch_device=device
    )
  for name in s.models:
    model = build_model(name, seed=0)
    twin = None
    if with_torch:
      twin, channels_first = _shared_twin(name, model)
    jax_side[name] = _JaxModel(model, data, s)
    ready["compile"][name] = jax_side[name].first
    if twin is not None:
      torch_side[name] = _TorchModel(twin, channels_first, data, s, device)
      got, expected = np.asarray(jax_side[name].infer_out), torch_side[name].infer_out
      diff = float(np.max(np.abs(got - expected)))
      ready["check"][name] = dict(
        max_abs_diff=diff, max_abs_output=float(np.max(np.abs(expected))), windows=int(len(got))
      )
      # Different summation orders only: float32 on outputs of order 1 m/s (TF32 on a GPU).
      tol = 1e-4 if device == "cpu" else 2e-2
      np.testing.assert_allclose(
        got, expected, rtol=tol, atol=tol, err_msg=f"{name}: JAX and PyTorch twin outputs differ"
      )
      ready["torch_first"][name] = torch_side[name].first
  matmul = None
  if with_torch:
    matmul = _Matmul(s.matmul, device)
    ready["matmul_flop"] = matmul.flop
  _reply(dict(ready=ready))
  for line in sys.stdin:
    if line.strip() != "round":
      break
    out = dict(jax={n: m.round() for n, m in jax_side.items()})
    if with_torch:
      out["torch"] = {n: m.round() for n, m in torch_side.items()}
      out["matmul"] = matmul.round()
    _reply(out)


# --- parent side -----------------------------------------------------------------------------


class _Worker:
  """A worker subprocess for one tree; `request` sends a line and waits for its JSON reply."""

  def __init__(self, label: str, tree: pathlib.Path, s: Settings, role: str):
    self.label, self.tree = label, tree
    cmd = [
      sys.executable,
      str(pathlib.Path(__file__).resolve()),
      "--worker",
      label,
      "--worker-role",
      role,
      "--worker-settings",
      json.dumps(dataclasses.asdict(s)),
    ]
    env = dict(os.environ, PYTHONPATH=str(tree))
    self.proc = subprocess.Popen(
      cmd, cwd=tree, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1
    )

  def receive(self) -> dict:
    for line in self.proc.stdout:
      if line.startswith(_REPLY):
        reply = json.loads(line[len(_REPLY) :])
        if "error" in reply:
          raise RuntimeError(f"worker {self.label} failed:\n{reply['error']}")
        return reply
    raise RuntimeError(f"worker {self.label} exited (status {self.proc.wait()}) before replying")

  def request(self, line: str) -> dict:
    self.proc.stdin.write(line + "\n")
    self.proc.stdin.flush()
    return self.receive()

  def close(self) -> None:
    if self.proc.poll() is None:
      self.proc.stdin.close()
      self.proc.wait(timeout=60)


def _git_describe(tree: pathlib.Path) -> str:
  run = lambda *a: subprocess.run(
    ["git", "-C", str(tree), *a], capture_output=True, text=True
  ).stdout.strip()
  commit = run("rev-parse", "--short", "HEAD") or "not a git checkout"
  dirty = run("status", "--porcelain", "--untracked-files=no")
  return commit + (" + uncommitted changes" if dirty else "")


def _summarise(ready: dict, rounds: list[dict], side: str, s: Settings) -> dict:
  """Medians over rounds of one side's per-model timings -> rates, latency, compile times."""
  out = {}
  for name in s.models:
    med = {
      k: statistics.median(r[side][name][k] for r in rounds)
      for k in ("train_s", "infer_s", "latency_s")
    }
    row = dict(
      train_wps=s.train_batch / med["train_s"],
      infer_wps=s.infer_batch / med["infer_s"],
      latency_ms=1e3 * med["latency_s"],
      per_round=[r[side][name] for r in rounds],
    )
    first = ready["compile" if side == "jax" else "torch_first"][name]
    # A first call is trace + compile + one run; less a steady run, it is the compile time.
    row["compile_s"] = {k.replace("_s", ""): first[k] - med[k] for k in first}
    streams = [r[side][name].get("stream_s") for r in rounds]
    row["stream_ms"] = None if None in streams else 1e3 * statistics.median(streams)
    out[name] = row
  return out


def _fmt(x: float | None, digits: int = 3) -> str:
  if x is None:
    return "-"
  if abs(x) >= 100:
    return f"{x:,.0f}"
  return f"{x:.{digits}g}"


def _markdown(result: dict) -> str:
  s, info = result["settings"], result["machine"]
  peak = result["matmul_gflops"]["jax"]
  lines = [
    "# Training step and inference: JAX vs PyTorch twins",
    "",
    f"- machine: {info['cpu']}; load average {info['load_start']} at the start, "
    f"{info['load_end']} at the end",
    f"- jax {info['jax']} ({info['jax_device']}), torch {info['torch']} "
    f"({info['torch_threads']} threads), python {info['python']}",
    "- " + "; ".join(f"{label} tree: {tree}" for label, tree in result["trees"].items()),
    f"- {s['rounds']} rounds (medians); per round {s['train_steps']} train steps, "
    f"{s['infer_calls']} batch-{s['infer_batch']} forwards, {s['latency_calls']} batch-1 "
    f"forwards (median); wall time {result['wall_s']:.0f} s",
    f"- {s['matmul']}x{s['matmul']} float32 matmul: JAX {_fmt(peak)} GFLOP/s, torch.mm "
    f"{_fmt(result['matmul_gflops']['torch'])} GFLOP/s; GFLOP/s columns give the fraction of "
    "the JAX matmul's rate in brackets",
  ]
  if result["flops_alongside_compile"]:
    lines.append(
      "- --quick: the MFLOPs were counted while the workers compiled, so compile times read high"
    )
  lines.append("")
  has_base = "baseline" in result["trees"]
  head = [
    "model",
    "measure",
    "JAX",
    "PyTorch",
    "JAX vs PyTorch",
    "JAX GFLOP/s",
    "PyTorch GFLOP/s",
  ] + (["baseline JAX", "current vs baseline"] if has_base else [])
  lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
  measures = (
    ("train_wps", f"train step, batch {s['train_batch']} (windows/s)", 3.0),
    ("infer_wps", f"inference, batch {s['infer_batch']} (windows/s)", 1.0),
    ("latency_ms", "latency, batch 1 (ms)", None),
    ("stream_ms", "streaming, one window (ms, Streamer)", None),
  )
  for name, m in result["models"].items():
    for key, label, flop_factor in measures:
      j, t = m["jax"][key], m["torch"].get(key)
      # Speed ratios (>1: the first is faster): rates divide one way, latencies the other.
      speed = (lambda a, b: a / b) if not key.endswith("_ms") else (lambda a, b: b / a)

      def gflops(v, m=m, flop_factor=flop_factor):
        if flop_factor is None:  # one window per call
          g = m["mflops"] / v  # MFLOP per ms = GFLOP/s
        else:
          g = flop_factor * m["mflops"] * v / 1e3
        return f"{_fmt(g)} ({g / peak:.2f})"

      ratio = lambda a, b, speed=speed: "-" if a is None or b is None else f"{speed(a, b):.2f}x"
      gf = lambda v, gflops=gflops: "-" if v is None else gflops(v)
      cells = [name, label, _fmt(j), _fmt(t), ratio(j, t), gf(j), gf(t)]
      if has_base:
        b = m["baseline"][key]
        cells += [_fmt(b), ratio(j, b)]
      lines.append("| " + " | ".join(cells) + " |")
  lines += [
    "",
    "| model | MFLOPs/window | JAX compile: train step / forward b1024 / forward b1 (s)"
    + (" | baseline compile (s)" if has_base else "")
    + " | check: max abs diff |",
    "|---|---|---|" + ("---|" if has_base else "") + "---|",
  ]
  # First call less a steady one: under load a small compile can come out at or below 0.
  sec = lambda x: f"{x:.1f}" if x >= 0.05 else "~0"
  compile_cells = lambda c: f"{sec(c['train'])} / {sec(c['infer'])} / {sec(c['latency'])}"
  for name, m in result["models"].items():
    c = m["jax"]["compile_s"]
    row = [name, f"{m['mflops']:.1f}", compile_cells(c)]
    if has_base:
      row.append(compile_cells(m["baseline"]["compile_s"]))
    check = m["check"]
    row.append(f"{check['max_abs_diff']:.1e} (outputs up to {check['max_abs_output']:.2f})")
    lines.append("| " + " | ".join(row) + " |")
  return "\n".join(lines) + "\n"


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument(
    "--quick",
    action="store_true",
    help=f"few rounds and steps ({QUICK}), for a check in a few minutes",
  )
  parser.add_argument(
    "--models", nargs="+", default=["fdio", "ronin_resnet18"], choices=MODELS_WITH_TWINS
  )
  parser.add_argument("--out", type=pathlib.Path, default=REPO_ROOT / "benchmarks" / "results")
  parser.add_argument(
    "--baseline-tree",
    type=pathlib.Path,
    default=None,
    help="another checkout of the repository (e.g. a git worktree of the "
    "previous commit) whose JAX side is timed in the same run",
  )
  for name, default in FULL.items():
    parser.add_argument(
      f"--{name.replace('_', '-')}",
      type=int,
      default=None,
      help=f"default {default} ({QUICK[name]} with --quick)",
    )
  parser.add_argument(
    "--torch-threads",
    type=int,
    default=None,
    help="torch.set_num_threads (default: PyTorch's own choice)",
  )
  parser.add_argument("--worker", help=argparse.SUPPRESS)
  parser.add_argument("--worker-settings", help=argparse.SUPPRESS)
  parser.add_argument(
    "--worker-role", choices=("jax", "jax+torch", "flops"), help=argparse.SUPPRESS
  )
  args = parser.parse_args()

  if args.worker:
    try:
      settings = Settings(**json.loads(args.worker_settings))
      if args.worker_role == "flops":
        _count_flops(settings)
      else:
        _worker(args.worker, settings, with_torch=args.worker_role == "jax+torch")
    except BaseException:
      _reply(dict(error=traceback.format_exc()))
      raise
    return

  counts = {
    k: getattr(args, k) if getattr(args, k) is not None else (QUICK if args.quick else FULL)[k]
    for k in FULL
  }
  s = Settings(models=args.models, torch_threads=args.torch_threads, **counts)
  start = time.perf_counter()
  say = lambda msg: print(
    f"[{time.perf_counter() - start:5.0f} s] {msg}", file=sys.stderr, flush=True
  )
  load_start = " ".join(f"{x:.1f}" for x in os.getloadavg())
  trees = {"current": REPO_ROOT}
  if args.baseline_tree is not None:
    trees["baseline"] = args.baseline_tree.resolve()
    if not (trees["baseline"] / "fdio_jax").is_dir():
      parser.error(f"--baseline-tree {trees['baseline']} has no fdio_jax package")
  workers, ready, flops = {}, {}, None
  try:
    # The MFLOP count compiles the forward with every loop unrolled (minutes for FDIO on 2 CPUs).
    # --quick lets it run beside the workers' compilations (which then read high) to save that
    # time; otherwise it runs first, alone. It is always done before the first timed round.
    say("counting MFLOPs" + (" beside the compilations" if args.quick else ""))
    flops = _Worker("flops", REPO_ROOT, s, role="flops")
    if not args.quick:
      mflops = flops.receive()["mflops"]
      say(f"MFLOPs per window: {mflops}")
    # The timing workers start one after the other, so that their compilations do not overlap.
    for label, tree in trees.items():
      role = "jax+torch" if label == "current" else "jax"
      say(f"{label}: building and compiling ({role}) in {tree}")
      workers[label] = _Worker(label, tree, s, role=role)
      ready[label] = workers[label].receive()["ready"]
      say(f"{label}: ready")
    if args.quick:
      mflops = flops.receive()["mflops"]
      say(f"MFLOPs per window: {mflops}")
    flops.close()
    rounds = {label: [] for label in workers}
    for r in range(s.rounds):
      # ABBA: alternate which tree goes first, so neither always runs after the other.
      order = list(workers) if r % 2 == 0 else list(workers)[::-1]
      for label in order:
        rounds[label].append(workers[label].request("round"))
      say(f"round {r + 1}/{s.rounds} done")
  finally:
    for w in [flops, *workers.values()]:
      if w is not None:
        w.close()

  cur = ready["current"]
  jax_rows = _summarise(cur, rounds["current"], "jax", s)
  torch_rows = _summarise(cur, rounds["current"], "torch", s)
  base_rows = (
    _summarise(ready["baseline"], rounds["baseline"], "jax", s) if "baseline" in workers else None
  )
  matmul = {
    k: cur["matmul_flop"]
    / 1e9
    / statistics.median(r["matmul"][f"{k}_s"] for r in rounds["current"])
    for k in ("jax", "torch")
  }
  result = dict(
    settings=dataclasses.asdict(s),
    machine=dict(
      cpu=cpu_name(),
      load_start=load_start,
      load_end=" ".join(f"{x:.1f}" for x in os.getloadavg()),
      jax=cur["jax"],
      jax_device=cur["devices"][0],
      torch=cur["torch"],
      torch_threads=cur["torch_threads"],
      python=platform.python_version(),
    ),
    trees={label: f"{tree} ({_git_describe(tree)})" for label, tree in trees.items()},
    matmul_gflops=matmul,
    flops_alongside_compile=args.quick,
    models={
      name: dict(
        mflops=mflops[name],
        check=cur["check"][name],
        jax=jax_rows[name],
        torch=torch_rows[name],
        **({"baseline": base_rows[name]} if base_rows else {}),
      )
      for name in s.models
    },
    workers=ready,
    wall_s=time.perf_counter() - start,
  )
  md = _markdown(result)
  args.out.mkdir(parents=True, exist_ok=True)
  (args.out / "bench_train_step.json").write_text(json.dumps(result, indent=2) + "\n")
  (args.out / "bench_train_step.md").write_text(md)
  print(md)
  print(f"wrote {args.out / 'bench_train_step.json'} and {args.out / 'bench_train_step.md'}")


if __name__ == "__main__":
  main()

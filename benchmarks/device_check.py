"""What the project wants to know from an accelerator, in one run of a few minutes.

Run by `benchmarks/device_check.sh` (which first installs the wheels sent beside the tree), on
whatever JAX's default backend is. Four steps, each in a subprocess with its own time limit, each
recorded whatever its outcome (a step that fails or runs out of time does not stop the others):

1. tests: the test files that touch the backend (the sharded training step over the devices, every
   selective-scan form against the sequential reference, export and reload for the platform), with
   pytest's JUnit report summarised (passed, failed, skipped, and each failure's first line);
2. scan: `bench_scan.py --quick` (FDIO's four scans and two sweep rows, every form against
   PyTorch eager, on the GPU where torch sees one);
3. step: `bench_train_step.py --quick` (FDIO's and RoNIN ResNet's training step, batch-1024
   inference and batch-1 latency against their PyTorch twins on the same device);
4. train: a short FDIO training at the paper's widths on simulated walks generated there
   (`fdio train`, data.format "synthetic"), its windows/s from metrics.jsonl (the first logged
   interval, which holds the compilation, left out).

Writes to --out (at most 8 files, so that all of them come back from a lent machine):
device_check.json (every step's outcome, its figures and the machine), device_check.md (the same
as tables), device_check.log (every step's output), junit.xml, bench_scan.json and
bench_train_step.json.

  python benchmarks/device_check.py --out DIR [--smoke]

--smoke runs every step at a size the project's 2-core CPU finishes in about 5 minutes (the same
tests, one-round benchmarks of fewer shapes and models, a smaller FDIO for a few steps): a check
of the script itself, not figures to report.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import platform
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
BENCHMARKS = REPO_ROOT / "benchmarks"
TEST_FILES = ("tests/test_train_step.py", "tests/test_ops_scan.py", "tests/test_export.py")
# Of those: the step on 1 and 4 devices (skipped where the backend has fewer), every scan form
# against the float64 reference and their gradients, and an export reloaded for the platform.
TEST_FILTER = "one_device_and_four or float64_reference or gradients_agree or load_exported"


@dataclasses.dataclass(frozen=True)
class Sizes:
  """How much each step does, and the seconds it may take."""

  scan_args: tuple[str, ...]
  step_args: tuple[str, ...]
  train_overrides: tuple[str, ...]
  limits_s: dict[str, int]


# On an accelerator: the issue's 5 minutes in all, the wheels' install and JAX's start included.
FULL = Sizes(
  scan_args=("--quick",),
  step_args=("--quick",),
  train_overrides=(
    "--config.data.synthetic_walks=6",
    "--config.data.synthetic_minutes=2.0",
    "--config.train.epochs=1",
    "--config.train.max_steps_per_epoch=120",
    "--config.train.log_every=20",
  ),
  limits_s={"tests": 90, "scan": 60, "step": 75, "train": 60},
)
SMOKE = Sizes(
  scan_args=("--quick", "--no-sweep", "--repeats", "1", "--torch-threads", "1"),
  step_args=(
    "--quick",
    "--models",
    "ronin_resnet18",
    "--rounds",
    "1",
    "--latency-calls",
    "1",
    "--matmul",
    "512",
  ),
  train_overrides=(
    "--config.data.synthetic_walks=3",
    "--config.data.synthetic_minutes=1.0",
    "--config.model.widths=(16, 32, 64, 128)",
    "--config.train.epochs=1",
    "--config.train.batch_size=32",
    "--config.train.max_steps_per_epoch=12",
    "--config.train.log_every=4",
  ),
  limits_s={"tests": 300, "scan": 240, "step": 300, "train": 300},
)


def _run(name: str, command: list[str], limit_s: int, log) -> dict:
  """Runs `command` from the repository root; returns its outcome, its output going to `log`."""
  log.write(f"\n===== {name}: {' '.join(command)} (limit {limit_s} s)\n")
  log.flush()
  start = time.perf_counter()
  # A session of its own, so that a step out of time is ended with everything it started (the
  # benchmarks' worker processes), which would otherwise hold the device during the next step.
  step = subprocess.Popen(
    command, cwd=REPO_ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
  )
  try:
    code = step.wait(timeout=limit_s)
    outcome = "ok" if code == 0 else f"exit status {code}"
  except subprocess.TimeoutExpired:
    os.killpg(step.pid, signal.SIGKILL)
    step.wait()
    outcome = f"timed out after {limit_s} s"
  seconds = time.perf_counter() - start
  log.write(f"===== {name}: {outcome} in {seconds:.1f} s\n")
  log.flush()
  return {"outcome": outcome, "seconds": round(seconds, 1)}


def _machine() -> dict:
  """The backend, its devices, the host CPU and the versions the figures came from."""
  import jax

  sys.path.insert(0, str(BENCHMARKS))
  from timing import cpu_name

  info = {
    "backend": jax.default_backend(),
    "devices": [f"{d.platform}: {d.device_kind}" for d in jax.devices()],
    "host": cpu_name(),
    "python": platform.python_version(),
    "jax": jax.__version__,
  }
  try:
    import torch

    info["torch"] = torch.__version__
    info["torch_cuda"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
  except ImportError:
    info["torch"] = None
  return info


def _test_summary(junit: pathlib.Path) -> dict:
  """Counts and the failures (test id and the first line of its message) of a JUnit report."""
  if not junit.is_file():
    return {}
  counts = {"passed": 0, "failed": 0, "skipped": 0}
  failures, skips = [], {}
  for case in ET.parse(junit).getroot().iter("testcase"):
    test = f"{case.get('classname')}::{case.get('name')}"
    problem = case.find("failure")
    problem = case.find("error") if problem is None else problem
    skipped = case.find("skipped")
    if problem is not None:
      counts["failed"] += 1
      failures.append({"test": test, "message": (problem.get("message") or "").splitlines()[:1]})
    elif skipped is not None:
      counts["skipped"] += 1
      reason = skipped.get("message") or ""
      skips[reason] = skips.get(reason, 0) + 1
    else:
      counts["passed"] += 1
  return {**counts, "failures": failures, "skip_reasons": skips}


def _training_rates(workdir: pathlib.Path) -> dict:
  """windows/s of each logged training interval after the first (which holds the compilation)."""
  path = workdir / "metrics.jsonl"
  if not path.is_file():
    return {}
  rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
  rates = [r["windows_per_s"] for r in rows if r.get("type") == "train"][1:]
  return {
    "intervals": len(rates),
    "median_windows_per_s": statistics.median(rates) if rates else None,
  }


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--out", type=pathlib.Path, required=True)
  parser.add_argument("--smoke", action="store_true", help="every step at a CPU-sized check size")
  args = parser.parse_args()
  sizes = SMOKE if args.smoke else FULL
  args.out.mkdir(parents=True, exist_ok=True)
  work = pathlib.Path(tempfile.mkdtemp(prefix="fdio-device-check-"))
  python = sys.executable
  report = {"smoke": args.smoke, "machine": _machine(), "steps": {}}
  with open(args.out / "device_check.log", "w") as log:
    junit = args.out / "junit.xml"
    tests = [python, "-m", "pytest", "-q", "-o", "addopts=", "-m", "not slow", *TEST_FILES]
    tests += ["-k", TEST_FILTER, f"--junitxml={junit}", "-p", "no:cacheprovider"]
    report["steps"]["tests"] = {
      **_run("tests", tests, sizes.limits_s["tests"], log),
      **_test_summary(junit),
    }

    for name, script, extra in (
      ("scan", "bench_scan.py", sizes.scan_args),
      ("step", "bench_train_step.py", sizes.step_args),
    ):
      out = work / name
      command = [python, str(BENCHMARKS / script), *extra, "--out", str(out)]
      report["steps"][name] = _run(name, command, sizes.limits_s[name], log)
      for saved in out.glob("*.json"):
        shutil.copy(saved, args.out / saved.name)
        report["steps"][name]["rows"] = json.loads(saved.read_text())

    train_dir = work / "train"
    command = [python, "-m", "fdio_jax", "train", "--config", "configs/synthetic.py"]
    command += ["--workdir", str(train_dir), f"--config.data.root={work / 'walks'}"]
    report["steps"]["train"] = {
      **_run("train", command + list(sizes.train_overrides), sizes.limits_s["train"], log),
      **_training_rates(train_dir),
    }

  (args.out / "device_check.json").write_text(json.dumps(report, indent=1))
  (args.out / "device_check.md").write_text(_tables(report, work))
  shutil.rmtree(work, ignore_errors=True)
  print(f"wrote {', '.join(sorted(p.name for p in args.out.iterdir()))} to {args.out}")


def _tables(report: dict, work: pathlib.Path) -> str:
  """device_check.md: the machine, each step's outcome, and the benchmarks' own tables."""
  machine, steps = report["machine"], report["steps"]
  lines = [
    f"# Device check{' (smoke size)' if report['smoke'] else ''}",
    "",
    f"Backend {machine['backend']}: {', '.join(machine['devices'])}; host {machine['host']}; "
    f"python {machine['python']}, jax {machine['jax']}, torch {machine.get('torch')} "
    f"(CUDA device: {machine.get('torch_cuda')}).",
    "",
    "| step | outcome | seconds | figures |",
    "|---|---|---|---|",
  ]
  tests, train = steps["tests"], steps["train"]
  figures = {
    "tests": f"{tests.get('passed', 0)} passed, {tests.get('failed', 0)} failed, "
    f"{tests.get('skipped', 0)} skipped",
    "scan": "bench_scan tables below",
    "step": "bench_train_step tables below",
    "train": f"{train.get('median_windows_per_s') or 0:,.0f} windows/s (median of "
    f"{train.get('intervals', 0)} intervals after the first)",
  }
  for name, step in steps.items():
    lines.append(f"| {name} | {step['outcome']} | {step['seconds']} | {figures[name]} |")
  for failure in tests.get("failures", []):
    lines.append(f"\nFailed: `{failure['test']}`: {' '.join(failure['message'])}")
  for reason, count in tests.get("skip_reasons", {}).items():
    lines.append(f"\nSkipped ({count}): {reason}")
  for name in ("scan", "step"):
    for table in sorted((work / name).glob("*.md")):
      lines += ["", f"## {name}: {table.name}", "", table.read_text()]
  return "\n".join(lines) + "\n"


if __name__ == "__main__":
  # JAX takes 75 % of a GPU's memory at its first use unless told not to; the PyTorch baselines
  # share the device with it.
  os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")
  main()

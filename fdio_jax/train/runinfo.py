"""`run.json`: how a workdir's run was produced, so that a result copied out of it names its
command.

One entry per invocation of `fdio train` on the workdir (a resumed run has several): the command
line, the source commit of the fdio_jax that ran (and whether its tree had uncommitted changes),
start and end times (UTC, ISO 8601), wall time in s, how it ended, and the machine (CPU model and
core count, JAX backend and devices). The total wall time is the sum over the invocations.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import os
import pathlib
import platform
import shlex
import subprocess
import sys
import time
from collections.abc import Iterator

import jax

RUN_FILE = "run.json"


def source_commit() -> dict:
  """{"commit": HEAD of the git tree holding this fdio_jax, "dirty": bool}; None values when the
  package is not in a git checkout (an installed wheel) or git is absent."""
  here = pathlib.Path(__file__).resolve().parent

  def git(*args: str) -> str | None:
    try:
      done = subprocess.run(
        ["git", "-C", str(here), *args], capture_output=True, text=True, timeout=30
      )
    except (OSError, subprocess.TimeoutExpired):
      return None
    return done.stdout.strip() if done.returncode == 0 else None

  commit = git("rev-parse", "HEAD")
  status = git("status", "--porcelain", "--untracked-files=no") if commit else None
  return {"commit": commit, "dirty": None if status is None else bool(status)}


def machine() -> dict:
  """The hardware that ran: CPU model and logical cores, JAX backend, device kinds and count."""
  cpu = platform.processor() or None
  with contextlib.suppress(OSError):
    for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
      if line.startswith("model name"):
        cpu = line.split(":", 1)[1].strip()
        break
  devices = jax.devices()
  return {
    "cpu": cpu,
    "cpu_count": os.cpu_count(),
    "system": platform.system(),
    "backend": jax.default_backend(),
    "devices": sorted({d.device_kind for d in devices}),
    "device_count": len(devices),
    "process_count": jax.process_count(),
    "jax": jax.__version__,
  }


def _now() -> str:
  return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


@contextlib.contextmanager
def recorded_invocation(workdir: str | os.PathLike, argv: list[str]) -> Iterator[None]:
  """Appends this invocation to `workdir`/run.json when the body ends, however it ends.

  Only process 0 writes. `argv` is the command line after the program name (``sys.argv[1:]``);
  it is recorded as ``fdio <argv>``. JAX is only asked about processes and devices when the body
  has ended, since a multi-process body must call `jax.distributed.initialize` before anything
  touches the backend.
  """
  entry = {
    "command": shlex.join(["fdio", *argv]),
    **source_commit(),
    "started": _now(),
    "python": sys.version.split()[0],
  }
  start = time.perf_counter()
  outcome = "interrupted"
  try:
    yield
    outcome = "finished"
  except Exception as e:
    outcome = f"failed: {type(e).__name__}: {e}"
    raise
  finally:
    if jax.process_index() == 0:
      _append(
        workdir,
        {
          **entry,
          "finished": _now(),
          "outcome": outcome,
          "machine": machine(),
          "wall_s": round(time.perf_counter() - start, 1),
        },
      )


def _append(workdir: str | os.PathLike, entry: dict) -> None:
  path = pathlib.Path(workdir) / RUN_FILE
  path.parent.mkdir(parents=True, exist_ok=True)
  record = json.loads(path.read_text()) if path.exists() else {"invocations": []}
  record["invocations"].append(entry)
  record["total_wall_s"] = round(sum(e["wall_s"] for e in record["invocations"]), 1)
  path.write_text(json.dumps(record, indent=2) + "\n")

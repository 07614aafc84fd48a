"""`run.json`: how a workdir's run was produced.

It is kept so that a result copied out of the workdir names its command.

One entry per invocation of `fdio train` on the workdir (a resumed run has several): the command
line, the source commit of the fdio_jax that ran (and whether its tree had uncommitted changes),
start and end times (UTC, ISO 8601), wall time in s, how it ended, and the machine (CPU model and
core count, JAX backend and devices). The total wall time is the sum over the invocations. An
invocation is entered as "running" when it starts training and completed when it ends, so that
one killed without cleanup is still on record, closed by the next (`Invocation`).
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

from fdio_jax.errors import FdioError

RUN_FILE = "run.json"


def source_commit() -> dict:
  """{"commit": HEAD of the git tree holding this fdio_jax, "dirty": bool}.

  None values when the package is not in a git checkout (an installed wheel) or git is absent.
  """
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


RUNNING = "running"
KILLED = (
  "killed: ended without recording its end (SIGKILL, a lost machine); finished and wall_s are "
  "the workdir's last write before the next invocation (metrics.jsonl, checkpoints/)"
)


class Invocation:
  """This invocation's entry in `workdir`/run.json (process 0 writes; others do nothing).

  `begin` enters it as "running" once the body has settled the workdir (after a ``--restart``
  move, which takes the old run.json with it), so that a process killed without cleanup still
  leaves its command, commit and start; `end` completes it. An entry still "running" when the
  next invocation begins was killed: it is closed as `KILLED`, its end taken from the workdir's
  last write. (Two invocations on one workdir at once are not supported, here as for checkpoints.)
  """

  def __init__(self, workdir: str | os.PathLike, argv: list[str]):
    self.path = pathlib.Path(workdir) / RUN_FILE
    self.entry = {
      "command": shlex.join(["fdio", *argv]),
      **source_commit(),
      "started": _now(),
      "python": sys.version.split()[0],
    }
    self._clock = time.perf_counter()
    self._index: int | None = None  # this entry's place in run.json, once `begin` wrote it

  def begin(self) -> None:
    """Closes the entries of killed invocations and enters this one as "running" (process 0)."""
    if jax.process_index() != 0:
      return
    record = self._read()
    last_write = _last_training_write(self.path.parent)
    for e in record["invocations"]:
      if e.get("outcome") == RUNNING:
        try:
          start = datetime.datetime.fromisoformat(e["started"])
        except (KeyError, TypeError, ValueError):  # an entry edited by hand: its start unknown
          start = last_write or datetime.datetime.now(datetime.UTC)
        end = max(start, last_write or start)
        e.update(finished=end.isoformat(timespec="seconds"), outcome=KILLED)
        e["wall_s"] = round((end - start).total_seconds(), 1)
    self._index = len(record["invocations"])
    record["invocations"].append({**self.entry, "outcome": RUNNING})
    self._write(record)

  def end(self, outcome: str) -> None:
    """Completes this invocation's entry (process 0).

    Nothing is written when `begin` never ran: the invocation was refused before it took the
    workdir (another config, another run training in it), whose record is not its to change.
    """
    if jax.process_index() != 0 or self._index is None:
      return
    entry = {
      **self.entry,
      "finished": _now(),
      "outcome": outcome,
      "machine": machine(),
      "wall_s": round(time.perf_counter() - self._clock, 1),
    }
    try:
      record = self._read()
    except FdioError as e:  # damaged while the run trained: say so, and hide nothing of the run's
      print(f"warning: this run is not recorded: {e}", file=sys.stderr, flush=True)
      return
    if self._index < len(record["invocations"]):
      record["invocations"][self._index] = entry
    else:  # run.json was removed or rewritten while the run trained
      record["invocations"].append(entry)
    self._write(record)

  def _read(self) -> dict:
    """run.json's record ({"invocations": [...]}); an empty one when the file is absent.

    Raises:
      FdioError: the file is unreadable or is not such a record (checked before training, in
        `begin`, so that it never hides the run's own outcome).
    """
    if not self.path.exists():
      return {"invocations": []}
    try:
      record = json.loads(self.path.read_text())
    except (OSError, ValueError) as e:
      raise FdioError(f"{self.path}: cannot be read as a run record ({e})") from None
    entries = record.get("invocations") if isinstance(record, dict) else None
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
      raise FdioError(
        f"{self.path}: not a run record (an object whose 'invocations' is a list of objects); "
        "move it aside to train here"
      )
    return record

  def _write(self, record: dict) -> None:
    record["total_wall_s"] = round(sum(e.get("wall_s", 0.0) for e in record["invocations"]), 1)
    self.path.parent.mkdir(parents=True, exist_ok=True)
    self.path.write_text(json.dumps(record, indent=2) + "\n")


def _last_training_write(workdir: pathlib.Path) -> datetime.datetime | None:
  """UTC time of the newest write to metrics.jsonl or checkpoints/, None if neither exists.

  Those are what training writes as it goes.
  """
  folder = workdir / "checkpoints"
  paths = [workdir / "metrics.jsonl", folder, *(folder.iterdir() if folder.is_dir() else ())]
  times = [p.stat().st_mtime for p in paths if p.exists()]
  return datetime.datetime.fromtimestamp(max(times), datetime.UTC) if times else None


@contextlib.contextmanager
def recorded_invocation(workdir: str | os.PathLike, argv: list[str]) -> Iterator[Invocation]:
  """Records this invocation in `workdir`/run.json, however it ends (`Invocation`).

  `argv` is the command line after the program name (``sys.argv[1:]``); it is recorded as
  ``fdio <argv>``. The body calls the yielded invocation's `begin` once it has joined its process
  group (`jax.distributed.initialize` must come before anything touches the backend, so JAX is
  asked nothing before) and settled the workdir; the entry is completed when the body ends.
  """
  invocation = Invocation(workdir, argv)
  outcome = "interrupted"
  try:
    yield invocation
    outcome = "finished"
  except Exception as e:
    outcome = f"failed: {type(e).__name__}: {e}"
    raise
  finally:
    invocation.end(outcome)

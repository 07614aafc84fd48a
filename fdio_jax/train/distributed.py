"""Multi-process setup: the same command on every host, `jax.distributed.initialize` first."""

from __future__ import annotations

import os
import sys
import threading

import jax

from fdio_jax.config import DistributedConfig, check_address
from fdio_jax.errors import ConfigError

# What `jax.distributed.initialize()` raises before it starts anything (jax/_src/distributed.py):
# when its auto-detection finds no cluster environment, and when this process has already used
# JAX (a notebook, a test, a second run in one process), where it could not join a group anyway.
# Any other error there is a cluster set up wrongly.
_NO_CLUSTER = "coordinator_address should be defined."
_JAX_IN_USE = "must be called before any JAX calls"


def initialize(config: DistributedConfig) -> None:
  """Joins the process group described by `config`, FDIO_* environment variables, or the cluster.

  With an address (`config.coordinator_address` or FDIO_COORDINATOR_ADDRESS), the number of
  processes and this process's id must be given too. With none of the three, JAX's own
  auto-detection runs (`jax.distributed.initialize()` without arguments: SLURM, Open MPI,
  Kubernetes, Cloud TPU, and JAX_COORDINATOR_ADDRESS) in a process that has not used JAX yet
  (the `fdio` command); outside such an environment, or after other JAX work in the process (a
  notebook), the process stays single. On CPU, collectives across processes use gloo. A group
  is joined only before any other JAX computation in the process.

  Raises:
    ConfigError: a partial description, or a cluster environment JAX cannot bootstrap from.
  """
  address = config.coordinator_address or os.environ.get("FDIO_COORDINATOR_ADDRESS")
  num = config.num_processes if config.num_processes is not None else _env_int("FDIO_NUM_PROCESSES")
  pid = config.process_id if config.process_id is not None else _env_int("FDIO_PROCESS_ID")
  if address is None and num is None and pid is None:
    if jax.distributed.is_initialized():  # joined by an earlier run in this process
      return
    try:
      jax.distributed.initialize()
    except ValueError as e:
      if str(e) == _NO_CLUSTER:
        return
      raise ConfigError(f"JAX's cluster auto-detection cannot start this process: {e}") from e
    except RuntimeError as e:
      if _JAX_IN_USE in str(e):
        return
      raise
    _cpu_collectives()
    return
  if address is None and num == 1:
    return
  if address is None or num is None or pid is None:
    raise ConfigError(
      "multi-process training needs a coordinator address, the number of "
      f"processes and this process's id (got {address!r}, {num!r}, {pid!r})"
    )
  if not 0 <= pid < num:
    raise ConfigError(f"process id {pid} is outside [0, {num})")
  check_address("the coordinator address", address)
  _cpu_collectives()
  _join(address, num, pid, config.join_timeout_s)


def _join(address: str, num: int, pid: int, timeout_s: int) -> None:
  """`jax.distributed.initialize` with a bound: a group that does not form is a named error.

  JAX's own timeout aborts the process from C++ with a stack trace, so a watchdog thread ends the
  process first, with a message naming the address and who is missing, and exit status 2 (a
  user's error, as `fdio` gives them).
  """
  others, ids = ("process 1", "1") if num == 2 else (f"processes 1-{num - 1}", f"1 to {num - 1}")
  if pid == 0:
    missing = (
      f"process 0 waited {timeout_s} s at {address} for the group of {num}, and {others} did "
      f"not join: start the same command with --config.distributed.process_id={ids} on the "
      "other hosts"
    )
  else:
    missing = (
      f"process {pid} could not join the coordinator at {address} (process 0) within "
      f"{timeout_s} s: is process 0 running, and its address reachable from here?"
    )

  def give_up() -> None:
    print(f"fdio train: error: {missing}", file=sys.stderr, flush=True)
    os._exit(2)

  print(
    f"joining the process group at {address} as process {pid} of {num} (waiting at most "
    f"{timeout_s} s: distributed.join_timeout_s)",
    flush=True,
  )
  watchdog = threading.Timer(timeout_s, give_up)
  watchdog.daemon = True
  watchdog.start()
  try:
    # JAX's own bound, later than the watchdog's, only for a watchdog that could not run.
    jax.distributed.initialize(
      coordinator_address=address,
      num_processes=num,
      process_id=pid,
      initialization_timeout=timeout_s + 60,
    )
  finally:
    watchdog.cancel()


def _cpu_collectives() -> None:
  # Set after joining the group and before any backend exists: without it a CPU backend has no
  # cross-process collectives.
  if jax.config.jax_platforms in (None, "", "cpu"):
    jax.config.update("jax_cpu_collectives_implementation", "gloo")


def _env_int(name: str) -> int | None:
  value = os.environ.get(name)
  if value is None:
    return None
  try:
    return int(value)
  except ValueError:
    raise ConfigError(f"${name} must be an integer, got {value!r}") from None

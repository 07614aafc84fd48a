"""Multi-process setup: the same command on every host, `jax.distributed.initialize` first."""

from __future__ import annotations

import os

import jax

from fdio_jax.errors import ConfigError
from fdio_jax.train.config import DistributedConfig


def initialize(config: DistributedConfig) -> None:
  """Joins the process group described by `config` or FDIO_* environment variables.

  Does nothing for a single process (no coordinator given). On CPU, collectives across processes
  use gloo. Must run before any other JAX computation in the process.
  """
  address = config.coordinator_address or os.environ.get("FDIO_COORDINATOR_ADDRESS")
  num = config.num_processes if config.num_processes is not None else _env_int("FDIO_NUM_PROCESSES")
  pid = config.process_id if config.process_id is not None else _env_int("FDIO_PROCESS_ID")
  if address is None and num in (None, 1):
    return
  if address is None or num is None or pid is None:
    raise ConfigError(
      "multi-process training needs a coordinator address, the number of "
      f"processes and this process's id (got {address!r}, {num!r}, {pid!r})"
    )
  if not 0 <= pid < num:
    raise ConfigError(f"process id {pid} is outside [0, {num})")
  if jax.config.jax_platforms in (None, "", "cpu"):
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
  jax.distributed.initialize(coordinator_address=address, num_processes=num, process_id=pid)


def _env_int(name: str) -> int | None:
  value = os.environ.get(name)
  if value is None:
    return None
  try:
    return int(value)
  except ValueError:
    raise ConfigError(f"${name} must be an integer, got {value!r}") from None

"""How a process joins its group.

Given explicitly, detected from a cluster launcher by JAX, or alone; a partial or broken description
is a one-line error, never a silent single process.

Auto-detection only runs in a process that has not used JAX yet (as the `fdio` command is), so
those cases run in fresh subprocesses.
"""

import os
import socket
import subprocess
import sys

import jax
import pytest
from train_helpers import train_command

from fdio_jax.config import DistributedConfig
from fdio_jax.errors import ConfigError
from fdio_jax.train.distributed import initialize

# Joins (or not), then prints: process count, this process's index, the global device count.
REPORT = (
  "import jax; from fdio_jax.config import DistributedConfig; "
  "from fdio_jax.train.distributed import initialize; initialize(DistributedConfig()); "
  "print(jax.process_count(), jax.process_index(), jax.device_count())"
)
SLURM = {"SLURM_JOB_ID": "4242", "SLURM_STEP_NODELIST": "localhost", "SLURM_NTASKS": "2"}


def _fresh_process(env: dict) -> subprocess.Popen:
  clean = {k: v for k, v in os.environ.items() if not k.startswith(("SLURM_", "FDIO_"))}
  return subprocess.Popen(
    [sys.executable, "-c", REPORT],
    env={**clean, "XLA_FLAGS": "--xla_force_host_platform_device_count=1", **env},
    stdout=subprocess.PIPE,
    stderr=subprocess.STDOUT,
    text=True,
  )


def _report(proc: subprocess.Popen) -> tuple[int, str]:
  out = proc.communicate(timeout=300)[0]
  return proc.returncode, out


def test_without_a_launcher_the_process_stays_single():
  code, out = _report(_fresh_process({}))
  assert code == 0 and out.split()[-3:] == ["1", "0", "1"], out
  initialize(DistributedConfig())  # in a process that has used JAX already: also alone
  assert not jax.distributed.is_initialized()


@pytest.mark.parametrize(
  "config, message",
  [
    (DistributedConfig(num_processes=2), "needs a coordinator address"),
    (DistributedConfig("localhost:1234", num_processes=2), "needs a coordinator address"),
    (DistributedConfig("localhost:1234", num_processes=2, process_id=2), r"outside \[0, 2\)"),
  ],
)
def test_a_partial_description_is_an_error(monkeypatch, config, message):
  for name in ("FDIO_COORDINATOR_ADDRESS", "FDIO_NUM_PROCESSES", "FDIO_PROCESS_ID"):
    monkeypatch.delenv(name, raising=False)
  with pytest.raises(ConfigError, match=message):
    initialize(config)


def test_a_launcher_jax_cannot_read_is_an_error_not_a_single_process():
  env = {**SLURM, "SLURM_NTASKS": "two", "SLURM_PROCID": "0", "SLURM_LOCALID": "0"}
  code, out = _report(_fresh_process(env))
  assert code != 0 and "cluster auto-detection cannot start this process" in out, out


@pytest.mark.slow  # two processes
def test_two_slurm_tasks_join_one_group_through_jax_detection():
  with socket.socket() as s:
    s.bind(("localhost", 0))
    port = s.getsockname()[1]
  env = {**SLURM, "JAX_COORDINATOR_PORT": str(port)}
  procs = [
    _fresh_process({**env, "SLURM_PROCID": str(i), "SLURM_LOCALID": str(i)}) for i in range(2)
  ]
  reports = [_report(p) for p in procs]
  assert [code for code, _ in reports] == [0, 0], reports
  assert sorted(out.split()[-3:] for _, out in reports) == [["2", "0", "2"], ["2", "1", "2"]]


@pytest.mark.parametrize(
  "address", ["not an address", "localhost", "localhost:0", "localhost:http", ":1234", "[]:80"]
)
def test_a_coordinator_address_that_does_not_parse_is_refused_by_the_config(address):
  with pytest.raises(ConfigError, match=r"distributed.coordinator_address: .* is not HOST:PORT"):
    DistributedConfig(address, num_processes=2, process_id=0).check()


@pytest.mark.slow  # a process of its own waiting out the timeout
def test_a_coordinator_nobody_joins_ends_with_a_named_error_in_its_timeout(tmp_path):
  with socket.socket() as s:
    s.bind(("localhost", 0))
    port = s.getsockname()[1]
  command = train_command(
    tmp_path / "run",
    tmp_path / "data",
    f"--config.distributed.coordinator_address=localhost:{port}",
    "--config.distributed.num_processes=2",
    "--config.distributed.process_id=0",
    "--config.distributed.join_timeout_s=2",
  )
  done = subprocess.run(command, capture_output=True, text=True, timeout=120)
  assert done.returncode == 2, done.stderr
  assert f"joining the process group at localhost:{port} as process 0 of 2" in done.stdout
  assert done.stderr.strip() == (
    f"fdio train: error: process 0 waited 2 s at localhost:{port} for the group of 2, and "
    "process 1 did not join: start the same command with --config.distributed.process_id=1 on "
    "the other hosts"
  )

"""Small experiments for the training tests, all from tests/tiny_preset.py."""

import os
import pathlib
import subprocess
import sys

from fdio_jax.config import apply_overrides, load_config

PRESET = pathlib.Path(__file__).with_name("tiny_preset.py")
_PRESET_MODEL = load_config(PRESET).model
# The preset's model, for tests that build it directly.
TINY_MODEL = {
  "widths": _PRESET_MODEL.widths,
  "depths": _PRESET_MODEL.depths,
  "dropout": _PRESET_MODEL.dropout,
}


def tiny_config(data_root: pathlib.Path, *overrides: str):
  return apply_overrides(load_config(PRESET), [f"--config.data.root={data_root}", *overrides])


def train_command(workdir: pathlib.Path, data_root: pathlib.Path, *overrides: str) -> list[str]:
  return [
    sys.executable,
    "-m",
    "fdio_jax",
    "train",
    "--config",
    str(PRESET),
    "--workdir",
    str(workdir),
    f"--config.data.root={data_root}",
    *overrides,
  ]


def run_train(workdir, data_root, *overrides, env=None, check=True) -> subprocess.CompletedProcess:
  return subprocess.run(
    train_command(workdir, data_root, *overrides),
    capture_output=True,
    text=True,
    env={**os.environ, **(env or {})},
    check=check,
    timeout=600,
  )


def first_devices(count: int) -> list:
  """The first `count` devices of the default backend, for a mesh.

  On a CPU the suite always has 4 (tests/conftest.py), so too few is a failure there; on an
  accelerator with fewer (benchmarks/device_check.py runs these tests on one GPU) the test is
  skipped, naming what it needed.
  """
  import jax
  import pytest

  devices = jax.devices()
  if len(devices) < count:
    if jax.default_backend() == "cpu":
      raise AssertionError(f"tests/conftest.py provides 4 fake CPU devices, found {len(devices)}")
    pytest.skip(f"needs {count} devices; the {jax.default_backend()} backend has {len(devices)}")
  return devices[:count]

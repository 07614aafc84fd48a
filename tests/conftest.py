"""Test-wide JAX hardening (as diffrax/equinox do) and shared fixtures.

Four fake CPU devices are made available so that sharded code is really sharded in tests; code that
does not ask for a mesh runs on the first device as usual. Runtime shape checking of the annotated
kernels (`fdio_jax.array_types.typed`) is switched on for the whole suite. XLA's persistent
compilation cache lives in a fresh folder per suite run, shared with the `fdio train` subprocesses
the end-to-end tests start (they inherit the environment), and keeps every compilation, however
short: building a small FDIO eagerly compiles its many initializer computations, and the same
tiny model is trained by many tests and processes. It never outlives the run, so no test reads
what another commit compiled.

XLA's expensive optimisation passes are switched off (``JAX_DISABLE_MOST_OPTIMIZATIONS``,
inherited by the subprocesses too): the tests' programs are small and run a few times each, so
compiling them is most of the suite's time, and the switch shortens every compilation while what
a program computes stays within the tests' tolerances. Tests marked ``xla_defaults`` compile with
XLA's defaults, as the benchmarks and every command a user runs do: those that train a model and
ask whether it learned in a few hundred steps, or score published weights against their card
(the two settings round differently, and a short training run can follow the rounding down
another path). Runs compared with each other (resumed against uninterrupted, two processes
against one) compile alike, whichever the setting.
"""

import atexit
import os
import pathlib
import shutil
import tempfile

import pytest

# Must happen before JAX initialises its backends.
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=4")
# Must happen before anything imports fdio_jax: `fdio_jax.array_types.typed` then checks the
# annotated kernels' shapes and dtypes (jaxtyping + beartype) in every test, and only in tests.
os.environ["FDIO_JAX_TYPECHECK"] = "1"
os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
  _cache = tempfile.mkdtemp(prefix="fdio-jax-test-xla-cache-")
  atexit.register(shutil.rmtree, _cache, ignore_errors=True)
  os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
  os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

import jax  # noqa: E402

jax.config.update("jax_numpy_rank_promotion", "raise")

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _xla_defaults_where_marked(request, monkeypatch):
  """XLA's default optimisation passes for a test marked ``xla_defaults`` (module docstring)."""
  if request.node.get_closest_marker("xla_defaults") is None:
    yield
    return
  monkeypatch.setenv("JAX_DISABLE_MOST_OPTIMIZATIONS", "0")  # and its subprocesses
  previous = jax.config.read("jax_disable_most_optimizations")
  jax.config.update("jax_disable_most_optimizations", False)
  try:
    yield
  finally:
    jax.config.update("jax_disable_most_optimizations", previous)


def shared_data_root() -> pathlib.Path | None:
  """Where the real data lives: $FDIO_SHARED_DATA, else ../shared/data beside the repository."""
  candidates = [os.environ.get("FDIO_SHARED_DATA"), REPO_ROOT.parent / "shared" / "data"]
  for c in candidates:
    if c and pathlib.Path(c).is_dir():
      return pathlib.Path(c).resolve()
  return None


def _shared_dataset(folder: str, what: str) -> pathlib.Path:
  """The shared data's `folder`; skipped where absent.

  Failed where FDIO_REQUIRE_SHARED_DATA=1 (CI).
  """
  root = shared_data_root()
  if root is None or not (root / folder).is_dir():
    message = f"real {what} data not found: set FDIO_SHARED_DATA or place it at ../shared/data"
    if os.environ.get("FDIO_REQUIRE_SHARED_DATA") == "1":
      pytest.fail(message + " (FDIO_REQUIRE_SHARED_DATA=1: required here)")
    pytest.skip(message)
  return root / folder


@pytest.fixture(scope="session")
def oxiod_root() -> pathlib.Path:
  """The real OxIOD copy (`_shared_dataset`)."""
  return _shared_dataset("oxiod", "OxIOD")


@pytest.fixture(scope="session")
def advio_root() -> pathlib.Path:
  """The real ADVIO walks (`_shared_dataset`)."""
  return _shared_dataset("advio", "ADVIO")


@pytest.fixture(scope="session")
def tiny_workdir(tmp_path_factory) -> pathlib.Path:
  """One finished training workdir of tests/tiny_preset.py for the tests that need a trained model.

  3 synthetic walks, a two-stage width-8 FDIO, 12 steps, trained by `fdio train` in-process (so it
  holds run.json as a user's would); its data is ``PARENT/data``.

  Trained once per suite run: the first xdist worker to ask trains it under a file lock in the
  run's shared temporary folder (pytest-xdist's recipe for a session fixture run once), the others
  wait and read it.

  Read-only by convention: a test that writes into a workdir copies this one first
  (`shutil.copytree`) or writes to a folder of its own (`--out`).
  """
  from filelock import FileLock
  from train_helpers import train_command

  from fdio_jax.cli import main as fdio_main

  shared = tmp_path_factory.getbasetemp()
  if os.environ.get("PYTEST_XDIST_WORKER"):
    shared = shared.parent  # the folder all workers' base folders sit in
  base, done = shared / "tiny_workdir", shared / "tiny_workdir.done"
  with FileLock(str(shared / "tiny_workdir.lock")):
    if not done.exists():
      shutil.rmtree(base, ignore_errors=True)  # a run that died half way
      command = train_command(base / "run", base / "data")[3:]  # after "python -m fdio_jax"
      assert fdio_main(command) == 0
      done.touch()
  return base / "run"

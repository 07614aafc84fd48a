"""XLA_FLAGS for the test processes; conftest.py imports it before JAX starts.

The suite's time is spent on XLA compiling small models, not on running them, so tests compile
with LLVM's optimisations off (the library's own runs keep XLA's defaults). Measured on the 2-core
development machine beside a training run: test_models_fdio's jit = eager tests 117 s -> 61 s.
The same flags go to every `fdio train` subprocess a test starts, through `xla_flags`.
"""

FAST_COMPILE_FLAGS = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"


def xla_flags(devices: int) -> str:
  """XLA_FLAGS for a test process: `devices` fake CPU devices, compiled as fast as possible."""
  return f"--xla_force_host_platform_device_count={devices} {FAST_COMPILE_FLAGS}"

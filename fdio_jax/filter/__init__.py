"""A differentiable stochastic-cloning EKF after TLIO: the network's windows fused with the IMU.

`ekf` holds the filter as pure JAX functions of pytrees (its rotation maths is
`fdio_jax.ops.quaternion`'s) (`run_filter` over a whole sequence, and its
steps: `propagate`, `clone`, `update`), `config` its config section (`FilterConfig`, TLIO's
defaults). The design, its equations and where it differs from TLIO: docs/filter.md.
"""

from fdio_jax.filter.config import FilterConfig
from fdio_jax.filter.ekf import (
  CLONE,
  EVOLVING,
  FilterOutput,
  FilterState,
  FilterTuning,
  Measure,
  Nominal,
  clone,
  gravity_aligned,
  initial_state,
  propagate,
  run_filter,
  update,
)

__all__ = [
  "CLONE",
  "EVOLVING",
  "FilterConfig",
  "FilterOutput",
  "FilterState",
  "FilterTuning",
  "Measure",
  "Nominal",
  "clone",
  "gravity_aligned",
  "initial_state",
  "propagate",
  "run_filter",
  "update",
]

"""Evaluation: window velocities -> trajectories -> ATE / RTE / PDE -> reports.

Layers: `integrate` and `metrics` are pure JAX kernels for one sequence (vmapped over padded
batches with masks); `batch` pads a split and runs both in one jitted call; `evaluate` runs a model
over every window of a split; `report` writes results.json, a markdown table and the figures.
"""

from fdio_jax.eval.batch import evaluate_batch, pad_batch
from fdio_jax.eval.integrate import (
    METHODS, PLACEMENTS, integrate_velocities, integrate_velocities_batch)
from fdio_jax.eval.metrics import (
    ALIGNMENTS, CONVENTIONS, ate, pde, rte, trajectory_metrics, trajectory_metrics_batch, umeyama_2d)

__all__ = [
    "ALIGNMENTS",
    "CONVENTIONS",
    "METHODS",
    "PLACEMENTS",
    "ate",
    "evaluate_batch",
    "integrate_velocities",
    "integrate_velocities_batch",
    "pad_batch",
    "pde",
    "rte",
    "trajectory_metrics",
    "trajectory_metrics_batch",
    "umeyama_2d",
]

"""Evaluation: window velocities -> trajectories -> ATE / RTE / PDE -> reports.

Layers: `integrate` and `metrics` are pure JAX kernels for one sequence (vmapped over padded
batches with masks); `batch` pads a split and runs both in one jitted call; `evaluate` runs a model
over every window of a split; `report` writes results.json, a markdown table and the figures.
"""

from fdio_jax.eval.batch import evaluate_batch, pad_batch
from fdio_jax.eval.evaluate import METRIC_FIELDS, evaluate_sequences, predict_windows
from fdio_jax.eval.integrate import (
    METHODS, PLACEMENTS, integrate_velocities, integrate_velocities_batch)
from fdio_jax.eval.metrics import (
    ALIGNMENTS, CONVENTIONS, ate, pde, rte, trajectory_metrics, trajectory_metrics_batch, umeyama_2d)
from fdio_jax.eval.report import compare_runs, load_report, write_report

__all__ = [
    "ALIGNMENTS",
    "CONVENTIONS",
    "METHODS",
    "METRIC_FIELDS",
    "PLACEMENTS",
    "ate",
    "compare_runs",
    "evaluate_batch",
    "evaluate_sequences",
    "integrate_velocities",
    "integrate_velocities_batch",
    "load_report",
    "pad_batch",
    "pde",
    "predict_windows",
    "rte",
    "trajectory_metrics",
    "trajectory_metrics_batch",
    "umeyama_2d",
    "write_report",
]

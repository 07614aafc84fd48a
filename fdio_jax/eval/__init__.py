"""Evaluation: window velocities -> trajectories -> ATE / RTE / PDE -> reports.

Layers: `integrate` and `metrics` are pure JAX kernels for one sequence (vmapped over padded
batches with masks); `batch` pads a split (in buckets of similar length) and runs both in two jitted calls per batch; `evaluate` runs a model
over every window of a split; `report` writes results.json, a markdown table and the figures;
`workdir` does all of it for a training workdir's best checkpoint (`fdio evaluate`, end of training).
"""

from fdio_jax.eval.batch import evaluate_batch, length_buckets, pad_batch
from fdio_jax.eval.evaluate import METRIC_FIELDS, evaluate_sequences, predict_windows
from fdio_jax.eval.integrate import (
    METHODS, PLACEMENTS, integrate_velocities, integrate_velocities_batch)
from fdio_jax.eval.metrics import (
    ALIGNMENTS, CONVENTIONS, ate, pde, rte, trajectory_metrics, trajectory_metrics_batch, umeyama_2d)
from fdio_jax.eval.report import compare_runs, load_report, write_report
from fdio_jax.eval.workdir import evaluate_model_on_split, evaluate_workdir, split_label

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
    "evaluate_model_on_split",
    "evaluate_workdir",
    "integrate_velocities",
    "integrate_velocities_batch",
    "length_buckets",
    "load_report",
    "pad_batch",
    "pde",
    "predict_windows",
    "rte",
    "split_label",
    "trajectory_metrics",
    "trajectory_metrics_batch",
    "umeyama_2d",
    "write_report",
]

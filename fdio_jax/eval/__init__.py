"""Evaluation: window velocities -> trajectories -> alignments -> ATE / RTE / PDE -> reports.

Layers: `integrate`, `metrics` and `align` are pure JAX kernels for one sequence (vmapped over
padded batches with masks); `batch` pads a split (in buckets of similar length) and runs them in two
jitted calls per batch; `evaluate` runs a model over every window of a split and scores it beside
the trivial predictors; `ground_truth_floor` scores the true velocities (the best any network
could do);
`report` writes results.json, a markdown table, the figures and a folder of files per sequence
(TUM trajectories for evo, a per-window CSV, time-series plots); `split` runs all of it for a
trained model on one split of a dataset (`fdio evaluate`, the end of training), beside the
mean-velocity predictor of `mean_train_velocity`; `config` is the experiment config's eval section.
Nothing here imports the trainer (`fdio_jax.train.workdir.evaluate_workdir` restores a workdir's
best checkpoint and calls `split`). docs/evaluation.md says what each alignment and orientation
source means.
"""

from fdio_jax.eval.align import ALIGNMENTS, align_frame, align_rigid, align_start
from fdio_jax.eval.evaluate import (
  METRIC_FIELDS,
  evaluate_predictions,
  evaluate_sequences,
  predict_windows,
  predict_windows_with_sigma,
  score_velocities,
)
from fdio_jax.eval.ground_truth_floor import sequence_floors
from fdio_jax.eval.integrate import (
  METHODS,
  PLACEMENTS,
  integrate_velocities,
  integrate_velocities_batch,
  window_centre_positions,
)
from fdio_jax.eval.metrics import (
  CONVENTIONS,
  ate,
  pde,
  rte,
  trajectory_metrics,
  trajectory_metrics_batch,
)
from fdio_jax.eval.report import (
  compare_runs,
  file_stem,
  load_report,
  plot_trajectory,
  write_report,
  write_sequence_files,
)
from fdio_jax.eval.split import evaluate_model_on_split
from fdio_jax.eval.trajectory_loss import LOSS_NAMES, trajectory_losses

__all__ = [
  "ALIGNMENTS",
  "CONVENTIONS",
  "LOSS_NAMES",
  "METHODS",
  "METRIC_FIELDS",
  "PLACEMENTS",
  "align_frame",
  "align_rigid",
  "align_start",
  "ate",
  "compare_runs",
  "evaluate_model_on_split",
  "evaluate_predictions",
  "evaluate_sequences",
  "file_stem",
  "integrate_velocities",
  "integrate_velocities_batch",
  "load_report",
  "pde",
  "plot_trajectory",
  "predict_windows",
  "predict_windows_with_sigma",
  "rte",
  "score_velocities",
  "sequence_floors",
  "trajectory_losses",
  "trajectory_metrics",
  "trajectory_metrics_batch",
  "window_centre_positions",
  "write_report",
  "write_sequence_files",
]

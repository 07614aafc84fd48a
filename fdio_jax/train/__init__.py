"""Training: the training state, its step, its checkpoints, the loop and a workdir.

The training state, the jitted data-parallel step, orbax checkpoints, the resumable loop, and a
workdir (its config check, restart, best-checkpoint evaluation and run record).

Modules bottom up: `state` -> `step` / `checkpoint` / `distributed` -> `workdir` -> `loop`;
`runinfo` records each command run in a workdir. The experiment config they read is
`fdio_jax.config` (its sections beside the code they configure), re-exported here.
"""

from fdio_jax.config import (
  DataConfig,
  DistributedConfig,
  EvalConfig,
  ExperimentConfig,
  ModelConfig,
  OptimConfig,
  TrainConfig,
  apply_overrides,
  default_config,
  load_config,
  read_config,
)
from fdio_jax.train.checkpoint import restore_best
from fdio_jax.train.loop import train_and_evaluate
from fdio_jax.train.workdir import evaluate_workdir

__all__ = [
  "DataConfig",
  "DistributedConfig",
  "EvalConfig",
  "ExperimentConfig",
  "ModelConfig",
  "OptimConfig",
  "TrainConfig",
  "apply_overrides",
  "default_config",
  "evaluate_workdir",
  "load_config",
  "read_config",
  "restore_best",
  "train_and_evaluate",
]

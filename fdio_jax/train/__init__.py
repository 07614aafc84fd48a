"""Training: typed configs, the training state, the jitted data-parallel step, orbax checkpoints,
the resumable loop, and what a workdir holds (its evaluation, run record, mean velocity).

Modules bottom up: `config` -> `state` -> `step` / `checkpoint` / `distributed` -> `workdir` ->
`loop`; `runinfo` records each command run in a workdir.
"""

from fdio_jax.train.checkpoint import restore_best
from fdio_jax.train.config import (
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
from fdio_jax.train.loop import train_and_evaluate
from fdio_jax.train.workdir import evaluate_model_on_split, evaluate_workdir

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
  "evaluate_model_on_split",
  "evaluate_workdir",
  "load_config",
  "read_config",
  "restore_best",
  "train_and_evaluate",
]

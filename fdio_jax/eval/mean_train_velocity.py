"""The mean-velocity predictor's constant: a run's mean training-window velocity, and its file.

The workdir file keeps it so that `fdio evaluate` need not read the training split again.
"""

from __future__ import annotations

import json
import os
import pathlib
from collections.abc import Sequence

import numpy as np

from fdio_jax.data.record import STRIDE, WINDOW
from fdio_jax.data.sources import load_split
from fdio_jax.data.windows import window_starts, window_targets

MEAN_VELOCITY_JSON = "mean_train_velocity.json"


def mean_window_velocity(
  sequences: Sequence, *, window: int = WINDOW, stride: int = STRIDE
) -> np.ndarray:
  """(2,) float64 m/s: the mean target velocity over every window of `PreparedSequence`s.

  In their features' frames and without augmentation: the constant that fits them best in MSE.
  """
  targets = [
    window_targets(s, window_starts(len(s.t), window=window, stride=stride), window=window)
    for s in sequences
  ]
  return np.concatenate(targets).astype(np.float64).mean(axis=0)


def save_mean_velocity(workdir: str | os.PathLike, velocity: np.ndarray) -> None:
  (pathlib.Path(workdir) / MEAN_VELOCITY_JSON).write_text(
    json.dumps({"mean_velocity_mps": [float(v) for v in velocity]}) + "\n"
  )


def load_mean_velocity(config, workdir: str | os.PathLike) -> np.ndarray:
  """The run's mean training-window velocity (2,) m/s, read from the workdir or computed once.

  Read from the workdir, or computed once from the training split (and saved) for a workdir that
  predates the file.
  """
  path = pathlib.Path(workdir) / MEAN_VELOCITY_JSON
  if path.is_file():
    return np.asarray(json.loads(path.read_text())["mean_velocity_mps"], np.float64)
  train = [
    s for dataset in config.data.datasets() for s in load_split(config, "train", dataset=dataset)
  ]
  velocity = mean_window_velocity(train, window=config.model.window, stride=config.data.stride)
  save_mean_velocity(workdir, velocity)
  return velocity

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
from fdio_jax.errors import FdioError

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
  if path.exists():
    return read_mean_velocity(path)
  train = [
    s for dataset in config.data.datasets() for s in load_split(config, "train", dataset=dataset)
  ]
  velocity = mean_window_velocity(train, window=config.model.window, stride=config.data.stride)
  save_mean_velocity(workdir, velocity)
  return velocity


def read_mean_velocity(path: str | os.PathLike) -> np.ndarray:
  """The (2,) float64 m/s of a mean-velocity file (``{"mean_velocity_mps": [vx, vy]}``), checked.

  Raises:
    FdioError: the file is missing, unreadable, not that object, or its values are not two finite
      numbers (a NaN would otherwise reach the report's JSON).
  """
  path = pathlib.Path(path)
  try:
    raw = json.loads(path.read_text())
  except (OSError, ValueError) as e:
    raise FdioError(f"{path}: cannot be read as the mean training velocity ({e})") from None
  values = raw.get("mean_velocity_mps") if isinstance(raw, dict) else None
  if not (
    isinstance(values, list)
    and len(values) == 2
    and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
    and all(np.isfinite(values))
  ):
    raise FdioError(
      f"{path}: mean_velocity_mps: expected two finite velocities in m/s, got "
      f"{values if values is not None else raw!r}"
    )
  return np.asarray(values, np.float64)

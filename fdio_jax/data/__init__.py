"""IMU sequences: the peers' dataset readers, frames, windows, the grain pipeline, the simulator.

Layers, bottom up: `record` (one validated 200 Hz sequence, the resampler) -> `readers` (one module
per dataset layout) -> `world_frame` (body -> world rotation, OxIOD's Vicon alignment) -> `windows`
(features, targets, window indexing) -> `pipeline` (grain datasets for training and evaluation).
`simulate` writes synthetic dual-device walks in RoNIN's layout; `check` summarises a dataset;
`recording_checks` measures the conventions every recording read must keep (`read_sequence`).
"""

from __future__ import annotations

from fdio_jax.data.readers import FORMATS
from fdio_jax.data.record import SequenceRecord
from fdio_jax.data.simulate import ensure_synthetic
from fdio_jax.data.sources import load_sequences, read_sequence, sequence_names
from fdio_jax.data.windows import (
  STRIDE,
  WINDOW,
  PreparedSequence,
  WindowGather,
  prepare,
  window_centres,
  window_index,
  window_starts,
  window_targets,
)

__all__ = [
  "FORMATS",
  "STRIDE",
  "WINDOW",
  "PreparedSequence",
  "SequenceRecord",
  "WindowGather",
  "ensure_synthetic",
  "load_sequences",
  "prepare",
  "read_sequence",
  "sequence_names",
  "window_centres",
  "window_index",
  "window_starts",
  "window_targets",
]

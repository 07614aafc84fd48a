"""The package's closed choices, as `Literal` types with their defaults.

Config fields are annotated with these (so `fdio_jax.config_fields` checks a value against
them), the kernels take them, and the CLI offers ``choices_of(T)`` as its argparse choices. This
module imports nothing heavy, so that ``fdio --help`` stays fast.
"""

from __future__ import annotations

import typing
from typing import Literal

# Trajectory reconstruction (`fdio_jax.eval.integrate_velocities`).
Placement = Literal["centre", "ronin"]
Method = Literal["trapezoid", "euler"]
DEFAULT_PLACEMENT: Placement = "centre"
DEFAULT_METHOD: Method = "trapezoid"
# Which BatchNorm statistics the trajectory terms' forward normalises by (`LossConfig`).
TrajectoryStatistics = Literal["batch", "running"]

# The selective scan's form (`fdio_jax.ops.selective_scan`).
ScanImpl = Literal["auto", "sequential", "associative", "chunked"]

# FDIO's architecture (`fdio_jax.models.FDIOConfig`): the block norm, the Mamba branch's input
# norm, which branches the blocks have, and which branch `silence_branch` zeroes.
Norm = Literal["batch", "layer"]
MixerNorm = Literal["layer", "none"]
Branches = Literal["both", "conv_only", "mamba_only"]
Branch = Literal["conv", "mamba"]

# The frame a model predicts in (`fdio_jax.models.ModelConfig.frame`): the data's
# heading-agnostic frame as it is, or EqNIO's learned canonical frame inside it.
ModelFrame = Literal["heading_agnostic", "canonical"]

# The frame the IMU is rotated into (`fdio_jax.data.prepare`).
OrientationSource = Literal["device", "reference"]

# How a weights folder stores its floating-point arrays (`fdio_jax.inference.export_weights`).
StorageDtype = Literal["float32", "float16"]

# How a mixture's per-source validation MSEs become the one number that drives the schedule and
# picks the best checkpoint (`fdio_jax.data.config.DataConfig.selection`).
Selection = Literal["mean", "pooled"]


def choices_of(literal: typing.Any) -> tuple[str, ...]:
  """The values of a ``Literal[...]`` type, in order."""
  return typing.get_args(literal)

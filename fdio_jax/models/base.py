"""What every model of the zoo is: a velocity regressor over one IMU window.

Contract (checked by the tests of every registered model):
- ``model(x)``: x (b, t, 6) float, channels [gyro xyz (rad/s), acc xyz (m/s^2)] in the
  heading-agnostic world frame (z up, arbitrary yaw), t = 200 samples at 200 Hz by default;
  returns (b, 2) float32, the mean horizontal velocity over the window in m/s, same frame.
- ``model.loss(x, target) -> Objective(loss, aux, velocity)``: the training objective on a batch,
  a float32 scalar, a dict of float32 scalars to log, and the (b, 2) velocity it scored (what the
  trajectory losses integrate, without a second forward pass). The default is the MSE on velocity
  (FDIO, RoNIN); methods with their own objective (TLIO's Gaussian NLL) override it, and the
  training step calls it as is.
- ``model.train()`` / ``model.eval()`` switch dropout and batch statistics; `eval_copy` gives an
  eval-mode model without touching the caller's.
- ``GRADIENT_GROUPS``: named groups of sub-modules (by attribute name, anywhere in the model) whose
  gradient norms the training step logs apart, e.g. FDIO's two branches; empty by default.
- Optional, for models with an uncertainty head (TLIO, RNIN-VIO): ``model.velocity_and_sigma(x)``
  -> ((b, 2) velocity, (b, 2) sigma), both m/s (`SigmaModel`); evaluation then reports the sigmas
  beside the velocities (`eval_forward_with_sigma`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import ClassVar, NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
from flax import nnx

from fdio_jax.array_types import ImuWindows, Scalar, Velocities
from fdio_jax.choices import ModelFrame
from fdio_jax.config_fields import check_fields, require
from fdio_jax.models.losses import mse


@dataclasses.dataclass(frozen=True, kw_only=True)
class ModelConfig:
  """The fields every model's config shares; each model's frozen config dataclass extends it.

  It is the model section of an experiment's config (``--config.model.FIELD=value``): every field
  is type-checked (`fdio_jax.config_fields`) and range-checked (`check`, which subclasses
  extend) when the config is built, so a bad option is a `ConfigError` naming it before any
  module is made.

  Attributes:
    name: the registry name (`fdio_jax.models.MODEL_NAMES`) whose defaults the config started
      from; set by `fdio_jax.models.model_config`.
    window: samples per input window (200 = 1 s at 200 Hz). The data pipeline cuts windows of this
      length; models with a dense head (every baseline) are built for it, fully convolutional ones
      (FDIO) take any length.
    in_channels: input channels, [gyro xyz rad/s, acc xyz m/s^2] = 6.
    out_dim: outputs, the 2D velocity in m/s = 2.
    frame: "heading_agnostic": the model sees the windows as the data gives them (arbitrary yaw;
      the random yaw augmentation teaches it the symmetry). "canonical": EqNIO's frame network
      (`fdio_jax.models.canonical`) rotates each window into a learned O(2) frame, the model
      runs there and its velocity is rotated back, so the prediction is equivariant by
      construction (needs in_channels 6 and out_dim 2).
    frame_width: channels of the canonical frame network (EqNIO's RoNIN model: 64).
    frame_depth: its conv blocks over time (EqNIO: 2).
    frame_kernel: their kernel, samples (EqNIO: 32).
  """

  name: str = ""
  window: int = 200
  in_channels: int = 6
  out_dim: int = 2
  frame: ModelFrame = "heading_agnostic"
  frame_width: int = 64
  frame_depth: int = 2
  frame_kernel: int = 32

  def __post_init__(self):
    check_fields(self, "model")
    self.check()

  def check(self) -> None:
    """Range checks; raises `ConfigError` naming the field (``fdio_jax.config_fields.require``)."""
    require(self.window >= 1, "model.window", "must be >= 1 sample")
    require(
      self.in_channels >= 1 and self.out_dim >= 1,
      "model.in_channels",
      "in_channels and out_dim must be >= 1",
    )
    require(
      self.frame_width >= 1 and self.frame_depth >= 0 and self.frame_kernel >= 1,
      "model.frame_width",
      "frame_width and frame_kernel must be >= 1, frame_depth >= 0",
    )
    require(
      self.frame != "canonical" or (self.in_channels == 6 and self.out_dim == 2),
      "model.frame",
      "the canonical frame rotates [gyro xyz, acc xyz] windows and a 2D velocity: it needs "
      f"in_channels 6 and out_dim 2, got {self.in_channels} and {self.out_dim}",
    )


class Objective(NamedTuple):
  """A model's training objective on a batch of windows.

  Attributes:
    loss: float32 scalar, what training minimises (the model's own objective: MSE, NLL, ...).
    aux: float32 scalars to log (e.g. the MSE beside an NLL).
    velocity: (b, 2) float32 m/s, the predicted mean velocity the objective scored, in the input's
      frame: ``model(x)`` in the same mode.
  """

  loss: Scalar
  aux: dict[str, Scalar]
  velocity: Velocities


class VelocityModel(nnx.Module):
  """Base class of the model zoo; subclasses implement ``__call__``."""

  # group name -> attribute names of the sub-modules whose parameters form the group.
  GRADIENT_GROUPS: ClassVar[Mapping[str, tuple[str, ...]]] = {}

  def __call__(self, x: ImuWindows) -> Velocities:
    """IMU windows (gyro rad/s, acc m/s^2; heading-agnostic frame) -> mean velocities, m/s."""
    raise NotImplementedError

  def check_windows(self, x: ImuWindows, window: int | None, channels: int) -> None:
    """Raises ValueError naming the expected shape unless x is (b, window, channels).

    window None: any length (fully convolutional models).
    """
    length_ok = window is None or x.shape[1] == window
    if x.ndim != 3 or x.shape[-1] != channels or not length_ok:
      expected = f"(b, {'t' if window is None else window}, {channels})"
      raise ValueError(f"{type(self).__name__} expects {expected} windows, got {x.shape}")

  def loss(self, x: ImuWindows, target: Velocities) -> Objective:
    """MSE between predicted and target velocity, averaged over batch and both axes (m^2/s^2)."""
    velocity = self(x).astype(jnp.float32)
    error = mse(velocity, target.astype(jnp.float32))
    return Objective(error, {"mse": error}, velocity)


@runtime_checkable
class SigmaModel(Protocol):
  """A velocity model with an uncertainty head (TLIO's, RNIN-VIO's).

  Besides ``model(x)`` it gives the standard deviation of each predicted velocity component (a
  diagonal Gaussian).
  """

  def velocity_and_sigma(self, x: ImuWindows) -> tuple[Velocities, Velocities]:
    """(b, window, 6) windows -> (velocity (b, 2) m/s, as ``model(x)``; sigma (b, 2) m/s).

    Sigma: the predicted standard deviation of each component, in the same frame.
    """
    ...


def has_sigma(model: nnx.Module) -> bool:
  """Whether `model` predicts its velocity's sigma (`SigmaModel`)."""
  return isinstance(model, SigmaModel)


def _jitted_eval(model: nnx.Module, method: str) -> Callable:
  """``getattr(model, method)`` of an eval-mode copy of `model` as one jitted function of windows.

  Every output is cast to float32.
  """
  graphdef, state = nnx.split(eval_copy(model))

  @jax.jit
  def forward(state, x):
    out = getattr(nnx.merge(graphdef, state), method)(x)
    return jax.tree.map(lambda a: a.astype(jnp.float32), out)

  return lambda x: forward(state, x)


def eval_forward(model: nnx.Module) -> Callable[[ImuWindows], Velocities]:
  """`model` in eval mode (running statistics, no dropout) as one jitted function.

  Windows (b, window, 6) -> (b, 2) float32 velocities in m/s; `model` itself is untouched. What
  evaluation (`fdio_jax.eval.evaluate_sequences`) and the inference benchmarks run.
  """
  return _jitted_eval(model, "__call__")


def eval_forward_with_sigma(
  model: nnx.Module,
) -> Callable[[ImuWindows], tuple[Velocities, Velocities]]:
  """As `eval_forward` for a `SigmaModel`: windows -> (velocity, sigma), in the windows' frame.

  Windows (b, window, 6) -> (velocity (b, 2), sigma (b, 2)), float32 m/s.

  Raises:
    TypeError: if `model` has no uncertainty head (`has_sigma`).
  """
  if not has_sigma(model):
    raise TypeError(f"{type(model).__name__} predicts no sigma (no velocity_and_sigma method)")
  return _jitted_eval(model, "velocity_and_sigma")


def eval_copy(model: nnx.Module) -> nnx.Module:
  """`model` in eval mode (running statistics, no dropout) as new module objects.

  They share its parameters and statistics; `model` itself keeps its mode.
  """
  # merge() builds new module objects, so switching them to eval mode leaves the caller's as it is.
  graphdef, state = nnx.split(model)
  copy = nnx.merge(graphdef, state)
  copy.eval()
  return copy

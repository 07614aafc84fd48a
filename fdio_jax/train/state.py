"""The training state and its constructors.

The model an experiment builds, Adam with an injectable learning rate, and PyTorch's plateau rule.
Checkpoints, the step and the loop all start here.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import nnx

from fdio_jax.config import OptimConfig


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class TrainState:
  """Everything a step reads and writes; a pytree of arrays (the model's structure is static).

  params: the model's nnx.Param state. stats: its other checkpointed state (BatchNorm running
  statistics). rngs: its RNG streams, reseeded every step from ``fold_in(rng, step)`` and so never
  checkpointed. opt_state: Adam's state with the injected learning rate. plateau: optax's
  reduce-on-plateau state, stepped once per epoch on the validation loss. step: int32 scalar.
  """

  params: nnx.State
  stats: nnx.State
  rngs: nnx.State
  opt_state: Any
  plateau: Any
  step: jax.Array


def make_optimizer(optim: OptimConfig) -> optax.GradientTransformation:
  """Adam with its learning rate a hyperparameter in the state, so the plateau rule can set it."""

  def adam(learning_rate):
    clip = [optax.clip_by_global_norm(optim.grad_clip)] if optim.grad_clip else []
    return optax.chain(*clip, optax.adam(learning_rate))

  return optax.inject_hyperparams(adam)(learning_rate=optim.lr)


def make_plateau(optim: OptimConfig) -> optax.GradientTransformationExtraArgs:
  """PyTorch's ReduceLROnPlateau (mode "min", threshold_mode "rel"), as used by RoNIN and FDIO.

  Built from optax's reduce_on_plateau; it scales the lr and is fed one validation loss per epoch
  (accumulation_size=1), so counts are in epochs.

  PyTorch cuts when its count of consecutive bad epochs exceeds `patience` (on the
  (patience + 1)-th); optax cuts when its count reaches its own `patience`, one epoch earlier, so
  it is given ``plateau_patience + 1``. The rest already agrees: an epoch improves iff
  ``val < best * (1 - rtol)`` (atol 0), which also updates best, in cooldown or not; each of the
  `cooldown` epochs after a cut resets the count; a cut multiplies the scale by the factor and
  floors it at ``min_lr / lr``. One PyTorch detail is not reproduced: it skips a cut that would
  change the lr by at most 1e-8 (its ``eps``), which only arises for learning rates below about
  1e-8 or within 1e-8 of `min_lr`.
  """
  return optax.contrib.reduce_on_plateau(
    factor=optim.plateau_factor,
    patience=optim.plateau_patience + 1,
    rtol=optim.plateau_rtol,
    cooldown=optim.plateau_cooldown,
    accumulation_size=1,
    min_scale=optim.min_lr / optim.lr,
  )


def effective_lr(state: TrainState) -> jax.Array:
  return state.opt_state.hyperparams["learning_rate"]


def init_state(model: nnx.Module, optim: OptimConfig) -> tuple[nnx.GraphDef, TrainState]:
  """Splits `model` into its static graphdef and a step-0 `TrainState` (fresh Adam and plateau)."""
  graphdef, params, rngs, stats = nnx.split(model, nnx.Param, nnx.RngState, ...)
  state = TrainState(
    params=params,
    stats=stats,
    rngs=rngs,
    opt_state=make_optimizer(optim).init(params),
    plateau=make_plateau(optim).init(jnp.zeros(())),
    step=jnp.zeros((), jnp.int32),
  )
  return graphdef, state

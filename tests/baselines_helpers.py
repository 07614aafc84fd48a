"""Shared helpers of the baseline tests.

Synthetic learnable data, a few-step Adam loop, and the full-size networks at their shapes only.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx

from fdio_jax.models import build_model


def synthetic_batch(
  batch: int = 16, window: int = 200, seed: int = 0
) -> tuple[jax.Array, jax.Array]:
  """Random windows (b, window, 6) with a per-window offset on every channel, and their targets.

  The target (b, 2) is the offset of the acc x / acc y channels, i.e. (up to noise) their mean over
  the window: learnable.
  """
  rng = np.random.default_rng(seed)
  offset = rng.normal(size=(batch, 1, 6)).astype(np.float32)
  x = offset + 0.5 * rng.normal(size=(batch, window, 6)).astype(np.float32)
  return jnp.asarray(x), jnp.asarray(offset[:, 0, 3:5])


def train_losses(
  model: nnx.Module, x: jax.Array, y: jax.Array, steps: int = 8, lr: float = 1e-2
) -> list[float]:
  """Runs `steps` Adam steps of ``model.loss`` on one fixed batch (train mode); returns the losses.

  Every step also checks forward and backward: the loss, its aux values and every gradient are
  finite, and some gradient is nonzero (one jitted function, compiled once, for test speed).
  """
  model.train()
  optimizer = nnx.Optimizer(model, optax.adam(lr), wrt=nnx.Param)

  @nnx.jit
  def step(model, optimizer, x, y):
    (loss, aux), grads = nnx.value_and_grad(lambda m: m.loss(x, y)[:2], has_aux=True)(model)
    optimizer.update(model, grads)
    leaves = jax.tree.leaves(grads)
    finite = jnp.all(
      jnp.stack(
        [jnp.all(jnp.isfinite(g)) for g in leaves] + [jnp.isfinite(v) for v in aux.values()]
      )
    )
    nonzero = jnp.any(jnp.stack([jnp.any(g != 0) for g in leaves]))
    return loss, finite, nonzero

  losses = []
  for _ in range(steps):
    loss, finite, nonzero = step(model, optimizer, x, y)
    assert bool(finite) and bool(nonzero) and np.isfinite(float(loss))
    losses.append(float(loss))
  return losses


def abstract_model(name: str, **overrides) -> nnx.Module:
  """Model `name` at its shapes only (`nnx.eval_shape`: no initialiser runs, nothing compiles).

  For parameter counts and output shapes of the full-size networks (test_models_full_width.py runs
  them).
  """
  return nnx.eval_shape(lambda: build_model(name, **overrides))


def abstract_output(model: nnx.Module, batch: int = 2, window: int = 200) -> jax.ShapeDtypeStruct:
  """The shape and dtype of `model`'s eval-mode output on (batch, window, 6) windows."""
  model.eval()
  windows = jax.ShapeDtypeStruct((batch, window, 6), jnp.float32)
  return nnx.eval_shape(lambda m, x: m(x), model, windows)

"""The jitted, data-parallel train, eval and plateau steps over a `TrainState`.

A training batch is either independent windows, {"features": (B, T, 6), "targets": (B, 2)}, or
segments (`fdio_jax.data.pipeline.train_dataset`), {"features": (B, K, T, 6), "targets":
(B, K, 2), "t": (B, N) s, "num_windows": (B,)}: the model's own objective is then taken over all
B * K windows and the trajectory terms of `LossConfig` over the B segments, weighted and summed.

Data parallelism is the global-view form: `jax.jit` over a one-axis ``("data",)`` mesh of every
device of every process, the batch sharded along its first axis, the state replicated. XLA inserts
the all-reduces (the gradient mean, and BatchNorm's batch statistics, which are therefore those of
the global batch: 1 device and N devices compute the same step).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx

from fdio_jax.choices import DEFAULT_METHOD, Method
from fdio_jax.config import LossConfig, OptimConfig
from fdio_jax.data.record import WINDOW
from fdio_jax.eval.trajectory_loss import LOSS_NAMES, trajectory_losses
from fdio_jax.models.base import eval_copy
from fdio_jax.models.losses import squared_error
from fdio_jax.train.state import TrainState, effective_lr, make_optimizer, make_plateau

Batch = dict[str, jax.Array]


@dataclasses.dataclass(frozen=True)
class StepFns:
  """The compiled functions of one experiment and the shardings their inputs need."""

  mesh: jax.sharding.Mesh
  graphdef: nnx.GraphDef
  eval_graphdef: nnx.GraphDef
  train_step: Callable[[TrainState, Batch, jax.Array], tuple[TrainState, dict]]
  eval_step: Callable[[TrainState, Batch], dict]
  apply_plateau: Callable[[TrainState, jax.Array], TrainState]
  replicated: jax.sharding.NamedSharding
  batch_sharding: jax.sharding.NamedSharding

  def shard_batch(self, local: dict[str, np.ndarray]) -> Batch:
    """This process's rows of a global batch -> global arrays sharded over the data axis."""
    return {
      k: jax.make_array_from_process_local_data(self.batch_sharding, v) for k, v in local.items()
    }

  def replicate(self, tree: Any) -> Any:
    """A pytree with the same value on every process -> global arrays replicated on the mesh.

    (`jax.device_put` cannot target another process's devices.) PRNG keys travel as key data.
    """

    def one(leaf):
      if jnp.issubdtype(leaf.dtype, jax.dtypes.prng_key):
        return jax.random.wrap_key_data(
          one(jax.random.key_data(leaf)), impl=jax.random.key_impl(leaf)
        )
      value = np.asarray(leaf)
      return jax.make_array_from_callback(value.shape, self.replicated, lambda index: value[index])

    return jax.tree.map(one, tree)

  def eval_model(self, state: TrainState) -> nnx.Module:
    """A process-local model of `state` in eval mode (arrays copied to this process's host)."""

    def local(leaf):
      if jnp.issubdtype(leaf.dtype, jax.dtypes.prng_key):
        return jax.random.wrap_key_data(
          local(jax.random.key_data(leaf)), impl=jax.random.key_impl(leaf)
        )
      return jnp.asarray(np.asarray(leaf.addressable_data(0)))

    model = nnx.merge(self.graphdef, *jax.tree.map(local, (state.params, state.rngs, state.stats)))
    model.eval()
    return model


def make_mesh(devices: list[jax.Device] | None = None) -> jax.sharding.Mesh:
  """A ("data",) mesh over `devices` (default: every device of every process)."""
  devices = jax.devices() if devices is None else devices
  return jax.make_mesh(
    (len(devices),), ("data",), axis_types=(jax.sharding.AxisType.Auto,), devices=devices
  )


def _group_norms(grads: nnx.State, groups) -> dict[str, jax.Array]:
  """{"grad_norm_<group>": global norm of the group's gradients} for each group with parameters.

  The norm is over the gradients of the group's parameters; the groups are
  `VelocityModel.GRADIENT_GROUPS`, each that has parameters in this model.
  """
  flat = nnx.to_flat_state(grads)
  norms = {}
  for group, names in groups.items():
    leaves = [v[...] for path, v in flat if set(map(str, path)) & set(names)]
    if leaves:
      norms[f"grad_norm_{group}"] = optax.tree.norm(leaves)
  return norms


def _objective(
  model: nnx.Module,
  batch: Batch,
  loss: LossConfig,
  *,
  segment_stride: int,
  window: int,
  method: Method,
) -> tuple[jax.Array, dict]:
  """The weighted training objective of a window or segment batch (module docstring).

  On segments the trajectory terms integrate the training forward's velocities, or those of an
  eval-mode forward of the same parameters (``loss.trajectory_statistics="running"``).

  Returns:
    (total, aux): the float32 scalar minimised, and the scalars to log: the model's own aux values,
    and, on segments, its objective unweighted ("objective") and every trajectory term in m^2
    ("traj_ate", "traj_rte", "traj_drift"; logged whatever their weights, from the forward the
    terms take).
  """
  features, targets = batch["features"], batch["targets"]
  segments = features.ndim == 4
  if segments:
    b, k = features.shape[:2]
    features = features.reshape(b * k, *features.shape[2:])
    targets = targets.reshape(b * k, 2)
    # Run before the training forward, which updates the running statistics (eval_copy shares
    # them), so that it normalises by those the step starts from.
    running = eval_copy(model)(features) if loss.trajectory_statistics == "running" else None
  own, aux, velocity = model.loss(features, targets)
  total = loss.velocity * own
  if segments:
    aux = dict(aux, objective=own)
    if running is not None:
      velocity = running
    terms = trajectory_losses(
      velocity.astype(jnp.float32).reshape(b, k, 2),
      batch["targets"].astype(jnp.float32),
      batch["t"],
      batch["num_windows"],
      rte_delta=loss.rte_samples,
      stride=segment_stride,
      window=window,
      method=method,
    )
    total = total + sum(getattr(loss, name) * terms[name] for name in LOSS_NAMES)
    aux.update({f"traj_{name}": terms[name] for name in LOSS_NAMES})
  return total, aux


def build_steps(
  graphdef: nnx.GraphDef,
  state: TrainState,
  optim: OptimConfig,
  mesh: jax.sharding.Mesh,
  *,
  loss: LossConfig | None = None,
  segment_stride: int = 200,
  window: int = WINDOW,
  method: Method = DEFAULT_METHOD,
) -> StepFns:
  """Compiles (lazily, once per shape) the train, eval and plateau steps of an experiment.

  `state` is only read for the model's structure (its eval-mode graphdef). `loss` weighs the
  objective's terms (default `LossConfig()`: the model's own objective alone); `segment_stride`
  (samples between a segment's windows), `window` (samples per window) and `method` (the
  integrator's, `fdio_jax.eval.integrate_velocities`) describe segment batches for the trajectory
  terms.
  """
  loss = LossConfig() if loss is None else loss
  tx = make_optimizer(optim)
  plateau = make_plateau(optim)
  replicated = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())
  batch_sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("data"))
  # Eval mode (running statistics, no dropout) is static structure: its own graphdef.
  probe = eval_copy(nnx.merge(graphdef, state.params, state.rngs, state.stats))
  eval_graphdef = nnx.graphdef(probe)
  gradient_groups = getattr(probe, "GRADIENT_GROUPS", {})

  def train_step(state: TrainState, batch: Batch, rng: jax.Array) -> tuple[TrainState, dict]:
    # This step's dropout randomness: the model's RNG streams reseeded from fold_in(rng, step).
    seeded = nnx.merge(graphdef, state.params, state.rngs, state.stats)
    nnx.reseed(seeded, default=jax.random.fold_in(rng, state.step))
    step_rngs = nnx.state(seeded, nnx.RngState)

    def loss_fn(params):
      # copy=True: fresh Variables at this trace level, so BatchNorm may update its statistics.
      model = nnx.merge(graphdef, params, step_rngs, state.stats, copy=True)
      total, aux = _objective(
        model, batch, loss, segment_stride=segment_stride, window=window, method=method
      )
      _, _, rngs, stats = nnx.split(model, nnx.Param, nnx.RngState, ...)
      return total, (aux, rngs, stats)

    (total, (aux, rngs, stats)), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params)
    updates, opt_state = tx.update(grads, state.opt_state, state.params)
    params = optax.apply_updates(state.params, updates)
    grad_norm = optax.tree.norm(grads)
    group_norms = _group_norms(grads, gradient_groups)
    finite = jnp.isfinite(total) & jnp.isfinite(grad_norm)
    candidate = dataclasses.replace(
      state, params=params, stats=stats, rngs=rngs, opt_state=opt_state, step=state.step + 1
    )
    # A non-finite step leaves the state untouched (the host stops the run on `finite`), so no NaN
    # ever reaches a parameter, a statistic or a checkpoint.
    new_state = jax.tree.map(lambda new, old: jnp.where(finite, new, old), candidate, state)
    metrics = {
      "loss": total,
      "grad_norm": grad_norm,
      "param_norm": optax.tree.norm(params),
      "lr": effective_lr(state),
      "finite": finite,
      **group_norms,
      **aux,
    }
    return new_state, metrics

  def eval_step(state: TrainState, batch: Batch) -> dict:
    model = nnx.merge(eval_graphdef, state.params, state.rngs, state.stats)
    pred = model(batch["features"]).astype(jnp.float32)
    mask = batch["mask"].astype(jnp.float32)
    sq = jnp.sum(squared_error(pred, batch["targets"]), axis=-1)
    return {"sq_error_sum": jnp.sum(sq * mask), "count": jnp.sum(mask)}

  def apply_plateau(state: TrainState, val_loss: jax.Array) -> TrainState:
    _, plateau_state = plateau.update(jnp.zeros(()), state.plateau, value=val_loss)
    opt_state = state.opt_state
    hyperparams = dict(opt_state.hyperparams, learning_rate=optim.lr * plateau_state.scale)
    return dataclasses.replace(
      state, plateau=plateau_state, opt_state=opt_state._replace(hyperparams=hyperparams)
    )

  return StepFns(
    mesh=mesh,
    graphdef=graphdef,
    eval_graphdef=eval_graphdef,
    train_step=jax.jit(
      train_step,
      in_shardings=(replicated, batch_sharding, replicated),
      out_shardings=(replicated, replicated),
      donate_argnums=(0,),
    ),
    eval_step=jax.jit(
      eval_step, in_shardings=(replicated, batch_sharding), out_shardings=replicated
    ),
    apply_plateau=jax.jit(
      apply_plateau,
      in_shardings=(replicated, replicated),
      out_shardings=replicated,
      donate_argnums=(0,),
    ),
    replicated=replicated,
    batch_sharding=batch_sharding,
  )

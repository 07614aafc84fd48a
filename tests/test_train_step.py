"""The jitted data-parallel step: 1 vs 4 devices, the NaN guard, the plateau schedule.

The plateau schedule is PyTorch's ReduceLROnPlateau rule.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from train_helpers import TINY_MODEL, first_devices

from fdio_jax.config import OptimConfig
from fdio_jax.data import pipeline, prepare
from fdio_jax.models import build_model
from fdio_jax.train.state import effective_lr, init_state
from fdio_jax.train.step import build_steps, make_mesh


@pytest.fixture(scope="module")
def sequences(tmp_path_factory):
  from fdio_jax.data import ensure_synthetic, load_sequences

  root = ensure_synthetic(tmp_path_factory.mktemp("syn"), sequences=3, minutes=0.5, seed=3)
  return [prepare(r) for r in load_sequences(root, "synthetic")]


def batches(sequences, n, batch_size=16):
  it = iter(pipeline.train_dataset(sequences, batch_size=batch_size, seed=0))
  return [next(it) for _ in range(n)]


OPTIM = OptimConfig(lr=1e-3)


def run_steps(devices, data, optim=OPTIM, **model_options):
  model = build_model("fdio", seed=0, **{**TINY_MODEL, **model_options})
  graphdef, state = init_state(model, optim)
  fns = build_steps(graphdef, state, optim, make_mesh(devices))
  state, rng = fns.replicate((state, jax.random.key(0)))
  losses = []
  for batch in data:
    state, metrics = fns.train_step(state, fns.shard_batch(batch), rng)
    losses.append(float(metrics["loss"]))
  return state, np.array(losses), fns


# LayerNorm's run, whose parameters agree too, in the slow tier: each run compiles two steps.
@pytest.mark.parametrize("norm", ["batch", pytest.param("layer", marks=pytest.mark.slow)])
def test_one_device_and_four_devices_take_the_same_steps(sequences, norm):
  four = first_devices(4)
  data = batches(sequences, 10)
  state1, losses1, _ = run_steps(four[:1], data, norm=norm)
  state4, losses4, fns4 = run_steps(four, data, norm=norm)
  assert len(fns4.mesh.devices.flat) == 4
  # The steps train, so that agreeing is not two no-ops: Adam moved the parameters (about lr per
  # step) from their initial values.
  _, initial = init_state(build_model("fdio", seed=0, **{**TINY_MODEL, "norm": norm}), OPTIM)
  moved = [
    np.max(np.abs(np.asarray(a) - np.asarray(b)))
    for a, b in zip(jax.tree.leaves(state1.params), jax.tree.leaves(initial.params))
  ]
  assert max(moved) > 1e-3
  if norm == "batch":
    # Losses only (BatchNorm statistics are those of the global batch, so they agree): the last
    # stage's biases shift each channel by a constant that the head's BatchNorm removes, so their
    # exact gradient is 0 and Adam turns float32 rounding noise, different for a 4-way reduction,
    # into +-lr steps of parameters (and running means) that the loss sees only through rounding,
    # so the losses drift apart a little (within the 1e-4 relative asserted here).
    np.testing.assert_allclose(losses4, losses1, rtol=1e-4)
    return
  np.testing.assert_allclose(losses4, losses1, rtol=1e-5)
  for a, b in zip(jax.tree.leaves(state4.params), jax.tree.leaves(state1.params)):
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_non_finite_batch_leaves_the_state_untouched(sequences):
  good, bad = batches(sequences, 2)
  bad = dict(bad, features=np.full_like(bad["features"], np.nan))
  state, _, fns = run_steps(first_devices(1), [good])
  before = jax.tree.map(np.asarray, (state.params, state.stats, state.step))
  state, metrics = fns.train_step(state, fns.shard_batch(bad), fns.replicate(jax.random.key(0)))
  assert not bool(metrics["finite"])
  after = jax.tree.map(np.asarray, (state.params, state.stats, state.step))
  for a, b in zip(jax.tree.leaves(after), jax.tree.leaves(before)):
    np.testing.assert_array_equal(a, b)


def test_dropout_randomness_is_a_function_of_the_step(sequences):
  data = batches(sequences, 3)
  _, losses_a, _ = run_steps(first_devices(1), data)
  _, losses_b, _ = run_steps(first_devices(1), data)
  np.testing.assert_array_equal(losses_a, losses_b)


def pytorch_plateau_lrs(losses, lr, factor, patience, threshold, cooldown, min_lr):
  """PyTorch's ReduceLROnPlateau.step (mode "min", threshold_mode "rel") written out.

  The lr after each epoch's step. (Its eps, which skips a cut of at most 1e-8 in lr, never acts at
  these lrs.)
  """
  best, num_bad_epochs, cooldown_counter, lrs = math.inf, 0, 0, []
  for current in losses:
    if current < best * (1 - threshold):
      best, num_bad_epochs = current, 0
    else:
      num_bad_epochs += 1
    if cooldown_counter > 0:
      cooldown_counter -= 1
      num_bad_epochs = 0  # bad epochs in cooldown are ignored
    if num_bad_epochs > patience:
      lr = max(lr * factor, min_lr)
      cooldown_counter, num_bad_epochs = cooldown, 0
    lrs.append(lr)
  return lrs


# Improvements, stalls, and two improvements smaller than the 1e-4 relative threshold
# (0.5 -> 0.49996 and 0.44 -> 0.43999), which count as bad epochs.
VAL_LOSSES = [
  1.0,
  0.5,
  0.49996,
  0.6,
  0.7,
  0.4999,
  0.45,
  0.46,
  0.47,
  0.48,
  0.44,
  0.44,
  0.43999,
  0.5,
  0.5,
  0.5,
  0.3,
  0.31,
  0.32,
  0.33,
  0.34,
  0.35,
  0.36,
  0.37,
]


@pytest.mark.parametrize(
  "patience,cooldown,factor,min_lr", [(2, 0, 0.1, 1e-6), (1, 2, 0.5, 1e-6), (0, 1, 0.1, 3e-6)]
)
def test_plateau_follows_pytorch_reduce_lr_on_plateau(patience, cooldown, factor, min_lr):
  optim = OptimConfig(
    lr=1e-4,
    plateau_factor=factor,
    plateau_patience=patience,
    plateau_rtol=1e-4,
    plateau_cooldown=cooldown,
    min_lr=min_lr,
  )
  graphdef, state = init_state(build_model("fdio", **TINY_MODEL), optim)
  fns = build_steps(graphdef, state, optim, make_mesh(first_devices(1)))
  lrs = []
  for val in VAL_LOSSES:
    state = fns.apply_plateau(state, jnp.float32(val))
    lrs.append(float(effective_lr(state)))
  expected = pytorch_plateau_lrs(VAL_LOSSES, 1e-4, factor, patience, 1e-4, cooldown, min_lr)
  assert len(set(expected)) >= 3 and expected[-1] < 1e-4  # the script cuts at least twice
  np.testing.assert_allclose(lrs, expected, rtol=1e-5)


def test_the_step_trains_with_the_model_own_loss(sequences):
  # TLIO's Gaussian NLL reaches the step through model.loss, its aux terms through the metrics.
  optim = OptimConfig(lr=1e-3)
  model = build_model(
    "tlio_resnet", base_plane=8, group_sizes=(1, 1, 1, 1), trans_planes=8, fc_dim=16
  )
  graphdef, state = init_state(model, optim)
  fns = build_steps(graphdef, state, optim, make_mesh(first_devices(2)))
  state, rng = fns.replicate((state, jax.random.key(0)))
  for batch in batches(sequences, 3):
    state, metrics = fns.train_step(state, fns.shard_batch(batch), rng)
    assert bool(metrics["finite"])
    np.testing.assert_allclose(metrics["loss"], metrics["nll"], rtol=1e-6)
  assert {"mse", "nll", "sigma_mean"} <= set(metrics)

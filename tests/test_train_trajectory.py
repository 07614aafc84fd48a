"""Training through the integrator.

The segment step's objective against a float64 reference, its agreement with the window step, 1 vs 4
devices, the config's checks, and `train.init_from`.
"""

import dataclasses
import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx
from train_helpers import TINY_MODEL, tiny_config

from fdio_jax.config import (
  LossConfig,
  OptimConfig,
  apply_overrides,
  build_experiment_model,
  default_config,
  read_config,
)
from fdio_jax.data import pipeline, prepare
from fdio_jax.errors import ConfigError
from fdio_jax.eval import integrate_velocities
from fdio_jax.models import build_model
from fdio_jax.train.checkpoint import restore_best
from fdio_jax.train.loop import _initial_weights, train_and_evaluate
from fdio_jax.train.state import init_state
from fdio_jax.train.step import build_steps, make_mesh

# Segments of 5 windows 1 s apart (5 s); the RTE term over 2 s.
K, SEGMENT_STRIDE, WINDOW, RTE_SECONDS = 5, 200, 200, 2.0
LOSS = LossConfig(velocity=1.0, ate=0.3, rte=0.2, drift=0.1, rte_seconds=RTE_SECONDS)
OPTIM = OptimConfig(lr=1e-3)
# No dropout: the training-mode forward is then a function of the batch alone.
MODEL = {**TINY_MODEL, "dropout": 0.0}


@pytest.fixture(scope="module")
def sequences(tmp_path_factory):
  from fdio_jax.data import ensure_synthetic, load_sequences

  root = ensure_synthetic(tmp_path_factory.mktemp("syn"), sequences=3, minutes=0.5, seed=3)
  return [prepare(r) for r in load_sequences(root, "synthetic")]


def segment_batch(sequences, batch_size=4, step=0):
  it = iter(
    pipeline.train_dataset(
      sequences, batch_size=batch_size, segment_windows=K, stride=SEGMENT_STRIDE, seed=0
    )
  )
  for _ in range(step):
    next(it)
  return next(it)


@functools.cache
def _compiled(num_devices: int, trajectory: bool):
  loss = LOSS if trajectory else LossConfig()
  graphdef, state = init_state(build_model("fdio", seed=0, **MODEL), OPTIM)
  mesh = make_mesh(jax.devices()[:num_devices])
  return build_steps(graphdef, state, OPTIM, mesh, loss=loss, segment_stride=SEGMENT_STRIDE), state


def steps_for(num_devices: int, trajectory: bool = True):
  """The steps (compiled once per test module), and a fresh initial (state, rng) on the mesh.

  The steps use `LOSS`'s trajectory terms or the velocity objective alone.
  """
  fns, state = _compiled(num_devices, trajectory)
  return fns, fns.replicate((state, jax.random.key(0)))


def reference_terms(pred, target, t, delta):
  """ATE, RTE and drift terms by a float64 loop over whole segments (no padding here)."""
  integrate = functools.partial(
    integrate_velocities, stride=SEGMENT_STRIDE, window=WINDOW, placement="centre"
  )
  ate, rte, drift = [], [], []
  with jax.enable_x64(True):
    for p, y, ts in zip(pred, target, t):
      ts = jnp.asarray(ts, jnp.float64)
      err = np.asarray(integrate(jnp.asarray(p, jnp.float64), ts, jnp.zeros(2))) - np.asarray(
        integrate(jnp.asarray(y, jnp.float64), ts, jnp.zeros(2))
      )
      ate.append(np.mean(err**2))
      rte.append(np.mean((err[delta:] - err[:-delta]) ** 2))
      drift.append(np.sum(err[-1] ** 2))
  return {"ate": np.mean(ate), "rte": np.mean(rte), "drift": np.mean(drift)}


def test_segment_objective_is_the_weighted_sum_of_float64_terms(sequences):
  batch = segment_batch(sequences)
  fns, (state, rng) = steps_for(1)
  _, metrics = fns.train_step(state, fns.shard_batch(batch), rng)
  # The same training-mode forward (batch statistics of all B * K windows), outside the step.
  model = build_model("fdio", seed=0, **MODEL)
  model.train()
  b = len(batch["features"])
  forward = nnx.jit(lambda m, x: m(x))  # op-by-op eager FDIO compiles for a minute
  velocity = np.asarray(forward(model, jnp.asarray(batch["features"].reshape(b * K, WINDOW, 6))))
  velocity = velocity.astype(np.float64).reshape(b, K, 2)
  target = batch["targets"].astype(np.float64)
  mse = np.mean((velocity - target) ** 2)
  terms = reference_terms(velocity, target, batch["t"], LOSS.rte_samples)
  expected = mse + sum(getattr(LOSS, k) * v for k, v in terms.items())
  assert terms["ate"] > 0.01 and terms["rte"] > 0.01 and terms["drift"] > 0.01, terms
  np.testing.assert_allclose(float(metrics["objective"]), mse, rtol=1e-5)
  for name, value in terms.items():
    np.testing.assert_allclose(float(metrics[f"traj_{name}"]), value, rtol=2e-4, err_msg=name)
  np.testing.assert_allclose(float(metrics["loss"]), expected, rtol=2e-4)


# Seconds of compilation or a training run each (the fast tier stays under 10 minutes).
@pytest.mark.slow
def test_running_statistics_terms_integrate_the_eval_mode_forward(sequences):
  # The trajectory terms from an eval-mode forward of the step's starting parameters (running
  # statistics); the velocity term, logged, from the training forward (batch statistics). With the
  # velocity weight 0 the step's gradient can only come through the eval-mode forward.
  batch = segment_batch(sequences)
  loss = dataclasses.replace(LOSS, velocity=0.0, trajectory_statistics="running")
  graphdef, state = init_state(build_model("fdio", seed=0, **MODEL), OPTIM)
  fns = build_steps(graphdef, state, OPTIM, make_mesh(jax.devices()[:1]), loss=loss)
  before = [np.asarray(leaf) for leaf in jax.tree.leaves(state.params)]
  state, rng = fns.replicate((state, jax.random.key(0)))
  state, metrics = fns.train_step(state, fns.shard_batch(batch), rng)
  b = len(batch["features"])
  features = jnp.asarray(batch["features"].reshape(b * K, WINDOW, 6))
  forward = nnx.jit(lambda m, x: m(x))
  target = batch["targets"].astype(np.float64)
  velocities = {}
  for mode in ("train", "eval"):
    model = build_model("fdio", seed=0, **MODEL)
    getattr(model, mode)()
    velocities[mode] = np.asarray(forward(model, features), np.float64).reshape(b, K, 2)
  terms = {
    m: reference_terms(v, target, batch["t"], LOSS.rte_samples) for m, v in velocities.items()
  }
  # At initialisation the two normalisations differ: the check can tell them apart.
  assert abs(terms["eval"]["ate"] - terms["train"]["ate"]) > 0.1 * terms["train"]["ate"], terms
  np.testing.assert_allclose(
    float(metrics["objective"]), np.mean((velocities["train"] - target) ** 2), rtol=1e-5
  )
  for name, value in terms["eval"].items():
    np.testing.assert_allclose(float(metrics[f"traj_{name}"]), value, rtol=2e-4, err_msg=name)
  expected = sum(getattr(LOSS, k) * v for k, v in terms["eval"].items())
  np.testing.assert_allclose(float(metrics["loss"]), expected, rtol=2e-4)
  assert bool(metrics["finite"]) and float(metrics["grad_norm"]) > 0
  after = jax.tree.leaves(state.params)
  assert max(float(np.max(np.abs(np.asarray(a) - w))) for a, w in zip(after, before)) > 0


# Seconds of compilation or a training run each (the fast tier stays under 10 minutes).
@pytest.mark.slow
def test_segments_without_trajectory_weights_train_as_their_windows(sequences):
  batch = segment_batch(sequences)
  b = len(batch["features"])
  windows = {
    "features": batch["features"].reshape(b * K, WINDOW, 6),
    "targets": batch["targets"].reshape(b * K, 2),
  }
  results = []
  for data in (batch, windows):
    fns, (state, rng) = steps_for(1, trajectory=False)
    state, metrics = fns.train_step(state, fns.shard_batch(data), rng)
    results.append((float(metrics["loss"]), jax.tree.leaves(state.params)))
  (loss_seg, params_seg), (loss_win, params_win) = results
  assert loss_seg == loss_win
  for a, w in zip(params_seg, params_win):  # one compiled graph each: equal up to rounding
    np.testing.assert_allclose(np.asarray(a), np.asarray(w), rtol=1e-6, atol=1e-9)


# Seconds of compilation or a training run each (the fast tier stays under 10 minutes).
@pytest.mark.slow
def test_one_device_and_four_devices_take_the_same_segment_steps(sequences):
  data = [segment_batch(sequences, step=s) for s in range(2)]
  runs = []
  for num_devices in (1, 4):
    fns, (state, rng) = steps_for(num_devices)
    losses = []
    for batch in data:
      state, metrics = fns.train_step(state, fns.shard_batch(batch), rng)
      losses.append(float(metrics["loss"]))
    runs.append(losses)
  # Losses only, as in test_train_step: BatchNorm makes some parameters' exact gradient 0, and Adam
  # turns the rounding noise of a 4-way reduction into +-lr steps of them that the loss cannot see.
  np.testing.assert_allclose(runs[1], runs[0], rtol=1e-5)


@pytest.mark.parametrize(
  ("overrides", "message"),
  [
    (["--config.loss.ate=0.1"], "needs segments"),
    (["--config.loss.rte=0.1", "--config.data.segment_windows=5"], "not shorter than a segment"),
    (["--config.data.segment_windows=1"], "data.segment_windows"),
    (["--config.loss.velocity=0"], "at least one loss weight"),
    (["--config.loss.drift=-1", "--config.data.segment_windows=5"], "loss.drift"),
    (["--config.loss.trajectory_statistics=frozen"], "loss.trajectory_statistics"),
  ],
)
def test_bad_loss_configs_are_refused(overrides, message):
  with pytest.raises(ConfigError, match=message):
    apply_overrides(default_config(), overrides)


def test_init_from_takes_the_source_model_weights(tiny_workdir, tmp_path):
  source, source_config = restore_best(tiny_workdir)
  config = dataclasses.replace(source_config)
  config.train = dataclasses.replace(config.train, init_from=str(tiny_workdir), seed=7)
  _, state = init_state(build_experiment_model(config), config.optim)
  initialised = _initial_weights(state, config)
  _, params, _, stats = nnx.split(source, nnx.Param, nnx.RngState, ...)
  for got, want in zip(
    jax.tree.leaves((initialised.params, initialised.stats)), jax.tree.leaves((params, stats))
  ):
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
  assert int(initialised.step) == 0
  # Another model, or another width of the same one, is refused by name.
  for base, override, message in (
    (default_config(), "--config.model.name=ronin_resnet18", "holds a fdio model"),
    (source_config, "--config.model.widths=(8, 16)", "do not fit"),
  ):
    other = apply_overrides(
      dataclasses.replace(base), [override, f"--config.train.init_from={tiny_workdir}"]
    )
    _, state = init_state(build_experiment_model(other), other.optim)
    with pytest.raises(ConfigError, match=message):
      _initial_weights(state, other)
  missing = apply_overrides(
    dataclasses.replace(source_config), [f"--config.train.init_from={tmp_path / 'none'}"]
  )
  with pytest.raises(ConfigError, match="not a directory"):
    _initial_weights(state, missing)


@pytest.mark.slow  # end to end; the segment step's terms are tested above
def test_a_trajectory_fine_tune_runs_end_to_end(tiny_workdir, tmp_path):
  """`fdio train` on segments with every trajectory term, started from a trained workdir."""
  config = tiny_config(
    read_config(tiny_workdir / "config.json").data.root,
    f"--config.train.init_from={tiny_workdir}",
    "--config.data.segment_windows=5",
    "--config.train.batch_size=4",
    "--config.train.epochs=1",
    "--config.train.max_steps_per_epoch=2",
    "--config.loss.ate=0.1",
    "--config.loss.rte=0.1",
    "--config.loss.drift=0.01",
    f"--config.loss.rte_seconds={RTE_SECONDS}",
  )
  summary = train_and_evaluate(config, tmp_path / "run")
  assert summary["epochs"] == 1 and summary["eval"]["selection"] is not None
  rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").open()]
  train_rows = [r for r in rows if r["type"] == "train"]
  assert [r["step"] for r in train_rows] == [1, 2]
  for row in train_rows:
    # The logged total is the weighted sum of the logged terms, each finite and positive.
    terms = [row[f"traj_{k}"] for k in ("ate", "rte", "drift")]
    assert all(np.isfinite(v) and v > 0 for v in terms), row
    expected = row["objective"] + 0.1 * terms[0] + 0.1 * terms[1] + 0.01 * terms[2]
    np.testing.assert_allclose(row["loss"], expected, rtol=1e-5)

"""EqNIO's canonical frame.

The group action and the frame's maths against float64 NumPy, the equivariance of every wrapped
model, its objective, and its place in configs and the step.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from baselines_helpers import synthetic_batch, train_losses
from flax import nnx
from scipy.spatial.transform import Rotation

from fdio_jax.config import OptimConfig, apply_overrides, default_config
from fdio_jax.errors import ConfigError
from fdio_jax.models import build_model, model_config
from fdio_jax.models.canonical import CanonicalFrame, CanonicalFrameWithSigma
from fdio_jax.models.summary import count_params
from fdio_jax.ops.o2 import (
  frame_features,
  orthonormal_frame,
  rotate_vectors,
  transform_window,
)
from fdio_jax.train.state import init_state
from fdio_jax.train.step import build_steps, make_mesh

# Small backbones and a small frame network: the wrapper, not the widths, is tested.
SMALL = {
  "fdio": dict(widths=(8, 8), depths=(1, 1), dropout=0.0),
  "ronin_resnet18": dict(base_plane=8, trans_planes=8, fc_dim=32, dropout=0.0),
  "tlio_resnet": dict(base_plane=8, trans_planes=8, fc_dim=32, dropout=0.0),
  "rnin": dict(base_plane=8, code_planes=8, lstm_size=16, fc_dim=16, dropout=0.0),
  "imunet": dict(stem_width=8, widths=(8, 16, 16, 16, 16)),
  "deepils": dict(base_plane=16, trans_planes=8, fc_dim=32, dropout=0.0),
}
SMALL_FRAME = dict(frame="canonical", frame_width=8, frame_kernel=8)


def canonical(name, seed=0, **overrides):
  return build_model(name, seed=seed, **{**SMALL[name], **SMALL_FRAME, **overrides})


def planar(angle, reflect=False):
  """An O(2) element: the rotation by `angle`, composed (on the right) with y -> -y."""
  c, s = np.cos(angle), np.sin(angle)
  q = np.array([[c, -s], [s, c]])
  return q @ np.diag([1.0, -1.0]) if reflect else q


ELEMENTS = [(0.7, False), (-2.9, False), (np.pi, False), (0.4, True), (2.2, True)]


def windows(batch=4, seed=0):
  x, y = synthetic_batch(batch=batch, seed=seed)
  return x, y


def test_transform_window_is_the_o3_action_of_float64_numpy():
  # Vectors move by M = diag(Q, 1); the gyro, a pseudovector, by det(M) M (scipy for rotations).
  x = np.random.default_rng(1).normal(size=(3, 50, 6))
  for angle, reflect in ELEMENTS:
    q = planar(angle, reflect)
    m = np.eye(3)
    m[:2, :2] = q
    expected = np.concatenate([np.linalg.det(m) * x[..., :3] @ m.T, x[..., 3:] @ m.T], axis=-1)
    got = transform_window(jnp.asarray(x, jnp.float32), jnp.broadcast_to(q, (3, 2, 2)))
    np.testing.assert_allclose(got, expected, atol=2e-6)
    if not reflect:
      rotation = Rotation.from_euler("z", angle)
      np.testing.assert_allclose(
        got[..., 3:], rotation.apply(x[..., 3:].reshape(-1, 3)).reshape(3, 50, 3), atol=2e-6
      )


def _features_float64(window):
  """`frame_features` in float64 NumPy, from its docstring."""
  w, a = window[..., :3], window[..., 3:]
  norm = np.linalg.norm(w, axis=-1, keepdims=True)
  turned = np.stack([-w[..., 1], w[..., 0], np.zeros_like(w[..., 0])], axis=-1)
  v1 = np.cross(w, turned) / norm
  v2 = np.cross(w, v1) / norm
  xy = [a[..., :2], v1[..., :2], v2[..., :2]]
  dot = lambda u, v: np.sum(u * v, axis=-1)
  scalars = [a[..., 2], v1[..., 2], v2[..., 2], *(np.linalg.norm(u, axis=-1) for u in xy)]
  scalars += [dot(xy[0], xy[1]), dot(xy[1], xy[2]), dot(xy[0], xy[2])]
  return np.stack(xy, axis=-1), np.stack(scalars, axis=-1)


def test_frame_features_equal_float64_and_move_as_vectors_and_invariants():
  x = np.random.default_rng(2).normal(size=(2, 40, 6))
  vectors, scalars = frame_features(jnp.asarray(x, jnp.float32))
  expected_vectors, expected_scalars = _features_float64(x)
  np.testing.assert_allclose(vectors, expected_vectors, atol=1e-5)
  np.testing.assert_allclose(scalars, expected_scalars, atol=1e-5)
  np.testing.assert_allclose(expected_scalars[..., 2], 0.0, atol=1e-12)  # v2 is horizontal
  for angle, reflect in ELEMENTS:
    q = planar(angle, reflect)
    moved = transform_window(jnp.asarray(x, jnp.float32), jnp.broadcast_to(q, (2, 2, 2)))
    moved_vectors, moved_scalars = frame_features(moved)
    np.testing.assert_allclose(moved_vectors, np.einsum("ij,btjk->btik", q, vectors), atol=1e-5)
    np.testing.assert_allclose(moved_scalars, scalars, atol=1e-5)


def test_frame_features_of_a_vertical_rotation_axis_are_finite_and_zero():
  x = np.zeros((1, 10, 6), np.float32)
  x[..., 2] = 0.8  # pure yaw rate: no horizontal direction to take from the gyro
  x[..., 5] = 9.81
  vectors, scalars = frame_features(jnp.asarray(x))
  np.testing.assert_array_equal(vectors, 0.0)
  np.testing.assert_allclose(scalars[..., 0], 9.81, rtol=1e-6)
  assert bool(jnp.all(jnp.isfinite(scalars)))


def test_orthonormal_frame_is_gram_schmidt():
  v = np.random.default_rng(3).normal(size=(64, 2, 2))
  frames = np.asarray(orthonormal_frame(jnp.asarray(v, jnp.float32)), np.float64)
  u1 = v[..., 0] / np.linalg.norm(v[..., 0], axis=-1, keepdims=True)
  u2 = v[..., 1] - np.sum(v[..., 1] * u1, axis=-1, keepdims=True) * u1
  u2 /= np.linalg.norm(u2, axis=-1, keepdims=True)
  np.testing.assert_allclose(frames, np.stack([u1, u2], axis=-1), atol=1e-6)
  np.testing.assert_allclose(
    frames @ np.swapaxes(frames, -1, -2), np.broadcast_to(np.eye(2), (64, 2, 2)), atol=1e-6
  )
  # Parallel inputs (Gram-Schmidt's 0 / 0) still give an orthonormal frame.
  parallel = orthonormal_frame(jnp.asarray([[[1.0, 2.0], [0.0, 0.0]]]))
  np.testing.assert_allclose(parallel[0], [[1.0, 0.0], [0.0, 1.0]], atol=1e-7)


# FDIO (fully convolutional), TLIO (sigma head), RNIN-VIO (sub-windows and an LSTM): the frame
# makes the equivariance structural, whatever runs inside; these three span the zoo's shapes. In
# the slow tier, as each trains first; the frame's own equivariance is tested in float64 above.
@pytest.mark.slow
@pytest.mark.parametrize("name", ["fdio", "rnin", "tlio_resnet"])
def test_models_are_equivariant_in_the_canonical_frame_after_training(name):
  # A few Adam steps first: at initialisation the frame network's output vectors can be short,
  # and a frame from short vectors turns with float rounding; trained ones are well conditioned.
  x, y = windows(batch=8)
  model = canonical(name)
  train_losses(model, x, y, steps=3)
  model.eval()
  # Every moved copy of the batch behind the batch itself: one jitted eval-mode call.
  n, k = len(x), len(ELEMENTS)
  q = jnp.asarray(np.repeat([planar(a, r) for a, r in ELEMENTS], n, axis=0), jnp.float32)
  copies = np.tile(np.asarray(x, np.float64), (k, 1, 1))
  moved = transform_window(jnp.asarray(copies, jnp.float32), q)
  # The same copies, each sample off by one float32 rounding (relative eps, random sign): what
  # rounding alone does to the canonical window is the floor equivariance is measured against.
  signs = np.random.default_rng(0).choice([-1.0, 1.0], size=copies.shape)
  rounded = jnp.asarray(copies * (1 + np.finfo(np.float32).eps * signs), jnp.float32)
  outputs = nnx.jit(lambda m, x: (m(x), m.canonical(x)[1]))
  prediction, x_canonical = outputs(model, jnp.concatenate([x, moved, rounded]))
  base, turned = prediction[:n], prediction[n : n + n * k]
  assert float(jnp.max(jnp.abs(base))) > 1e-2  # not trivially equivariant (zero)
  expected = rotate_vectors(q, jnp.tile(base, (k, 1)))
  np.testing.assert_allclose(turned, expected, atol=1e-5)
  # The canonical window is O(1), so it shows the frame's own error. After 3 steps a frame can be
  # sensitive to rounding (EqNIO's vector layer norm gives a near-zero channel vector unit length),
  # by how much depends on the CPU and the device count (1e-6 to 2e-4 here): each window's error
  # is bounded by 10x its rounding floor; a broken equivariance moves it by O(1).
  invariant = np.tile(np.asarray(x_canonical[:n]), (k, 1, 1))
  error = np.abs(np.asarray(x_canonical[n : n + n * k]) - invariant).max(axis=(1, 2))
  floor = np.abs(np.asarray(x_canonical[n + n * k :]) - invariant).max(axis=(1, 2))
  floor = floor.reshape(k, n).max(axis=0)
  assert floor.max() < 1e-3, floor  # the floor itself is small: the check is not vacuous
  np.testing.assert_array_less(error.reshape(k, n), np.broadcast_to(10 * floor + 1e-5, (k, n)))


@pytest.mark.slow  # a learning test, as tests/test_models_learn.py's
def test_training_through_the_frame_lowers_the_loss():
  # TLIO's NLL through the frame; FDIO trains through it in the step test below. At lr 1e-2 the
  # NLL's path is jumpy and differs between CPUs (8 steps fell only 11 % on an AMD EPYC), so a
  # gentler lr, more steps, and the best of the last 8 against the first.
  x, y = windows(batch=16)
  losses = train_losses(canonical("tlio_resnet"), x, y, steps=20, lr=3e-3)
  assert min(losses[-8:]) < 0.75 * losses[0], losses


def test_the_heading_agnostic_model_is_not_equivariant():
  # The control: without the frame, a rotated window is another input.
  model = build_model("ronin_resnet18", **SMALL["ronin_resnet18"])
  model.eval()
  x, _ = windows()
  q = jnp.broadcast_to(jnp.asarray(planar(1.0), jnp.float32), (4, 2, 2))
  error = jnp.max(jnp.abs(model(transform_window(x, q)) - rotate_vectors(q, model(x))))
  assert float(error) > 1e-3


def test_the_backbone_keeps_the_plain_model_parameters_and_the_frame_adds_eqnio_count():
  plain = build_model("ronin_resnet18", seed=5)
  framed = build_model("ronin_resnet18", seed=5, frame="canonical")
  assert isinstance(framed, CanonicalFrame) and not isinstance(framed, CanonicalFrameWithSigma)
  params = lambda m: jax.tree.leaves(nnx.state(m, nnx.Param))
  for a, b in zip(params(plain), params(framed.backbone), strict=True):
    np.testing.assert_array_equal(a, b)
  # 595,584 = the frame network of EqNIO's resnet18_eq_frame_o2 (width 64, depth 2, kernel 32).
  assert count_params(framed.frame_net) == 595_584
  assert count_params(framed) == 4_634_882 + 595_584


def test_mse_objective_equals_the_world_frame_mse():
  model = canonical("ronin_resnet18")
  model.eval()
  x, y = windows()
  loss, aux, velocity = model.loss(x, y)
  prediction = np.asarray(model(x), np.float64)
  np.testing.assert_allclose(velocity, prediction, atol=1e-6)
  np.testing.assert_allclose(loss, np.mean((prediction - np.asarray(y)) ** 2), rtol=1e-5)
  np.testing.assert_allclose(aux["mse"], loss, rtol=1e-6)


def test_nll_objective_is_the_world_frame_nll_of_the_rotated_covariance():
  model = canonical("tlio_resnet")
  assert isinstance(model, CanonicalFrameWithSigma)
  model.eval()
  x, y = windows()
  loss, _, _ = model.loss(x, y)
  frame = np.asarray(model.frame_net(x), np.float64)
  _, x_canonical = model.canonical(x)
  _, sigma = model.backbone.velocity_and_sigma(x_canonical)
  sigma = np.asarray(sigma, np.float64)
  mean = np.asarray(model(x), np.float64)
  covariance = frame @ (sigma[..., None] ** 2 * np.swapaxes(frame, -1, -2))
  error = np.asarray(y, np.float64) - mean
  mahalanobis = np.einsum("bi,bij,bj->b", error, np.linalg.inv(covariance), error)
  # TLIO's loss: the mean over batch and axes of the per-axis NLL = half the full NLL per axis.
  expected = np.mean(0.5 * mahalanobis + 0.5 * np.log(np.linalg.det(covariance))) / 2
  np.testing.assert_allclose(loss, expected, rtol=1e-4)


def test_sigma_is_the_std_of_the_rotated_gaussian():
  model = canonical("tlio_resnet")
  model.eval()
  x, _ = windows()
  velocity, sigma = model.velocity_and_sigma(x)
  np.testing.assert_allclose(velocity, model(x), atol=1e-6)
  # A quarter turn of the window swaps the world axes of the same canonical Gaussian.
  q = jnp.broadcast_to(jnp.asarray(planar(np.pi / 2), jnp.float32), (4, 2, 2))
  _, turned = model.velocity_and_sigma(transform_window(x, q))
  np.testing.assert_allclose(turned, sigma[:, ::-1], rtol=1e-4)


def test_a_window_with_no_horizontal_motion_gives_zero_and_finite_gradients():
  model = canonical("ronin_resnet18")
  x, y = windows()
  x = x.at[0, :, jnp.array([0, 1, 3, 4])].set(0.0)  # no horizontal gyro or acc in window 0
  losses = train_losses(model, x, y, steps=2)  # asserts every gradient finite
  assert np.isfinite(losses).all()
  model.eval()
  np.testing.assert_allclose(model(x)[0], 0.0, atol=1e-6)


def test_frame_is_a_config_switch_kept_across_a_model_change():
  config = apply_overrides(
    default_config(), ["--config.model.frame=canonical", "--config.model.name=ronin_resnet18"]
  )
  assert config.model.name == "ronin_resnet18" and config.model.frame == "canonical"
  with pytest.raises(ConfigError, match="model.frame.*out_dim 2"):
    model_config("tlio_resnet", frame="canonical", out_dim=3)
  with pytest.raises(ConfigError, match="model.frame"):
    model_config("fdio", frame="equivariant")


# Seconds of compilation or a training run each (the fast tier stays under 10 minutes).
@pytest.mark.slow
def test_the_training_step_logs_the_frame_network_gradient():
  x, y = windows(batch=8)
  model = canonical("fdio")
  optim = OptimConfig(lr=1e-3)
  graphdef, state = init_state(model, optim)
  fns = build_steps(graphdef, state, optim, make_mesh(jax.devices()[:1]))
  state, rng = fns.replicate((state, jax.random.key(0)))
  batch = {"features": np.asarray(x), "targets": np.asarray(y)}
  _, metrics = fns.train_step(state, fns.shard_batch(batch), rng)
  assert bool(metrics["finite"])
  assert {"grad_norm_frame", "grad_norm_conv_branch", "grad_norm_mamba_branch"} <= set(metrics)
  assert float(metrics["grad_norm_frame"]) > 0

"""Depthwise convs, squeeze-excitation and the Laplacian split against direct NumPy sums."""

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl.testing import parameterized

from fdio_jax.ops import (
  depthwise_conv1d,
  laplacian_split,
  multiscale_depthwise_conv1d,
  squeeze_excitation,
)


def reference_depthwise(x, kernel, bias, stride, left, right):
  x = np.pad(np.asarray(x, np.float64), ((0, 0), (left, right), (0, 0)))
  k = kernel.shape[0]
  t_out = (x.shape[1] - k) // stride + 1
  out = np.zeros((x.shape[0], t_out, x.shape[2]))
  for i in range(t_out):
    for j in range(k):
      out[:, i] += kernel[j] * x[:, i * stride + j]
  return out + (0 if bias is None else bias)


class DepthwiseConvTest(chex.TestCase):
  """Each case eagerly and under jit (the padding and stride are static)."""

  @chex.variants(with_jit=True, without_jit=True)
  @parameterized.parameters(
    (1, 1, "same", (0, 0)),
    (3, 1, "same", (1, 1)),
    (7, 1, "same", (3, 3)),
    (4, 1, "same", (1, 2)),
    (5, 2, "same", (2, 2)),
    (3, 2, "valid", (0, 0)),
    (5, 3, (1, 4), (1, 4)),
  )
  def test_depthwise_conv_matches_direct_sum(self, k, stride, padding, expected_pad):
    rng = np.random.default_rng(k * 10 + stride)
    x = rng.normal(size=(2, 23, 5)).astype(np.float32)
    kernel = rng.normal(size=(k, 5)).astype(np.float32)
    bias = rng.normal(size=(5,)).astype(np.float32)
    conv = self.variant(functools.partial(depthwise_conv1d, stride=stride, padding=padding))
    out = conv(x, kernel, bias)
    chex.assert_trees_all_close(
      out, reference_depthwise(x, kernel, bias, stride, *expected_pad), rtol=1e-7, atol=1e-5
    )
    chex.assert_trees_all_close(conv(x[1], kernel, bias), out[1], rtol=1e-7, atol=1e-6)


def test_multiscale_concatenates_each_scale():
  rng = np.random.default_rng(0)
  x = rng.normal(size=(3, 40, 4)).astype(np.float32)
  kernels = [rng.normal(size=(k, 4)).astype(np.float32) for k in (1, 3, 7)]
  out = multiscale_depthwise_conv1d(x, kernels)
  assert out.shape == (3, 40, 12)
  expected = [
    reference_depthwise(x, kern, None, 1, len(kern) // 2, len(kern) // 2) for kern in kernels
  ]
  chex.assert_trees_all_close(jnp.split(out, 3, axis=-1), expected, rtol=1e-7, atol=1e-5)


def test_squeeze_excitation_gates_channels_by_temporal_mean():
  rng = np.random.default_rng(1)
  x = rng.normal(size=(2, 30, 6)).astype(np.float32)
  w1, b1 = rng.normal(size=(6, 2)), rng.normal(size=(2,))
  w2, b2 = rng.normal(size=(2, 6)), rng.normal(size=(6,))
  hidden = np.maximum(x.astype(np.float64).mean(1) @ w1 + b1, 0)
  gate = 1 / (1 + np.exp(-(hidden @ w2 + b2)))
  out = squeeze_excitation(x, *(jnp.asarray(a, jnp.float32) for a in (w1, b1, w2, b2)))
  np.testing.assert_allclose(out, x * gate[:, None, :], atol=1e-5)


class LaplacianSplitTest(chex.TestCase):
  @chex.variants(with_jit=True, without_jit=True)
  @parameterized.parameters(200, 201, 17, 4, 1)
  def test_laplacian_split(self, t):
    rng = np.random.default_rng(t)
    x = rng.normal(size=(2, t, 3)).astype(np.float32)
    low, high = self.variant(laplacian_split)(x)
    assert low.shape == high.shape == x.shape
    chex.assert_trees_all_close(low + high, x, rtol=1e-7, atol=1e-6)
    # The low band is, for sample j, the zero-padded 5-point mean around 2 * (j // 2).
    xp = np.pad(x.astype(np.float64), ((0, 0), (2, 2), (0, 0)))
    expected = np.stack([xp[:, 2 * (j // 2) : 2 * (j // 2) + 5].mean(1) for j in range(t)], axis=1)
    chex.assert_trees_all_close(low, expected, rtol=1e-7, atol=1e-5)


def test_laplacian_interior_is_five_point_mean_constant_on_pairs():
  x = np.arange(20, dtype=np.float32)[:, None] ** 2  # (t, c) unbatched
  low, _ = laplacian_split(x)
  low = np.asarray(low)[:, 0]
  # interior output 4 averages x[6..10] and is upsampled onto samples 8 and 9
  assert low[8] == low[9] == pytest.approx(np.mean(np.arange(6, 11) ** 2))
  np.testing.assert_array_equal(low[0::2], low[1::2])


def test_laplacian_gradient_flows():
  x = jnp.asarray(np.random.default_rng(0).normal(size=(1, 16, 2)), jnp.float32)
  g = jax.grad(lambda a: jnp.sum(laplacian_split(a)[0] ** 2))(x)
  assert np.all(np.isfinite(g)) and np.abs(np.asarray(g)).sum() > 0
  # The high band of a constant is zero away from the zero-padded edges.
  _, high = laplacian_split(jnp.ones((16, 2)))
  np.testing.assert_allclose(high[2:-2], 0.0, atol=1e-6)

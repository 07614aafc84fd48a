"""selective_scan: every form against a float64 NumPy loop, and gradients across forms."""

import functools
import itertools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl.testing import parameterized
from jaxtyping import TypeCheckError

from fdio_jax.array_types import unchecked
from fdio_jax.ops import SCAN_IMPLS, selective_scan

B_, L, D_, N = 2, 200, 16, 8


def reference_scan(u, delta, A, B, C, D=None, z=None, delta_bias=None, delta_softplus=False):
  """Mamba's selective_scan_ref, channels-last, as a plain float64 loop over time."""
  u, delta, A, B, C = (np.asarray(a, np.float64) for a in (u, delta, A, B, C))
  if delta_bias is not None:
    delta = delta + np.asarray(delta_bias, np.float64)
  if delta_softplus:
    delta = np.log1p(np.exp(delta))
  b, l, d = u.shape
  h = np.zeros((b, d, A.shape[1]))
  y = np.zeros((b, l, d))
  for t in range(l):
    dA = np.exp(delta[:, t, :, None] * A)
    dBu = delta[:, t, :, None] * B[:, t, None, :] * u[:, t, :, None]
    h = dA * h + dBu
    y[:, t] = np.einsum("bdn,bn->bd", h, C[:, t])
  if D is not None:
    y = y + np.asarray(D, np.float64) * u
  if z is not None:
    z = np.asarray(z, np.float64)
    y = y * z / (1 + np.exp(-z))
  return y, h


def random_inputs(seed=0):
  rng = np.random.default_rng(seed)
  return dict(
    u=rng.normal(size=(B_, L, D_)).astype(np.float32),
    delta=rng.normal(-1.0, 0.5, size=(B_, L, D_)).astype(np.float32),
    A=-np.exp(rng.normal(size=(D_, N))).astype(np.float32),
    B=rng.normal(size=(B_, L, N)).astype(np.float32),
    C=rng.normal(size=(B_, L, N)).astype(np.float32),
    D=rng.normal(size=(D_,)).astype(np.float32),
    z=rng.normal(size=(B_, L, D_)).astype(np.float32),
    delta_bias=rng.normal(size=(D_,)).astype(np.float32),
  )


IMPL_CASES = [
  ("sequential", None),
  ("associative", None),
  ("chunked", 40),
  ("chunked", 37),
  ("chunked", 1),
  ("chunked", 256),
]


@pytest.mark.parametrize("impl,chunk", IMPL_CASES)
@pytest.mark.parametrize(
  "with_d,with_z,with_bias,softplus",
  list(itertools.product([False, True], repeat=4))[::3] + [(True,) * 4],
)
def test_matches_float64_reference(impl, chunk, with_d, with_z, with_bias, softplus):
  x = random_inputs()
  if not softplus:
    x["delta"] = np.abs(x["delta"])  # positive step sizes, as after a softplus
  opt = dict(
    D=x["D"] if with_d else None,
    z=x["z"] if with_z else None,
    delta_bias=np.abs(x["delta_bias"]) if with_bias else None,
  )
  y_ref, h_ref = reference_scan(
    x["u"], x["delta"], x["A"], x["B"], x["C"], delta_softplus=softplus, **opt
  )
  y, h = selective_scan(
    x["u"],
    x["delta"],
    x["A"],
    x["B"],
    x["C"],
    opt["D"],
    z=opt["z"],
    delta_bias=opt["delta_bias"],
    delta_softplus=softplus,
    return_last_state=True,
    impl=impl,
    chunk_size=chunk or 32,
  )
  assert y.dtype == jnp.float32 and h.shape == (B_, D_, N)
  chex.assert_trees_all_close((y, h), (y_ref, h_ref), rtol=0, atol=1e-5)


class UnbatchedTest(chex.TestCase):
  @chex.variants(with_jit=True, without_jit=True)
  @parameterized.parameters(*SCAN_IMPLS)
  def test_unbatched_equals_batched(self, impl):
    x = random_inputs(1)
    scan = self.variant(functools.partial(selective_scan, delta_softplus=True, impl=impl))
    y = scan(x["u"], x["delta"], x["A"], x["B"], x["C"], x["D"])
    y0 = scan(x["u"][0], x["delta"][0], x["A"], x["B"][0], x["C"][0], x["D"])
    chex.assert_trees_all_close(y0, y[0], rtol=1e-7, atol=1e-6)


@pytest.mark.parametrize("impl", SCAN_IMPLS)
def test_low_precision_input_accumulates_in_float32(impl):
  x = random_inputs(2)
  args = [jnp.asarray(x[k], jnp.bfloat16) for k in ("u", "delta", "A", "B", "C")]
  y = selective_scan(*args, delta_softplus=True, impl=impl, chunk_size=37)
  assert y.dtype == jnp.bfloat16
  # The reference sees the same bf16-rounded inputs, so the only errors left are the float32
  # accumulation's (about 1e-6 of the largest output at l = 200) and the rounding of the result to
  # bf16, at most 2^-8 of each value (8-bit significand). A scan that accumulated in bf16 rounds
  # the state at each of the 200 steps: measured, about 60 % of the outputs then exceed this bound.
  y_ref, _ = reference_scan(*[np.asarray(a, np.float64) for a in args], delta_softplus=True)
  np.testing.assert_allclose(
    np.asarray(y, np.float64), y_ref, rtol=2**-8, atol=1e-5 * np.abs(y_ref).max()
  )


def test_gradients_agree_between_impls():
  x = random_inputs(3)
  names = ("u", "delta", "A", "B", "C", "D")

  def loss(args, impl, chunk):
    u, delta, A, B, C, D = args
    y = selective_scan(
      u, delta, A, B, C, D, z=x["z"], delta_softplus=True, impl=impl, chunk_size=chunk
    )
    return jnp.sum(jnp.sin(y))

  args = tuple(jnp.asarray(x[k]) for k in names)
  grads = {
    (impl, c): jax.grad(loss)(args, impl, c)
    for impl, c in [("sequential", 32), ("associative", 32), ("chunked", 37)]
  }
  ref = grads[("sequential", 32)]
  # Divided by each reference gradient's largest entry, so that one atol is 1e-4 of that scale.
  scale = [np.abs(np.asarray(b, np.float64)).max() for b in ref]
  per_name = lambda g: {
    f"d/d{n}": np.asarray(a, np.float64) / s for n, a, s in zip(names, g, scale)
  }
  chex.assert_trees_all_close(
    {key: per_name(g) for key, g in grads.items()},
    {key: per_name(ref) for key in grads},
    rtol=1e-4,
    atol=1e-4,
  )


def test_sequential_backward_matches_autodiff_through_the_last_state():
  # The sequential form's hand-written backward against autodiff of the associative form, with a
  # loss on the last state too (its cotangent enters the reverse scan at t = l - 1) and D, z and
  # delta_bias all present.
  x = random_inputs(5)
  names = ("u", "delta", "A", "B", "C", "D", "z", "delta_bias")

  def loss(args, impl):
    u, delta, A, B, C, D, z, delta_bias = args
    y, h = selective_scan(
      u,
      delta,
      A,
      B,
      C,
      D,
      z=z,
      delta_bias=delta_bias,
      delta_softplus=True,
      return_last_state=True,
      impl=impl,
    )
    return jnp.sum(jnp.sin(y)) + jnp.sum(jnp.cos(3.0 * h))

  args = tuple(jnp.asarray(x[k]) for k in names)
  got = jax.jit(jax.grad(loss), static_argnums=1)(args, "sequential")
  expected = jax.grad(loss)(args, "associative")
  # Divided by each expected gradient's largest entry, so that one atol is 1e-5 of that scale.
  scale = [np.abs(np.asarray(b, np.float64)).max() for b in expected]
  per_name = lambda g: {
    f"d/d{n}": np.asarray(a, np.float64) / s for n, a, s in zip(names, g, scale)
  }
  chex.assert_trees_all_close(per_name(got), per_name(expected), rtol=1e-4, atol=1e-5)


def test_shape_errors_name_the_argument():
  x = random_inputs()
  # What users get: the kernel's own errors.
  with pytest.raises(ValueError, match="B must have shape"):
    unchecked(selective_scan)(x["u"], x["delta"], x["A"], x["B"][:, :10], x["C"])
  with pytest.raises(ValueError, match="impl must be"):
    unchecked(selective_scan)(x["u"], x["delta"], x["A"], x["B"], x["C"], impl="parallel")
  # Under the test suite's checker (`fdio_jax.array_types.typed`), its error comes first.
  with pytest.raises(TypeCheckError, match="parameter 'B'"):
    selective_scan(x["u"], x["delta"], x["A"], x["B"][:, :10], x["C"])
  with pytest.raises(TypeCheckError, match="parameter 'impl'"):
    selective_scan(x["u"], x["delta"], x["A"], x["B"], x["C"], impl="parallel")


def test_every_impl_is_listed():
  assert set(SCAN_IMPLS) == {"sequential", "associative", "chunked"}

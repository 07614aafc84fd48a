"""The selective scan of Mamba (S6), in three forms behind one function.

Semantics are those of Mamba's ``selective_scan_ref``, channels-last (see `selective_scan`), with
Mamba's letters for the axes: l = time, d = channels, n = state (`fdio_jax.array_types`). The
recurrence is written once per sequence, as recurrentgemma and S5 do, and vmapped over the batch:

- "sequential": `jax.lax.scan` over time, the reference form, with a hand-written reverse-time
  scan as its gradient; fastest on CPU.
- "associative": `jax.lax.associative_scan` over (dA, dBu) pairs, O(log l) depth; materialises
  (l, d, n) tensors at every level, so it is the parallel form for GPU/TPU, not for CPU.
- "chunked": sequential over chunks of `chunk_size` steps, associative within each chunk; the
  carry between chunks is the state at the chunk's end.

All forms accumulate in float32 whatever the input dtype.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from fdio_jax.array_types import Bias, ScanInputs, ScanProjections, ScanState, StateMatrix, typed
from fdio_jax.choices import ScanImpl, choices_of

# The concrete forms ("auto" picks one of them per backend).
SCAN_IMPLS: tuple[str, ...] = tuple(f for f in choices_of(ScanImpl) if f != "auto")

# Measured on this project's 2-core CPUs (`python benchmarks/bench_scan.py`, benchmarks/README.md):
# at FDIO's own shapes (batch 128, its four stages) the sequential form is the fastest forward and
# forward+backward at every stage (forward+backward summed over the stages, full run on an AMD EPYC:
# sequential 171-248 ms by unroll, associative 517 ms, chunked 635-918 ms), and on the sweep at
# batch 4 (l 50-4096, d 64-1024, n 8 and 16) in 35 of 36 shapes. On GPU/TPU the associative form is
# the parallel one; that entry is not measured by this project yet.
_AUTO_IMPL = {"cpu": "sequential"}
_AUTO_IMPL_ACCELERATOR = "associative"


def resolve_impl(impl: ScanImpl) -> str:
  """The concrete form that `impl` stands for on the default backend."""
  if impl == "auto":
    return _AUTO_IMPL.get(jax.default_backend(), _AUTO_IMPL_ACCELERATOR)
  if impl not in SCAN_IMPLS:
    raise ValueError(f"impl must be 'auto' or one of {SCAN_IMPLS}, got {impl!r}")
  return impl


def _combine(earlier, later):
  """(a_i, b_i) o (a_j, b_j) = (a_j a_i, a_j b_i + b_j): applying step i, then step j."""
  a_i, b_i = earlier
  a_j, b_j = later
  return a_j * a_i, a_j * b_i + b_j


def _discretise(u, delta, A, B):
  """dA = exp(delta A), dBu = delta B u, each (l, d, n).

  From u, delta (l, d), A (d, n), B (l, n).
  """
  dA = jnp.exp(delta[:, :, None] * A[None])
  dBu = delta[:, :, None] * B[:, None, :] * u[:, :, None]
  return dA, dBu


@functools.partial(jax.custom_vjp, nondiff_argnums=(5,))
def _scan_sequential(u, delta, A, B, C, unroll):
  """Returns y (l, d) without the D term, and the last state (d, n).

  One `lax.scan` step per time step, discretising inside the step, so nothing of size (l, d, n)
  but the states themselves is ever written. The gradient is a hand-written reverse-time scan
  (`_scan_sequential_bwd`) that keeps only the forward states and recomputes exp(delta A):
  autodiff of the forward loop instead saves several (l, d, n) intermediates per step and reads
  them back, which measured about 2x slower forward+backward on CPU (benchmarks/README.md).
  """
  return _scan_sequential_fwd(u, delta, A, B, C, unroll)[0]


def _scan_sequential_fwd(u, delta, A, B, C, unroll):
  def step(h, inputs):
    u_t, delta_t, B_t, C_t = inputs
    h = jnp.exp(delta_t[:, None] * A) * h + (delta_t * u_t)[:, None] * B_t[None, :]
    return h, (jnp.sum(h * C_t[None, :], axis=1), h)

  h0 = jnp.zeros(A.shape, jnp.float32)
  h_last, (y, h) = jax.lax.scan(step, h0, (u, delta, B, C), unroll=unroll)
  return (y, h_last), (u, delta, A, B, C, h)


def _scan_sequential_bwd(unroll, residuals, cotangents):
  """Reverse mode of h[t] = exp(delta[t] A) h[t-1] + delta[t] u[t] B[t], y[t] = h[t] . C[t].

  Backward in time, the carry is a[t+1] dh[t+1] (a = exp(delta A)), so that
  dh[t] = dy[t] C[t] + carry, plus the last state's cotangent at t = l - 1; each step's input
  gradients follow from dh[t], h[t-1] and a[t], and dA accumulates in the carry.
  """
  u, delta, A, B, C, h = residuals
  dy, dh_last = cotangents
  h_prev = jnp.concatenate([jnp.zeros_like(h[:1]), h[:-1]])

  def step(carry, inputs):
    through, dA_sum = carry
    u_t, delta_t, B_t, C_t, dy_t, h_t, h_prev_t = inputs
    a_t = jnp.exp(delta_t[:, None] * A)
    dh = dy_t[:, None] * C_t[None, :] + through
    d_log_a = dh * h_prev_t * a_t  # cotangent of delta_t A through exp
    dh_b = jnp.sum(dh * B_t[None, :], axis=1)  # cotangent of delta_t * u_t, (d,)
    du_t = delta_t * dh_b
    ddelta_t = jnp.sum(d_log_a * A, axis=1) + u_t * dh_b
    dB_t = jnp.sum((delta_t * u_t)[:, None] * dh, axis=0)
    dC_t = jnp.sum(dy_t[:, None] * h_t, axis=0)
    return (dh * a_t, dA_sum + d_log_a * delta_t[:, None]), (du_t, ddelta_t, dB_t, dC_t)

  init = (dh_last, jnp.zeros_like(A))
  (_, dA), (du, ddelta, dB, dC) = jax.lax.scan(
    step, init, (u, delta, B, C, dy, h, h_prev), reverse=True, unroll=unroll
  )
  return du, ddelta, dA, dB, dC


_scan_sequential.defvjp(_scan_sequential_fwd, _scan_sequential_bwd)


def _scan_associative(u, delta, A, B, C):
  dA, dBu = _discretise(u, delta, A, B)
  _, h = jax.lax.associative_scan(_combine, (dA, dBu), axis=0)
  return jnp.einsum("ldn,ln->ld", h, C), h[-1]


def _scan_chunked(u, delta, A, B, C, chunk_size, unroll):
  l, d = u.shape
  n = A.shape[1]
  num_chunks = -(-l // chunk_size)
  pad = num_chunks * chunk_size - l
  # Padding with delta = 0 gives the identity element (dA = 1, dBu = 0): the state after the
  # padded steps is still h[l-1], and the padded outputs are dropped.
  pad_time = lambda a: jnp.pad(a, ((0, pad),) + ((0, 0),) * (a.ndim - 1))
  chunked = lambda a: pad_time(a).reshape((num_chunks, chunk_size) + a.shape[1:])

  def step(h, inputs):
    u_c, delta_c, B_c, C_c = inputs
    dA, dBu = _discretise(u_c, delta_c, A, B_c)
    a_cum, b_cum = jax.lax.associative_scan(_combine, (dA, dBu), axis=0)
    h_c = a_cum * h[None] + b_cum  # (chunk, d, n)
    return h_c[-1], jnp.einsum("ldn,ln->ld", h_c, C_c)

  h0 = jnp.zeros((d, n), jnp.float32)
  h_last, y = jax.lax.scan(
    step, h0, (chunked(u), chunked(delta), chunked(B), chunked(C)), unroll=unroll
  )
  return y.reshape(num_chunks * chunk_size, d)[:l], h_last


def _selective_scan_one(
  u, delta, A, B, C, D, z, delta_bias, *, delta_softplus, impl, chunk_size, unroll
):
  """One sequence: u, delta, z (l, d); B, C (l, n). Returns y (l, d) float32, h_last (d, n)."""
  if delta_bias is not None:
    delta = delta + delta_bias[None]
  if delta_softplus:
    delta = jax.nn.softplus(delta)
  if impl == "sequential":
    y, h_last = _scan_sequential(u, delta, A, B, C, unroll)
  elif impl == "associative":
    y, h_last = _scan_associative(u, delta, A, B, C)
  else:
    y, h_last = _scan_chunked(u, delta, A, B, C, chunk_size, unroll)
  if D is not None:
    y = y + D[None] * u
  if z is not None:
    y = y * jax.nn.silu(z)
  return y, h_last


@typed
def selective_scan(
  u: ScanInputs,
  delta: ScanInputs,
  A: StateMatrix,
  B: ScanProjections,
  C: ScanProjections,
  D: Bias | None = None,
  *,
  z: ScanInputs | None = None,
  delta_bias: Bias | None = None,
  delta_softplus: bool = False,
  return_last_state: bool = False,
  impl: ScanImpl = "auto",
  chunk_size: int = 32,
  unroll: int | bool = 1,
) -> ScanInputs | tuple[ScanInputs, ScanState]:
  """Mamba's selective scan (``selective_scan_ref`` semantics), channels-last.

  1. ``delta += delta_bias`` (if given); ``delta = softplus(delta)`` (if `delta_softplus`).
  2. ``dA[t] = exp(delta[t, :, None] * A)``,
     ``dBu[t] = delta[t, :, None] * B[t, None, :] * u[t, :, None]``.
  3. ``h[-1] = 0``; ``h[t] = dA[t] * h[t-1] + dBu[t]``.
  4. ``y[t] = sum_n h[t] * C[t] + D * u[t]``; if `z` is given, ``y *= silu(z)``.

  Args:
    u: (b, l, d) input, or unbatched (l, d) (then every batched argument drops its b too).
    delta: (b, l, d) step sizes (before bias/softplus).
    A: (d, n) state matrix (diagonal per channel; negative for a stable scan).
    B: (b, l, n) input matrix, per time step.
    C: (b, l, n) output matrix, per time step.
    D: optional (d,) skip connection.
    z: optional (b, l, d) gate.
    delta_bias: optional (d,) added to delta before the softplus.
    delta_softplus: apply softplus to delta.
    return_last_state: also return h[l-1].
    impl: "sequential", "associative", "chunked", or "auto" (per backend, see `resolve_impl`).
    chunk_size: steps per chunk for "chunked" (need not divide l).
    unroll: `jax.lax.scan` unroll for "sequential" and "chunked" (True unrolls fully, which also
      makes XLA's cost analysis count every step).

  Returns:
    y: (b, l, d) in the dtype of `u`; with `return_last_state`, also h_last (b, d, n) float32.
  """
  if u.ndim == 2:
    add_b = lambda a: None if a is None else a[None]
    out = selective_scan(
      u[None],
      delta[None],
      A,
      B[None],
      C[None],
      D,
      z=add_b(z),
      delta_bias=delta_bias,
      delta_softplus=delta_softplus,
      return_last_state=return_last_state,
      impl=impl,
      chunk_size=chunk_size,
      unroll=unroll,
    )
    return tuple(o[0] for o in out) if return_last_state else out[0]
  _check_shapes(u, delta, A, B, C, D, z, delta_bias)
  impl = resolve_impl(impl)
  f32 = lambda a: None if a is None else a.astype(jnp.float32)
  one = functools.partial(
    _selective_scan_one,
    delta_softplus=delta_softplus,
    impl=impl,
    chunk_size=chunk_size,
    unroll=unroll,
  )
  batch_axes = (0, 0, None, 0, 0, None, None if z is None else 0, None)
  # Named so that profiles (benchmarks/profile_train_step.py) can attribute time to the scan.
  with jax.named_scope("selective_scan"):
    y, h_last = jax.vmap(one, in_axes=batch_axes)(
      f32(u), f32(delta), f32(A), f32(B), f32(C), f32(D), f32(z), f32(delta_bias)
    )
  y = y.astype(u.dtype)
  return (y, h_last) if return_last_state else y


def _check_shapes(u, delta, A, B, C, D, z, delta_bias):
  if u.ndim != 3:
    raise ValueError(f"u must be (b, l, d) or (l, d), got {u.shape}")
  b, l, d = u.shape
  if A.ndim != 2 or A.shape[0] != d:
    raise ValueError(f"A must be (d={d}, n), got {A.shape}")
  n = A.shape[1]
  expected = {
    "delta": (delta, (b, l, d)),
    "B": (B, (b, l, n)),
    "C": (C, (b, l, n)),
    "D": (D, (d,)),
    "z": (z, (b, l, d)),
    "delta_bias": (delta_bias, (d,)),
  }
  for name, (array, shape) in expected.items():
    if array is not None and array.shape != shape:
      raise ValueError(
        f"{name} must have shape {shape} (u is {u.shape}, A is {A.shape}), got {array.shape}"
      )

"""The MambaVision mixer and the selective scan against their PyTorch twins (shared weights)."""

import jax
import numpy as np
import pytest
from flax import nnx
from test_ops_scan import reference_scan

from fdio_jax import ops
from fdio_jax.models.mamba import MambaVisionMixer

torch = pytest.importorskip("torch")
import torch_twins  # noqa: E402  (imports torch: only after the skip)


def scan_inputs(dtype):
  rng = np.random.default_rng(0)
  b, l, d, n = 2, 50, 16, 8
  x = dict(
    u=rng.normal(size=(b, l, d)),
    delta=rng.normal(-1.0, 0.5, size=(b, l, d)),
    A=-np.exp(rng.normal(size=(d, n))),
    B=rng.normal(size=(b, l, n)),
    C=rng.normal(size=(b, l, n)),
    D=rng.normal(size=(d,)),
    z=rng.normal(size=(b, l, d)),
    delta_bias=rng.normal(size=(d,)),
  )
  return {k: v.astype(dtype) for k, v in x.items()}


def torch_scan(x):
  t = {k: torch.from_numpy(v) for k, v in x.items()}
  return torch_twins.selective_scan(
    *[t[k] for k in ("u", "delta", "A", "B", "C", "D")],
    z=t["z"],
    delta_bias=t["delta_bias"],
    delta_softplus=True,
    return_last_state=True,
  )


def float64_scan(x):
  args = [x[k] for k in ("u", "delta", "A", "B", "C", "D")]
  return reference_scan(*args, z=x["z"], delta_bias=x["delta_bias"], delta_softplus=True)


def test_torch_scan_has_the_reference_semantics_in_float64():
  x = scan_inputs(np.float64)
  y_t, h_t = torch_scan(x)
  y_ref, h_ref = float64_scan(x)
  assert y_t.dtype == h_t.dtype == torch.float64
  assert np.abs(y_ref).max() > 0.1  # the comparison is not between near-zero outputs
  np.testing.assert_allclose(y_t.numpy(), y_ref, rtol=1e-12, atol=1e-12)
  np.testing.assert_allclose(h_t.numpy(), h_ref, rtol=1e-12, atol=1e-12)


def test_torch_scan_equals_ours_in_float32():
  x = scan_inputs(np.float32)
  y, h = ops.selective_scan(
    *[x[k] for k in ("u", "delta", "A", "B", "C", "D")],
    z=x["z"],
    delta_bias=x["delta_bias"],
    delta_softplus=True,
    return_last_state=True,
    impl="sequential",
  )
  y_t, h_t = torch_scan(x)
  assert y_t.dtype == h_t.dtype == torch.float32 and h_t.shape == h.shape
  y_ref, _ = float64_scan(x)
  np.testing.assert_allclose(y, y_ref, rtol=1e-5, atol=1e-5)
  # PyTorch's float32 CPU kernels are not equally exact on every CPU: here the twin is 1e-6 off
  # the float64 loop, on CI's CPU it once came out 2e-3 off (from the second step on, which
  # points at the decay exp(delta A)). Its semantics are pinned in float64 above; this bounds the
  # float32 drift.
  np.testing.assert_allclose(y_t.numpy(), y, rtol=1e-2, atol=1e-2)
  np.testing.assert_allclose(h_t.numpy(), h, rtol=1e-2, atol=1e-2)


@pytest.mark.parametrize("quirks", [False, True])
def test_mixer_twin_matches_the_jax_mixer(quirks):
  d_model = 32
  mixer = MambaVisionMixer(d_model, mambavision_quirks=quirks, rngs=nnx.Rngs(0))
  # A dt bias of order 1: with the quirks its init is 0, which would hide the doubled bias, and
  # the intended init (softplus^-1 of 1e-3..0.1) makes softplus nearly linear in it.
  mixer.dt_proj.bias[...] = jax.random.uniform(
    jax.random.key(1), (d_model // 2,), minval=-1.0, maxval=1.0
  )
  twin = torch_twins.copy_mixer_params(
    mixer, torch_twins.MambaVisionMixer(d_model, mambavision_quirks=quirks)
  )
  x = np.random.default_rng(2).normal(size=(2, 50, d_model)).astype(np.float32)
  with torch.no_grad():
    expected = twin(torch.from_numpy(x)).numpy()
  assert np.abs(expected).max() > 0.1
  np.testing.assert_allclose(np.asarray(mixer(x)), expected, rtol=1e-5, atol=1e-5)


def test_copy_rejects_mixers_of_different_forms():
  mixer = MambaVisionMixer(32, mambavision_quirks=True, rngs=nnx.Rngs(0))
  with pytest.raises(ValueError, match="conv_x.bias"):
    torch_twins.copy_mixer_params(mixer, torch_twins.MambaVisionMixer(32))
  with pytest.raises(ValueError, match="in_proj.weight"):
    torch_twins.copy_mixer_params(mixer, torch_twins.MambaVisionMixer(48, mambavision_quirks=True))

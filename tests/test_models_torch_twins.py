"""FDIO and its ablations against their PyTorch twins (`tests/torch_twins.py`).

In eval mode, with shared weights and random BatchNorm statistics.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from fdio_jax.models import build_model
from fdio_jax.models.fdio import FDIOConfig

torch = pytest.importorskip("torch")
import torch_twins  # noqa: E402  (imports torch: only after the skip)

SMALL = dict(widths=(8, 8, 16, 16))


def _outputs(name: str, **overrides) -> tuple[np.ndarray, np.ndarray]:
  """(JAX output, twin output) of model `name` in eval mode on the same random (4, 200, 6) batch."""
  model = torch_twins.randomize_norms(build_model(name, seed=0, **overrides), seed=1)
  model.eval()
  twin = torch_twins.copy_fdio_params(model, torch_twins.fdio(model.config)).eval()
  x = np.random.default_rng(2).normal(size=(4, 200, 6)).astype(np.float32)
  with torch.no_grad():
    expected = twin(torch.from_numpy(x)).numpy()
  # Jitted: one compilation costs less than the many per-primitive ones of an eager forward.
  graphdef, state = nnx.split(model)
  got = jax.jit(lambda state, x: nnx.merge(graphdef, state)(x))(state, x)
  return np.asarray(got), expected


@pytest.mark.parametrize("name", ["fdio", "fdio_conv_only", "fdio_mamba_only"])
def test_fdio_twin_matches(name):
  got, expected = _outputs(name, **SMALL)
  assert got.shape == expected.shape == (4, 2)
  assert np.abs(expected).max() > 0.1  # the comparison is not between near-zero outputs
  np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)


@pytest.mark.filterwarnings("ignore:Using padding='same' with even kernel")
def test_fdio_twin_follows_the_other_options():
  # Options the presets do not use, so that a twin that hard-codes a default fails here: layer
  # norm, no MLP, two blocks in a stage, the MambaVision quirks, a k=3 fusion conv, another LP
  # kernel and an even MSC kernel (asymmetric "same" padding).
  got, expected = _outputs(
    "fdio",
    widths=(8, 8, 16, 16),
    depths=(2, 1, 1, 1),
    norm="layer",
    mlp_ratio=0.0,
    mambavision_quirks=True,
    fusion_kernel=3,
    lp_kernel=3,
    msc_kernels=(1, 2, 5),
  )
  assert np.abs(expected).max() > 0.1
  np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)


def test_copy_rejects_mismatches():
  model = build_model("fdio", seed=0, **SMALL)
  with pytest.raises(ValueError, match="different configs.*branches"):
    torch_twins.copy_fdio_params(model, torch_twins.fdio(FDIOConfig(branches="conv_only", **SMALL)))
  twin = torch_twins.fdio(model.config)
  twin.extra = torch.nn.Linear(2, 2)
  with pytest.raises(ValueError, match="no JAX variable filled.*extra.weight"):
    torch_twins.copy_fdio_params(model, twin)
  model.extra = nnx.Param(jnp.zeros(3))
  with pytest.raises(ValueError, match="no place in the twin.*extra"):
    torch_twins.copy_fdio_params(model, torch_twins.fdio(model.config))

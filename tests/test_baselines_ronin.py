"""RoNIN ResNet: exact parameter count, PyTorch parity through the state-dict importer, training."""

import numpy as np
import pytest
from baselines_helpers import abstract_model, abstract_output, synthetic_batch, train_losses
from flax import nnx

from fdio_jax.models import build_model, import_torch_state_dict
from fdio_jax.models.ronin_resnet import RoninResNet, RoninResNetConfig
from fdio_jax.models.summary import count_params
from fdio_jax.models.torch_interop import load_torch_checkpoint, load_torch_state_dict


def test_parameter_count_shape_and_window_check():
  model = abstract_model("ronin_resnet18")
  # The parameter count of RoNIN's released ResNet1D.
  assert count_params(model) == 4_634_882
  assert abstract_output(model, batch=3).shape == (3, 2)
  with pytest.raises(ValueError, match=r"\(b, 200, 6\)"):
    abstract_output(model, window=100)


def _torch_twin():
  """(torch, RoNIN's ResNet1D rebuilt in PyTorch), or a skip where torch is not installed."""
  torch = pytest.importorskip("torch")
  from torch_twins import ronin_resnet1d

  return torch, ronin_resnet1d(seed=0)


def test_torch_twin_parity_after_import(tmp_path):
  torch, twin = _torch_twin()
  assert sum(p.numel() for p in twin.parameters()) == 4_634_882
  x = np.random.default_rng(0).normal(size=(8, 200, 6)).astype(np.float32)
  with torch.no_grad():
    expected = twin(torch.from_numpy(x).transpose(1, 2)).numpy()
  assert np.abs(expected).max() > 1e-2  # outputs are not trivially small
  model = import_torch_state_dict("ronin_resnet18", twin.state_dict(), seed=1)
  np.testing.assert_allclose(np.asarray(model(x)), expected, atol=1e-5, rtol=1e-5)
  # RoNIN's checkpoint files wrap the state dict: {"model_state_dict": ..., "epoch": ...}.
  path = tmp_path / "checkpoint_best.pt"
  torch.save({"model_state_dict": twin.state_dict(), "epoch": 3}, path)
  reloaded = load_torch_checkpoint("ronin_resnet18", path)
  np.testing.assert_allclose(np.asarray(reloaded(x)), expected, atol=1e-5, rtol=1e-5)


def test_import_rejects_a_mismatched_state_dict():
  torch, twin = _torch_twin()
  state = dict(twin.state_dict())
  model = RoninResNet(RoninResNetConfig(), rngs=nnx.Rngs(0))
  with pytest.raises(ValueError, match="not used"):
    load_torch_state_dict("ronin_resnet18", model, {**state, "extra.weight": torch.zeros(1)})
  del state["output_block.fc.6.bias"]
  with pytest.raises(ValueError, match="output_block.fc.6.bias"):
    load_torch_state_dict("ronin_resnet18", model, state)
  with pytest.raises(ValueError, match="no PyTorch importer"):
    import_torch_state_dict("imunet", state)


@pytest.mark.slow  # a learning test, as tests/test_models_learn.py's
def test_small_ronin_trains():
  # Narrow widths: the training loop, not the full model, is what is tested here.
  model = build_model("ronin_resnet18", base_plane=8, trans_planes=8, fc_dim=32, dropout=0.0)
  x, y = synthetic_batch()
  losses = train_losses(model, x, y)
  assert losses[-1] < 0.7 * losses[0], losses

"""RoNIN ResNet: exact parameter count, PyTorch parity through the state-dict importer, training."""

import numpy as np
import pytest
from flax import nnx

from fdio_jax.models import build_model, import_torch_state_dict
from fdio_jax.models.resnet1d import count_params
from fdio_jax.models.ronin_resnet import RoninResNet, RoninResNetConfig
from fdio_jax.models.torch_interop import load_torch_checkpoint, load_torch_state_dict
from baselines_helpers import synthetic_batch, train_losses


def test_parameter_count_shape_and_window_check():
  model = build_model("ronin_resnet18")
  # Stated in REFERENCE.md section 4 (the count of RoNIN's released ResNet1D).
  assert count_params(model) == 4_634_882
  x, _ = synthetic_batch(batch=3)
  assert model(x).shape == (3, 2)
  with pytest.raises(ValueError, match=r"\(b, 200, 6\)"):
    model(x[:, :100])


def _torch_twin():
  """RoNIN's ResNet1D rebuilt here in PyTorch from REFERENCE.md section 4, with RoNIN's key names."""
  torch = pytest.importorskip("torch")
  nn = torch.nn

  class Block(nn.Module):
    def __init__(self, cin, cout, stride):
      super().__init__()
      self.conv1 = nn.Conv1d(cin, cout, 3, stride, 1, bias=False)
      self.bn1 = nn.BatchNorm1d(cout)
      self.conv2 = nn.Conv1d(cout, cout, 3, 1, 1, bias=False)
      self.bn2 = nn.BatchNorm1d(cout)
      self.downsample = None
      if stride != 1 or cin != cout:
        self.downsample = nn.Sequential(nn.Conv1d(cin, cout, 1, stride, bias=False), nn.BatchNorm1d(cout))

    def forward(self, x):
      out = self.bn2(self.conv2(torch.relu(self.bn1(self.conv1(x)))))
      return torch.relu(out + (x if self.downsample is None else self.downsample(x)))

  class Head(nn.Module):
    def __init__(self):
      super().__init__()
      self.transition = nn.Sequential(nn.Conv1d(512, 128, 1, bias=False), nn.BatchNorm1d(128))
      self.fc = nn.Sequential(nn.Linear(128 * 7, 512), nn.ReLU(), nn.Dropout(0.5), nn.Linear(512, 512),
                              nn.ReLU(), nn.Dropout(0.5), nn.Linear(512, 2))

    def forward(self, x):
      return self.fc(self.transition(x).flatten(1))

  class Twin(nn.Module):
    def __init__(self):
      super().__init__()
      self.input_block = nn.Sequential(nn.Conv1d(6, 64, 7, 2, 3, bias=False), nn.BatchNorm1d(64), nn.ReLU(),
                                       nn.MaxPool1d(3, 2, 1))
      groups, cin = [], 64
      for planes, stride in zip((64, 128, 256, 512), (1, 2, 2, 2)):
        groups.append(nn.Sequential(Block(cin, planes, stride), Block(planes, planes, 1)))
        cin = planes
      self.residual_groups = nn.Sequential(*groups)
      self.output_block = Head()

    def forward(self, x):  # x: (b, 6, t), PyTorch's channels-first
      return self.output_block(self.residual_groups(self.input_block(x)))

  torch.manual_seed(0)
  twin = Twin()
  # Non-trivial batch-norm statistics and affine terms, so that a mix-up of mean/var/scale/bias shows.
  with torch.no_grad():
    for m in twin.modules():
      if isinstance(m, nn.BatchNorm1d):
        m.running_mean.uniform_(-0.5, 0.5)
        m.running_var.uniform_(0.5, 2.0)
        m.weight.uniform_(0.5, 1.5)
        m.bias.uniform_(-0.2, 0.2)
  return torch, twin.eval()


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


def test_small_ronin_trains():
  # Narrow widths: the training loop, not the full model, is what is tested here.
  model = build_model("ronin_resnet18", base_plane=8, trans_planes=8, fc_dim=32, dropout=0.0)
  x, y = synthetic_batch()
  losses = train_losses(model, x, y)
  assert losses[-1] < 0.7 * losses[0], losses

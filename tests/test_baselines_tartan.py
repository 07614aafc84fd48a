"""Tartan IMU: released parameter count, contract, losses, training, PyTorch-twin weight import."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from baselines_helpers import abstract_model, abstract_output, synthetic_batch, train_losses
from flax import nnx

from fdio_jax.errors import ConfigError
from fdio_jax.models import build_model
from fdio_jax.models.summary import count_params
from fdio_jax.models.tartan_imu import PLATFORMS, TartanIMU, TartanIMUConfig
from fdio_jax.models.torch_interop import import_torch_state_dict, load_torch_state_dict

SMALL = dict(base_plane=8, code_planes=8, lstm_size=16, fc_dim=16, dropout=0.0, lstm_dropout=0.0)


def released_layer_count(lstm_size=128, lstm_layers=2, samples=40, heads=4, trunk_fc=True):
  """Parameters of the released Foundation_Model counted from its layer list (not from our code).

  The layers: conv 6->64 k7 + BN, ResBlocks [2, 2, 2, 2] 64..512, 1x1 conv 512->128 + BN, nn.LSTM,
  the trunk's two FcBlocks 128->256->256->3, per head velocity_scale (1, 3) and FcBlocks to 2, 3
  and 1.
  """

  def conv(i, o, k):
    return i * o * k

  def block(i, o, stride):
    n = conv(i, o, 3) + 2 * o + conv(o, o, 3) + 2 * o
    return n + (conv(i, o, 1) + 2 * o if stride != 1 or i != o else 0)

  def fc(i, o, mid=256):
    return (i * mid + mid) + (mid * mid + mid) + (mid * o + o)

  n, length, c_in = conv(6, 64, 7) + 2 * 64, (samples + 6 - 7) // 2 + 1, 64
  for g, planes in enumerate((64, 128, 256, 512)):
    stride = 1 if g == 0 else 2
    n += block(c_in, planes, stride) + block(planes, planes, 1)
    length, c_in = (length + 2 - 3) // stride + 1, planes
  n += conv(512, 128, 1) + 2 * 128
  for layer in range(lstm_layers):
    n_in = 128 * length if layer == 0 else lstm_size
    n += 4 * lstm_size * (n_in + lstm_size) + 8 * lstm_size
  n += 2 * fc(lstm_size, 3) if trunk_fc else 0
  return n + heads * (3 + fc(lstm_size, 2) + fc(lstm_size, 3) + fc(lstm_size, 1))


def test_parameter_count_is_the_released_models_and_output_shapes():
  assert released_layer_count() == 5_698_346  # the third-party fixture's count of the release
  model = abstract_model("tartan_imu")
  assert count_params(model) == released_layer_count()
  # The trunk + human head variant.
  config = TartanIMUConfig(heads=("human",), trunk_fc_blocks=False)
  human_only = nnx.eval_shape(lambda: TartanIMU(config, rngs=nnx.Rngs(0)))
  assert count_params(human_only) == released_layer_count(heads=1, trunk_fc=False) == 4_605_193
  y = abstract_output(model)
  assert y.shape == (2, 2) and y.dtype == jnp.float32
  sequence = jax.ShapeDtypeStruct((1, 2, 200, 6), jnp.float32)
  mean, log_std = nnx.eval_shape(lambda m, x: m.predict_sequence(x, head="dog"), model, sequence)
  assert mean.shape == log_std.shape == (1, 2, 3)


@pytest.mark.slow  # a learning test, as tests/test_models_learn.py's
@pytest.mark.parametrize("objective", ["l1", "nll"])  # the default and the one using log sigma
def test_small_variant_trains(objective):
  x, y = synthetic_batch()
  losses = train_losses(build_model("tartan_imu", objective=objective, **SMALL), x, y)
  assert losses[-1] < losses[0] - 0.1 * abs(losses[0]), losses


def test_loss_recomputed_by_hand():
  x, y = synthetic_batch(batch=4)
  y = np.asarray(y)
  for objective in ("l1", "mse", "nll"):
    model = build_model("tartan_imu", objective=objective, **SMALL)
    model.eval()
    mean, log_std = (np.asarray(a) for a in model.predict(x))  # (b, 1, 2) each
    mean, log_std = mean[:, 0], np.clip(log_std[:, 0], -10, 10)
    err = mean - y
    expected = {
      "l1": 20 * np.mean(np.abs(err)),
      "mse": np.mean(err**2),
      "nll": np.mean(err**2 / (2 * np.exp(2 * log_std)) + log_std),
    }
    loss, aux, velocity = model.loss(x, jnp.asarray(y))
    np.testing.assert_allclose(loss, expected[objective], rtol=1e-5)
    np.testing.assert_allclose(aux["mae"], np.mean(np.abs(err)), rtol=1e-5)
    np.testing.assert_allclose(velocity, mean, rtol=1e-6)
    np.testing.assert_allclose(model(x), mean, rtol=1e-6)
    np.testing.assert_allclose(model.velocity_and_sigma(x)[1], np.exp(log_std), rtol=1e-5)


def test_sub_windows_decimation_and_shape_checks():
  model = build_model("tartan_imu", num_sub_windows=2, **SMALL)
  model.eval()
  x, _ = synthetic_batch(batch=3)
  means, _ = model.predict_sequence(x.reshape(3, 2, 100, 6))
  np.testing.assert_allclose(model(x), means[..., :2].mean(axis=1), rtol=1e-6, atol=1e-7)
  # Plain [::5] decimation: only samples 0, 5, 10, ... reach the network.
  off_grid = np.ones(200, bool)
  off_grid[::5] = False
  np.testing.assert_array_equal(model(x.at[:, off_grid].set(9.0)), model(x))
  with pytest.raises(ValueError, match=r"\(b, 200, 6\)"):
    model(x[:, :100])
  with pytest.raises(ValueError, match=r"\(b, s, 100, 6\)"):
    model.predict_sequence(x.reshape(3, 1, 200, 6))
  with pytest.raises(ConfigError, match="model.output_head"):
    TartanIMUConfig(heads=("dog",))
  with pytest.raises(ConfigError, match="model.num_sub_windows"):
    TartanIMUConfig(num_sub_windows=3)


def test_initialisation_follows_the_source():
  model = build_model("tartan_imu")
  for layer in model.lstm:  # orthogonal, forget-gate hidden bias 1
    np.testing.assert_array_equal(
      np.asarray(layer.b_hh[...]).reshape(4, 128).mean(axis=1), [0, 1, 0, 0]
    )
    w = np.asarray(layer.w_hh[...])
    np.testing.assert_allclose(w @ w.T, np.eye(128), atol=1e-4)
  # Heads keep PyTorch's default U(+-1/sqrt(fan_in)); the trunk's unused FcBlocks N(0, 0.01^2).
  head_fc = np.asarray(model.heads["human"].xy.fc2.kernel[...])
  assert np.abs(head_fc).max() <= 1 / 16 and head_fc.std() == pytest.approx(1 / 16 / 3**0.5, 0.05)
  assert np.asarray(model.heads["human"].xy.fc2.bias[...]).std() > 0
  np.testing.assert_array_equal(model.heads["car"].velocity_scale[...], np.ones(3))
  trunk_fc = np.asarray(model.trunk_fc_blocks[0].fc2.kernel[...])
  assert trunk_fc.std() == pytest.approx(0.01, 0.05)


def released_foundation_model(torch):
  """The released Foundation_Model (LSTM, split_z, pred_velocity), rebuilt in PyTorch.

  With its state-dict keys: forward (B, S, 6, 40) decimated sub-windows -> {head: (mean (B, S, 3),
  log sigma (B, S, 3))}. BN statistics and affine terms and velocity_scale are randomised.
  """
  nn = torch.nn

  class ResBlock(nn.Module):
    def __init__(self, cin, cout, stride):
      super().__init__()
      self.convs = nn.Sequential(
        nn.Conv1d(cin, cout, 3, stride, 1, bias=False),
        nn.BatchNorm1d(cout),
        nn.ReLU(),
        nn.Conv1d(cout, cout, 3, 1, 1, bias=False),
        nn.BatchNorm1d(cout),
      )
      self.downsample = None
      if stride != 1 or cin != cout:
        self.downsample = nn.Sequential(
          nn.Conv1d(cin, cout, 1, stride, bias=False), nn.BatchNorm1d(cout)
        )

    def forward(self, x):
      return torch.relu(self.convs(x) + (x if self.downsample is None else self.downsample(x)))

  class FcBlock(nn.Module):
    def __init__(self, cin, cout):
      super().__init__()
      self.fcs = nn.Sequential(
        nn.Linear(cin, 256),
        nn.ReLU(),
        nn.Dropout(0.3),
        nn.Linear(256, 256),
        nn.ReLU(),
        nn.Dropout(0.3),
        nn.Linear(256, cout),
      )

    def forward(self, x):
      return self.fcs(x)

  class Trunk(nn.Module):
    def __init__(self):
      super().__init__()
      self.input_block = nn.Sequential(
        nn.Conv1d(6, 64, 7, 2, 3, bias=False), nn.BatchNorm1d(64), nn.ReLU()
      )
      groups, cin = [], 64
      for planes, stride in zip((64, 128, 256, 512), (1, 2, 2, 2)):
        groups.append(nn.Sequential(ResBlock(cin, planes, stride), ResBlock(planes, planes, 1)))
        cin = planes
      self.residual_groups = nn.Sequential(*groups)
      self.resnet_post_pro = nn.Sequential(nn.Conv1d(512, 128, 1, bias=False), nn.BatchNorm1d(128))
      self.lstm = nn.LSTM(384, 128, 2, batch_first=True, dropout=0.1)
      self.output_block1 = FcBlock(128, 3)  # registered, never called (as released)
      self.output_block2 = FcBlock(128, 3)

    def forward(self, x):
      b, s = x.shape[:2]
      code = self.resnet_post_pro(self.residual_groups(self.input_block(x.flatten(0, 1))))
      return self.lstm(code.reshape(b, s, -1))[0]

  class OutputHead(nn.Module):
    def __init__(self):
      super().__init__()
      self.output_block1 = FcBlock(128, 2)
      self.output_block2 = FcBlock(128, 3)
      self.output_block1_z = FcBlock(128, 1)
      self.velocity_scale = nn.Parameter(torch.ones(1, 3))

    def forward(self, h):
      mean = torch.cat([self.output_block1(h), self.output_block1_z(h)], dim=-1)
      return mean * self.velocity_scale, self.output_block2(h)

  class FoundationModel(nn.Module):
    def __init__(self):
      super().__init__()
      self.model = Trunk()
      self.heads = nn.ModuleDict({p: OutputHead() for p in PLATFORMS})

    def forward(self, x):
      h = self.model(x)
      return {p: head(h) for p, head in self.heads.items()}

  from torch_twins import randomize_batch_norms

  torch.manual_seed(0)
  twin = FoundationModel()
  randomize_batch_norms(twin)
  with torch.no_grad():
    for head in twin.heads.values():
      head.velocity_scale.uniform_(0.5, 1.5)
  return twin.eval()


def test_released_weights_import_matches_a_pytorch_twin(tmp_path):
  torch = pytest.importorskip("torch")
  twin = released_foundation_model(torch)
  state = twin.state_dict()
  assert sum(p.numel() for p in twin.parameters()) == 5_698_346
  for key in ("model.residual_groups.3.0.convs.4.running_var", "model.lstm.weight_ih_l1"):
    assert key in state
  x = np.random.default_rng(0).normal(size=(4, 3, 200, 6)).astype(np.float32)
  with torch.no_grad():  # the source decimates [::5] in its loader, channels-first
    expected = twin(torch.from_numpy(x[:, :, ::5]).transpose(2, 3).contiguous())
  # A checkpoint as the release writes it (weights_only load, as a user would read one).
  path = tmp_path / "expert_human.pt"
  torch.save({"model_state_dict": state, "epoch": 18, "trainer_state": {}}, path)
  loaded = torch.load(path, map_location="cpu", weights_only=True)["model_state_dict"]
  model = import_torch_state_dict("tartan_imu", loaded, seed=1)
  for platform in PLATFORMS:
    mean, log_std = model.predict_sequence(jnp.asarray(x), head=platform)
    want_mean, want_log_std = (t.numpy() for t in expected[platform])
    assert np.abs(want_mean).max() > 1e-2
    np.testing.assert_allclose(mean, want_mean, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(log_std, want_log_std, atol=1e-5, rtol=1e-5)
  # The (b, 200, 6) contract: one sub-window, a one-step LSTM, the human head's (x, y).
  with torch.no_grad():
    first = twin(torch.from_numpy(x[:, :1, ::5]).transpose(2, 3).contiguous())["human"][0]
  np.testing.assert_allclose(model(jnp.asarray(x[:, 0])), first[:, 0, :2].numpy(), atol=1e-5)
  # Trunk + human head only: the other keys are skipped, the output is the same.
  small = import_torch_state_dict("tartan_imu", state, heads=("human",), trunk_fc_blocks=False)
  np.testing.assert_allclose(small(jnp.asarray(x[:, 0])), first[:, 0, :2].numpy(), atol=1e-5)


def test_import_rejects_a_mismatched_state_dict():
  torch = pytest.importorskip("torch")
  state = dict(released_foundation_model(torch).state_dict())
  model = build_model("tartan_imu")
  with pytest.raises(ValueError, match="not used"):
    load_torch_state_dict("tartan_imu", model, {**state, "extra.weight": torch.zeros(1)})
  del state["heads.human.output_block1_z.fcs.6.bias"]
  with pytest.raises(ValueError, match="output_block1_z.fcs.6.bias"):
    load_torch_state_dict("tartan_imu", model, state)
  with pytest.raises(ValueError, match="shape"):
    load_torch_state_dict("tartan_imu", build_model("tartan_imu", **SMALL), state)

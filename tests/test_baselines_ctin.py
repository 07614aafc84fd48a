"""CTIN baseline: parameter count, contract, multi-task loss, sigma head, attention ordering."""

import jax.numpy as jnp
import numpy as np
import pytest
from baselines_helpers import abstract_model, abstract_output, synthetic_batch, train_losses
from flax import nnx

from fdio_jax.errors import ConfigError
from fdio_jax.models import build_model
from fdio_jax.models.base import eval_forward_with_sigma, has_sigma
from fdio_jax.models.ctin import CTINConfig, DecoderLayer
from fdio_jax.models.summary import count_params

# A narrow variant for the value and training tests: the wiring, not the width, is tested.
SMALL = dict(
  width=16,
  num_heads=2,
  ff_dim=32,
  decoder_layers=1,
  share_planes=4,
  encoder_dropout=0.0,
  decoder_dropout=0.0,
)


def small(**overrides):
  return build_model("ctin", **{**SMALL, **overrides})


# Jitted calls: eager CTIN runs op by op, tens of seconds per call on a shared 2-core machine.
sequence = nnx.jit(lambda model, x: model.predict_sequence(x))
objective = nnx.jit(lambda model, x, y: model.loss(x, y))
forward = nnx.jit(lambda model, x: model(x))
decode = nnx.jit(lambda model, target, memory: model.decode(target, memory))


def test_parameter_count_and_output_shape():
  model = abstract_model("ctin")
  # Counted from the layer list in the module docstring (d = 64, feed-forward 512, the two task
  # weights included). The paper's Table 3 gives 0.5571 M for widths it does not state; 512 is
  # the power-of-two feed-forward width that comes closest (256: 348,526; 1024: 744,814).
  assert count_params(model) == 480_622
  assert abs(count_params(model) - 557_100) / 557_100 < 0.15
  y = abstract_output(model)
  assert y.shape == (2, 2) and y.dtype == jnp.float32


# Seconds of compilation or a training run each (the fast tier stays under 10 minutes).
@pytest.mark.slow
def test_forward_backward_and_training():
  x, y = synthetic_batch()
  losses = train_losses(small(), x, y)
  assert losses[-1] < losses[0] - 0.1 * abs(losses[0]), losses


def _window_stats(model, x):
  """NumPy window velocity and log sigma from the model's per-step heads (eval mode)."""
  velocities, log_stds = (np.asarray(a, np.float64) for a in sequence(model, x))
  return velocities.mean(axis=1), np.log(np.exp(log_stds).mean(axis=1))


@pytest.mark.parametrize("task_weights", ["learned", "fixed"])
def test_loss_is_eq7_of_the_two_heads(task_weights):
  model = small(task_weights=task_weights)
  model.log_delta_v[...] = jnp.asarray(0.3)
  model.log_delta_c[...] = jnp.asarray(-0.2)
  model.eval()
  x, y = synthetic_batch(batch=4)
  mean, log_std = _window_stats(model, x)
  err2 = (mean - np.asarray(y)) ** 2
  ivl = np.mean(np.sum((1.0**2 + 1.0) * err2, axis=1))  # T_w = 200 / 200 Hz = 1 s
  cnl = np.mean(np.sum(err2 / (2 * np.exp(2 * log_std)) + log_std, axis=1))
  u_v, u_c = (0.3, -0.2) if task_weights == "learned" else (0.0, 0.0)
  expected = 0.5 * np.exp(-2 * u_v) * ivl + 0.5 * np.exp(-2 * u_c) * cnl + u_v + u_c
  loss, aux, velocity = objective(model, x, y)
  np.testing.assert_allclose(loss, expected, rtol=1e-5)
  np.testing.assert_allclose(aux["ivl"], ivl, rtol=1e-5)
  np.testing.assert_allclose(aux["cnl"], cnl, rtol=1e-5, atol=1e-6)
  np.testing.assert_allclose(aux["mse"], err2.mean(), rtol=1e-5)
  np.testing.assert_allclose(velocity, mean, rtol=1e-5, atol=1e-7)
  ivl_only = build_model("ctin", **{**SMALL, "objective": "ivl"})
  ivl_only.eval()
  mean_ivl, _ = _window_stats(ivl_only, x)
  expected_ivl = np.mean(np.sum(2.0 * (mean_ivl - np.asarray(y)) ** 2, axis=1))
  np.testing.assert_allclose(objective(ivl_only, x, y)[0], expected_ivl, rtol=1e-5)


def test_learned_covariance_weight_shrinks_whenever_the_cnl_is_negative():
  # The caveat of Eq. 7 in the module docstring: d L / d u_c = 1 - L_c exp(-2 u_c).
  model = small(task_weights="learned")
  model.eval()
  x, y = synthetic_batch(batch=4)
  cnl = float(objective(model, x, y)[1]["cnl"])
  grads = nnx.jit(nnx.grad(lambda m: m.loss(x, y)[0]))(model)
  np.testing.assert_allclose(grads["log_delta_c"][...], 1.0 - cnl, rtol=1e-5)


def test_velocity_and_sigma_match_the_forward_and_the_per_step_heads():
  model = small()
  model.eval()
  x, _ = synthetic_batch(batch=3)
  assert has_sigma(model)
  velocity, sigma = eval_forward_with_sigma(model)(x)
  np.testing.assert_allclose(velocity, forward(model, x), rtol=1e-5, atol=1e-7)
  velocities, log_stds = sequence(model, x)
  assert velocities.shape == log_stds.shape == (3, 200, 2)
  np.testing.assert_allclose(velocity, velocities.mean(axis=1), rtol=1e-5, atol=1e-7)
  np.testing.assert_allclose(sigma, np.exp(np.asarray(log_stds)).mean(axis=1), rtol=1e-5)
  eager_velocity, eager_sigma = model.velocity_and_sigma(x[:1])
  np.testing.assert_allclose(eager_velocity, velocity[:1], rtol=1e-4, atol=1e-6)
  np.testing.assert_allclose(eager_sigma, sigma[:1], rtol=1e-4)


def test_time_order_matters_through_the_positional_encoding_and_the_causal_mask():
  model = small()
  model.eval()
  x, _ = synthetic_batch(batch=2)
  # A time-reversed window is a different motion.
  assert float(jnp.max(jnp.abs(forward(model, x[:, ::-1]) - forward(model, x)))) > 1e-3
  d = SMALL["width"]
  rng = np.random.default_rng(0)
  const_target = jnp.broadcast_to(jnp.asarray(rng.normal(size=(1, 1, d)), jnp.float32), (1, 200, d))
  const_memory = jnp.broadcast_to(jnp.asarray(rng.normal(size=(1, 1, d)), jnp.float32), (1, 200, d))
  # Attention alone is blind to order: identical steps give identical outputs ...
  flat = decode(model, const_target, const_memory)
  np.testing.assert_allclose(flat, jnp.broadcast_to(flat[:, :1], flat.shape), atol=1e-5)
  # ... the positional table makes each step distinct.
  placed = decode(model, const_target + model.positional[...][None], const_memory)
  assert float(jnp.min(jnp.max(jnp.abs(placed[:, 1:] - placed[:, :1]), axis=-1))) > 1e-3
  # Causal self-attention: a later target step never reaches an earlier output, the memory
  # (cross-attention over the whole window) does.
  target = jnp.asarray(rng.normal(size=(1, 200, d)), jnp.float32)
  memory = jnp.asarray(rng.normal(size=(1, 200, d)), jnp.float32)
  base = decode(model, target, memory)
  late_target = decode(model, target.at[:, 150:].add(1.0), memory)
  np.testing.assert_allclose(late_target[:, :150], base[:, :150], atol=1e-5)
  assert float(jnp.max(jnp.abs(late_target[:, 150:] - base[:, 150:]))) > 1e-3
  late_memory = decode(model, target, memory.at[:, 150:].add(1.0))
  assert float(jnp.max(jnp.abs(late_memory[:, :150] - base[:, :150]))) > 1e-3


def test_decoder_layer_matches_torch():
  torch = pytest.importorskip("torch")
  config = CTINConfig(**SMALL)
  d, heads, ff = config.width, config.num_heads, config.ff_dim
  layer = DecoderLayer(config, rngs=nnx.Rngs(0))
  layer.eval()
  twin = torch.nn.TransformerDecoderLayer(d, heads, ff, dropout=0.0, batch_first=True)
  assert sum(p.numel() for p in twin.parameters()) == count_params(layer)

  def set_attention(attention, torch_attention):
    w_q, w_k, w_v = torch_attention.in_proj_weight.detach().numpy().reshape(3, d, d)
    b_q, b_k, b_v = torch_attention.in_proj_bias.detach().numpy().reshape(3, d)
    for name, w, b in (("query", w_q, b_q), ("key", w_k, b_k), ("value", w_v, b_v)):
      getattr(attention, name).kernel[...] = jnp.asarray(w.T.reshape(d, heads, d // heads))
      getattr(attention, name).bias[...] = jnp.asarray(b.reshape(heads, d // heads))
    w_o = torch_attention.out_proj.weight.detach().numpy()
    attention.out.kernel[...] = jnp.asarray(w_o.T.reshape(heads, d // heads, d))
    attention.out.bias[...] = jnp.asarray(torch_attention.out_proj.bias.detach().numpy())

  with torch.no_grad():  # non-trivial biases and norms, to test that they are wired
    for p in twin.parameters():
      p.add_(0.1 * torch.randn_like(p))
  set_attention(layer.self_attention, twin.self_attn)
  set_attention(layer.cross_attention, twin.multihead_attn)
  for ours, theirs in ((layer.ff_in, twin.linear1), (layer.ff_out, twin.linear2)):
    ours.kernel[...] = jnp.asarray(theirs.weight.detach().numpy().T)
    ours.bias[...] = jnp.asarray(theirs.bias.detach().numpy())
  for ours, theirs in zip(layer.norms, (twin.norm1, twin.norm2, twin.norm3)):
    ours.scale[...] = jnp.asarray(theirs.weight.detach().numpy())
    ours.bias[...] = jnp.asarray(theirs.bias.detach().numpy())
  rng = np.random.default_rng(0)
  target = rng.normal(size=(2, 12, d)).astype(np.float32)
  memory = rng.normal(size=(2, 9, d)).astype(np.float32)
  mask = jnp.tril(jnp.ones((12, 12), dtype=bool))[None, None]
  with torch.no_grad():
    expected = twin(
      torch.from_numpy(target),
      torch.from_numpy(memory),
      tgt_mask=torch.nn.Transformer.generate_square_subsequent_mask(12),
    ).numpy()
  np.testing.assert_allclose(layer(target, memory, mask), expected, atol=1e-5)


def test_wrong_window_shape_raises():
  model = small()
  model.eval()
  with pytest.raises(ValueError, match=r"expects \(b, 200, 6\) windows"):
    model(jnp.zeros((2, 100, 6)))
  with pytest.raises(ValueError, match=r"expects \(b, 200, 6\) windows"):
    model(jnp.zeros((2, 200, 5)))


def test_config_checks_and_rate():
  from fdio_jax.data.record import RATE_HZ

  assert CTINConfig().rate_hz == RATE_HZ  # the IVL's window duration is the pipeline's
  with pytest.raises(ConfigError, match="'model.num_heads': must divide model.width=64"):
    CTINConfig(num_heads=6)
  with pytest.raises(ConfigError, match="'model.local_kernel': must be odd"):
    CTINConfig(local_kernel=4)


def test_local_attention_sees_neighbours_only_and_global_attention_the_whole_window():
  # The encoder block's two attentions, as values: the local one (with the k = 3 keys conv, two
  # taps each side) leaves outputs further than its reach untouched, the global one does not.
  model = small()
  model.eval()
  block = model.encoder[0]
  x = jnp.asarray(np.random.default_rng(1).normal(size=(1, 200, SMALL["width"])), jnp.float32)
  bumped = x.at[:, 100].add(1.0)
  local = block.local_attention
  # The pooled split-attention weights see the whole window, so compare the two contexts'
  # difference only through what the bump can reach: outputs beyond 2 steps change only through
  # the (global) pooled fusion weights, by far less than the ones next to the bump.
  near = jnp.max(jnp.abs(local(bumped)[:, 98:103] - local(x)[:, 98:103]))
  far = jnp.max(jnp.abs(local(bumped)[:, :90] - local(x)[:, :90]))
  assert float(far) < 0.05 * float(near)
  attended = block.global_attention(x)
  assert float(jnp.max(jnp.abs(block.global_attention(bumped)[:, :90] - attended[:, :90]))) > 1e-4


def test_dropout_acts_in_train_mode_only():
  # Built in train mode, as every model of the zoo (the training step calls no train()).
  model = small(encoder_dropout=0.5, decoder_dropout=0.05)
  x, _ = synthetic_batch(batch=2)
  first, second = forward(model, x), forward(model, x)
  assert float(jnp.max(jnp.abs(first - second))) > 1e-4
  model.eval()
  np.testing.assert_array_equal(forward(model, x), forward(model, x))

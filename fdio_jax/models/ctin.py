"""CTIN: a CoT-style attention ResNet encoder, a Transformer decoder, velocity and covariance heads.

The encoder runs over the IMU window, the decoder over time; trained on the paper's multi-task loss
(task weights fixed by default).

Source: B. Rao, E. Kazemi, Y. Ding, D. M. Shila, F. M. Tucker, L. Wang, "CTIN: Robust Contextual
Transformer Network for Inertial Navigation", AAAI 2022 (arXiv 2112.02143). There is no official
code (bingrao/ctin holds a README and a licence only, as reported by the spec card below). The
paper's abstract and introduction were read from stored copies (ar5iv, SPIQA); its method section
(§3, Eq. 6-8, appendix A.2-A.3, Table 3) was read through two third-party accounts that quote it
section by section: a reproduction spec card of CTIN (found by text search, its repository not
shown; it marks what the paper states apart from its own assumptions) and the README of a METU
CENG502 (Spring 2023) reproduction project by Y. B. Kurt (a RoNIN-based
``source/model_temporal.py``). What the paper states according to them (the spec card for all of
it; the CENG502 README confirms the modules, the two losses, Ns, Nt and the optimiser settings):
- a spatial embedding "1D CNN followed by batch normalization and linear layers";
- a spatial encoder of Ns = 1 layer (A.3): a ResNet-18 bottleneck whose spatial convolution is
  replaced by local self-attention (keys from a 3x3 group convolution give the static context C1;
  the queries (the input) concatenated with C1 pass 1x1 convolutions with a ReLU to give the
  attention, applied to the values (a 1x1 convolution) for the dynamic context C2; C1 and C2 are
  fused by an attention mechanism), with global multi-head self-attention (Q, K, V from 1x1
  convolutions) before its last 1x1 convolution, then Add & ReLU;
- a temporal embedding: a 1-layer bidirectional LSTM on the raw window plus a trainable
  positional encoding;
- a temporal decoder of Nt = 4 vanilla (post-norm) Transformer decoder layers: masked (causal)
  self-attention, attention over the spatial encoder's output, feed-forward, each with Add & Norm;
- two heads ("a simple linear network followed by a layer normalization") giving a 2D velocity and
  the diagonal of its 2x2 covariance ("parametrized by two coefficients") at every time step;
- the loss (Eq. 6-8): L = L_v / (2 delta_v^2) + L_c / (2 delta_c^2) + log(delta_v delta_c), with
  delta_v, delta_c learned (homoscedastic task uncertainty); L_v, the integral velocity loss
  (IVL), is the error of the position integrated from the predicted velocities plus the velocity
  error; L_c, the covariance NLL loss (CNL), is 1/2 ||v - v_hat||^2_Sigma + 1/2 ln|Sigma|;
- Adam, learning rate 5e-4, weight decay 1e-6, early stopping (patience 30), dropout 0.5 in the
  spatial encoder and 0.05 in the temporal decoder; 0.5571 M parameters (Table 3).
The block is the "Contextual Transformer" (CoT) block of Y. Li, T. Yao, Y. Pan, T. Mei, "Contextual
Transformer Networks for Visual Recognition" (CoTNet, 2021), which CTIN's name and description
follow; where the CTIN accounts stop, the layer details below are CoTNet's public ``CotLayer``,
translated from 2D to 1D.

Architecture, on (b, 200, 6), d = width = 64:
  spatial embedding: Conv(6->d, k3, p1, bias) + BN + Linear(d->d) per step          -> (b, 200, d)
  spatial encoder, 1 block (`SpatialEncoderBlock`):
    Conv 1x1 (no bias) + BN + ReLU
    local self-attention (`LocalSelfAttention`, k = 3):
      C1 = ReLU(BN(Conv k3, groups 4, no bias)(x))                        static context
      w  = GroupNorm(Conv 1x1(d/2 -> k d/8, bias)(ReLU(BN(Conv 1x1(2d -> d/2)([x, C1])))))
           : k weights per step for each of d/8 channel groups (8 channels share them)
      V  = BN(Conv 1x1 (no bias)(x));  C2 = ReLU(BN(sum_j w_j V_{t+j-1}))  dynamic context
      a  = softmax over {C2, C1} of Conv 1x1(32 -> 2d)(ReLU(BN(Conv 1x1(d -> 32)(mean_t(C1+C2)))))
      out = a_0 C2 + a_1 C1                                               split-attention fusion
    BN + ReLU, global multi-head self-attention (8 heads, no mask, no positional encoding),
    Conv 1x1 (no bias) + BN, plus the block's input, ReLU, dropout 0.5      -> memory (b, 200, d)
  temporal embedding: BiLSTM(6 -> d/2 per direction, concatenated) + trainable positional
    encoding (200, d)                                                       -> (b, 200, d)
  temporal decoder, 4 layers (`DecoderLayer`), post-norm, dropout 0.05: LN(x + SelfAttn_causal(x)),
    LN(x + Attn(x, memory)), LN(x + Linear(512->d)(ReLU(Linear(d->512)(x))))  -> (b, 200, d)
  heads, per step: Linear(d->d) + LayerNorm(d) + Linear(d->2): velocity v_t (m/s); the same for
    log sigma_t (sigma in m/s)                                          -> (b, 200, 2) each
  window output: v = mean_t v_t (b, 2), the velocity integrated over the window divided by its
    duration; sigma = mean_t sigma_t (b, 2), the sigma of that mean when the per-step errors are
    fully correlated (`CTIN.predict`).
Attention is multi-head scaled dot-product attention (`nnx.MultiHeadAttention`, with output
projection). Initialisation: PyTorch's defaults (the paper's framework is PyTorch 1.7.1): conv /
linear weights and biases U(+-1/sqrt(fan_in)), BN and LayerNorm (1, 0), attention as
``nn.MultiheadAttention`` (packed-input Xavier-uniform Q/K/V kernels, zero biases, U(+-1/sqrt(d))
output kernel), LSTM weights and biases U(+-1/sqrt(hidden)), positional table N(0, 1) as
``nn.Embedding``, log delta_v = log delta_c = 0. 480,622 trainable parameters (the two task weights
included); the paper's Table 3 gives 0.5571 M, which the paper's text (as quoted) does not pin
down: its widths are not stated.

Loss (`CTIN.loss`), on this project's one (b, 2) target per window (the window's mean velocity):
the per-step targets of the paper are not available, so both terms score the window velocity v:
  L_v = mean_b sum_axes [ (T_w (v - v_true))^2 + (v - v_true)^2 ], T_w = window / rate_hz = 1 s:
        the displacement integrated over the window against the true one (m^2), plus the velocity
        error (m^2/s^2) (the IVL's two terms, which coincide up to T_w^2 here);
  L_c = mean_b sum_axes [ (v - v_true)^2 / (2 sigma^2) + log sigma ] (the CNL, diagonal Sigma);
  L   = exp(-2 u_v) L_v / 2 + exp(-2 u_c) L_c / 2 + u_v + u_c, u = log delta (Eq. 7; at the start
        delta = 1 and L = (L_v + L_c) / 2).
Caveat of Eq. 7, as stated: the learned weighting assumes non-negative task losses. The CNL turns
negative once sigma is below about |error| (e.g. -1.1 per axis for a 0.2 m/s error at sigma = 0.2),
and then d L / d u_c = 1 - L_c exp(-2 u_c) > 0 for every u_c: delta_c shrinks without bound and the
loss runs to -infinity. In m/s units sigma is below 1 m/s, so the CNL is negative for any
well-trained model: the default is therefore `task_weights="fixed"` (delta_v = delta_c = 1, the
plain sum L_v / 2 + L_c / 2), and `task_weights="learned"` is Eq. 7 as stated; the aux dict logs
both deltas so that the drift shows.

Choices where the paper (as quoted) is silent, and where each came from:
- Widths: d = 64, 8 heads, feed-forward 512. None is stated; d = 64 and 512 are the powers of two
  that bring the count closest to the paper's 0.5571 M (feed-forward 256: 0.349 M, 1024: 0.745 M;
  d = 128: over 1.3 M); 8 heads as the vanilla Transformer (the spec card: the paper's §2.3 uses
  h = 8). The BiLSTM has d/2 units per direction so that its output is d wide.
- The local self-attention's layers beyond the quoted ones (BN and ReLU on C1, BN on V, the
  two-layer 1x1 attention embedding with reduction 2 and GroupNorm, weights shared by 8 channels,
  4 key groups, the BN + ReLU on C2, the radix-2 split-attention fusion with 32 hidden channels):
  CoTNet's ``CotLayer``; its local aggregation (a per-step, per-group weighted sum over the k
  neighbours, zero padded) is written here as a sum of k shifted copies; channel c uses weight
  group c // 8.
- No activation between the spatial embedding's conv, BN and linear layer (the paper names none;
  the YAJAT-gif/CTIN_project re-implementation adds a ReLU).
- The global attention has an output projection (`nnx.MultiHeadAttention`'s; YAJAT-gif/CTIN_project
  has one too) and no residual of its own; no positional encoding enters the spatial encoder.
- Encoder dropout (0.5) on the block's output; decoder dropout (0.05) where PyTorch's
  ``TransformerDecoderLayer`` puts it (attention weights, each residual branch, the feed-forward
  hidden layer); ReLU in the feed-forward (PyTorch's default).
- The positional encoding is a learned (window, d) table added to the BiLSTM output (the paper:
  "trainable"; YAJAT-gif/CTIN_project and the spec card: the same table).
- Heads: Linear(d->d), LayerNorm(d), Linear(d->2); the literal Linear(d->2) + LayerNorm(2) would
  leave only +-gamma + beta as outputs (the spec card's reading; YAJAT-gif/CTIN_project uses
  Linear-ReLU-Linear). The covariance head gives log sigma per axis (TLIO's parameterisation,
  `fdio_jax.models.tlio`); YAJAT-gif/CTIN_project uses log variance.
- Window output: the mean over time of the per-step outputs (the decoder is not causal as a whole:
  its target sequence comes from a bidirectional LSTM and its memory from a non-causal encoder,
  so no step is privileged); the window sigma assumes fully correlated per-step errors.
- Learned task weights parameterised as u = log delta, initialised at 0 (YAJAT-gif/CTIN_project
  the same). No warm-up: the paper mentions none; according to the spec card, the iMoT paper
  (arXiv 2412.12190) trained its CTIN baseline on the velocity loss first, which
  `objective="ivl"` gives.
- Channels-last layout; BN and LayerNorm with PyTorch's epsilon and momentum
  (`fdio_jax.models.torch_style`); the IVL's window duration from `rate_hz` (the data pipeline's
  200 Hz).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import jax
import jax.numpy as jnp
from flax import nnx

from fdio_jax.config_fields import require
from fdio_jax.models.base import ModelConfig, Objective, VelocityModel
from fdio_jax.models.losses import gaussian_nll, mse, squared_error
from fdio_jax.models.resnet1d import ConvBN
from fdio_jax.models.rnin import LSTM
from fdio_jax.models.torch_style import (
  NORM_EPSILON,
  batch_norm,
  conv1d,
  torch_default_bias_init,
  torch_default_kernel_init,
  torch_linear,
)

# nn.MultiheadAttention's in_proj_weight is one (3d, d) Xavier-uniform matrix: variance
# 2 / (d + 3d) = 1 / (2 d), i.e. variance scaling 0.5 on fan_in = d for each of Q, K and V.
torch_attention_qkv_init = nnx.initializers.variance_scaling(0.5, "fan_in", "uniform")


@dataclasses.dataclass(frozen=True, kw_only=True)
class CTINConfig(ModelConfig):
  """CTIN hyper-parameters (defaults: the paper's Ns = 1, Nt = 4 and dropouts).

  The widths are chosen, see the module docstring.

  Attributes:
    width: channels of the embeddings, the encoder and the decoder (d_model).
    num_heads: attention heads of the global self-attention and of the decoder.
    encoder_layers: spatial encoder blocks (the paper's Ns).
    decoder_layers: Transformer decoder layers (the paper's Nt).
    ff_dim: hidden width of the decoder's feed-forward layers.
    local_kernel: neighbours the local self-attention attends to (odd; the paper's 3x3 in 2D).
    key_groups: groups of the keys' convolution.
    share_planes: channels that share one set of local attention weights.
    attention_reduction: width reduction of the local attention's first 1x1 convolution.
    encoder_dropout, decoder_dropout: dropout rates, in [0, 1).
    objective: "multitask" (the paper's Eq. 7) or "ivl" (the velocity loss L_v alone).
    task_weights: "fixed" (delta_v = delta_c = 1; the default, module docstring) or "learned"
      (Eq. 7's delta_v, delta_c, which diverge once the CNL is negative).
    rate_hz: sample rate of the windows (the data pipeline's), for the IVL's displacement.
    scan_unroll: the BiLSTM's `jax.lax.scan` unroll (how it computes, not what).
  """

  width: int = 64
  num_heads: int = 8
  encoder_layers: int = 1
  decoder_layers: int = 4
  ff_dim: int = 512
  local_kernel: int = 3
  key_groups: int = 4
  share_planes: int = 8
  attention_reduction: int = 2
  encoder_dropout: float = 0.5
  decoder_dropout: float = 0.05
  objective: Literal["multitask", "ivl"] = "multitask"
  task_weights: Literal["learned", "fixed"] = "fixed"
  rate_hz: float = 200.0
  scan_unroll: int | bool = 1

  def check(self) -> None:
    super().check()
    require(self.width >= 2 and self.width % 2 == 0, "model.width", "must be even (BiLSTM halves)")
    require(
      self.num_heads >= 1 and self.width % self.num_heads == 0,
      "model.num_heads",
      f"must divide model.width={self.width}",
    )
    require(
      self.encoder_layers >= 1 and self.decoder_layers >= 1,
      "model.encoder_layers",
      "encoder_layers and decoder_layers must be >= 1",
    )
    require(self.ff_dim >= 1, "model.ff_dim", "must be >= 1")
    require(
      self.local_kernel >= 1 and self.local_kernel % 2 == 1, "model.local_kernel", "must be odd"
    )
    for field in ("key_groups", "share_planes", "attention_reduction"):
      value = getattr(self, field)
      require(
        value >= 1 and self.width % value == 0,
        f"model.{field}",
        f"must divide model.width={self.width}",
      )
    require(
      0 <= self.encoder_dropout < 1 and 0 <= self.decoder_dropout < 1,
      "model.encoder_dropout",
      "encoder_dropout and decoder_dropout must be in [0, 1)",
    )
    require(self.rate_hz > 0, "model.rate_hz", "must be > 0")


def torch_attention(width: int, num_heads: int, *, dropout: float, rngs: nnx.Rngs):
  """Multi-head attention initialised as PyTorch's nn.MultiheadAttention(width, num_heads).

  Called as ``attention(q, kv, mask=...)`` on (b, t_q, width) queries and (b, t_k, width)
  keys/values (``kv`` omitted: self-attention); returns (b, t_q, width). `dropout` drops
  attention weights in train mode. Built in train mode, as `nnx.Dropout` is (the models of the zoo
  are built in train mode; ``eval()`` switches it).
  """
  return nnx.MultiHeadAttention(
    num_heads,
    width,
    kernel_init=torch_attention_qkv_init,
    out_kernel_init=torch_default_kernel_init,
    dropout_rate=dropout,
    deterministic=False,
    decode=False,
    rngs=rngs,
  )


def torch_lstm(in_features: int, hidden: int, *, unroll: int | bool, rngs: nnx.Rngs) -> LSTM:
  """RNIN-VIO's `LSTM` module (PyTorch's layout) with PyTorch's default initialisation.

  Instead of RNIN-VIO's: every weight and bias U(+-1/sqrt(hidden)). (b, s, in) -> (b, s, hidden).
  """
  lstm = LSTM(in_features, hidden, unroll=unroll, rngs=rngs)
  uniform = torch_default_bias_init(hidden)
  for param in (lstm.w_ih, lstm.w_hh, lstm.b_ih, lstm.b_hh):
    param[...] = uniform(rngs.params(), param.shape)
  return lstm


class SpatialEmbedding(nnx.Module):
  """Conv(c_in->d, k3, bias) + BN + Linear(d->d) per step: (b, t, c_in) -> (b, t, d)."""

  def __init__(self, in_channels: int, width: int, *, rngs: nnx.Rngs):
    self.conv = conv1d(in_channels, width, 3, use_bias=True, rngs=rngs)
    self.bn = batch_norm(width, rngs=rngs)
    self.linear = torch_linear(width, width, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    return self.linear(self.bn(self.conv(x)))


def local_aggregate(values: jax.Array, weights: jax.Array) -> jax.Array:
  """CoTNet's local matrix multiplication in 1D, zero padded.

  Args:
    values: (b, t, c) values.
    weights: (b, t, g, k) weights of the k neighbours (offsets -(k-1)/2 .. (k-1)/2) of each step,
      one set per group of c / g consecutive channels.

  Returns:
    (b, t, c): out[t, ch] = sum_j weights[t, ch // (c / g), j] * values[t + j - (k-1)/2, ch].
  """
  b, t, c = values.shape
  g, k = weights.shape[2:]
  half = (k - 1) // 2
  padded = jnp.pad(values, ((0, 0), (half, half), (0, 0)))
  shifted = jnp.stack([padded[:, j : j + t] for j in range(k)], axis=-1)  # (b, t, c, k)
  out = jnp.sum(shifted.reshape(b, t, g, c // g, k) * weights[:, :, :, None, :], axis=-1)
  return out.reshape(b, t, c)


class LocalSelfAttention(nnx.Module):
  """CoTNet's CotLayer in 1D: a static and a dynamic context, fused by split attention.

  Static context C1 from grouped keys, dynamic context C2 from values attended with weights
  computed from [input, C1], fused by split attention. (b, t, d) -> (b, t, d).
  """

  def __init__(
    self,
    width: int,
    kernel_size: int,
    *,
    key_groups: int,
    share_planes: int,
    reduction: int,
    rngs: nnx.Rngs,
  ):
    self.kernel_size = kernel_size
    self.weight_groups = width // share_planes
    self.key_conv = conv1d(width, width, kernel_size, groups=key_groups, rngs=rngs)
    self.key_bn = batch_norm(width, rngs=rngs)
    self.value = ConvBN(width, width, 1, kernel_init=torch_default_kernel_init, rngs=rngs)
    self.embed_in = ConvBN(
      2 * width, width // reduction, 1, kernel_init=torch_default_kernel_init, rngs=rngs
    )
    embed_out = kernel_size * self.weight_groups
    self.embed_out = conv1d(width // reduction, embed_out, 1, use_bias=True, rngs=rngs)
    # One normalisation group per weight group: its k weights at every step (CoTNet's GroupNorm).
    self.embed_norm = nnx.GroupNorm(
      embed_out, num_groups=self.weight_groups, epsilon=NORM_EPSILON, rngs=rngs
    )
    self.dynamic_bn = batch_norm(width, rngs=rngs)
    # Split attention over the two contexts (radix 2), CoTNet's hidden width max(2 d / 4, 32).
    hidden = max(2 * width // 4, 32)
    self.fuse_in = conv1d(width, hidden, 1, use_bias=True, rngs=rngs)
    self.fuse_bn = batch_norm(hidden, rngs=rngs)
    self.fuse_out = conv1d(hidden, 2 * width, 1, use_bias=True, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    b, t, d = x.shape
    static = nnx.relu(self.key_bn(self.key_conv(x)))
    weights = self.embed_out(nnx.relu(self.embed_in(jnp.concatenate([x, static], axis=-1))))
    weights = self.embed_norm(weights).reshape(b, t, self.weight_groups, self.kernel_size)
    dynamic = nnx.relu(self.dynamic_bn(local_aggregate(self.value(x), weights)))
    pooled = jnp.mean(static + dynamic, axis=1, keepdims=True)  # (b, 1, d)
    logits = self.fuse_out(nnx.relu(self.fuse_bn(self.fuse_in(pooled))))
    # (b, 1, 2d) -> (b, 1, d, 2): PyTorch's view(B, C, radix), softmax over the two contexts.
    attention = jax.nn.softmax(logits.reshape(b, 1, d, 2), axis=-1)
    return attention[..., 0] * dynamic + attention[..., 1] * static


class SpatialEncoderBlock(nnx.Module):
  """CTIN's encoder layer: a ResNet bottleneck with `LocalSelfAttention` as its spatial layer.

  Global self-attention comes before its last 1x1 conv; (b, t, d) -> (b, t, d).
  """

  def __init__(self, config: CTINConfig, *, rngs: nnx.Rngs):
    d = config.width
    self.reduce = ConvBN(d, d, 1, kernel_init=torch_default_kernel_init, rngs=rngs)
    self.local_attention = LocalSelfAttention(
      d,
      config.local_kernel,
      key_groups=config.key_groups,
      share_planes=config.share_planes,
      reduction=config.attention_reduction,
      rngs=rngs,
    )
    self.local_bn = batch_norm(d, rngs=rngs)
    self.global_attention = torch_attention(d, config.num_heads, dropout=0.0, rngs=rngs)
    self.expand = ConvBN(d, d, 1, kernel_init=torch_default_kernel_init, rngs=rngs)
    self.dropout = nnx.Dropout(config.encoder_dropout, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    out = nnx.relu(self.reduce(x))
    out = nnx.relu(self.local_bn(self.local_attention(out)))
    out = self.expand(self.global_attention(out))
    return self.dropout(nnx.relu(out + x))


class DecoderLayer(nnx.Module):
  """PyTorch's post-norm nn.TransformerDecoderLayer (ReLU feed-forward).

  (b, t, d) target and (b, t_m, d) memory -> (b, t, d); `mask` (broadcastable to
  (b, heads, t, t), True = attend) masks the self-attention.
  """

  def __init__(self, config: CTINConfig, *, rngs: nnx.Rngs):
    d, p = config.width, config.decoder_dropout
    self.self_attention = torch_attention(d, config.num_heads, dropout=p, rngs=rngs)
    self.cross_attention = torch_attention(d, config.num_heads, dropout=p, rngs=rngs)
    self.ff_in = torch_linear(d, config.ff_dim, rngs=rngs)
    self.ff_out = torch_linear(config.ff_dim, d, rngs=rngs)
    self.norms = nnx.List([nnx.LayerNorm(d, epsilon=NORM_EPSILON, rngs=rngs) for _ in range(3)])
    self.dropout = nnx.Dropout(p, rngs=rngs)

  def __call__(self, x: jax.Array, memory: jax.Array, mask: jax.Array) -> jax.Array:
    x = self.norms[0](x + self.dropout(self.self_attention(x, mask=mask)))
    x = self.norms[1](x + self.dropout(self.cross_attention(x, memory)))
    hidden = self.dropout(nnx.relu(self.ff_in(x)))
    return self.norms[2](x + self.dropout(self.ff_out(hidden)))


class Head(nnx.Module):
  """Linear(d->d) + LayerNorm(d) + Linear(d->out), per step: (b, t, d) -> (b, t, out)."""

  def __init__(self, width: int, out_features: int, *, rngs: nnx.Rngs):
    self.hidden = torch_linear(width, width, rngs=rngs)
    self.norm = nnx.LayerNorm(width, epsilon=NORM_EPSILON, rngs=rngs)
    self.out = torch_linear(width, out_features, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    return self.out(self.norm(self.hidden(x)))


class CTIN(VelocityModel):
  """CTIN: (b, window, 6) IMU [gyro rad/s, acc m/s^2] -> (b, 2) mean velocity (m/s).

  The IMU in the heading-agnostic frame, the velocity in the same frame; also per-step velocities
  and sigmas (`predict_sequence`).
  """

  def __init__(self, config: CTINConfig, *, rngs: nnx.Rngs):
    self.config = config
    d = config.width
    self.embedding = SpatialEmbedding(config.in_channels, d, rngs=rngs)
    self.encoder = nnx.List(
      [SpatialEncoderBlock(config, rngs=rngs) for _ in range(config.encoder_layers)]
    )
    self.lstm_forward = torch_lstm(config.in_channels, d // 2, unroll=config.scan_unroll, rngs=rngs)
    self.lstm_backward = torch_lstm(
      config.in_channels, d // 2, unroll=config.scan_unroll, rngs=rngs
    )
    self.positional = nnx.Param(jax.random.normal(rngs.params(), (config.window, d)))
    self.decoder = nnx.List([DecoderLayer(config, rngs=rngs) for _ in range(config.decoder_layers)])
    self.velocity_head = Head(d, config.out_dim, rngs=rngs)
    self.log_std_head = Head(d, config.out_dim, rngs=rngs)
    # u = log delta of Eq. 7's task weights, delta = 1 at the start.
    self.log_delta_v = nnx.Param(jnp.zeros(()))
    self.log_delta_c = nnx.Param(jnp.zeros(()))

  def encode(self, x: jax.Array) -> jax.Array:
    """Spatial branch: (b, window, 6) -> memory (b, window, d)."""
    memory = self.embedding(x)
    for block in self.encoder:
      memory = block(memory)
    return memory

  def temporal_embedding(self, x: jax.Array) -> jax.Array:
    """BiLSTM [forward, backward] plus the positional table: (b, window, 6) -> (b, window, d)."""
    backward = self.lstm_backward(x[:, ::-1])[:, ::-1]
    return jnp.concatenate([self.lstm_forward(x), backward], axis=-1) + self.positional[...][None]

  def decode(self, target: jax.Array, memory: jax.Array) -> jax.Array:
    """Temporal decoder: (b, t, d) target sequence, (b, t_m, d) memory -> (b, t, d).

    Step t of the target sequence attends to its steps <= t (causal mask) and to all of the memory.
    """
    mask = jnp.tril(jnp.ones((target.shape[1],) * 2, dtype=bool))[None, None]
    for layer in self.decoder:
      target = layer(target, memory, mask)
    return target

  def predict_sequence(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The paper's per-step outputs, in the input's frame.

    (b, window, 6) -> (velocity (b, window, 2) m/s, log sigma (b, window, 2), sigma in m/s).
    """
    self.check_windows(x, self.config.window, self.config.in_channels)
    hidden = self.decode(self.temporal_embedding(x), self.encode(x))
    return self.velocity_head(hidden), self.log_std_head(hidden)

  def predict(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(b, window, 6) -> (mean velocity (b, 2) m/s, log sigma (b, 2)), float32.

    The per-step velocities' mean, and the log of the per-step sigmas' mean (computed in log space).
    """
    velocities, log_stds = self.predict_sequence(x)
    velocities, log_stds = velocities.astype(jnp.float32), log_stds.astype(jnp.float32)
    log_std = jax.nn.logsumexp(log_stds, axis=1) - math.log(log_stds.shape[1])
    return jnp.mean(velocities, axis=1), log_std

  def __call__(self, x: jax.Array) -> jax.Array:
    return self.predict(x)[0]

  def velocity_and_sigma(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(b, window, 6) -> (velocity (b, 2) m/s, its sigma (b, 2) m/s, the one the CNL scores).

    The method of `fdio_jax.models.base.SigmaModel`.
    """
    mean, log_std = self.predict(x)
    return mean, jnp.exp(log_std)

  def loss(self, x: jax.Array, target: jax.Array) -> Objective:
    """Eq. 7's multi-task loss (or the IVL alone, per `config.objective`).

    On (b, 2) target velocities in m/s; terms in the module docstring.
    """
    mean, log_std = self.predict(x)
    target = target.astype(jnp.float32)
    duration = self.config.window / self.config.rate_hz  # s
    error = squared_error(mean, target)  # (b, 2), m^2/s^2
    ivl = jnp.mean(jnp.sum((duration**2 + 1.0) * error, axis=-1))
    cnl = jnp.mean(jnp.sum(gaussian_nll(mean, target, log_std=log_std), axis=-1))
    u_v, u_c = self.log_delta_v[...], self.log_delta_c[...]
    if self.config.task_weights == "fixed":
      u_v, u_c = jnp.zeros(()), jnp.zeros(())
    multitask = 0.5 * jnp.exp(-2.0 * u_v) * ivl + 0.5 * jnp.exp(-2.0 * u_c) * cnl + u_v + u_c
    aux = {
      "mse": mse(mean, target),
      "ivl": ivl,
      "cnl": cnl,
      "delta_v": jnp.exp(u_v),
      "delta_c": jnp.exp(u_c),
      "sigma_mean": jnp.mean(jnp.exp(log_std)),
    }
    return Objective(multitask if self.config.objective == "multitask" else ivl, aux, mean)

"""iMoT: a Transformer over channel tokens, decoded by learnable query motion particles.

Each IMU channel's 1 s series is one token; a dynamic scoring mechanism combines the particles'
refined velocities.

Source: S. M. Nguyen, L. D. Tran, D. V. Le, P. J. M. Havinga, "iMoT: Inertial Motion Transformer
for Inertial Navigation", AAAI 2025, 39(6), pp. 6209-6217 (arXiv 2412.12190). There is no official
code: Minh-Son-Nguyen/iMoT (at 7f27570) holds a README ("will be made publicly available soon") and
an MIT licence only. The paper's abstract was read directly (arXiv HTML); its method section
(Eq. 1-10, "Implementation Details", appendix Table 3) through a third-party spec card,
BUG423/inertial-positioning-benchmark ``docs/algorithms/imot.md``, which marks what the paper
states [P] apart from its own assumptions [A]; that repository's PyTorch build of the card
(``src/inertial_benchmark/models/imot/model.py``) was read to cross-check the reading, not copied.
Two token-dimension sentences were read verbatim in a third-party related-work note ("the token
dimension is set to ... 200 for sequences recorded at 200 Hz"). Built from the paper's description
via the card; it is not a reproduction of FDIO's own (unpublished) re-implementation of iMoT.

What the paper states (through the card):
- tokens: each channel's whole 1 s series is one token of T = window = 200 features
  (iTransformer-style variate tokens), acceleration before angular velocity, A = {A_a, A_g};
- encoder of N = 2 layers, each starting with the Progressive Series Decoupler (PSD): trend
  A_t = MA_k2(MA_k1(A)), k1 = 9, k2 = 3, centred and length-preserving; seasonal A_s = A - A_t; the
  decoupled tokens are Ã in R^{6D x T} (D = 3 axes);
- Adaptive Positional Encoding (APE): Ẽ = [MLP_a(Ã_a) * E, MLP_g(Ã_g) * E], E in R^{D x T}
  sinusoidal; self-attention with q = k = Ã + Ẽ, v = Ã (Eq. 3);
- the ASC (adaptive spatial-channel) branch on every residual connection: acc and gyro tokens
  concatenated in time (3D x 2T), a "1x3 conv", a channel gate (pooling, 1x1 conv, sigmoid), then
  "1x1 conv + GELU";
- decoder of M = 2 layers over P = 128 learnable query motion particles v̂ in R^{P x 2} with
  content features C^0 = 0: particle positional encoding E_v = MLP_pos(PE(v̂)) (Eq. 4, sinusoidal);
  self-attention q = k = C + E_v, v = C (Eq. 5); qpos = MLP_s(C) * E_v; cross-attention to the acc
  and to the gyro tokens with query [C_sa, qpos], key [Ã, Ẽ], value Ã (Eq. 6); fusion
  MLP_c([C_a, C_g]); refinement v̂^j = v̂^{j-1} + MLP_Δ(C^j) with MLP_Δ shared by the layers (Eq. 7);
- dynamic scoring (DSM, Eq. 10): S^d = MLP_dsm(v̂^T), v_m = S^d v̂, the (1, 2) velocity segment;
- loss J_vel = (1/B) sum_b ||v_gt - v_m||^2 alone ("iMoT can be efficiently optimized using only
  the velocity loss"); Adam, lr 1e-4, batch 128; 14.49 M parameters, 7.79 GFLOPs at 200 Hz
  (appendix Table 3).

Architecture, on x (b, 200, 6) [gyro xyz rad/s, acc xyz m/s^2], heading-agnostic frame; T = 200,
9 tokens per modality = 3 axes x [raw, trend, seasonal], d = T everywhere:
  tokens: transpose and reorder to [acc xyz, gyro xyz]                      raw (b, 6, T)
  encoder layer (`EncoderLayer`), x 2:
    PSD (`decouple`, no parameters) on the 6 raw tokens (layer 1: the input; later layers: the
      raw slots of the previous layer's output) -> Ã = [acc raw, trend, seasonal,
      gyro raw, trend, seasonal]                                               (b, 18, T)
    APE (`AdaptivePositionalEncoding`): Ẽ = [MLP_a(Ã_a), MLP_g(Ã_g)] * tile(E, 3)    (b, 18, T)
    X = LN(Ã + Drop(SelfAttn(q = k = Ã + Ẽ, v = Ã)) + ASC_1(Ã))                (b, 18, T)
    X = LN(X + Drop(FFN(X)) + ASC_2(X))                                        (b, 18, T)
    ASC (`AdaptiveSpatialChannel`): [acc | gyro] concatenated in time (b, 9, 2T); Conv1d over the
      9 tokens (k = 3, 2T -> 2T channels, zero padded); times sigmoid(Linear(2T -> 2T)(mean over
      tokens)); split back to (b, 18, T); GELU(Linear(T -> T))
  decoder, with the last encoder layer's X and Ẽ as memory (acc tokens 0:9, gyro 9:18):
    v̂^0 = particles (P, 2) broadcast to (b, P, 2), C^0 = 0 (b, P, T)
    layer j (`DecoderLayer`), x 2:
      E_v = MLP_pos(PE(v̂^{j-1}))     PE: sinusoidal of 2 pi v per axis, T/2 features each (b, P, T)
      C_sa = LN(C + Drop(SelfAttn(q = k = C + E_v, v = C)))                     (b, P, T)
      qpos = MLP_s(C) * E_v                                                      (b, P, T)
      C_a = CrossAttn_a(q = [C_sa, qpos], k = [X_a, Ẽ_a], v = X_a); C_g likewise (b, P, T) each
      C = LN(C_sa + Drop(MLP_c([C_a, C_g]))); C = LN(C + Drop(FFN(C)))           (b, P, T)
      v̂^j = v̂^{j-1} + MLP_Δ(C)           (MLP_Δ and MLP_pos shared by the layers) (b, P, 2)
  DSM (`IMoT.decode`): S = softmax over P of MLP_dsm(v̂^T) (b, 2, P);
    v_m[:, a] = sum_p S[:, a, p] v̂[:, p, a]: per axis, a convex combination of the particles (b, 2)
Attention: `nnx.MultiHeadAttention`, 8 heads; the self-attentions project to d = T (heads of 25);
the cross-attentions project their 2T-wide queries and keys and their T-wide values to d = T.
FFN: Linear(T -> 4T), GELU, dropout, Linear(4T -> T). MLPs: Linear-ReLU-Linear, hidden T (MLP_dsm:
hidden P). Dropout 0.1 on attention weights, residual branches and the FFN's hidden layer.

Initialisation: PyTorch's defaults (the paper's framework is PyTorch 2.4.0): Linear / Conv1d weights
and biases U(+-1/sqrt(fan_in)); LayerNorm (1, 0); the self-attentions as ``nn.MultiheadAttention``
(`fdio_jax.models.ctin.torch_attention`: Xavier-uniform Q/K/V, zero biases); the cross-attentions'
projections as ``nn.Linear`` weights (Conditional DETR's, whose layout Eq. 6 follows), zero biases;
particles U(-1, 1) (m/s).

Parameters: 6,495,882 at the defaults (per encoder layer 2,005,400: APE 160,800, self-attention
160,800, two ASC 681,000 each, FFN 321,000, LayerNorms 800; per decoder layer 1,165,400:
self-attention 160,800, MLP_s 80,400, two cross-attentions 240,800 each, MLP_c 120,400, FFN
321,000, LayerNorms 1,200; shared MLP_pos 80,400 and MLP_Δ 40,602; DSM 33,024; particles 256).
The paper's Table 3 gives 14.49 M; the card's build has 7,137,482. The difference to the card is
the cross-attentions only (its Conditional-DETR projections keep 2T-wide queries and keys: 401,200
each, 641,600 more in all). The gap to the paper's 14.49 M is not explained by what the paper
states: the card reports that a 2048-wide FFN (PyTorch's default) brings its build to 9.14 M only,
so widths or modules the paper leaves unstated (MLP depths and widths, the ASC convolutions' form,
perhaps per-layer rather than shared MLPs) must account for it. Two thirds of the encoder's
4.01 M are its four ASC branches (2.72 M, mostly their 2T x 2T x 3 convolutions), whose size follows
from T once the "1x3 conv" is read as the card reads it.
Compute: 672.5 MFLOPs per (1, 200, 6) window (XLA's count of the eval-mode forward,
``python -m fdio_jax models imot``), about 85 % of it in the decoder over 128 particles; the paper's
Table 3 gives "7.79 GFLOPs/s", a unit it does not define further (as quoted).

Loss: the base class's MSE on velocity (`VelocityModel.loss`), mean over batch and both axes; the
paper's J_vel sums the two axes, i.e. J_vel = 2 MSE, the same minimiser and, under Adam, the same
updates up to epsilon.

Choices where the paper (as the card quotes it) is silent, and where each came from:
- Token order per modality [raw(3), trend(3), seasonal(3)] (the card's); the paper gives the
  count 6D only.
- "Progressive" PSD: every layer re-decomposes the raw slots of its input, and its new trend and
  seasonal tokens replace the old ones, so there are always 18 tokens (the card's; decomposing
  all 18 would grow them to 54). Replicate (edge) padding for the moving averages (the card's;
  Autoformer's series decomposition pads the same way).
- APE's base E: the sinusoidal encoding (Vaswani: sin / cos pairs, temperature 1e4) of the axis
  index 0..2 over T features, tiled over raw / trend / seasonal to (9, T); MLP_a, MLP_g
  Linear(T -> T)-ReLU-Linear(T -> T) (the card's).
- 8 heads, dropout 0.1, post-LN, FFN width 4T (the card's); GELU in both FFNs (the card: GELU in the
  encoder, ReLU in the decoder; one FFN module here). Exact (erf) GELU, as PyTorch's ``nn.GELU``.
- The ASC: the "1x3 conv" as a Conv1d with 2T channels over the 9 tokens of a modality pair
  (k = 3, zero padding 1); the gate pools the conv's output over tokens, then Linear(2T -> 2T)
  (a 1x1 conv) and sigmoid, and scales it; "1x1 conv + GELU" as a per-token Linear(T -> T) + GELU;
  the branch is added beside the sub-layer inside the LayerNorm, LN(X + Drop(F(X)) + ASC(X))
  (all the card's). Each residual has its own ASC.
- The decoder: a feed-forward sub-layer after the fusion (the card's addition; the paper names
  none, and it is the usual Transformer decoder layer's); residuals and LayerNorms around the
  self-attention and the fusion (the card's); qpos from the layer's input content C^{j-1} (the
  card's; Conditional DETR scales with the previous layer's output too).
- The cross-attentions (Eq. 6, written "SelfAttn" but attending to the encoder's tokens): a
  standard multi-head attention whose query input is [C_sa, qpos] (2T) and key input [X, Ẽ] (2T),
  both projected to T features (8 heads of 25), and value input X projected T -> T. Ours, the
  simplest reading of the equation with `nnx.MultiHeadAttention`; the card keeps Conditional DETR's
  2T-wide q/k projections (8 heads of 50). Memory: the last encoder layer's output X and Ẽ.
- Particle encoding (Eq. 4): DAB-DETR's sine embedding of 2 pi v per axis (T/2 features each,
  temperature 1e4, axes in the order x, y), then the shared MLP_pos Linear(T -> T)-ReLU-Linear;
  MLP_s per layer Linear(T -> T)-ReLU-Linear; MLP_c Linear(2T -> T)-ReLU-Linear(T -> T); MLP_Δ
  Linear(T -> T)-ReLU-Linear(T -> 2); gradients flow through the refinements (no detach between
  layers, unlike DAB-DETR's boxes). All the card's.
- The DSM: MLP_dsm Linear(P -> P)-ReLU-Linear(P -> P), the same for both axes, normalised by a
  softmax over the particles, so each axis of v_m is a convex combination of the particles' values
  (the card's; without a normalisation the scale of v_m is unconstrained). Eq. 10's product S^d v̂
  (2 x P times P x 2) is read per axis, i.e. its diagonal.
- Particles U(-1, 1) m/s (the card's), P = 128 (the paper's Fig. 4 best value).
- The variant without DSM (Eq. 8-9, entropy loss, mean pooling at test time) is an ablation in the
  paper and not built.
- Input: the project's heading-agnostic, gravity-aligned world frame, no normalisation; the paper
  states none, its RoNIN-style baselines use this frame (the card's reading). Target: the window's
  mean velocity (the project's; the paper's "velocity segment" is not defined further).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import nnx

from fdio_jax.config_fields import require
from fdio_jax.models.base import ModelConfig, VelocityModel
from fdio_jax.models.ctin import torch_attention
from fdio_jax.models.torch_style import (
  NORM_EPSILON,
  conv1d,
  torch_default_kernel_init,
  torch_linear,
)

AXES = 3  # the paper's D: axes per modality
MODALITY_TOKENS = 3 * AXES  # raw, trend and seasonal tokens of one modality's axes


@dataclasses.dataclass(frozen=True, kw_only=True)
class IMoTConfig(ModelConfig):
  """iMoT hyper-parameters (defaults: the paper's N = M = 2, P = 128, k1 = 9, k2 = 3).

  The rest are chosen, see the module docstring. The token dimension is the window (T = 200 at
  200 Hz).

  Attributes:
    encoder_layers: encoder layers (the paper's N).
    decoder_layers: decoder layers (the paper's M).
    particles: learnable query motion particles (the paper's P).
    num_heads: heads of every attention; must divide the window.
    ff_dim: hidden width of the feed-forward sub-layers (0: 4 x window).
    trend_kernels: the PSD's stacked moving averages (k1, k2), odd lengths in samples.
    asc_kernel: kernel of the ASC's convolution across tokens (odd).
    dropout: dropout rate, in [0, 1).
  """

  encoder_layers: int = 2
  decoder_layers: int = 2
  particles: int = 128
  num_heads: int = 8
  ff_dim: int = 0
  trend_kernels: tuple[int, ...] = (9, 3)
  asc_kernel: int = 3
  dropout: float = 0.1

  def check(self) -> None:
    super().check()
    require(
      self.in_channels == 2 * AXES,
      "model.in_channels",
      "iMoT tokenises [gyro xyz, acc xyz]: must be 6",
    )
    require(
      self.window % (2 * self.out_dim) == 0,
      "model.window",
      f"must be a multiple of 2 x out_dim = {2 * self.out_dim} (sin/cos pairs per particle axis)",
    )
    require(
      self.num_heads >= 1 and self.window % self.num_heads == 0,
      "model.num_heads",
      f"must divide model.window={self.window} (the token dimension)",
    )
    require(
      self.encoder_layers >= 1 and self.decoder_layers >= 1,
      "model.encoder_layers",
      "encoder_layers and decoder_layers must be >= 1",
    )
    require(self.particles >= 1, "model.particles", "must be >= 1")
    require(self.ff_dim >= 0, "model.ff_dim", "must be >= 0 (0: 4 x window)")
    require(
      len(self.trend_kernels) >= 1 and all(k >= 1 and k % 2 == 1 for k in self.trend_kernels),
      "model.trend_kernels",
      "must be one or more odd lengths",
    )
    require(self.asc_kernel >= 1 and self.asc_kernel % 2 == 1, "model.asc_kernel", "must be odd")
    require(0 <= self.dropout < 1, "model.dropout", "must be in [0, 1)")


def moving_average(x: jax.Array, kernel: int) -> jax.Array:
  """Centred moving average over the last axis, edge (replicate) padded, length-preserving.

  (..., t) -> (..., t), out[i] = mean(x[i - (k-1)/2 .. i + (k-1)/2]), `kernel` odd.
  """
  half = (kernel - 1) // 2
  padded = jnp.pad(x, [(0, 0)] * (x.ndim - 1) + [(half, half)], mode="edge")
  t = x.shape[-1]
  return sum(padded[..., j : j + t] for j in range(kernel)) / kernel


def decouple(raw: jax.Array, kernels: tuple[int, ...]) -> tuple[jax.Array, jax.Array]:
  """The PSD: (trend, seasonal) of (..., t) series, both (..., t) in raw's units.

  trend = MA_kn(...MA_k1(raw)), seasonal = raw - trend.
  """
  trend = raw
  for kernel in kernels:
    trend = moving_average(trend, kernel)
  return trend, raw - trend


def sinusoidal_encoding(positions: jax.Array, features: int) -> jax.Array:
  """Vaswani / DAB-DETR sine encoding: (...,) positions -> (..., features), features even.

  [sin(p w_0), cos(p w_0), sin(p w_1), ...], w_i = 1e4^(-2 i / features).
  """
  frequencies = 1e4 ** (-2.0 * jnp.arange(features // 2) / features)
  angles = positions[..., None] * frequencies.reshape((1,) * positions.ndim + (-1,))
  return jnp.stack([jnp.sin(angles), jnp.cos(angles)], axis=-1).reshape(*positions.shape, features)


class Mlp(nnx.Module):
  """Linear(in -> hidden), ReLU, Linear(hidden -> out), PyTorch's default init.

  (..., in) -> (..., out).
  """

  def __init__(self, in_features: int, hidden: int, out_features: int, *, rngs: nnx.Rngs):
    self.fc1 = torch_linear(in_features, hidden, rngs=rngs)
    self.fc2 = torch_linear(hidden, out_features, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    return self.fc2(nnx.relu(self.fc1(x)))


class FeedForward(nnx.Module):
  """Linear(d -> hidden), exact GELU, dropout, Linear(hidden -> d): (b, n, d) -> (b, n, d)."""

  def __init__(self, width: int, hidden: int, *, dropout: float, rngs: nnx.Rngs):
    self.fc1 = torch_linear(width, hidden, rngs=rngs)
    self.fc2 = torch_linear(hidden, width, rngs=rngs)
    self.dropout = nnx.Dropout(dropout, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    return self.fc2(self.dropout(jax.nn.gelu(self.fc1(x), approximate=False)))


def layer_norm(width: int, *, rngs: nnx.Rngs) -> nnx.LayerNorm:
  """LayerNorm over the last axis with PyTorch's epsilon: (..., width) -> (..., width)."""
  return nnx.LayerNorm(width, epsilon=NORM_EPSILON, rngs=rngs)


def cross_attention(
  width: int, num_heads: int, *, dropout: float, rngs: nnx.Rngs
) -> nnx.MultiHeadAttention:
  """Eq. 6's attention, its queries, keys and values all projected to `width` features.

  (b, n_q, 2 width) queries, (b, n_k, 2 width) keys, (b, n_k, width) values -> (b, n_q, width);
  all three projected to `width` features (num_heads heads), nn.Linear's default weights, zero
  biases. `dropout` drops attention weights in train mode.
  """
  attention = nnx.MultiHeadAttention(
    num_heads,
    2 * width,
    qkv_features=width,
    out_features=width,
    in_kv_features=2 * width,
    kernel_init=torch_default_kernel_init,
    dropout_rate=dropout,
    deterministic=False,
    decode=False,
    rngs=rngs,
  )
  # The keys are [tokens, encoding] but the values the tokens alone (Eq. 6), and
  # nnx.MultiHeadAttention sizes both projections by one in_kv_features: narrow the value's.
  attention.value = nnx.LinearGeneral(
    width,
    (num_heads, width // num_heads),
    kernel_init=torch_default_kernel_init,
    rngs=rngs,
  )
  return attention


class AdaptivePositionalEncoding(nnx.Module):
  """APE: Ẽ = [MLP_a(Ã_a) * E, MLP_g(Ã_g) * E]: (b, 18, T) tokens -> (b, 18, T) encodings.

  E is the sine encoding of the axis index tiled over raw / trend / seasonal; the encodings are
  unitless.
  """

  def __init__(self, width: int, *, rngs: nnx.Rngs):
    self.acc_mlp = Mlp(width, width, width, rngs=rngs)
    self.gyro_mlp = Mlp(width, width, width, rngs=rngs)

  def base(self, width: int) -> jax.Array:
    """The tiled sinusoidal base, (1, 9, width)."""
    return jnp.tile(sinusoidal_encoding(jnp.arange(AXES, dtype=jnp.float32), width), (1, 3, 1))

  def __call__(self, tokens: jax.Array) -> jax.Array:
    base = self.base(tokens.shape[-1])
    acc, gyro = tokens[:, :MODALITY_TOKENS], tokens[:, MODALITY_TOKENS:]
    return jnp.concatenate([self.acc_mlp(acc) * base, self.gyro_mlp(gyro) * base], axis=1)


class AdaptiveSpatialChannel(nnx.Module):
  """ASC: a conv across tokens, a sigmoid channel gate, a per-token Linear + GELU.

  The acc | gyro tokens are first concatenated in time; (b, 18, T) -> (b, 18, T).
  """

  def __init__(self, width: int, kernel: int, *, rngs: nnx.Rngs):
    self.conv = conv1d(2 * width, 2 * width, kernel, use_bias=True, rngs=rngs)
    self.gate = torch_linear(2 * width, 2 * width, rngs=rngs)
    self.project = torch_linear(width, width, rngs=rngs)

  def __call__(self, tokens: jax.Array) -> jax.Array:
    width = tokens.shape[-1]
    acc, gyro = tokens[:, :MODALITY_TOKENS], tokens[:, MODALITY_TOKENS:]
    # Channels-last: the 9 token slots are the conv's length axis, the 2T features its channels.
    spatial = self.conv(jnp.concatenate([acc, gyro], axis=-1))  # (b, 9, 2T)
    gate = jax.nn.sigmoid(self.gate(jnp.mean(spatial, axis=1, keepdims=True)))  # (b, 1, 2T)
    mixed = spatial * gate
    restored = jnp.concatenate([mixed[..., :width], mixed[..., width:]], axis=1)  # (b, 18, T)
    return jax.nn.gelu(self.project(restored), approximate=False)


class EncoderLayer(nnx.Module):
  """PSD, APE, self-attention and FFN with ASC on both residuals, post-LN.

  (b, 6, T) raw tokens [acc xyz, gyro xyz] -> (tokens (b, 18, T), this layer's Ẽ (b, 18, T)).
  """

  def __init__(self, config: IMoTConfig, *, rngs: nnx.Rngs):
    d, p = config.window, config.dropout
    self.trend_kernels = tuple(config.trend_kernels)
    self.positional = AdaptivePositionalEncoding(d, rngs=rngs)
    self.attention = torch_attention(d, config.num_heads, dropout=p, rngs=rngs)
    self.asc_attention = AdaptiveSpatialChannel(d, config.asc_kernel, rngs=rngs)
    self.feed_forward = FeedForward(d, config.ff_dim or 4 * d, dropout=p, rngs=rngs)
    self.asc_feed_forward = AdaptiveSpatialChannel(d, config.asc_kernel, rngs=rngs)
    self.norms = nnx.List([layer_norm(d, rngs=rngs) for _ in range(2)])
    self.dropout = nnx.Dropout(p, rngs=rngs)

  def __call__(self, raw: jax.Array) -> tuple[jax.Array, jax.Array]:
    tokens = decoupled_tokens(raw, self.trend_kernels)
    encoding = self.positional(tokens)
    query = tokens + encoding
    attended = self.attention(query, query, tokens)
    x = self.norms[0](tokens + self.dropout(attended) + self.asc_attention(tokens))
    x = self.norms[1](x + self.dropout(self.feed_forward(x)) + self.asc_feed_forward(x))
    return x, encoding


def raw_tokens(tokens: jax.Array) -> jax.Array:
  """The raw slots of (b, 18, T) tokens: (b, 6, T) [acc xyz, gyro xyz]."""
  return jnp.concatenate([tokens[:, :AXES], tokens[:, MODALITY_TOKENS : MODALITY_TOKENS + AXES]], 1)


def decoupled_tokens(raw: jax.Array, kernels: tuple[int, ...]) -> jax.Array:
  """The PSD's tokens: (b, 6, T) raw [acc xyz, gyro xyz] -> (b, 18, T), in the raw tokens' units.

  The 18 tokens: [acc raw, trend, seasonal, gyro raw, trend, seasonal], 3 axes each.
  """
  trend, seasonal = decouple(raw, kernels)
  parts = [a[:, m * AXES : (m + 1) * AXES] for m in range(2) for a in (raw, trend, seasonal)]
  return jnp.concatenate(parts, axis=1)


class DecoderLayer(nnx.Module):
  """Particle self-attention, scaled query position, acc and gyro cross-attentions, fusion, FFN.

  The fusion is an MLP; post-LN.

  (b, P, T) content C and particle encoding E_v, (b, 18, T) encoder tokens and their Ẽ ->
  (b, P, T) content.
  """

  def __init__(self, config: IMoTConfig, *, rngs: nnx.Rngs):
    d, p, heads = config.window, config.dropout, config.num_heads
    self.self_attention = torch_attention(d, heads, dropout=p, rngs=rngs)
    self.query_scale = Mlp(d, d, d, rngs=rngs)
    self.acc_attention = cross_attention(d, heads, dropout=p, rngs=rngs)
    self.gyro_attention = cross_attention(d, heads, dropout=p, rngs=rngs)
    self.fuse = Mlp(2 * d, d, d, rngs=rngs)
    self.feed_forward = FeedForward(d, config.ff_dim or 4 * d, dropout=p, rngs=rngs)
    self.norms = nnx.List([layer_norm(d, rngs=rngs) for _ in range(3)])
    self.dropout = nnx.Dropout(p, rngs=rngs)

  def __call__(
    self, content: jax.Array, particle_encoding: jax.Array, memory: jax.Array, encoding: jax.Array
  ) -> jax.Array:
    query = content + particle_encoding
    attended = self.self_attention(query, query, content)
    content_sa = self.norms[0](content + self.dropout(attended))
    joint_query = jnp.concatenate([content_sa, self.query_scale(content) * particle_encoding], -1)
    contexts = []
    for attention, tokens in (
      (self.acc_attention, slice(0, MODALITY_TOKENS)),
      (self.gyro_attention, slice(MODALITY_TOKENS, 2 * MODALITY_TOKENS)),
    ):
      keys = jnp.concatenate([memory[:, tokens], encoding[:, tokens]], axis=-1)
      contexts.append(attention(joint_query, keys, memory[:, tokens]))
    fused = self.fuse(jnp.concatenate(contexts, axis=-1))
    content = self.norms[1](content_sa + self.dropout(fused))
    return self.norms[2](content + self.dropout(self.feed_forward(content)))


class IMoT(VelocityModel):
  """iMoT: (b, window, 6) IMU [gyro rad/s, acc m/s^2] -> (b, 2) velocity (m/s).

  The IMU in the heading-agnostic frame, the velocity in the same frame: the DSM's combination of
  the refined motion particles.
  """

  def __init__(self, config: IMoTConfig, *, rngs: nnx.Rngs):
    self.config = config
    d = config.window
    self.encoder = nnx.List([EncoderLayer(config, rngs=rngs) for _ in range(config.encoder_layers)])
    self.particles = nnx.Param(
      jax.random.uniform(rngs.params(), (config.particles, config.out_dim), minval=-1.0, maxval=1.0)
    )
    # Shared by the decoder layers (MLP_Δ: the paper's; MLP_pos: the card's).
    self.particle_position = Mlp(d, d, d, rngs=rngs)
    self.refine = Mlp(d, d, config.out_dim, rngs=rngs)
    self.decoder = nnx.List([DecoderLayer(config, rngs=rngs) for _ in range(config.decoder_layers)])
    self.scoring = Mlp(config.particles, config.particles, config.particles, rngs=rngs)

  def encode(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(b, window, 6) [gyro, acc] -> (tokens (b, 18, T), Ẽ (b, 18, T)) of the last encoder layer.

    The first layer's PSD tokenises the raw [acc, gyro] channels.
    """
    self.check_windows(x, self.config.window, self.config.in_channels)
    raw = jnp.swapaxes(x[..., [3, 4, 5, 0, 1, 2]], 1, 2)  # (b, 6, T): acc before gyro
    for layer in self.encoder:
      tokens, encoding = layer(raw)
      raw = raw_tokens(tokens)  # what the next layer's PSD decomposes again
    return tokens, encoding

  def particle_encoding(self, particles: jax.Array) -> jax.Array:
    """Eq. 4 and the shared MLP_pos: (b, P, 2) particle velocities (m/s) -> (b, P, T)."""
    features = self.config.window // self.config.out_dim
    codes = [
      sinusoidal_encoding(2.0 * math.pi * particles[..., a], features)
      for a in range(particles.shape[-1])
    ]
    return self.particle_position(jnp.concatenate(codes, axis=-1))

  def decode(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(b, window, 6) windows -> (refined particles (b, P, 2) m/s, DSM scores (b, 2, P)).

    Each axis's scores are non-negative and sum to 1 over the particles.
    """
    memory, encoding = self.encode(x)
    b, d = x.shape[0], self.config.window
    particles = jnp.broadcast_to(self.particles[...], (b, *self.particles.shape))
    content = jnp.zeros((b, self.config.particles, d), memory.dtype)  # C^0 = 0
    for layer in self.decoder:
      content = layer(content, self.particle_encoding(particles), memory, encoding)
      particles = particles + self.refine(content)  # Eq. 7
    scores = jax.nn.softmax(self.scoring(jnp.swapaxes(particles, 1, 2)), axis=-1)  # Eq. 10
    return particles, scores

  def __call__(self, x: jax.Array) -> jax.Array:
    particles, scores = self.decode(x)
    velocity = jnp.sum(scores * jnp.swapaxes(particles, 1, 2), axis=-1)
    return velocity.astype(jnp.float32)

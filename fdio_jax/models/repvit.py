"""RepViT-M0.6 as a 1D network over IMU windows, with RoNIN's regression head.

Sources: A. Wang, H. Chen, Z. Lin, J. Han, G. Ding, "RepViT: Revisiting Mobile CNN From ViT
Perspective", CVPR 2024 (arXiv 2307.09283); official code THU-MIG/RepViT ``model/repvit.py`` at
its last version (commit 960c61b, which adds ``repvit_m0_6``: ``Conv2d_BN``, ``RepVGGDW``,
``RepViTBlock``, ``Residual``, and the cfgs), ``utils.replace_batchnorm`` (the conversion to the
inference form); the SE module is timm's ``SqueezeExcite`` (``timm.layers.SEModule``), which the
source imports. The FDIO paper compares against a 1D RepViT-M0.6; no 1D version of it is public:
this is our translation, by the rule of `fdio_jax.models.mobilenetv4` (k x k conv -> k-tap conv
over time, stride s -> stride s, BN -> BN, the source's activations, a 6-channel stem, the global
pooling and classifier replaced by RoNIN's head).

Architecture, on (b, 200, 6); ConvBN = conv (no bias) + BN (`resnet1d.ConvBN`), DW = depthwise, GELU
exact (erf), as PyTorch's nn.GELU:
  stem: ConvBN k3 s2 6->20, GELU, ConvBN k3 s2 20->40                                -> (b, 50, 40)
  RepViT block, stride 1 (c -> c):
    token mixer: RepVGGDW = BN(DW ConvBN k3 (x) + DW conv k1 with bias (x) + x), then SE if flagged
    channel mixer: x + ConvBN 1x1 c->2c, GELU, ConvBN 1x1 2c->c (its BN scale initialised to 0)
  RepViT block, stride 2 (the downsampling, c -> c'):
    token mixer: DW ConvBN k3 s2, [SE], ConvBN 1x1 c->c'; channel mixer as above, at c'
  SE: x * sigmoid(conv1x1(ReLU(conv1x1(mean over t of x)))), c -> make_divisible(c / 4, 8) -> c,
    both 1x1 convs with bias (timm's SEModule, rd_ratio 0.25, ReLU, sigmoid gate).
  stages (widths, blocks; the first block of stages 2-4 is the stride-2 one), M0.6's cfgs:
    40 x 2 -> (b, 50, 40); 80 x 3 -> (b, 25, 80); 160 x 10 -> (b, 13, 160); 320 x 2 -> (b, 7, 320)
  SE on blocks 1, 4, 7, 9, 11, 13 and 17 of the 17 (every other stride-1 block of a stage from its
    first, except the last block before a downsampling, which the paper counts as the
    downsampling layer's pre-block: `block_specs` reproduces the cfgs of M0.6 and M0.9)
  RoNIN's head: ConvBN 1x1 320->128, flatten (128 x 7, channel-major), FC 896->512 + ReLU +
    Dropout 0.5, FC 512->512 + ReLU + Dropout 0.5, FC 512->2.
The stem (4x) and three stride-2 blocks downsample 32x as in 2D: 200 samples -> 7.
2,911,154 trainable parameters in training form (2,146,992 before the head); the fused inference
form (`reparameterize`) has 2,892,446. No parameter count of the 2D M0.6 is published (the README
gives its accuracy and latency only); its official cfg with the 1000-class classifier (no
distillation head) counts 2,487,292 (~2.5M) by our count of its layer list, the count that
reproduces the README's 5.1M for M0.9 and 6.8M for M1.0.

Initialisation as the source: PyTorch's defaults for every conv (`torch_style`), BN (1, 0) except
the zero scale of each FFN's last BN (``bn_weight_init=0``); the head is RoNIN's
(`TransitionFCHead`). Trained with MSE on velocity (the base class's `loss`).

Structural re-parameterisation (`reparameterize`): as the source's ``replace_batchnorm``, every
ConvBN becomes one conv with bias (``Conv2d_BN.fuse``) and every RepVGGDW one depthwise k3 conv
with bias (``RepVGGDW.fuse``: the k1 kernel and the identity added to the centre tap, then the
outer BN folded in); equal to the training form in eval mode (tests: to 1e-5).

Choices where the source is silent:
- The last version of the official code is followed: its RepVGGDW has a k1 conv with bias (no BN)
  and one BN after the sum of the three branches (the first version, without M0.6, had a BN on
  each conv branch and none after the sum).
- Kernel size 3 (the cfgs' k) for every depthwise conv; padding PyTorch's symmetric (k - 1) // 2.
- `reparameterize` folds the RoNIN head's ConvBN too (not part of the source's network, but as exact
  in eval mode as every other fold), so the inference form has no batch norm left.
- ``widths`` (multiples of 8; the source rounds with _make_divisible to 8) and ``depths`` override
  the stages for narrow test variants; the SE placement follows the rule above.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from fdio_jax.config_fields import require
from fdio_jax.models.base import VelocityModel
from fdio_jax.models.mobilenetv4 import make_divisible, strided_length
from fdio_jax.models.resnet1d import (
  ConvBN,
  RoninHeadConfig,
  TransitionFCHead,
  biased_conv_like,
  fold_batch_norm,
)
from fdio_jax.models.torch_style import batch_norm, conv1d, torch_default_kernel_init

# RepViT's Conv2d_BN keeps PyTorch's default conv init (ConvBN's default is RoNIN's).
conv_bn = functools.partial(ConvBN, kernel_init=torch_default_kernel_init)

# RepViT's FFN expansion (the source asserts hidden_dim == 2 * inp) and SE reduction.
FFN_RATIO = 2
SE_RATIO = 0.25


def gelu(x: jax.Array) -> jax.Array:
  """PyTorch's nn.GELU (exact, erf-based); jax.nn.gelu defaults to the tanh approximation."""
  return jax.nn.gelu(x, approximate=False)


class SqueezeExcite1d(nnx.Module):
  """timm's SEModule over time: (b, t, c) -> (b, t, c), x times a (b, 1, c) gate in (0, 1)."""

  def __init__(self, channels: int, *, rngs: nnx.Rngs):
    reduced = make_divisible(channels * SE_RATIO, 8, round_limit=0.0)
    self.fc1 = conv1d(channels, reduced, 1, use_bias=True, rngs=rngs)
    self.fc2 = conv1d(reduced, channels, 1, use_bias=True, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    gate = self.fc2(nnx.relu(self.fc1(jnp.mean(x, axis=1, keepdims=True))))
    return x * jax.nn.sigmoid(gate)


class RepVGGDW1d(nnx.Module):
  """RepViT's re-parameterisable token mixer: BN(DW ConvBN k(x) + DW conv1(x) + x).

  (b, t, c) -> (b, t, c); `fuse` gives the one depthwise conv with bias it equals in eval mode.
  """

  def __init__(self, channels: int, *, kernel_size: int = 3, rngs: nnx.Rngs):
    self.conv = conv_bn(channels, channels, kernel_size, groups=channels, rngs=rngs)
    self.conv1 = conv1d(channels, channels, 1, groups=channels, use_bias=True, rngs=rngs)
    self.bn = batch_norm(channels, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    return self.bn(self.conv(x) + self.conv1(x) + x)

  def fuse(self) -> nnx.Conv:
    """One depthwise conv (k taps, with bias) equal to this module in eval mode.

    The k1 kernel and the identity join the folded k-tap kernel at its centre tap, the biases add,
    and the outer BN folds in (the source's ``RepVGGDW.fuse``); all in float64, cast once.
    """
    kernel, bias = self.conv.folded()
    # Depthwise kernels are (k, 1, c): the 1x1 branch and the identity act on the centre tap.
    kernel[kernel.shape[0] // 2] += np.asarray(self.conv1.kernel[...][0], np.float64) + 1.0
    bias = bias + np.asarray(self.conv1.bias[...], np.float64)
    return biased_conv_like(self.conv.conv, *fold_batch_norm(kernel, bias, self.bn))


class ChannelMixer(nnx.Module):
  """RepViT's FFN with its residual: x + ConvBN(GELU(ConvBN(x))), (b, t, c) -> (b, t, c)."""

  def __init__(self, channels: int, *, rngs: nnx.Rngs):
    hidden = FFN_RATIO * channels
    self.expand = conv_bn(channels, hidden, 1, rngs=rngs)
    # bn_weight_init=0 in the source: the block starts as the identity.
    self.project = conv_bn(hidden, channels, 1, bn_scale=0.0, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    return x + self.project(gelu(self.expand(x)))


class RepViTBlock1d(nnx.Module):
  """RepViT block: token mixer (spatial, here temporal) then channel mixer (module docstring).

  Stride 1 needs in == out: (b, t, c) -> (b, t, c). Stride 2: (b, t, c) -> (b, ceil(t/2), c').
  """

  def __init__(
    self,
    in_channels: int,
    out_channels: int,
    *,
    stride: int,
    use_se: bool,
    kernel_size: int = 3,
    rngs: nnx.Rngs,
  ):
    if stride not in (1, 2) or (stride == 1 and in_channels != out_channels):
      raise ValueError(
        f"RepViT blocks have stride 1 with equal widths or stride 2, got {in_channels}->"
        f"{out_channels}, stride {stride}"
      )
    self.se = SqueezeExcite1d(in_channels, rngs=rngs) if use_se else None
    if stride == 1:
      self.mixer = RepVGGDW1d(in_channels, kernel_size=kernel_size, rngs=rngs)
      self.pointwise = None
    else:
      self.mixer = conv_bn(
        in_channels, in_channels, kernel_size, stride=2, groups=in_channels, rngs=rngs
      )
      self.pointwise = conv_bn(in_channels, out_channels, 1, rngs=rngs)
    self.channel_mixer = ChannelMixer(out_channels, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    x = self.mixer(x)
    if self.se is not None:
      x = self.se(x)
    if self.pointwise is not None:
      x = self.pointwise(x)
    return self.channel_mixer(x)


class RepViTBlockSpec(NamedTuple):
  """One row of the source's cfgs (k = 3, t = 2 and the GELU of every row are fixed)."""

  channels: int
  use_se: bool
  stride: int


def block_specs(widths: tuple[int, ...], depths: tuple[int, ...]) -> tuple[RepViTBlockSpec, ...]:
  """The cfgs rows of stages of `widths` with `depths` blocks each.

  The first block of every stage but the first has stride 2. SE sits on every other stride-1
  block of a stage, from its first, except on a stage's last block when a downsampling follows
  (the downsampling layer's pre-block in the paper): the rule of every official cfg (M0.6's
  widths (40, 80, 160, 320), depths (2, 3, 10, 2) among them).
  """
  specs = []
  for stage, (width, depth) in enumerate(zip(widths, depths)):
    first = 1 if stage > 0 else 0  # index of the stage's first stride-1 block
    for j in range(depth):
      pre_block = j == depth - 1 and stage < len(widths) - 1
      use_se = j >= first and (j - first) % 2 == 0 and not pre_block
      specs.append(RepViTBlockSpec(width, use_se, 2 if j < first else 1))
  return tuple(specs)


@dataclasses.dataclass(frozen=True, kw_only=True)
class RepViTConfig(RoninHeadConfig):
  """RepViT (1D) hyper-parameters; defaults: the source's ``repvit_m0_6``.

  Attributes:
    widths: channels per stage (multiples of 8); the stem maps 6 -> widths[0] // 2 -> widths[0].
    depths: blocks per stage, the stride-2 block included for stages after the first.
  """

  widths: tuple[int, ...] = (40, 80, 160, 320)
  depths: tuple[int, ...] = (2, 3, 10, 2)

  def output_length(self) -> int:
    """Time length of the last feature map (200 -> 7).

    After the two stride-2 stem convs, then each stage's stride-2 block.
    """
    strides = (2, 2) + tuple(
      s.stride for s in block_specs(self.widths, self.depths) if s.stride > 1
    )
    return strided_length(self.window, tuple((3, s) for s in strides))

  def check(self) -> None:
    super().check()
    require(
      len(self.widths) == len(self.depths) and bool(self.widths),
      "model.widths",
      f"{len(self.widths)} widths but {len(self.depths)} depths",
    )
    require(
      all(w >= 8 and w % 8 == 0 for w in self.widths),
      "model.widths",
      "must be multiples of 8 (the source's _make_divisible)",
    )
    require(all(d >= 1 for d in self.depths), "model.depths", "must be >= 1 each")


class RepViT(VelocityModel):
  """RepViT (1D) + RoNIN's head: (b, window, 6) IMU -> (b, 2) velocity in m/s.

  The IMU [gyro rad/s, acc m/s^2] in the heading-agnostic frame, the velocity in the same frame.
  Training form; `reparameterize` gives the inference form.
  """

  def __init__(self, config: RepViTConfig, *, rngs: nnx.Rngs):
    self.config = config
    width = config.widths[0]
    self.stem1 = conv_bn(config.in_channels, width // 2, 3, stride=2, rngs=rngs)
    self.stem2 = conv_bn(width // 2, width, 3, stride=2, rngs=rngs)
    blocks = []
    for spec in block_specs(config.widths, config.depths):
      blocks.append(
        RepViTBlock1d(width, spec.channels, stride=spec.stride, use_se=spec.use_se, rngs=rngs)
      )
      width = spec.channels
    self.blocks = nnx.List(blocks)
    self.head = TransitionFCHead.from_config(
      width, config, length=config.output_length(), rngs=rngs
    )

  def __call__(self, x: jax.Array) -> jax.Array:
    self.check_windows(x, self.config.window, self.config.in_channels)
    x = self.stem2(gelu(self.stem1(x)))
    for block in self.blocks:
      x = block(x)
    return self.head(x)


def _fuse_children(module: nnx.Module) -> None:
  """Replaces, depth-first, every `ConvBN` / `RepVGGDW1d` under `module` by its fused conv."""
  for key, child in list(nnx.iter_children(module)):
    if isinstance(child, (ConvBN, RepVGGDW1d)):
      fused = child.fuse()
      if isinstance(key, int):
        module[key] = fused
      else:
        setattr(module, key, fused)
    elif isinstance(child, nnx.Module):
      _fuse_children(child)


def reparameterize(model: RepViT) -> RepViT:
  """The inference form of `model`: its ConvBN and RepVGGDW branches folded into single convs.

  Single biased convs, with its running BN statistics (the source's ``utils.replace_batchnorm``).

  Returns a new model in eval mode, equal to ``eval_copy(model)`` on (b, window, 6) windows up to
  float rounding (same (b, 2) m/s velocities); `model` itself is untouched. Every batch norm is
  folded (the RoNIN head's ConvBN too); it is for inference, not for further training.
  """
  fused = nnx.merge(*nnx.split(model))  # new module objects: `model` keeps its layers
  fused.eval()
  _fuse_children(fused)
  return fused

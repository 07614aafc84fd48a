"""FDIO: Frequency Decomposed Inertial Odometry (Zhang et al.), and its two ablations.

FDE(X) = Conv(Concat[MSC(X_H), Mamba(X_L)]) with (X_L, X_H) the Laplacian split of X; four stages
of FDE blocks with channels [64, 128, 256, 512]; the window's mean 2D velocity is regressed.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import nnx

from fdio_jax import ops
from fdio_jax.choices import Branch, Branches, MixerNorm, Norm, ScanImpl, choices_of
from fdio_jax.config_fields import require
from fdio_jax.errors import ConfigError
from fdio_jax.models.base import ModelConfig, VelocityModel
from fdio_jax.models.canonical import CanonicalFrame
from fdio_jax.models.layers import Conv1d, DepthwiseConv1d, Mlp, make_norm
from fdio_jax.models.mamba import MambaVisionMixer


@dataclasses.dataclass(frozen=True, kw_only=True)
class FDIOConfig(ModelConfig):
  """FDIO's architecture.

  Fixed by the paper: the LP (averaging kernel k=5, stride 2, nearest upsampling, residual high
  band), MSC (depthwise k=1,3,7 -> concat -> SE -> pointwise), the MambaVision mixer on the low
  band, the fusion conv, four stages of widths [64, 128, 256, 512], and the ablations. Everything
  else the paper leaves open; each choice below says why. FDIO is fully convolutional: the shared
  `ModelConfig.window` only sets the length the data pipeline cuts.

  Attributes:
    widths: channels of the four stages (the paper's [64, 128, 256, 512]).
    depths: FDE blocks per stage. 1 each: the paper names no count, and one block per stage keeps
      FDIO at about the parameter budget of the RoNIN ResNet18 it is compared with (see
      `fdio models`), so a gain cannot be bought with size.
    branches: "both" (FDIO), "conv_only" (MSC on the raw features, no LP) or "mamba_only" (mixer
      on the raw features, no LP), the paper's ablations; the fusion conv then sees one branch.
    stem_kernel, stem_stride: the "shallow projection stem", a Conv(6 -> widths[0]) + norm + GELU.
      k=7, stride 2 as RoNIN's stem (without its max-pool): 200 samples -> 100, so that the scan
      and the LP of stage 1 still see 0.5-1 s structure at 100 Hz.
    downsample_kernel: stages 2-4 open with a Conv(k, stride 2) + norm, halving time and changing
      width (100 -> 50 -> 25 -> 13 samples), the usual hierarchical-backbone transition (ResNet,
      MambaVision).
    norm: "batch" (as RoNIN ResNet and the conv baselines; pre-norm of each residual branch) or
      "layer" (as MambaVision).
    mixer_norm: "layer": a LayerNorm over channels on the Mamba branch's input, after the block's
      `norm` (and after the LP in FDIO), as every Mamba and MambaVision block has one; "none": the
      mixer reads the block's `norm` output directly. Why it is needed with BatchNorm: the mixer's
      output is a product of three linear maps of its input (B, C and x of the scan) scaled by the
      input-dependent step dt, so it grows with the cube of the input's scale; BatchNorm bounds each
      channel's variance over the batch but not any one sample's size, and its outliers reach the
      scan amplified. Without it `fdio_mamba_only` does not learn and its eval-mode forward blows
      up; with it the Mamba-only model learns as FDIO does (docs/fdio.md, "The Mamba branch's
      input norm", with the commands).
    mlp_ratio: each block is ``x += FDE(norm(x)); x += MLP(norm(x))``, MambaVision's block shape (a
      mixer is always followed by a channel MLP there); hidden = mlp_ratio * width; 0 drops the MLP.
    msc_kernels, se_reduction: MSC's depthwise kernel sizes (the paper's 1, 3, 7) and the SE
      bottleneck ratio (16, Hu et al.'s default).
    lp_kernel, lp_stride: the LP's averaging kernel and stride (the paper's 5 and 2).
    fusion_kernel: kernel of the fusion conv after the concat; 1 (pointwise), the cheapest reading
      of the paper's "Conv", since both branches already mix time.
    d_state, d_conv, expand: MambaVision's defaults (8, 3, 1).
    dropout: before the linear head (MambaVision's head is norm -> average pool -> linear; RoNIN
      uses dropout 0.5 in its deeper FC head, a single layer here warrants less).
    scan_impl, scan_chunk, scan_unroll: the selective-scan form (`fdio_jax.ops.selective_scan`).
    mambavision_quirks: reproduce the public MambaVision code's flaws in the mixer (dt bias added
      twice, bias-free convs, dt initialisation overwritten); off: the intended form.
  """

  widths: tuple[int, ...] = (64, 128, 256, 512)
  depths: tuple[int, ...] = (1, 1, 1, 1)
  branches: Branches = "both"
  stem_kernel: int = 7
  stem_stride: int = 2
  downsample_kernel: int = 3
  norm: Norm = "batch"
  mixer_norm: MixerNorm = "layer"
  mlp_ratio: float = 2.0
  msc_kernels: tuple[int, ...] = (1, 3, 7)
  se_reduction: int = 16
  lp_kernel: int = 5
  lp_stride: int = 2
  fusion_kernel: int = 1
  d_state: int = 8
  d_conv: int = 3
  expand: int = 1
  dropout: float = 0.2
  scan_impl: ScanImpl = "auto"
  scan_chunk: int = 32
  scan_unroll: int | bool = 1
  mambavision_quirks: bool = False

  def check(self) -> None:
    super().check()
    require(
      len(self.widths) == len(self.depths) >= 1,
      "model.widths",
      f"widths {self.widths} and depths {self.depths} must be non-empty and of one length",
    )
    require(
      all(w >= 1 for w in self.widths) and all(d >= 1 for d in self.depths),
      "model.widths",
      "widths and depths must be >= 1 each",
    )
    require(
      all(self.expand * w % 2 == 0 for w in self.widths),
      "model.expand",
      "expand x every width must be even (the mixer splits it into x and z)",
    )
    require(
      all(k >= 1 for k in self.msc_kernels) and self.msc_kernels,
      "model.msc_kernels",
      "must be >= 1 each",
    )
    for name in (
      "stem_kernel",
      "stem_stride",
      "downsample_kernel",
      "se_reduction",
      "lp_kernel",
      "lp_stride",
      "fusion_kernel",
      "d_state",
      "d_conv",
      "expand",
      "scan_chunk",
    ):
      require(getattr(self, name) >= 1, f"model.{name}", "must be >= 1")
    require(self.mlp_ratio >= 0, "model.mlp_ratio", "must be >= 0 (0: no MLP)")
    require(0 <= self.dropout < 1, "model.dropout", "must be in [0, 1)")


class MultiScaleConv(nnx.Module):
  """MSC: depthwise convs of several sizes -> concat -> squeeze-excitation -> pointwise.

  (b, t, c) -> (b, t, c).
  """

  def __init__(self, channels: int, kernels: tuple[int, ...], se_reduction: int, *, rngs: nnx.Rngs):
    self.convs = nnx.List([DepthwiseConv1d(channels, k, rngs=rngs) for k in kernels])
    total = channels * len(kernels)
    hidden = max(total // se_reduction, 1)
    self.se_reduce = nnx.Linear(total, hidden, rngs=rngs)
    self.se_expand = nnx.Linear(hidden, total, rngs=rngs)
    self.pointwise = nnx.Linear(total, channels, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    y = ops.multiscale_depthwise_conv1d(
      x, [c.kernel[...] for c in self.convs], [c.bias[...] for c in self.convs]
    )
    y = ops.squeeze_excitation(
      y,
      self.se_reduce.kernel[...],
      self.se_reduce.bias[...],
      self.se_expand.kernel[...],
      self.se_expand.bias[...],
    )
    return self.pointwise(y)


class FDE(nnx.Module):
  """Frequency decomposed encoder: Conv(Concat[MSC(X_H), Mamba(X_L)]), (b, t, c) -> (b, t, c).

  With ``branches="conv_only"`` it is Conv(MSC(X)); with ``"mamba_only"`` Conv(Mamba(X)). The
  Mamba branch reads its input through ``mixer_norm`` (see `FDIOConfig`).
  """

  def __init__(self, channels: int, config: FDIOConfig, *, rngs: nnx.Rngs):
    self.branches = config.branches
    self.lp_kernel, self.lp_stride = config.lp_kernel, config.lp_stride
    self.msc = (
      MultiScaleConv(channels, config.msc_kernels, config.se_reduction, rngs=rngs)
      if config.branches != "mamba_only"
      else None
    )
    self.mixer = (
      MambaVisionMixer(
        channels,
        d_state=config.d_state,
        d_conv=config.d_conv,
        expand=config.expand,
        scan_impl=config.scan_impl,
        scan_chunk=config.scan_chunk,
        scan_unroll=config.scan_unroll,
        mambavision_quirks=config.mambavision_quirks,
        rngs=rngs,
      )
      if config.branches != "conv_only"
      else None
    )
    self.mixer_norm = (
      make_norm("layer", channels, rngs=rngs)
      if self.mixer is not None and config.mixer_norm == "layer"
      else None
    )
    fused_in = channels * (2 if config.branches == "both" else 1)
    self.fusion = Conv1d(fused_in, channels, config.fusion_kernel, rngs=rngs)

  def mamba(self, x: jax.Array) -> jax.Array:
    """The Mamba branch, (b, t, c) -> (b, t, c)."""
    if self.mixer_norm is not None:
      with jax.named_scope("norm"):
        x = self.mixer_norm(x)
    return self.mixer(x)

  def __call__(self, x: jax.Array) -> jax.Array:
    if self.branches == "conv_only":
      return self.fusion(self.msc(x))
    if self.branches == "mamba_only":
      return self.fusion(self.mamba(x))
    low, high = ops.laplacian_split(x, kernel_size=self.lp_kernel, stride=self.lp_stride)
    return self.fusion(jnp.concatenate([self.msc(high), self.mamba(low)], axis=-1))


class FDEBlock(nnx.Module):
  """``x += FDE(norm(x)); x += MLP(norm(x))`` (the MLP if mlp_ratio > 0), (b, t, c) -> (b, t, c)."""

  def __init__(self, channels: int, config: FDIOConfig, *, rngs: nnx.Rngs):
    self.norm1 = make_norm(config.norm, channels, rngs=rngs)
    self.fde = FDE(channels, config, rngs=rngs)
    hidden = int(round(config.mlp_ratio * channels))
    self.norm2 = make_norm(config.norm, channels, rngs=rngs) if hidden else None
    self.mlp = Mlp(channels, hidden, rngs=rngs) if hidden else None

  def __call__(self, x: jax.Array) -> jax.Array:
    # "norm" scopes name the normalisation for profiles (benchmarks/profile_train_step.py).
    with jax.named_scope("norm"):
      h = self.norm1(x)
    x = x + self.fde(h)
    if self.mlp is not None:
      with jax.named_scope("norm"):
        h = self.norm2(x)
      x = x + self.mlp(h)
    return x


class FDIO(VelocityModel):
  """FDIO network: (b, t, 6) IMU window -> (b, 2) mean velocity (m/s).

  Input channels [gyro xyz (rad/s), acc xyz (m/s^2)] in the heading-agnostic frame, t = 200 at
  200 Hz; output in the same frame. See `FDIOConfig` for every architectural choice.
  """

  # Logged apart during training: a branch that stops learning shows as a vanishing norm.
  GRADIENT_GROUPS = {"conv_branch": ("msc",), "mamba_branch": ("mixer_norm", "mixer")}

  def __init__(self, config: FDIOConfig, *, rngs: nnx.Rngs):
    self.config = config
    w = config.widths
    self.stem = Conv1d(
      config.in_channels,
      w[0],
      config.stem_kernel,
      stride=config.stem_stride,
      use_bias=False,
      rngs=rngs,
    )
    self.stem_norm = make_norm(config.norm, w[0], rngs=rngs)
    self.downsamples = nnx.List(
      [
        nnx.Sequential(
          Conv1d(w[i - 1], w[i], config.downsample_kernel, stride=2, use_bias=False, rngs=rngs),
          make_norm(config.norm, w[i], rngs=rngs),
        )
        for i in range(1, len(w))
      ]
    )
    self.stages = nnx.List(
      [
        nnx.Sequential(*[FDEBlock(w[i], config, rngs=rngs) for _ in range(config.depths[i])])
        for i in range(len(w))
      ]
    )
    self.head_norm = make_norm(config.norm, w[-1], rngs=rngs)
    self.dropout = nnx.Dropout(config.dropout, rngs=rngs)
    self.head = nnx.Linear(w[-1], config.out_dim, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    self.check_windows(x, None, self.config.in_channels)
    h = self.stem(x)
    with jax.named_scope("norm"):
      h = self.stem_norm(h)
    h = jax.nn.gelu(h)
    for i, stage in enumerate(self.stages):
      if i > 0:
        conv, norm = self.downsamples[i - 1].layers
        h = conv(h)
        with jax.named_scope("norm"):
          h = norm(h)
      h = stage(h)
    with jax.named_scope("norm"):
      h = self.head_norm(h)
    h = jnp.mean(h, axis=1)  # global average pool over time
    return self.head(self.dropout(h)).astype(jnp.float32)


BRANCH_NAMES = choices_of(Branch)


def silence_branch(model: FDIO | CanonicalFrame, branch: Branch) -> FDIO | CanonicalFrame:
  """A copy of a (trained) FDIO-family model whose `branch` outputs zeros in every FDE block.

  The model may sit inside EqNIO's canonical frame (`CanonicalFrame`): its backbone's branch is
  silenced, the frame network is left as it is.

  "conv": MSC's pointwise conv (kernel and bias) is zeroed, so MSC(X_H) = 0; "mamba": the mixer's
  out_proj (no bias) is zeroed, so Mamba(X_L) = 0. The fusion conv then sees only the other branch,
  as if the silenced one had learned nothing. `model` is left unchanged. Used to measure how much
  each branch of a trained FDIO contributes (``fdio evaluate --silence-branch``).

  Raises:
    ConfigError: `branch` is not in `BRANCH_NAMES`, the model is not of the FDIO family, or it has
      no such branch (an ablation).
  """
  if branch not in BRANCH_NAMES:
    raise ConfigError(f"branch must be one of {BRANCH_NAMES}, got {branch!r}")
  quiet = nnx.clone(model)
  fdio = quiet.backbone if isinstance(quiet, CanonicalFrame) else quiet
  if not isinstance(fdio, FDIO):
    raise ConfigError(
      f"only FDIO-family models have branches to silence, got {type(fdio).__name__}"
    )
  layers = []
  for stage in fdio.stages:
    for block in stage.layers:
      part = block.fde.msc if branch == "conv" else block.fde.mixer
      if part is not None:
        layers.append(part.pointwise if branch == "conv" else part.out_proj)
  if not layers:
    raise ConfigError(f"this model ({fdio.config.branches}) has no {branch} branch")
  for layer in layers:
    layer.kernel[...] = jnp.zeros_like(layer.kernel[...])
    if layer.bias is not None:
      layer.bias[...] = jnp.zeros_like(layer.bias[...])
  return quiet

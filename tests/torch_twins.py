"""PyTorch twins of our models and kernels, for parity tests and side-by-side benchmarks.

Each twin is written in PyTorch from the semantics of the peer's public code (RoNIN's and the
mixer's in that code's layout and key names; FDIO's, which has no public code of ours to follow,
channels-last like our model: see the note above `_ConvCL`), so that a test can copy weights
across and compare outputs, and a benchmark can time the same maths eagerly in PyTorch.

- `ronin_resnet1d`: RoNIN's ResNet1D (Herath et al., ICRA 2020), with RoNIN's state-dict keys.
- `selective_scan`: Mamba's selective scan as a plain eager loop over time, float32 accumulation.
- `MambaVisionMixer`: the MambaVision mixer (Hatamizadeh & Kautz, 2024) forward, intended form or
  the public code's quirks; `copy_mixer_params` loads our JAX mixer's parameters into it.
- `fdio`: FDIO (and its ablations) from an `FDIOConfig`; `copy_fdio_params` loads a JAX FDIO's
  parameters and BatchNorm statistics into it.
- `randomize_norms`: random statistics and affine terms for every norm of a JAX model, so that a
  parity check sees a mix-up of mean / var / scale / bias.

RoNIN's weights go the other way, torch -> JAX, with `fdio_jax.models.torch_interop`
(`load_torch_state_dict(name, model, twin.state_dict())`).

torch is imported at the top of this module: only tests and benchmarks that need torch import it
(torch is the optional ``[torch]`` extra; nothing in the package imports this module).
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np
import torch
import torch.nn.functional as F
from flax import nnx
from torch import nn

from fdio_jax.models import mamba
from fdio_jax.models.fdio import FDIOConfig


class _BasicBlock1D(nn.Module):
  """RoNIN's BasicBlock1D: conv3-BN-ReLU-conv3-BN plus a (1x1 conv + BN when shapes change) skip."""

  def __init__(self, cin: int, cout: int, stride: int):
    super().__init__()
    self.conv1 = nn.Conv1d(cin, cout, 3, stride, 1, bias=False)
    self.bn1 = nn.BatchNorm1d(cout)
    self.conv2 = nn.Conv1d(cout, cout, 3, 1, 1, bias=False)
    self.bn2 = nn.BatchNorm1d(cout)
    self.downsample = None
    if stride != 1 or cin != cout:
      self.downsample = nn.Sequential(
        nn.Conv1d(cin, cout, 1, stride, bias=False), nn.BatchNorm1d(cout)
      )

  def forward(self, x: torch.Tensor) -> torch.Tensor:
    out = self.bn2(self.conv2(torch.relu(self.bn1(self.conv1(x)))))
    return torch.relu(out + (x if self.downsample is None else self.downsample(x)))


class _FCOutputModule(nn.Module):
  """RoNIN's head: 1x1 conv 512->128 + BN, channel-major flatten, FC 896-512-512-2 with dropout."""

  def __init__(self):
    super().__init__()
    self.transition = nn.Sequential(nn.Conv1d(512, 128, 1, bias=False), nn.BatchNorm1d(128))
    self.fc = nn.Sequential(
      nn.Linear(128 * 7, 512),
      nn.ReLU(),
      nn.Dropout(0.5),
      nn.Linear(512, 512),
      nn.ReLU(),
      nn.Dropout(0.5),
      nn.Linear(512, 2),
    )

  def forward(self, x: torch.Tensor) -> torch.Tensor:
    return self.fc(self.transition(x).flatten(1))


class _ResNet1D(nn.Module):
  """(b, 6, 200) channels-first IMU window -> (b, 2) velocity; RoNIN's module and key names."""

  def __init__(self):
    super().__init__()
    self.input_block = nn.Sequential(
      nn.Conv1d(6, 64, 7, 2, 3, bias=False), nn.BatchNorm1d(64), nn.ReLU(), nn.MaxPool1d(3, 2, 1)
    )
    groups, cin = [], 64
    for planes, stride in zip((64, 128, 256, 512), (1, 2, 2, 2)):
      groups.append(
        nn.Sequential(_BasicBlock1D(cin, planes, stride), _BasicBlock1D(planes, planes, 1))
      )
      cin = planes
    self.residual_groups = nn.Sequential(*groups)
    self.output_block = _FCOutputModule()

  def forward(self, x: torch.Tensor) -> torch.Tensor:
    return self.output_block(self.residual_groups(self.input_block(x)))


def ronin_resnet1d(seed: int = 0) -> nn.Module:
  """RoNIN's released ResNet1D (ResNet-18 layout, 4,634,882 parameters), in eval mode.

  Input (b, 6, 200) channels-first (gyro xyz rad/s, acc xyz m/s^2), output (b, 2) m/s. Its
  ``state_dict()`` has RoNIN's keys (``input_block.0.weight``, ``residual_groups.0.0.conv1.weight``,
  ``output_block.fc.6.bias``, ...), as `fdio_jax.models.import_torch_state_dict` expects.

  Weights are PyTorch's default init under ``torch.manual_seed(seed)``; every BatchNorm then gets
  random running statistics and affine terms (mean U(-0.5, 0.5), var U(0.5, 2), weight U(0.5, 1.5),
  bias U(-0.2, 0.2)) instead of the identity (0, 1, 1, 0), so that a parity check sees a mix-up of
  mean / var / scale / bias.
  """
  torch.manual_seed(seed)
  twin = _ResNet1D()
  randomize_batch_norms(twin)
  return twin.eval()


def randomize_batch_norms(module: nn.Module) -> None:
  """Gives every BatchNorm1d of `module`, in place, random running statistics and affine terms.

  They are drawn from torch's global generator (mean U(-0.5, 0.5), var U(0.5, 2), weight
  U(0.5, 1.5), bias U(-0.2, 0.2)) instead of the identity, so that a weight-import check sees any
  mix-up of them.
  """
  with torch.no_grad():
    for m in module.modules():
      if isinstance(m, nn.BatchNorm1d):
        m.running_mean.uniform_(-0.5, 0.5)
        m.running_var.uniform_(0.5, 2.0)
        m.weight.uniform_(0.5, 1.5)
        m.bias.uniform_(-0.2, 0.2)


def selective_scan(
  u: torch.Tensor,
  delta: torch.Tensor,
  A: torch.Tensor,
  B: torch.Tensor,
  C: torch.Tensor,
  D: torch.Tensor | None = None,
  *,
  z: torch.Tensor | None = None,
  delta_bias: torch.Tensor | None = None,
  delta_softplus: bool = False,
  return_last_state: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
  """Mamba's selective scan (``selective_scan_ref`` semantics), channels-last, an eager loop.

  The same contract and layout as `fdio_jax.ops.selective_scan`: ``delta += delta_bias``,
  ``delta = softplus(delta)`` (as asked); ``h[t] = exp(delta[t] A) h[t-1] + delta[t] B[t] u[t]``
  from ``h[-1] = 0``; ``y[t] = sum_n h[t] C[t] + D u[t]``, times ``silu(z[t])`` if `z` is given.
  Computes in float32 (as Mamba's reference), or in float64 for float64 inputs, so that its
  semantics can be checked against a float64 loop whatever the CPU's float32 kernels do; the
  recurrence is one step per Python iteration, the way an eager PyTorch reference runs it.

  Args:
    u, delta: (b, l, d); A: (d, n); B, C: (b, l, n); D: optional (d,); z: optional (b, l, d);
    delta_bias: optional (d,).

  Returns:
    y (b, l, d) in the dtype of `u`; with `return_last_state`, also h[l-1] (b, d, n) in the
    compute dtype (float32, or float64).
  """
  dtype = u.dtype
  compute = torch.promote_types(dtype, torch.float32)
  cast = lambda t: None if t is None else t.to(compute)
  u, delta, A, B, C, D, z = (cast(t) for t in (u, delta, A, B, C, D, z))
  if delta_bias is not None:
    delta = delta + cast(delta_bias)
  if delta_softplus:
    delta = F.softplus(delta)
  b, l, d = u.shape
  # As Mamba's selective_scan_ref: the discretised terms of every step are whole-tensor ops and
  # only the recurrence runs step by step; the read-out by C is then one contraction over all
  # steps. Per step that leaves one fused op, not seven: eager PyTorch pays its dispatch (and, on
  # a busy machine, a thread-pool barrier) per op, so this is the form a PyTorch user would write.
  dA = torch.exp(delta[..., None] * A)  # (b, l, d, n)
  dBu = (delta * u)[..., None] * B[:, :, None, :]  # (b, l, d, n)
  h = u.new_zeros((b, d, A.shape[1]))
  hs = []
  # unbind, not dA[:, t]: autograd's backward of each index would write a whole (b, l, d, n) zero
  # tensor per step (quadratic in l); unbind's backward stacks the step gradients once.
  for dA_t, dBu_t in zip(dA.unbind(1), dBu.unbind(1)):
    h = torch.addcmul(dBu_t, dA_t, h)  # dA[t] * h[t-1] + dBu[t]
    hs.append(h)
  # y[t] = sum_n h[t, n] C[t, n], elementwise: no matmul backend chooses the arithmetic.
  y = (torch.stack(hs, dim=1) * C[:, :, None, :]).sum(-1)
  if D is not None:
    y = y + D * u
  if z is not None:
    y = y * F.silu(z)
  y = y.to(dtype)
  return (y, h) if return_last_state else y


class MambaVisionMixer(nn.Module):
  """The MambaVision mixer forward in PyTorch, (b, l, d_model) -> (b, l, d_model).

  As the public MambaVision code lays it out: in_proj (no bias) to d_inner channels, split into
  x and z halves, each through its own depthwise Conv1d (kernel d_conv, "same" padding,
  channels-first) and SiLU; x_proj (no bias) gives dt (dt_rank), B and C (d_state each); dt_proj
  (with bias) lifts dt back to d_inner/2; y = selective scan of x with softplus step sizes,
  A = -exp(A_log) and skip D; out_proj (no bias) of concat[y, z].

  ``mambavision_quirks=False`` is the intended form: the dt bias is applied once (inside dt_proj)
  and the convs have biases. ``True`` reproduces the public code: the convs have no bias, and
  dt_proj's bias is also passed to the scan as its delta bias, so it is added twice. (The public
  code's third quirk, a model-wide init that overwrites the dt initialisation, only changes initial
  values: parameters come from our JAX mixer through `copy_mixer_params` either way.)
  """

  def __init__(
    self,
    d_model: int,
    *,
    d_state: int = 8,
    d_conv: int = 3,
    expand: int = 1,
    mambavision_quirks: bool = False,
  ):
    super().__init__()
    d_inner = expand * d_model
    half = d_inner // 2
    self.dt_rank = math.ceil(d_model / 16)
    self.d_state = d_state
    self.quirks = mambavision_quirks
    self.in_proj = nn.Linear(d_model, d_inner, bias=False)
    self.conv1d_x = nn.Conv1d(
      half, half, d_conv, padding="same", groups=half, bias=not mambavision_quirks
    )
    self.conv1d_z = nn.Conv1d(
      half, half, d_conv, padding="same", groups=half, bias=not mambavision_quirks
    )
    self.x_proj = nn.Linear(half, self.dt_rank + 2 * d_state, bias=False)
    self.dt_proj = nn.Linear(self.dt_rank, half, bias=True)
    self.A_log = nn.Parameter(
      torch.log(torch.arange(1, d_state + 1, dtype=torch.float32)).repeat(half, 1)
    )
    self.D = nn.Parameter(torch.ones(half))
    self.out_proj = nn.Linear(d_inner, d_model, bias=False)

  def forward(self, hidden_states: torch.Tensor) -> torch.Tensor:
    # (b, d_inner, l): PyTorch's convs are channels-first.
    xz = self.in_proj(hidden_states).transpose(1, 2)
    x, z = xz.chunk(2, dim=1)
    x = F.silu(self.conv1d_x(x)).transpose(1, 2)  # back to (b, l, d_inner/2)
    z = F.silu(self.conv1d_z(z)).transpose(1, 2)
    dt, B, C = torch.split(self.x_proj(x), [self.dt_rank, self.d_state, self.d_state], dim=-1)
    dt = self.dt_proj(dt)
    A = -torch.exp(self.A_log.float())
    delta_bias = self.dt_proj.bias if self.quirks else None
    y = selective_scan(x, dt, A, B, C, self.D, delta_bias=delta_bias, delta_softplus=True)
    return self.out_proj(torch.cat([y, z], dim=-1))


class _Copier:
  """Copies JAX arrays, by dotted state path, into the tensors of a torch twin, checking both ends.

  Every JAX variable but RNG state (params, BatchNorm statistics) must be taken exactly once, and
  every torch parameter and buffer (bar BatchNorm's ``num_batches_tracked``) written exactly once;
  `finish` raises naming whatever was left over.
  """

  def __init__(self, source: nnx.Module, twin: nn.Module):
    flat = nnx.to_flat_state(nnx.state(source, nnx.Not(nnx.RngState)))
    self._arrays = {".".join(map(str, path)): np.asarray(v[...]) for path, v in flat}
    self._taken: set[str] = set()
    self._names = {id(t): n for n, t in [*twin.named_parameters(), *twin.named_buffers()]}
    self._written: set[str] = set()

  def put(self, target: torch.Tensor | None, path: str, layout=lambda a: a) -> None:
    """Writes ``layout(array at JAX path)`` into `target`; both absent (no bias) is fine."""
    name = "(none)" if target is None else self._names.get(id(target), "(not in the twin)")
    value = self._arrays.get(path)
    if (target is None) != (value is None):
      have, lack = ("torch", "JAX") if value is None else ("JAX", "torch")
      raise ValueError(
        f"JAX {path} / torch {name}: the {have} model has it and the {lack} model "
        "not (different configs? mambavision_quirks differ?)"
      )
    if target is None:
      return
    if path in self._taken or name in self._written:
      raise ValueError(f"JAX {path} / torch {name}: copied twice")
    value = torch.from_numpy(np.array(layout(value), np.float32))  # a writable copy
    if tuple(target.shape) != tuple(value.shape):
      raise ValueError(
        f"JAX {path} / torch {name}: twin shape {tuple(target.shape)}, "
        f"JAX gives {tuple(value.shape)}"
      )
    with torch.no_grad():
      target.copy_(value)
    self._taken.add(path)
    self._written.add(name)

  def linear(self, layer: nn.Linear, path: str) -> None:
    """nnx.Linear kernel (in, out) -> weight (out, in); bias unchanged."""
    self.put(layer.weight, f"{path}.kernel", lambda a: a.T)
    self.put(layer.bias, f"{path}.bias")

  def conv(self, conv: nn.Conv1d, path: str) -> None:
    """nnx.Conv kernel (k, in/groups, out) -> Conv1d weight (out, in/groups, k); bias unchanged."""
    self.put(conv.weight, f"{path}.kernel", lambda a: np.transpose(a, (2, 1, 0)))
    self.put(conv.bias, f"{path}.bias")

  def depthwise(self, conv: nn.Conv1d, path: str) -> None:
    """Our DepthwiseConv1d kernel (k, c) -> Conv1d(groups=c) weight (c, 1, k); bias unchanged."""
    self.put(conv.weight, f"{path}.kernel", lambda a: a.T[:, None, :])
    self.put(conv.bias, f"{path}.bias")

  def norm(self, norm: nn.Module, path: str) -> None:
    """BatchNorm scale / bias / mean / var -> weight / bias / running_mean / running_var.

    LayerNorm scale / bias -> weight / bias.
    """
    self.put(norm.weight, f"{path}.scale")
    self.put(norm.bias, f"{path}.bias")
    if isinstance(norm, nn.BatchNorm1d):
      self.put(norm.running_mean, f"{path}.mean")
      self.put(norm.running_var, f"{path}.var")

  def mixer(self, twin: MambaVisionMixer, prefix: str) -> None:
    for name in ("in_proj", "x_proj", "dt_proj", "out_proj"):
      self.linear(getattr(twin, name), f"{prefix}{name}")
    self.depthwise(twin.conv1d_x, f"{prefix}conv_x")
    self.depthwise(twin.conv1d_z, f"{prefix}conv_z")
    self.put(twin.A_log, f"{prefix}A_log")
    self.put(twin.D, f"{prefix}D")

  def finish(self) -> None:
    untaken = sorted(set(self._arrays) - self._taken)
    if untaken:
      raise ValueError(f"JAX variables with no place in the twin: {untaken}")
    unwritten = sorted(
      n for n in set(self._names.values()) - self._written if not n.endswith("num_batches_tracked")
    )
    if unwritten:
      raise ValueError(f"twin tensors that no JAX variable filled: {unwritten}")


def copy_mixer_params(source: mamba.MambaVisionMixer, twin: MambaVisionMixer) -> MambaVisionMixer:
  """Copies every parameter of our JAX mixer `source` into `twin` (in place) and returns `twin`.

  Layouts: nnx.Linear kernel (in, out) -> weight (out, in); depthwise kernel (k, c) -> Conv1d
  weight (c, 1, k); biases, A_log (d_inner/2, d_state) and D unchanged.

  Raises:
    ValueError: a shape differs, or one side has conv biases and the other not (the two were built
      with different sizes or a different `mambavision_quirks`), or a parameter of either side is
      left without a counterpart.
  """
  copier = _Copier(source, twin)
  copier.mixer(twin, "")
  copier.finish()
  return twin


# --- FDIO ------------------------------------------------------------------------------------
#
# The twin runs channels-last, (b, t, c), like the JAX model. Most of FDIO's work is matmuls
# (the mixer's projections, the channel MLP, MSC's pointwise and the fusion conv), and on this
# CPU an nn.Linear on a contiguous channels-last tensor measured 2-3x faster than the same maths
# as a 1x1 Conv1d on channels-first; BatchNorm needs no transpose either (it normalises a
# (b*t, c) view). Only the k > 1 convs (stem, downsampling, MSC's depthwise bank, the mixer's
# depthwise convs) and the pyramid's average pool transpose to PyTorch's channels-first around
# themselves.


class _ConvCL(nn.Conv1d):
  """Conv1d on channels-last (b, t, c_in) -> (b, t', c_out), symmetric (k - 1) // 2 zero padding.

  It is our `layers.Conv1d`. A dense pointwise stride-1 conv runs as a matmul, with no transposes.
  """

  def __init__(self, cin: int, cout: int, kernel_size: int, *, stride: int = 1, bias: bool = True):
    super().__init__(cin, cout, kernel_size, stride, (kernel_size - 1) // 2, bias=bias)

  def forward(self, x: torch.Tensor) -> torch.Tensor:
    if self.kernel_size == (1,) and self.stride == (1,):
      return F.linear(x, self.weight[:, :, 0], self.bias)
    return super().forward(x.transpose(1, 2)).transpose(1, 2)


class _BatchNormCL(nn.BatchNorm1d):
  """BatchNorm1d over (b, t) per channel of a channels-last (b, t, c) tensor, as a (b*t, c) batch.

  The same statistics, running averages and unbiased running variance as on (b, c, t).
  """

  def forward(self, x: torch.Tensor) -> torch.Tensor:
    return super().forward(x.reshape(-1, x.shape[-1])).view(x.shape)


def _make_norm(kind: str, channels: int) -> nn.Module:
  """Our `layers.make_norm`: 'batch' (eps 1e-5, momentum 0.1) or 'layer' (over c, eps 1e-5)."""
  if kind == "batch":
    return _BatchNormCL(channels, eps=1e-5, momentum=0.1)
  if kind == "layer":
    return nn.LayerNorm(channels, eps=1e-5)
  raise ValueError(f"norm must be 'batch' or 'layer', got {kind!r}")


def _laplacian_split(
  x: torch.Tensor, kernel_size: int, stride: int
) -> tuple[torch.Tensor, torch.Tensor]:
  """(low, high) of channels-last (b, t, c), ``low + high == x``, as `fdio_jax.ops.laplacian_split`.

  The paper's code is a Conv1d(k, stride, padding=(k-1)//2, groups=c) of fixed weights 1/k, i.e.
  an average pool that counts the zero padding: output i averages x[stride*i - (k-1)//2 ..
  stride*i + (k-1)//2], ceil(t / stride) outputs for odd k; nearest upsampling back to t.
  """
  if kernel_size % 2 != 1:
    raise ValueError(f"kernel_size must be odd (centred window), got {kernel_size}")
  t = x.shape[1]
  xt = x.transpose(1, 2)  # (b, c, t): the pool and MSC's convs below are channels-first
  low = F.avg_pool1d(xt, kernel_size, stride, (kernel_size - 1) // 2, count_include_pad=True)
  low = low.repeat_interleave(stride, dim=-1)[..., :t]
  # high is computed channels-first, so that MSC's transpose back is a contiguous view.
  return low.transpose(1, 2), (xt - low).transpose(1, 2)


class _MultiScaleConv(nn.Module):
  """MSC: depthwise convs (k = 1, 3, 7) -> concat -> squeeze-excitation -> pointwise, (b, t, c)."""

  def __init__(self, channels: int, kernels: tuple[int, ...], se_reduction: int):
    super().__init__()
    self.convs = nn.ModuleList(
      [nn.Conv1d(channels, channels, k, padding="same", groups=channels) for k in kernels]
    )
    total = channels * len(kernels)
    hidden = max(total // se_reduction, 1)
    self.se_reduce = nn.Linear(total, hidden)
    self.se_expand = nn.Linear(hidden, total)
    self.pointwise = nn.Linear(total, channels)

  def forward(self, x: torch.Tensor) -> torch.Tensor:
    # One transpose for the whole bank; padding="same" pads ((k-1)//2, k//2) as ours does.
    xt = x.transpose(1, 2)
    y = torch.cat([conv(xt) for conv in self.convs], dim=1)  # (b, c * len(kernels), t)
    gate = torch.sigmoid(self.se_expand(torch.relu(self.se_reduce(y.mean(dim=-1)))))
    return self.pointwise((y * gate[:, :, None]).transpose(1, 2))


class _FDE(nn.Module):
  """Conv(Concat[MSC(X_H), Mamba(X_L)]), or one branch on the raw input for the ablations."""

  def __init__(self, channels: int, config: FDIOConfig):
    super().__init__()
    self.branches = config.branches
    self.lp_kernel, self.lp_stride = config.lp_kernel, config.lp_stride
    self.msc = (
      _MultiScaleConv(channels, config.msc_kernels, config.se_reduction)
      if config.branches != "mamba_only"
      else None
    )
    self.mixer = (
      MambaVisionMixer(
        channels,
        d_state=config.d_state,
        d_conv=config.d_conv,
        expand=config.expand,
        mambavision_quirks=config.mambavision_quirks,
      )
      if config.branches != "conv_only"
      else None
    )
    self.mixer_norm = (
      _make_norm("layer", channels)
      if self.mixer is not None and config.mixer_norm == "layer"
      else None
    )
    fused_in = channels * (2 if config.branches == "both" else 1)
    self.fusion = _ConvCL(fused_in, channels, config.fusion_kernel)

  def mamba(self, x: torch.Tensor) -> torch.Tensor:
    return self.mixer(x if self.mixer_norm is None else self.mixer_norm(x))

  def forward(self, x: torch.Tensor) -> torch.Tensor:
    if self.branches == "conv_only":
      return self.fusion(self.msc(x))
    if self.branches == "mamba_only":
      return self.fusion(self.mamba(x))
    low, high = _laplacian_split(x, self.lp_kernel, self.lp_stride)
    return self.fusion(torch.cat([self.msc(high), self.mamba(low)], dim=-1))


class _Mlp(nn.Module):
  def __init__(self, channels: int, hidden: int):
    super().__init__()
    self.fc1 = nn.Linear(channels, hidden)
    self.fc2 = nn.Linear(hidden, channels)

  def forward(self, x: torch.Tensor) -> torch.Tensor:
    # jax.nn.gelu's default is the tanh approximation.
    return self.fc2(F.gelu(self.fc1(x), approximate="tanh"))


class _FDEBlock(nn.Module):
  """``x += FDE(norm1(x)); x += MLP(norm2(x))`` (the MLP where mlp_ratio > 0)."""

  def __init__(self, channels: int, config: FDIOConfig):
    super().__init__()
    self.norm1 = _make_norm(config.norm, channels)
    self.fde = _FDE(channels, config)
    hidden = int(round(config.mlp_ratio * channels))
    self.norm2 = _make_norm(config.norm, channels) if hidden else None
    self.mlp = _Mlp(channels, hidden) if hidden else None

  def forward(self, x: torch.Tensor) -> torch.Tensor:
    x = x + self.fde(self.norm1(x))
    if self.mlp is not None:
      x = x + self.mlp(self.norm2(x))
    return x


class _FDIO(nn.Module):
  """(b, t, 6) channels-last IMU window -> (b, 2) mean velocity (m/s), as our JAX `FDIO`."""

  def __init__(self, config: FDIOConfig):
    super().__init__()
    self.config = config
    w = config.widths
    self.stem = _ConvCL(
      config.in_channels, w[0], config.stem_kernel, stride=config.stem_stride, bias=False
    )
    self.stem_norm = _make_norm(config.norm, w[0])
    self.downsamples = nn.ModuleList(
      [
        nn.Sequential(
          _ConvCL(w[i - 1], w[i], config.downsample_kernel, stride=2, bias=False),
          _make_norm(config.norm, w[i]),
        )
        for i in range(1, len(w))
      ]
    )
    self.stages = nn.ModuleList(
      [
        nn.Sequential(*[_FDEBlock(w[i], config) for _ in range(config.depths[i])])
        for i in range(len(w))
      ]
    )
    self.head_norm = _make_norm(config.norm, w[-1])
    self.dropout = nn.Dropout(config.dropout)
    self.head = nn.Linear(w[-1], config.out_dim)

  def forward(self, x: torch.Tensor) -> torch.Tensor:
    if x.ndim != 3 or x.shape[-1] != self.config.in_channels:
      raise ValueError(
        f"FDIO twin expects (b, t, {self.config.in_channels}) windows, got {tuple(x.shape)}"
      )
    h = F.gelu(self.stem_norm(self.stem(x)), approximate="tanh")
    for i, stage in enumerate(self.stages):
      if i > 0:
        h = self.downsamples[i - 1](h)
      h = stage(h)
    h = self.head_norm(h).mean(dim=1)  # global average pool over time
    return self.head(self.dropout(h))


def fdio(config: FDIOConfig | None = None) -> nn.Module:
  """FDIO's PyTorch twin, built from the same `FDIOConfig` as the JAX model (default: the paper's).

  Input (b, t, 6) channels-last, like the JAX model (gyro xyz rad/s, acc xyz m/s^2, heading-
  agnostic frame, t = 200 at 200 Hz); output (b, 2) m/s. Every option of the config that changes
  the maths is honoured (widths, depths, branches, norm, mixer_norm, kernels, strides, mlp_ratio,
  d_state, d_conv, expand, dropout, mambavision_quirks); the scan options (scan_impl, scan_chunk,
  scan_unroll) only choose how the JAX side computes the same scan, here always the eager loop of
  `selective_scan`. Module names follow the JAX model's attributes (``stem``, ``stages.0.0.fde.
  mixer.in_proj``, ...). Weights are PyTorch's default init: fill them from a JAX model with
  `copy_fdio_params`. Returned in train mode, as a fresh PyTorch module is.
  """
  return _FDIO(FDIOConfig() if config is None else config)


# Fields of FDIOConfig that choose how the JAX side computes, not what.
_FDIO_HOW_FIELDS = ("scan_impl", "scan_chunk", "scan_unroll")


def copy_fdio_params(source: nnx.Module, twin: nn.Module) -> nn.Module:
  """Copies every parameter and BatchNorm statistic of a JAX FDIO `source` into `twin` (in place).

  `twin` is a `fdio(config)`; `source` a `fdio_jax.models.fdio.FDIO` (``build_model("fdio", ...)``
  or an ablation). Layouts: nnx.Conv kernel (k, in, out) -> Conv1d weight (out, in, k); our
  depthwise kernel (k, c) -> (c, 1, k); nnx.Linear kernel (in, out) -> weight (out, in);
  BatchNorm scale / bias / mean / var -> weight / bias / running_mean / running_var.

  Returns:
    `twin` (its train/eval mode unchanged).

  Raises:
    ValueError: the two configs differ in a field that changes the maths, a shape differs, a layer
      has a bias on one side only, a JAX variable has no place in the twin, or a twin tensor is
      left unfilled.
  """
  mine = {
    f.name: getattr(twin.config, f.name)
    for f in dataclasses.fields(twin.config)
    if f.name not in _FDIO_HOW_FIELDS
  }
  theirs = {name: getattr(source.config, name, None) for name in mine}
  if mine != theirs:
    diff = {k: (theirs[k], mine[k]) for k in mine if mine[k] != theirs[k]}
    raise ValueError(f"JAX model and twin built from different configs, (JAX, twin): {diff}")
  c = _Copier(source, twin)
  c.conv(twin.stem, "stem.conv")
  c.norm(twin.stem_norm, "stem_norm")
  for i, (conv, norm) in enumerate(twin.downsamples):
    c.conv(conv, f"downsamples.{i}.layers.0.conv")
    c.norm(norm, f"downsamples.{i}.layers.1")
  for i, stage in enumerate(twin.stages):
    for j, block in enumerate(stage):
      path = f"stages.{i}.layers.{j}"
      c.norm(block.norm1, f"{path}.norm1")
      fde = block.fde
      if fde.msc is not None:
        for k, conv in enumerate(fde.msc.convs):
          c.depthwise(conv, f"{path}.fde.msc.convs.{k}")
        for name in ("se_reduce", "se_expand", "pointwise"):
          c.linear(getattr(fde.msc, name), f"{path}.fde.msc.{name}")
      if fde.mixer is not None:
        c.mixer(fde.mixer, f"{path}.fde.mixer.")
      if fde.mixer_norm is not None:
        c.norm(fde.mixer_norm, f"{path}.fde.mixer_norm")
      c.conv(fde.fusion, f"{path}.fde.fusion.conv")
      if block.mlp is not None:
        c.norm(block.norm2, f"{path}.norm2")
        c.linear(block.mlp.fc1, f"{path}.mlp.fc1")
        c.linear(block.mlp.fc2, f"{path}.mlp.fc2")
  c.norm(twin.head_norm, "head_norm")
  c.linear(twin.head, "head")
  c.finish()
  return twin


def randomize_norms(model: nnx.Module, seed: int = 0) -> nnx.Module:
  """Gives every norm of a JAX `model` random statistics and affine terms, in place; returns it.

  BatchNorm: mean U(-0.5, 0.5), var U(0.5, 2), scale U(0.5, 1.5), bias U(-0.2, 0.2) (the ranges
  `ronin_resnet1d` uses); LayerNorm: scale and bias as BatchNorm's. Fresh norms hold the identity
  (0, 1, 1, 0), under which an eval-mode parity check cannot see mean / var / scale / bias mixed
  up.
  """
  rng = np.random.default_rng(seed)

  def uniform(var: nnx.Variable, lo: float, hi: float) -> None:
    var[...] = jnp.asarray(rng.uniform(lo, hi, var[...].shape), jnp.float32)

  for _, node in nnx.iter_graph(model):
    if isinstance(node, (nnx.BatchNorm, nnx.LayerNorm)):
      uniform(node.scale, 0.5, 1.5)
      uniform(node.bias, -0.2, 0.2)
    if isinstance(node, nnx.BatchNorm):
      uniform(node.mean, -0.5, 0.5)
      uniform(node.var, 0.5, 2.0)
  return model

"""PyTorch twins of our models and kernels, for parity tests and side-by-side benchmarks.

Each twin is written in PyTorch from the semantics of the peer's public code (same layout as that
code: channels-first convs, PyTorch key names), so that a test can copy weights across and compare
outputs, and a benchmark can time the same maths eagerly in PyTorch.

- `ronin_resnet1d`: RoNIN's ResNet1D (Herath et al., ICRA 2020), with RoNIN's state-dict keys.
- `selective_scan`: Mamba's selective scan as a plain eager loop over time, float32 accumulation.
- `MambaVisionMixer`: the MambaVision mixer (Hatamizadeh & Kautz, 2024) forward, intended form or
  the public code's quirks; `copy_mixer_params` loads our JAX mixer's parameters into it.

torch is imported at the top of this module: only tests and benchmarks that need torch import it
(torch is the optional ``[torch]`` extra; nothing in the package imports this module).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from fdio_jax.models import mamba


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
      self.downsample = nn.Sequential(nn.Conv1d(cin, cout, 1, stride, bias=False),
                                      nn.BatchNorm1d(cout))

  def forward(self, x: torch.Tensor) -> torch.Tensor:
    out = self.bn2(self.conv2(torch.relu(self.bn1(self.conv1(x)))))
    return torch.relu(out + (x if self.downsample is None else self.downsample(x)))


class _FCOutputModule(nn.Module):
  """RoNIN's head: 1x1 conv 512->128 + BN, channel-major flatten, FC 896-512-512-2 with dropout."""

  def __init__(self):
    super().__init__()
    self.transition = nn.Sequential(nn.Conv1d(512, 128, 1, bias=False), nn.BatchNorm1d(128))
    self.fc = nn.Sequential(nn.Linear(128 * 7, 512), nn.ReLU(), nn.Dropout(0.5),
                            nn.Linear(512, 512), nn.ReLU(), nn.Dropout(0.5), nn.Linear(512, 2))

  def forward(self, x: torch.Tensor) -> torch.Tensor:
    return self.fc(self.transition(x).flatten(1))


class _ResNet1D(nn.Module):
  """(b, 6, 200) channels-first IMU window -> (b, 2) velocity; RoNIN's module and key names."""

  def __init__(self):
    super().__init__()
    self.input_block = nn.Sequential(nn.Conv1d(6, 64, 7, 2, 3, bias=False), nn.BatchNorm1d(64),
                                     nn.ReLU(), nn.MaxPool1d(3, 2, 1))
    groups, cin = [], 64
    for planes, stride in zip((64, 128, 256, 512), (1, 2, 2, 2)):
      groups.append(nn.Sequential(_BasicBlock1D(cin, planes, stride),
                                  _BasicBlock1D(planes, planes, 1)))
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
  with torch.no_grad():
    for m in twin.modules():
      if isinstance(m, nn.BatchNorm1d):
        m.running_mean.uniform_(-0.5, 0.5)
        m.running_var.uniform_(0.5, 2.0)
        m.weight.uniform_(0.5, 1.5)
        m.bias.uniform_(-0.2, 0.2)
  return twin.eval()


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
  Accumulates in float32 whatever the input dtype; one step per Python iteration, the way an
  eager PyTorch reference runs it.

  Args:
    u, delta: (b, l, d); A: (d, n); B, C: (b, l, n); D: optional (d,); z: optional (b, l, d);
    delta_bias: optional (d,).

  Returns:
    y (b, l, d) in the dtype of `u`; with `return_last_state`, also h[l-1] (b, d, n) float32.
  """
  f32 = lambda t: None if t is None else t.float()
  dtype = u.dtype
  u, delta, A, B, C, D, z = (f32(t) for t in (u, delta, A, B, C, D, z))
  if delta_bias is not None:
    delta = delta + delta_bias.float()
  if delta_softplus:
    delta = F.softplus(delta)
  b, l, d = u.shape
  h = u.new_zeros((b, d, A.shape[1]))
  ys = []
  for t in range(l):
    dBu = (delta[:, t] * u[:, t])[:, :, None] * B[:, t, None, :]
    h = torch.exp(delta[:, t, :, None] * A) * h + dBu
    ys.append(torch.einsum("bdn,bn->bd", h, C[:, t]))
  y = torch.stack(ys, dim=1)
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

  def __init__(self, d_model: int, *, d_state: int = 8, d_conv: int = 3, expand: int = 1,
               mambavision_quirks: bool = False):
    super().__init__()
    d_inner = expand * d_model
    half = d_inner // 2
    self.dt_rank = math.ceil(d_model / 16)
    self.d_state = d_state
    self.quirks = mambavision_quirks
    self.in_proj = nn.Linear(d_model, d_inner, bias=False)
    self.conv1d_x = nn.Conv1d(half, half, d_conv, padding="same", groups=half,
                              bias=not mambavision_quirks)
    self.conv1d_z = nn.Conv1d(half, half, d_conv, padding="same", groups=half,
                              bias=not mambavision_quirks)
    self.x_proj = nn.Linear(half, self.dt_rank + 2 * d_state, bias=False)
    self.dt_proj = nn.Linear(self.dt_rank, half, bias=True)
    self.A_log = nn.Parameter(torch.log(torch.arange(1, d_state + 1, dtype=torch.float32)
                                        ).repeat(half, 1))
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


def copy_mixer_params(source: mamba.MambaVisionMixer, twin: MambaVisionMixer) -> MambaVisionMixer:
  """Copies every parameter of our JAX mixer `source` into `twin` (in place) and returns `twin`.

  Layouts: nnx.Linear kernel (in, out) -> weight (out, in); depthwise kernel (k, c) -> Conv1d
  weight (c, 1, k); biases, A_log (d_inner/2, d_state) and D unchanged.

  Raises:
    ValueError: a shape differs, or one side has conv biases and the other not (the two were built
      with different sizes or a different `mambavision_quirks`).
  """

  def put(target: torch.Tensor | None, value, name: str) -> None:
    if (target is None) != (value is None):
      raise ValueError(f"{name}: one mixer has it and the other not (mambavision_quirks differ?)")
    if target is None:
      return
    value = torch.from_numpy(np.array(value, np.float32))
    if tuple(target.shape) != tuple(value.shape):
      raise ValueError(f"{name}: twin shape {tuple(target.shape)}, "
                       f"JAX mixer gives {tuple(value.shape)}")
    target.copy_(value)

  array = lambda p: None if p is None else np.asarray(p[...])
  with torch.no_grad():
    for name in ("in_proj", "x_proj", "dt_proj", "out_proj"):
      linear, layer = getattr(source, name), getattr(twin, name)
      put(layer.weight, array(linear.kernel).T, f"{name}.weight")
      put(layer.bias, array(linear.bias), f"{name}.bias")
    for name, conv in (("conv_x", twin.conv1d_x), ("conv_z", twin.conv1d_z)):
      depthwise = getattr(source, name)
      put(conv.weight, array(depthwise.kernel).T[:, None, :], f"{name}.weight")
      put(conv.bias, array(depthwise.bias), f"{name}.bias")
    put(twin.A_log, array(source.A_log), "A_log")
    put(twin.D, array(source.D), "D")
  return twin

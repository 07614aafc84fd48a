"""EqNIO's canonical frame around any model of the zoo (``--config.model.frame=canonical``).

Source: R. K. Jayanth, Y. Xu, D. Gehrig, Z. Wang, E. Chatzipantazis, K. Daniilidis, "EqNIO:
Subequivariant Neural Inertial Odometry", ICLR 2025 (arXiv 2408.06321); public code
RoyinaJayanth/EqNIO, ``RONIN/source/model_resnet1d_eq_frame_o2.py`` (``Eq_Motion_Model_o2``, the
frame network) and ``RONIN/source/ronin_resnet.py`` (``preprocess_eq_o2_frame``, and the
``resnet18_eq_frame_o2`` sizes used below as defaults). The maths (the group action on a window,
the frame's inputs, Gram-Schmidt) is in `fdio_jax.ops.o2`; docs/canonical_frame.md explains it.

What it computes, for windows x (b, t, 6) in the heading-agnostic frame:
  F = frame_net(x)                 (b, 2, 2), an O(2) frame, equivariant: F(Q x) = Q F(x)
  x_c = transform_window(x, F^T)   the window in F's coordinates: invariant, x_c(Q x) = x_c(x)
  v = F backbone(x_c)              (b, 2) m/s, equivariant: v(Q x) = Q v(x)
for every Q in O(2) (rotations about gravity and reflections in vertical planes). The backbone is
any model of the zoo, built from the same config and unchanged.

The frame network (EqNIO's O(2) model for RoNIN; widths c = ``frame_width``, default 64):
  per sample: 3 vectors (b, t, 2, 3) and 9 invariant scalars (b, t, 9) (`frame_features`)
  vector and scalar Linear (no bias) -> c, gated nonlinearity
  ``frame_depth`` x [replicate-padded conv over time, kernel ``frame_kernel`` (default 32; the
    same weights on both components of a vector), gated nonlinearity, vector layer norm, scalar
    layer norm]
  mean over time; vector and scalar Linear c -> c, gated nonlinearity to vectors only,
  vector Linear c -> c, vector layer norm, vector Linear c -> 2; Gram-Schmidt -> F.
Every vector operation mixes channels with real weights or scales whole vectors by invariant
gates, so it commutes with O(2). Gated nonlinearity (EqNIO's ``NonLinearity``): the vector norms
and the scalars go through Linear (no bias), ReLU and a layer norm; the first c outputs scale the
unit vectors, the rest are the new scalars. Layer norms have a scale and no offset, as EqNIO's.
Initialisation PyTorch's defaults, as the source (it sets none). 595,584 trainable parameters at
the defaults, on top of the backbone's.

Training objective: the backbone's own, evaluated in the canonical frame on the target rotated
into it (F^T target). For MSE that is the world-frame MSE (F is orthogonal); for a Gaussian NLL
with a diagonal covariance in the canonical frame (TLIO, RNIN-VIO) it is the world-frame NLL of
the rotated covariance F diag(sigma^2) F^T, which is how EqNIO trains TLIO; for DeepILS's MAE term
it is the MAE of the canonical components. Gradients reach the frame network through x_c, the
rotated target and the rotation back.

Choices where the source is silent or not followed:
- The inputs v1, v2 made from the gyro are scaled to |w_xy|, not |w| (`frame_features`), so the
  frame is equivariant for every input, windows with a vertical rotation axis included.
- Gram-Schmidt's second axis is written as sign(v1 x v2) R90 u1, equal to the source's wherever
  that is defined, and an exact O(2) frame however close the two vectors are
  (`orthonormal_frame`).
- The backbone sees the canonical window directly (gyro rotated as a pseudovector); the source
  rebuilds the gyro from v1 and v2 by a cross product, which gives the same vector, and feeds
  [acc, gyro]: here the channel order is every model's [gyro, acc].
- A window whose horizontal acceleration and gyro are exactly zero has no direction: F is then
  degenerate (zero first column), x_c loses its (zero) horizontal components and the output is 0.
- The data's random yaw augmentation still runs when configured; under the frame it changes the
  prediction only by float rounding (EqNIO trains its frame models without it).
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp
from flax import nnx

from fdio_jax.array_types import ImuWindows, PlanarFrames, Velocities
from fdio_jax.models.base import ModelConfig, Objective, VelocityModel, has_sigma
from fdio_jax.models.torch_style import NORM_EPSILON, conv1d, torch_default_kernel_init
from fdio_jax.ops.o2 import (
  FRAME_SCALARS,
  FRAME_VECTORS,
  frame_features,
  orthonormal_frame,
  rotate_vectors,
  safe_norm,
  transform_window,
)


def _linear(c_in: int, c_out: int, rngs: nnx.Rngs) -> nnx.Linear:
  """PyTorch's ``nn.Linear(c_in, c_out, bias=False)`` on the last axis.

  On vector features (..., 2, c) it mixes channels with the same weights for both components:
  O(2)-equivariant.
  """
  return nnx.Linear(c_in, c_out, use_bias=False, kernel_init=torch_default_kernel_init, rngs=rngs)


def _scale_norm(channels: int, rngs: nnx.Rngs) -> nnx.LayerNorm:
  """EqNIO's LayerNorm: a learned scale, no offset, PyTorch's epsilon."""
  return nnx.LayerNorm(channels, epsilon=NORM_EPSILON, use_bias=False, rngs=rngs)


class GatedNonlinearity(nnx.Module):
  """EqNIO's ``NonLinearity``: invariant gates scale the unit vectors and give the new scalars.

  Vectors (..., 2, c) and scalars (..., s_in) -> vectors (..., 2, c) and scalars (..., s_out).
  Invariant gates [|v|, s] -> Linear -> ReLU -> LayerNorm scale the unit vectors; the remaining
  outputs are the new scalars (none when s_out = 0).
  """

  def __init__(self, vectors: int, scalars_in: int, scalars_out: int, *, rngs: nnx.Rngs):
    self.vectors = vectors
    self.linear = _linear(vectors + scalars_in, vectors + scalars_out, rngs)
    self.norm = _scale_norm(vectors + scalars_out, rngs)

  def __call__(self, v: jax.Array, s: jax.Array) -> tuple[jax.Array, jax.Array]:
    norms = safe_norm(v, axis=-2)
    x = self.norm(jax.nn.relu(self.linear(jnp.concatenate([norms, s], axis=-1))))
    gate = x[..., : self.vectors]
    return gate[..., None, :] * v / norms[..., None, :], x[..., self.vectors :]


class VectorLayerNorm(nnx.Module):
  """EqNIO's ``VNLayerNorm``: each unit vector scaled by the layer norm of the vector norms.

  (..., 2, c) -> (..., 2, c); the layer norm is over channels.
  """

  def __init__(self, channels: int, *, rngs: nnx.Rngs):
    self.norm = _scale_norm(channels, rngs)

  def __call__(self, v: jax.Array) -> jax.Array:
    norms = safe_norm(v, axis=-2)
    return v / norms[..., None, :] * self.norm(norms)[..., None, :]


class ReplicateConv(nnx.Module):
  """Conv over time with PyTorch's ``padding="same", padding_mode="replicate"``, no bias.

  (..., t, c_in) -> (..., t, c_out), edge samples repeated ((k - 1) // 2 before, k // 2 after).
  """

  def __init__(self, c_in: int, c_out: int, kernel_size: int, *, rngs: nnx.Rngs):
    self.pad = ((kernel_size - 1) // 2, kernel_size // 2)
    self.conv = conv1d(c_in, c_out, kernel_size, padding=0, rngs=rngs)

  def __call__(self, x: jax.Array) -> jax.Array:
    widths = [(0, 0)] * (x.ndim - 2) + [self.pad, (0, 0)]
    return self.conv(jnp.pad(x, widths, mode="edge"))


class FrameBlock(nnx.Module):
  """One conv block of the frame network: vectors (b, t, 2, c), scalars (b, t, c) -> same."""

  def __init__(self, width: int, kernel_size: int, *, rngs: nnx.Rngs):
    self.vector_conv = ReplicateConv(width, width, kernel_size, rngs=rngs)
    self.scalar_conv = ReplicateConv(width, width, kernel_size, rngs=rngs)
    self.gate = GatedNonlinearity(width, width, width, rngs=rngs)
    self.vector_norm = VectorLayerNorm(width, rngs=rngs)
    self.scalar_norm = _scale_norm(width, rngs)

  def __call__(self, v: jax.Array, s: jax.Array) -> tuple[jax.Array, jax.Array]:
    # Time is axis -3 of the vectors: the components go to a batch axis for the conv, so both
    # components of a vector are filtered by the same weights.
    v = jnp.swapaxes(self.vector_conv(jnp.swapaxes(v, -3, -2)), -3, -2)
    v, s = self.gate(v, self.scalar_conv(s))
    return self.vector_norm(v), self.scalar_norm(s)


class CanonicalFrameNet(nnx.Module):
  """EqNIO's O(2) frame network: (b, t, 6) windows -> (b, 2, 2) frames (module docstring)."""

  def __init__(self, width: int, depth: int, kernel_size: int, *, rngs: nnx.Rngs):
    self.vector_in = _linear(FRAME_VECTORS, width, rngs)
    self.scalar_in = _linear(FRAME_SCALARS, width, rngs)
    self.gate_in = GatedNonlinearity(width, width, width, rngs=rngs)
    self.blocks = nnx.List([FrameBlock(width, kernel_size, rngs=rngs) for _ in range(depth)])
    self.vector_pooled = _linear(width, width, rngs)
    self.scalar_pooled = _linear(width, width, rngs)
    self.gate_pooled = GatedNonlinearity(width, width, 0, rngs=rngs)
    self.vector_hidden = _linear(width, width, rngs)
    self.vector_norm = VectorLayerNorm(width, rngs=rngs)
    self.vector_out = _linear(width, 2, rngs)

  def __call__(self, x: ImuWindows) -> PlanarFrames:
    v, s = frame_features(x)
    v, s = self.gate_in(self.vector_in(v), self.scalar_in(s))
    for block in self.blocks:
      v, s = block(v, s)
    v, _ = self.gate_pooled(
      self.vector_pooled(jnp.mean(v, axis=-3)), self.scalar_pooled(jnp.mean(s, axis=-2))
    )
    return orthonormal_frame(self.vector_out(self.vector_norm(self.vector_hidden(v))))


class CanonicalFrame(VelocityModel):
  """A zoo model inside EqNIO's canonical frame, O(2)-equivariant.

  (b, t, 6) windows [gyro rad/s, acc m/s^2, heading-agnostic frame] -> (b, 2) velocity in m/s in
  the same frame.
  """

  def __init__(self, backbone: VelocityModel, config: ModelConfig, *, rngs: nnx.Rngs):
    self.config = config
    self.backbone = backbone
    self.frame_net = CanonicalFrameNet(
      config.frame_width, config.frame_depth, config.frame_kernel, rngs=rngs
    )

  @property
  def GRADIENT_GROUPS(self) -> Mapping[str, tuple[str, ...]]:  # noqa: N802 (the base's name)
    """The backbone's groups, and the frame network's."""
    return {**self.backbone.GRADIENT_GROUPS, "frame": ("frame_net",)}

  def canonical(self, x: ImuWindows) -> tuple[PlanarFrames, ImuWindows]:
    """(frame F (b, 2, 2), the windows in F's coordinates (b, t, 6))."""
    self.check_windows(x, None, self.config.in_channels)
    frame = self.frame_net(x)
    return frame, transform_window(x, jnp.swapaxes(frame, -1, -2))

  def __call__(self, x: ImuWindows) -> Velocities:
    frame, x_canonical = self.canonical(x)
    return rotate_vectors(frame, self.backbone(x_canonical))

  def loss(self, x: ImuWindows, target: Velocities) -> Objective:
    """The backbone's objective in the canonical frame (module docstring).

    The velocity it returns is rotated back into the windows' frame.
    """
    frame, x_canonical = self.canonical(x)
    target_canonical = rotate_vectors(jnp.swapaxes(frame, -1, -2), target.astype(jnp.float32))
    objective = self.backbone.loss(x_canonical, target_canonical)
    return objective._replace(velocity=rotate_vectors(frame, objective.velocity))


class CanonicalFrameWithSigma(CanonicalFrame):
  """`CanonicalFrame` around a backbone with an uncertainty head (`SigmaModel`)."""

  def velocity_and_sigma(self, x: ImuWindows) -> tuple[Velocities, Velocities]:
    """((b, 2) velocity, as ``model(x)``; (b, 2) sigma, m/s, in the windows' frame).

    Sigma: the standard deviation of each world component of the backbone's diagonal Gaussian
    rotated by F, sqrt(sum_j F_ij^2 sigma_j^2).
    """
    frame, x_canonical = self.canonical(x)
    velocity, sigma = self.backbone.velocity_and_sigma(x_canonical)
    variance = rotate_vectors(frame * frame, sigma * sigma)
    return rotate_vectors(frame, velocity), jnp.sqrt(variance)


def in_canonical_frame(
  backbone: VelocityModel, config: ModelConfig, *, rngs: nnx.Rngs
) -> CanonicalFrame:
  """`backbone` (built from `config`) inside a new frame network drawn from `rngs`."""
  wrapper = CanonicalFrameWithSigma if has_sigma(backbone) else CanonicalFrame
  return wrapper(backbone, config, rngs=rngs)

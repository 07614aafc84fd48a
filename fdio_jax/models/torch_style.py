"""PyTorch's layer conventions in Flax NNX: conv padding, normalisation settings, default inits.

FDIO's public code and every baseline's are PyTorch; the layers built here behave as PyTorch's
(channels-last: activations are (b, t, c)) so that numbers match the sources and PyTorch weights
load with a plain transpose (`fdio_jax.models.torch_interop`).

- Conv padding: PyTorch's Conv1d pads `padding` zeros at both ends, and the sources use
  padding=k//2, i.e. (k - 1) // 2 each side for an odd kernel (`symmetric_padding`). JAX's "SAME"
  pads asymmetrically for stride 2, which would shift every strided output by one sample.
- Batch norm as PyTorch's BatchNorm1d: epsilon 1e-5 (`NORM_EPSILON`, also PyTorch's LayerNorm
  default), running averages updated as ``0.9 * running + 0.1 * batch`` (PyTorch's momentum 0.1 is
  Flax's 0.9, `BN_MOMENTUM`). One difference is inherent to Flax: the running variance is updated
  with the biased batch variance where PyTorch uses the unbiased one (a factor n / (n - 1),
  n = batch x time elements; irrelevant to training, negligible in eval).
- Default initialisation of Conv1d / Linear: weights kaiming_uniform(a=sqrt(5)) and biases alike,
  both U(+-1/sqrt(fan_in)) (`torch_default_kernel_init`, `torch_default_bias_init`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

# PyTorch's default eps of BatchNorm1d and LayerNorm.
NORM_EPSILON = 1e-5
# Flax's momentum is the weight of the running average: PyTorch's momentum 0.1.
BN_MOMENTUM = 0.9

# PyTorch's default for Conv1d / Linear weights: kaiming_uniform(a=sqrt(5)), i.e.
# U(+-1/sqrt(fan_in)).
torch_default_kernel_init = nnx.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform")


def torch_default_bias_init(fan_in: int) -> nnx.initializers.Initializer:
  """PyTorch's default bias initialiser: U(+-1/sqrt(fan_in)), fan_in of the layer's weight.

  The same law as its default weight initialiser, so it also serves for weights whose fan-in is
  given rather than read from the shape (`fdio_jax.models.layers.DepthwiseConv1d`).
  """
  bound = 1.0 / float(fan_in) ** 0.5

  def init(key, shape, dtype=jnp.float32):
    return jax.random.uniform(key, shape, dtype, -bound, bound)

  return init


def symmetric_padding(kernel_size: int) -> int:
  """Zeros at each end for PyTorch's padding=k//2 with an odd kernel: (kernel_size - 1) // 2."""
  return (kernel_size - 1) // 2


def conv1d(
  in_channels: int,
  out_channels: int,
  kernel_size: int,
  *,
  stride: int = 1,
  groups: int = 1,
  use_bias: bool = False,
  padding: int | None = None,
  kernel_init: nnx.initializers.Initializer = torch_default_kernel_init,
  bias_init: nnx.initializers.Initializer | None = None,
  rngs: nnx.Rngs,
) -> nnx.Conv:
  """A PyTorch-style Conv1d on (b, t, c_in) -> (b, t_out, c_out) with `padding` zeros at each end.

  Default padding: `symmetric_padding(kernel_size)` for odd kernels, 0 for even ones (IMUNet's
  k = 2 output conv is unpadded). Default initialisation: PyTorch's (kernel
  `torch_default_kernel_init`, bias `torch_default_bias_init` of fan_in = in/groups * k).
  """
  if padding is None:
    padding = symmetric_padding(kernel_size) if kernel_size % 2 == 1 else 0
  if use_bias and bias_init is None:
    bias_init = torch_default_bias_init(in_channels // groups * kernel_size)
  extra = {} if bias_init is None else {"bias_init": bias_init}
  return nnx.Conv(
    in_channels,
    out_channels,
    kernel_size=(kernel_size,),
    strides=(stride,),
    padding=((padding, padding),),
    feature_group_count=groups,
    use_bias=use_bias,
    kernel_init=kernel_init,
    rngs=rngs,
    **extra,
  )


def torch_linear(in_features: int, out_features: int, *, rngs: nnx.Rngs) -> nnx.Linear:
  """PyTorch's default ``nn.Linear(in_features, out_features)``: (..., in) -> (..., out).

  Weight and bias U(+-1/sqrt(in_features)).
  """
  return nnx.Linear(
    in_features,
    out_features,
    kernel_init=torch_default_kernel_init,
    bias_init=torch_default_bias_init(in_features),
    rngs=rngs,
  )


def batch_norm(num_features: int, *, rngs: nnx.Rngs) -> nnx.BatchNorm:
  """BatchNorm1d over (b, t) per channel with PyTorch's epsilon and momentum (module docstring)."""
  return nnx.BatchNorm(num_features, momentum=BN_MOMENTUM, epsilon=NORM_EPSILON, rngs=rngs)

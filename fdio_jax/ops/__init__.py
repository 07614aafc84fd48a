"""Pure jnp kernels (no Flax, no parameters owned): the maths the model modules call.

Arrays are channels-last, (batch, time, channels), and every kernel also takes an unbatched
(time, channels); the axis names and array aliases are `fdio_jax.array_types`'.
"""

from fdio_jax.ops.conv import depthwise_conv1d, multiscale_depthwise_conv1d, squeeze_excitation
from fdio_jax.ops.pyramid import laplacian_split
from fdio_jax.ops.scan import SCAN_IMPLS, resolve_impl, selective_scan

__all__ = [
  "SCAN_IMPLS",
  "depthwise_conv1d",
  "laplacian_split",
  "multiscale_depthwise_conv1d",
  "resolve_impl",
  "selective_scan",
  "squeeze_excitation",
]

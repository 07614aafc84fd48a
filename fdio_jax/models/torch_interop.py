"""Loading PyTorch weights into the NNX baselines (RoNIN's released checkpoints are state dicts).

`import_torch_state_dict(name, state_dict)` builds model `name` and copies every parameter and
batch-norm running statistic of `state_dict` into it. The state dict's values may be torch tensors
or NumPy arrays: this module never imports torch itself; only `load_torch_checkpoint`, which reads a
``.pt`` file, does (lazily: torch is the optional ``[torch]`` extra).

Layout conversions (PyTorch -> Flax, channels-last):
- Conv1d weight (out, in/groups, k) -> kernel (k, in/groups, out).
- Linear weight (out, in) -> kernel (in, out). The flatten before RoNIN's first FC keeps PyTorch's
  channel-major order in the JAX model (`resnet1d.flatten_channel_major`), so no permutation is
  needed.
- BatchNorm1d weight / bias / running_mean / running_var -> scale / bias / mean / var;
  ``num_batches_tracked`` is dropped (only used by PyTorch's cumulative-average mode).
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Callable, Mapping
from typing import Any

import jax.numpy as jnp
import numpy as np
from flax import nnx

from fdio_jax.models.registry import build_model
from fdio_jax.models.resnet1d import BasicBlock1D, ConvBN, MLPHead, ResNet1DTrunk
from fdio_jax.models.rnin import LSTM
from fdio_jax.models.ronin_resnet import RoninResNet
from fdio_jax.models.tartan_imu import PLATFORMS, TartanIMU


def _to_numpy(value: Any) -> np.ndarray:
  """A torch tensor (duck-typed: torch is not imported here) or array-like -> float32/int array."""
  if hasattr(value, "detach"):
    value = value.detach().cpu().numpy()
  return np.asarray(value)


class _Reader:
  """Hands out state-dict entries by key, checking shapes and remembering which keys were used."""

  def __init__(self, state_dict: Mapping[str, Any]):
    self._arrays = {k: _to_numpy(v) for k, v in state_dict.items()}
    self._used: set[str] = set()

  def take(self, key: str, shape: tuple[int, ...]) -> np.ndarray:
    if key not in self._arrays:
      raise ValueError(f"state dict has no key {key!r}, which the model needs")
    array = self._arrays[key]
    if array.shape != shape:
      raise ValueError(f"state dict {key!r}: shape {array.shape}, the model expects {shape}")
    self._used.add(key)
    return array

  def ignore(self, prefix: str) -> None:
    """Counts the keys starting with `prefix` as used.

    Parts of the source's network that the model was configured without (e.g. Tartan IMU's other
    platform heads).
    """
    self._used.update(k for k in self._arrays if k.startswith(prefix))

  def check_all_used(self) -> None:
    unused = sorted(
      k for k in self._arrays if k not in self._used and not k.endswith("num_batches_tracked")
    )
    if unused:
      raise ValueError(f"state dict keys not used by the model: {unused}")


def _load_conv(conv: nnx.Conv, reader: _Reader, key: str) -> None:
  k, in_per_group, out = conv.kernel[...].shape
  conv.kernel[...] = jnp.asarray(
    np.transpose(reader.take(f"{key}.weight", (out, in_per_group, k)), (2, 1, 0))
  )
  if conv.bias is not None:
    conv.bias[...] = jnp.asarray(reader.take(f"{key}.bias", (out,)))


def _load_bn(bn: nnx.BatchNorm, reader: _Reader, key: str) -> None:
  (n,) = bn.scale[...].shape
  bn.scale[...] = jnp.asarray(reader.take(f"{key}.weight", (n,)))
  bn.bias[...] = jnp.asarray(reader.take(f"{key}.bias", (n,)))
  bn.mean[...] = jnp.asarray(reader.take(f"{key}.running_mean", (n,)))
  bn.var[...] = jnp.asarray(reader.take(f"{key}.running_var", (n,)))


def _load_linear(layer: nnx.Linear, reader: _Reader, key: str) -> None:
  n_in, n_out = layer.kernel[...].shape
  layer.kernel[...] = jnp.asarray(reader.take(f"{key}.weight", (n_out, n_in)).T)
  layer.bias[...] = jnp.asarray(reader.take(f"{key}.bias", (n_out,)))


def _load_conv_bn(module: ConvBN, reader: _Reader, key: str) -> None:
  """A PyTorch ``nn.Sequential(Conv1d, BatchNorm1d)`` at `key`."""
  _load_conv(module.conv, reader, f"{key}.0")
  _load_bn(module.bn, reader, f"{key}.1")


def _load_block(block: BasicBlock1D, reader: _Reader, key: str) -> None:
  _load_conv(block.conv1, reader, f"{key}.conv1")
  _load_bn(block.bn1, reader, f"{key}.bn1")
  _load_conv(block.conv2, reader, f"{key}.conv2")
  _load_bn(block.bn2, reader, f"{key}.bn2")
  if block.downsample is not None:
    _load_conv_bn(block.downsample, reader, f"{key}.downsample")


def _load_trunk(trunk: ResNet1DTrunk, reader: _Reader) -> None:
  """RoNIN's ``input_block`` (Sequential: 0 conv, 1 BN) and ``residual_groups.{g}.{b}``."""
  _load_conv(trunk.stem_conv, reader, "input_block.0")
  _load_bn(trunk.stem_bn, reader, "input_block.1")
  for g, group in enumerate(trunk.groups):
    for b, block in enumerate(group):
      _load_block(block, reader, f"residual_groups.{g}.{b}")


def _load_mlp(mlp: MLPHead, reader: _Reader, key: str) -> None:
  """A PyTorch Sequential(Linear, ReLU, Dropout, Linear, ReLU, Dropout, Linear) at `key`."""
  for index, layer in zip((0, 3, 6), (mlp.fc1, mlp.fc2, mlp.fc3)):
    _load_linear(layer, reader, f"{key}.{index}")


def _load_ronin_resnet(model: RoninResNet, reader: _Reader) -> None:
  _load_trunk(model.trunk, reader)
  _load_conv_bn(model.head.transition, reader, "output_block.transition")
  _load_mlp(model.head.mlp, reader, "output_block.fc")


def _load_lstm(layer: LSTM, reader: _Reader, key: str) -> None:
  """One layer of a PyTorch nn.LSTM: weight_ih / weight_hh (4h, in) -> (in, 4h).

  The same gate order (i, f, g, o); both biases kept apart, as PyTorch's.
  """
  n_in, four_h = layer.w_ih[...].shape
  layer.w_ih[...] = jnp.asarray(reader.take(key.format("weight_ih"), (four_h, n_in)).T)
  layer.w_hh[...] = jnp.asarray(reader.take(key.format("weight_hh"), (four_h, four_h // 4)).T)
  layer.b_ih[...] = jnp.asarray(reader.take(key.format("bias_ih"), (four_h,)))
  layer.b_hh[...] = jnp.asarray(reader.take(key.format("bias_hh"), (four_h,)))


def _load_tartan_imu(model: TartanIMU, reader: _Reader) -> None:
  """The released Foundation_Model (superxslam/TartanIMU), loaded into `model` key by key.

  ``model.input_block.{0,1}`` -> stem; ``model.residual_groups.{g}.{b}.convs.{0,1,3,4}`` -> conv1,
  bn1, conv2, bn2 (``.downsample`` likewise); ``model.resnet_post_pro`` -> post;
  ``model.lstm.*_l{i}`` -> lstm[i]; ``model.output_block{1,2}`` -> trunk_fc_blocks;
  ``heads.{p}.velocity_scale`` (1, 3) and the FcBlocks ``output_block1`` (xy), ``output_block1_z``
  (z), ``output_block2`` (log sigma). The keys of heads and trunk FcBlocks the model was built
  without are ignored.
  """
  _load_conv(model.trunk.stem_conv, reader, "model.input_block.0")
  _load_bn(model.trunk.stem_bn, reader, "model.input_block.1")
  for g, group in enumerate(model.trunk.groups):
    for b, block in enumerate(group):
      key = f"model.residual_groups.{g}.{b}"
      for i, (conv, bn) in enumerate(((block.conv1, block.bn1), (block.conv2, block.bn2))):
        _load_conv(conv, reader, f"{key}.convs.{3 * i}")
        _load_bn(bn, reader, f"{key}.convs.{3 * i + 1}")
      if block.downsample is not None:
        _load_conv_bn(block.downsample, reader, f"{key}.downsample")
  _load_conv_bn(model.post, reader, "model.resnet_post_pro")
  for i, layer in enumerate(model.lstm):
    _load_lstm(layer, reader, "model.lstm.{}_l" + str(i))
  if model.trunk_fc_blocks is None:
    reader.ignore("model.output_block")
  else:
    for i, block in enumerate(model.trunk_fc_blocks):
      _load_mlp(block, reader, f"model.output_block{i + 1}.fcs")
  for platform in PLATFORMS:
    if platform not in model.heads:
      reader.ignore(f"heads.{platform}.")
  for name, head in model.heads.items():
    scale = reader.take(f"heads.{name}.velocity_scale", (1, 3))
    head.velocity_scale[...] = jnp.asarray(np.reshape(scale, (3,)))
    _load_mlp(head.xy, reader, f"heads.{name}.output_block1.fcs")
    _load_mlp(head.z, reader, f"heads.{name}.output_block1_z.fcs")
    _load_mlp(head.log_std, reader, f"heads.{name}.output_block2.fcs")


# Model name -> (module class, loader). One row per baseline with a PyTorch counterpart.
_LOADERS: dict[str, tuple[type, Callable[[Any, _Reader], None]]] = {
  "ronin_resnet18": (RoninResNet, _load_ronin_resnet),
  "tartan_imu": (TartanIMU, _load_tartan_imu),
}


def load_torch_state_dict(
  name: str, model: nnx.Module, state_dict: Mapping[str, Any]
) -> nnx.Module:
  """Copies a PyTorch state dict into an already built `model` of registry name `name`, in place.

  Returns the same model, switched to eval mode. Raises ValueError as `import_torch_state_dict`.
  """
  if name not in _LOADERS:
    raise ValueError(f"no PyTorch importer for model {name!r}; available: {sorted(_LOADERS)}")
  module_class, loader = _LOADERS[name]
  if not isinstance(model, module_class):
    raise ValueError(
      f"model {name!r} must be a {module_class.__name__}, got {type(model).__name__}"
    )
  reader = _Reader(state_dict)
  loader(model, reader)
  reader.check_all_used()
  model.eval()
  return model


def import_torch_state_dict(
  name: str, state_dict: Mapping[str, Any], *, seed: int = 0, **overrides: Any
) -> nnx.Module:
  """Builds model `name` and loads a PyTorch state dict into it, BN running statistics included.

  Args:
    name: a registered model with a PyTorch counterpart: ``"ronin_resnet18"``, whose keys are
      those of RoNIN's ``ResNet1D`` (``input_block.0.weight``,
      ``residual_groups.0.0.conv1.weight``, ``output_block.transition.0.weight``,
      ``output_block.fc.6.bias``, ...), or ``"tartan_imu"``, those of Tartan IMU's released
      ``Foundation_Model`` (`_load_tartan_imu`).
    state_dict: key -> torch tensor or NumPy array (``torch.load(...)["model_state_dict"]`` for
      RoNIN's and Tartan IMU's checkpoints).
    seed, overrides: as for `build_model` (e.g. ``window=...`` for a checkpoint trained on another
      window length).

  Returns:
    The NNX model in eval mode (dropout off, running statistics used) holding the loaded weights.

  Raises:
    ValueError: `name` has no importer, a key is missing or unused, or a shape does not match.
  """
  if name not in _LOADERS:
    raise ValueError(f"no PyTorch importer for model {name!r}; available: {sorted(_LOADERS)}")
  return load_torch_state_dict(name, build_model(name, seed=seed, **overrides), state_dict)


def load_torch_checkpoint(name: str, path: str | os.PathLike, **kwargs: Any) -> nnx.Module:
  """Reads a PyTorch ``.pt`` checkpoint into the named model (`import_torch_state_dict`).

  The checkpoint: a state dict, or RoNIN's ``{"model_state_dict": ...}``; returns
  `import_torch_state_dict(name, state_dict, **kwargs)`. Needs torch installed.
  """
  try:
    import torch
  except ImportError as e:
    raise ImportError("reading .pt checkpoints needs torch: pip install 'fdio_jax[torch]'") from e
  try:
    checkpoint = torch.load(os.fspath(path), map_location="cpu", weights_only=True)
  # What torch.load raises for a file that is not a checkpoint (or a truncated one): pickle's
  # errors (weights_only refuses anything but tensors and containers), zip and EOF errors.
  except (pickle.UnpicklingError, RuntimeError, EOFError) as e:
    first_line = str(e).splitlines()[0] if str(e) else ""
    raise ValueError(f"{path}: not a readable PyTorch checkpoint ({first_line})") from e
  if not isinstance(checkpoint, Mapping):
    raise ValueError(f"{path}: holds a {type(checkpoint).__name__}, not a state dict")
  state_dict = checkpoint.get("model_state_dict", checkpoint)
  return import_torch_state_dict(name, state_dict, **kwargs)

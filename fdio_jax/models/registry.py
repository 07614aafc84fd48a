"""The model zoo: every name `build_model` knows, each with its module class and default config.

The table is immutable; a variant of a model is a new row with its own default config, not an edit
of a shared global at call time.
"""

from __future__ import annotations

import dataclasses
import types
from typing import Any, Callable, NamedTuple

from flax import nnx

from fdio_jax.errors import ConfigError
from fdio_jax.models import fdio
from fdio_jax.models import deepils, imunet, rnin, ronin_resnet, tlio


class ModelEntry(NamedTuple):
  module: Callable[..., nnx.Module]  # called as module(config, rngs=nnx.Rngs(seed))
  config: Any  # a frozen dataclass instance: the defaults of this name
  summary: str


_ENTRIES: types.MappingProxyType[str, ModelEntry] = types.MappingProxyType({
    "fdio": ModelEntry(fdio.FDIO, fdio.FDIOConfig(), "FDIO: LP -> (MSC on high, Mamba on low) -> fusion"),
    "fdio_conv_only": ModelEntry(
        fdio.FDIO, fdio.FDIOConfig(branches="conv_only"), "FDIO ablation: MSC on raw features, no LP"),
    "fdio_mamba_only": ModelEntry(
        fdio.FDIO, fdio.FDIOConfig(branches="mamba_only"), "FDIO ablation: Mamba on raw features, no LP"),
    "ronin_resnet18": ModelEntry(
        ronin_resnet.RoninResNet, ronin_resnet.RoninResNetConfig(), "RoNIN ResNet-18 (1D), MSE on velocity"),
    "tlio_resnet": ModelEntry(
        tlio.TLIOResNet, tlio.TLIOConfig(), "TLIO: RoNIN trunk, mean + log-std heads, Gaussian NLL"),
    "rnin": ModelEntry(
        rnin.RNIN, rnin.RNINConfig(), "RNIN-VIO: ResNet per sub-window, LSTM over the sub-windows"),
    "imunet": ModelEntry(imunet.IMUNet, imunet.IMUNetConfig(), "IMUNet: depthwise separable 1D ResNet"),
    "deepils": ModelEntry(
        deepils.DeepILS, deepils.DeepILSConfig(), "DeepILS: separable-conv ResNet with CBAM, MSE + MAE"),
})

MODEL_NAMES: tuple[str, ...] = tuple(_ENTRIES)


def model_entry(name: str) -> ModelEntry:
  if name not in _ENTRIES:
    raise ConfigError(f"unknown model {name!r}; known models: {', '.join(MODEL_NAMES)}")
  return _ENTRIES[name]


def model_config(name: str, **overrides: Any) -> Any:
  """The default config of `name` with `overrides` applied (unknown fields raise ConfigError)."""
  config = model_entry(name).config
  fields = {f.name for f in dataclasses.fields(config)}
  unknown = sorted(set(overrides) - fields)
  if unknown:
    raise ConfigError(f"model {name!r} has no config field(s) {unknown}; fields: {sorted(fields)}")
  return dataclasses.replace(config, **overrides)


def build_model(name: str, *, seed: int = 0, **overrides: Any) -> nnx.Module:
  """Builds model `name` with parameters initialised from `seed`.

  Args:
    name: one of `MODEL_NAMES`.
    seed: seed of the parameter and dropout RNG streams.
    **overrides: fields of the model's config dataclass to change (e.g. ``widths=(8, 8, 8, 8)``).

  Returns:
    An NNX module in train mode; ``model(x)`` maps (b, 200, 6) windows to (b, 2) velocities (m/s).
  """
  entry = model_entry(name)
  return entry.module(model_config(name, **overrides), rngs=nnx.Rngs(seed))

"""The model zoo: every name `build_model` knows, each with its module class and default config.

The table is immutable; a variant of a model is a new row with its own default config, not an edit
of a shared global at call time.
"""

from __future__ import annotations

import dataclasses
import types
from collections.abc import Callable
from typing import Any, NamedTuple

from flax import nnx

from fdio_jax.errors import ConfigError
from fdio_jax.models import (
  canonical,
  ctin,
  deepils,
  fdio,
  imot,
  imunet,
  mobilenetv4,
  repvit,
  rnin,
  ronin_resnet,
  tartan_imu,
  tlio,
)
from fdio_jax.models.base import ModelConfig


class ModelEntry(NamedTuple):
  module: Callable[..., nnx.Module]  # called as module(config, rngs=nnx.Rngs(seed))
  config: ModelConfig  # a frozen dataclass instance: the defaults of this name
  summary: str


_ENTRIES: types.MappingProxyType[str, ModelEntry] = types.MappingProxyType(
  {
    "fdio": ModelEntry(
      fdio.FDIO, fdio.FDIOConfig(name="fdio"), "FDIO: LP -> (MSC on high, Mamba on low) -> fusion"
    ),
    "fdio_conv_only": ModelEntry(
      fdio.FDIO,
      fdio.FDIOConfig(name="fdio_conv_only", branches="conv_only"),
      "FDIO ablation: MSC on raw features, no LP",
    ),
    "fdio_mamba_only": ModelEntry(
      fdio.FDIO,
      fdio.FDIOConfig(name="fdio_mamba_only", branches="mamba_only"),
      "FDIO ablation: Mamba on raw features, no LP",
    ),
    "ronin_resnet18": ModelEntry(
      ronin_resnet.RoninResNet,
      ronin_resnet.RoninResNetConfig(name="ronin_resnet18"),
      "RoNIN ResNet-18 (1D), MSE on velocity",
    ),
    "tlio_resnet": ModelEntry(
      tlio.TLIOResNet,
      tlio.TLIOConfig(name="tlio_resnet"),
      "TLIO: RoNIN trunk, mean + log-std heads, Gaussian NLL",
    ),
    "rnin": ModelEntry(
      rnin.RNIN,
      rnin.RNINConfig(name="rnin"),
      "RNIN-VIO: ResNet per sub-window, LSTM over the sub-windows",
    ),
    "imunet": ModelEntry(
      imunet.IMUNet, imunet.IMUNetConfig(name="imunet"), "IMUNet: depthwise separable 1D ResNet"
    ),
    "deepils": ModelEntry(
      deepils.DeepILS,
      deepils.DeepILSConfig(name="deepils"),
      "DeepILS: separable-conv ResNet with CBAM, MSE + MAE",
    ),
    "mobilenetv4_s": ModelEntry(
      mobilenetv4.MobileNetV4,
      mobilenetv4.MobileNetV4Config(name="mobilenetv4_s"),
      "MobileNetV4-Conv-Small, 1D translation, RoNIN's head",
    ),
    "repvit_m0_6": ModelEntry(
      repvit.RepViT,
      repvit.RepViTConfig(name="repvit_m0_6"),
      "RepViT-M0.6, 1D translation, RoNIN's head; reparameterize() fuses it",
    ),
    "ctin": ModelEntry(
      ctin.CTIN,
      ctin.CTINConfig(name="ctin"),
      "CTIN: CoT attention encoder, Transformer decoder, velocity + covariance, multi-task loss",
    ),
    "imot": ModelEntry(
      imot.IMoT,
      imot.IMoTConfig(name="imot"),
      "iMoT: channel-token Transformer (PSD, APE, ASC), motion-particle decoder, DSM",
    ),
    "tartan_imu": ModelEntry(
      tartan_imu.TartanIMU,
      tartan_imu.TartanIMUConfig(name="tartan_imu"),
      "Tartan IMU Foundation_Model: ResNet per 1 s sub-window, 2-layer LSTM, 4 heads, 20 x L1",
    ),
  }
)

MODEL_NAMES: tuple[str, ...] = tuple(_ENTRIES)


def model_entry(name: str) -> ModelEntry:
  if name not in _ENTRIES:
    raise ConfigError(f"unknown model {name!r}; known models: {', '.join(MODEL_NAMES)}")
  return _ENTRIES[name]


def model_config(name: str, **overrides: Any) -> ModelConfig:
  """The default config of `name` with `overrides` applied, type- and range-checked.

  Raises:
    ConfigError: an unknown model, an unknown field (the message lists the model's fields) or a
      bad value (named by its ``model.FIELD`` key).
  """
  config = model_entry(name).config
  fields = {f.name for f in dataclasses.fields(config)} - {"name"}
  unknown = sorted(set(overrides) - fields)
  if unknown:
    raise ConfigError(f"model {name!r} has no config field(s) {unknown}; fields: {sorted(fields)}")
  return dataclasses.replace(config, **overrides)


def renamed_model_config(config: ModelConfig, name: str) -> ModelConfig:
  """`name`'s defaults with the fields `config` changed from its own model's defaults carried over.

  How ``--config.model.name`` switches model without losing, e.g., a preset's widths.

  Raises:
    ConfigError: as `model_config`, e.g. a changed field that the new model does not have.
  """
  defaults = model_config(config.name)
  changed = {
    f.name: getattr(config, f.name)
    for f in dataclasses.fields(config)
    if f.name != "name" and getattr(config, f.name) != getattr(defaults, f.name)
  }
  return model_config(name, **changed)


def build_model_from_config(config: ModelConfig, *, seed: int = 0) -> nnx.Module:
  """The module of ``config.name`` built from `config` (a `model_config`), parameters from `seed`.

  Returns:
    An NNX module in train mode; ``model(x)`` maps (b, config.window, 6) IMU windows in the
    heading-agnostic frame to (b, 2) velocities (m/s). With ``config.frame == "canonical"`` it is
    the model inside EqNIO's canonical frame (`fdio_jax.models.canonical`); the model's own
    parameters are then the same as without the frame (drawn first, from the same seed).
  """
  rngs = nnx.Rngs(seed)
  model = model_entry(config.name).module(config, rngs=rngs)
  if config.frame == "canonical":
    model = canonical.in_canonical_frame(model, config, rngs=rngs)
  return model


def build_model(name: str, *, seed: int = 0, **overrides: Any) -> nnx.Module:
  """Builds model `name` with parameters initialised from `seed`.

  Args:
    name: one of `MODEL_NAMES`.
    seed: seed of the parameter and dropout RNG streams.
    **overrides: fields of the model's config dataclass to change (e.g. ``widths=(8, 8, 8, 8)``).

  Returns:
    As `build_model_from_config`.

  Examples:
    A two-stage FDIO (the paper's has four, ``build_model("fdio")``), run in eval mode on three
    windows of 200 samples (1 s at 200 Hz) of gyro and accelerometer:

    >>> import numpy as np
    >>> from fdio_jax.models import build_model
    >>> from fdio_jax.models.base import eval_forward
    >>> model = build_model("fdio", widths=(8, 8), depths=(1, 1), seed=0)
    >>> model.config.widths
    (8, 8)
    >>> velocities = eval_forward(model)(np.zeros((3, 200, 6), np.float32))
    >>> velocities.shape, velocities.dtype
    ((3, 2), dtype('float32'))
  """
  return build_model_from_config(model_config(name, **overrides), seed=seed)

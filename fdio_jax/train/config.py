"""One typed description of an experiment, its presets and its command-line overrides.

Presets are `configs/NAME.py` files whose `get_config()` starts from `default_config()` and
overrides a few fields (big_vision / flax-examples style). On the command line every field can be
changed as ``--config.section.field=value``; values are parsed as Python literals (``3e-4``,
``True``, ``(8, 8, 16, 16)``, ``'train'``), falling back to the raw string. The resolved config
is written to ``WORKDIR/config.json`` and read back by `from_dict` for evaluation and resume.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib.util
import json
import os
import pathlib
import types
import typing
from typing import Any

from fdio_jax.errors import ConfigError


@dataclasses.dataclass
class DataConfig:
  """Which sequences, and how they become windows (see `fdio_jax.data`).

  Attributes:
    format: a reader of `fdio_jax.data.FORMATS`; "synthetic" generates the simulator's data in
      `root` on first use (`synthetic_walks` walks of `synthetic_minutes`, seed `synthetic_seed`).
    root: dataset root folder (relative paths are relative to the working directory).
    train_split, val_split, test_split: split names (packaged lists) or list files.
    window, stride: samples per window (200 = 1 s at 200 Hz) and between windows (10 = 20 Hz).
    orientation: the frame the IMU is rotated into (`fdio_jax.data.readers.ORIENTATION_SOURCES`):
      "device", the phone's own attitude estimate (what a user has; its yaw drifts), or
      "reference", the ground-truth orientation of the IMU device (OxIOD: Vicon composed with the
      solved marker-to-IMU rotation; the simulator's true pose; TLIO's and RNIN's own), refused for
      formats whose ground truth belongs to another body (RoNIN, RIDI, IMUNet).
    max_shift, rotate: RoNIN's augmentation (random shift of up to +-max_shift samples, random yaw).
    bias_noise, gravity_tilt_noise: TLIO's augmentation (m/s^2 acc bias range, tilt in rad); off.
    worker_count: grain worker processes for the training pipeline (0: in-process).
  """

  format: str = "synthetic"
  root: str = "runs/data/synthetic"
  train_split: str = "train"
  val_split: str = "val"
  test_split: str = "test"
  window: int = 200
  stride: int = 10
  orientation: str = "device"
  max_shift: int = 5
  rotate: bool = True
  bias_noise: float = 0.0
  gravity_tilt_noise: float = 0.0
  worker_count: int = 0
  synthetic_walks: int = 10
  synthetic_minutes: float = 2.0
  synthetic_seed: int = 0


@dataclasses.dataclass
class ModelConfig:
  """`name` of `fdio_jax.models.MODEL_NAMES`; `options` override fields of that model's config."""

  name: str = "fdio"
  options: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class OptimConfig:
  """The paper's schedule: Adam at `lr`, decayed by PyTorch's ReduceLROnPlateau rule (mode "min",
  relative threshold, as RoNIN and FDIO use it) on the per-epoch validation MSE, and training
  stops when the lr reaches `min_lr`.

  The rule: an epoch improves iff ``val < best * (1 - plateau_rtol)`` (then best = val and the
  count of bad epochs restarts at 0), otherwise the count grows by one; the lr is multiplied by
  `plateau_factor`, floored at `min_lr`, when the count exceeds `plateau_patience`, i.e. on the
  (plateau_patience + 1)-th consecutive bad epoch; the count then restarts, and during the next
  `plateau_cooldown` epochs bad epochs are not counted. `grad_clip` (global norm, None: off) is not
  in the paper."""

  lr: float = 1e-4
  plateau_factor: float = 0.1
  plateau_patience: int = 10
  plateau_rtol: float = 1e-4
  plateau_cooldown: int = 0
  min_lr: float = 1e-6
  grad_clip: float | None = None


@dataclasses.dataclass
class TrainConfig:
  """Loop settings. `batch_size` is global (split over processes and devices); `epochs` is the
  paper's 40 at most; `max_steps_per_epoch` caps an epoch (None: every window once);
  checkpoints every `checkpoint_every` steps and at each epoch's end, the last `keep_checkpoints`
  kept, the best-validation state kept apart."""

  seed: int = 0
  batch_size: int = 128
  epochs: int = 40
  max_steps_per_epoch: int | None = None
  log_every: int = 50
  checkpoint_every: int = 500
  keep_checkpoints: int = 3
  eval_batch_size: int = 512


@dataclasses.dataclass
class EvalConfig:
  """The evaluation of the best checkpoint at the end of training (`fdio_jax.eval`): on the
  validation split (marked "selection": it picked the checkpoint) and on the test split when every
  sequence it lists is present."""

  placement: str = "centre"
  method: str = "trapezoid"
  batch_size: int = 1024


@dataclasses.dataclass
class DistributedConfig:
  """`jax.distributed.initialize` settings; None fields come from the environment (JAX's own
  auto-detection, or FDIO_COORDINATOR_ADDRESS / FDIO_NUM_PROCESSES / FDIO_PROCESS_ID).
  Single-process when none is set."""

  coordinator_address: str | None = None
  num_processes: int | None = None
  process_id: int | None = None


@dataclasses.dataclass
class ExperimentConfig:
  data: DataConfig = dataclasses.field(default_factory=DataConfig)
  model: ModelConfig = dataclasses.field(default_factory=ModelConfig)
  optim: OptimConfig = dataclasses.field(default_factory=OptimConfig)
  train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
  eval: EvalConfig = dataclasses.field(default_factory=EvalConfig)
  distributed: DistributedConfig = dataclasses.field(default_factory=DistributedConfig)

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)


def default_config() -> ExperimentConfig:
  return ExperimentConfig()


def from_dict(raw: dict) -> ExperimentConfig:
  """Inverse of `ExperimentConfig.to_dict` (e.g. a workdir's config.json); unknown keys raise."""
  config = default_config()
  for section, fields in raw.items():
    for field, value in fields.items():
      _set(config, f"{section}.{field}", value)
  return config


def load_config(path: str | os.PathLike) -> ExperimentConfig:
  """Runs the preset file `path` and returns its `get_config()`."""
  path = pathlib.Path(path)
  if not path.is_file():
    raise ConfigError(f"--config {path}: no such file")
  spec = importlib.util.spec_from_file_location(f"fdio_preset_{path.stem}", path)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  if not hasattr(module, "get_config"):
    raise ConfigError(f"--config {path}: defines no get_config()")
  config = module.get_config()
  if not isinstance(config, ExperimentConfig):
    raise ConfigError(f"--config {path}: get_config() returned {type(config).__name__}, "
                      "not an ExperimentConfig")
  return config


def apply_overrides(config: ExperimentConfig, overrides: list[str]) -> ExperimentConfig:
  """Applies ``--config.section.field=value`` arguments (``--config.model.options.KEY=value`` too)."""
  for arg in overrides:
    if not arg.startswith("--config.") or "=" not in arg:
      raise ConfigError(f"unrecognised argument {arg!r}; overrides look like "
                        "--config.section.field=value")
    key, raw = arg[len("--config."):].split("=", 1)
    _set(config, key, _parse_literal(raw))
  return config


def _parse_literal(raw: str) -> Any:
  try:
    return ast.literal_eval(raw)
  except (ValueError, SyntaxError):
    return raw  # a bare string such as a path or a model name


def _set(config: ExperimentConfig, key: str, value: Any) -> None:
  parts = key.split(".")
  if len(parts) == 3 and parts[:2] == ["model", "options"]:
    config.model.options[parts[2]] = tuple(value) if isinstance(value, list) else value
    return
  if len(parts) != 2:
    raise ConfigError(f"config key {key!r}: expected section.field")
  section_name, field = parts
  section = getattr(config, section_name, None)
  if not dataclasses.is_dataclass(section):
    sections = [f.name for f in dataclasses.fields(config)]
    raise ConfigError(f"config key {key!r}: no section {section_name!r} (sections: {sections})")
  types_ = typing.get_type_hints(type(section))
  if field not in types_:
    raise ConfigError(f"config key {key!r}: section {section_name!r} has no field {field!r} "
                      f"(fields: {sorted(types_)})")
  setattr(section, field, _coerce(key, value, types_[field]))


def _coerce(key: str, value: Any, hint: Any) -> Any:
  """Checks `value` against the field's type, converting where it is unambiguous (int -> float)."""
  if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
    options = typing.get_args(hint)
    if value is None and type(None) in options:
      return None
    hint = next(h for h in options if h is not type(None))
  if hint is float and isinstance(value, int) and not isinstance(value, bool):
    return float(value)
  if hint is dict and isinstance(value, dict):
    return {k: tuple(v) if isinstance(v, list) else v for k, v in value.items()}
  if not isinstance(value, hint) or (hint is int and isinstance(value, bool)):
    raise ConfigError(f"config key {key!r}: expected {hint.__name__}, got {value!r}")
  return value


def save_config(config: ExperimentConfig, path: str | os.PathLike) -> None:
  pathlib.Path(path).write_text(json.dumps(config.to_dict(), indent=2, sort_keys=True) + "\n")


def read_config(path: str | os.PathLike) -> ExperimentConfig:
  path = pathlib.Path(path)
  try:
    return from_dict(json.loads(path.read_text()))
  except (OSError, json.JSONDecodeError, AttributeError) as e:
    raise ConfigError(f"{path}: cannot read the resolved config ({e})") from e

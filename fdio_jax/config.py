"""One typed description of an experiment, its presets and its command-line overrides.

Presets are `configs/NAME.py` files whose `get_config()` starts from `default_config()` and
overrides a few fields (big_vision / flax-examples style); configs/ is installed as the package
`fdio_jax.presets`, so `load_config("NAME")` finds one by name from anywhere. On the command
line every field can be changed as ``--config.section.field=value``; values are parsed as Python
literals (``3e-4``, ``True``, ``(8, 8, 16, 16)``, ``'train'``), falling back to the raw string.
The resolved config is written to ``WORKDIR/config.json`` and read back by `from_dict` for
evaluation and resume.

The model section is the model's own frozen config dataclass (`fdio_jax.models.ModelConfig`, e.g.
`FDIOConfig` for "fdio"): ``--config.model.widths='(16, 32, 64, 128)'`` sets one of its fields,
and ``--config.model.name=...`` switches to another model, keeping the fields changed from the old
model's defaults. Every value is type-checked (`fdio_jax.config_fields`) and range-checked when the
config is built, loaded or overridden, so a bad value is a one-line `ConfigError` before any work.
config.json files of older versions (a model "options" block, ``data.window``,
``train.eval_batch_size``) are read into this schema.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib.resources
import importlib.util
import json
import os
import pathlib
import traceback
import typing
from typing import Any

import jax
from flax import nnx

from fdio_jax.choices import TrajectoryStatistics
from fdio_jax.config_fields import ConfigSection, check_fields, coerce, require
from fdio_jax.data.config import DataConfig, DataSource
from fdio_jax.data.pipeline import segment_samples
from fdio_jax.data.record import RATE_HZ
from fdio_jax.errors import ConfigError
from fdio_jax.eval.config import EvalConfig
from fdio_jax.models import ModelConfig, build_model_from_config, model_config, renamed_model_config

__all__ = [
  "DataConfig",
  "DataSource",
  "DistributedConfig",
  "EvalConfig",
  "ExperimentConfig",
  "LossConfig",
  "OptimConfig",
  "TrainConfig",
  "apply_overrides",
  "build_experiment_model",
  "check_config",
  "default_config",
  "describe_fields",
  "from_dict",
  "load_config",
  "model_to_restore",
  "preset_names",
  "read_config",
  "save_config",
]


@dataclasses.dataclass
class LossConfig(ConfigSection):
  """The training objective: weights of its terms, summed.

  ``velocity`` weighs the model's own objective on its windows (`VelocityModel.loss`: the MSE for
  FDIO and RoNIN, TLIO's and RNIN's NLL per their ``model.objective``). ``ate``, ``rte`` and
  ``drift`` weigh the trajectory losses of `fdio_jax.eval.trajectory_losses` (m^2) on segments
  (``data.segment_windows`` >= 2): each segment's predicted and true window velocities integrated by
  the evaluation's integrator (placement "centre", ``eval.method``) from the segment's first sample,
  then the mean squared position error (ate), the mean squared error of displacements over
  `rte_seconds` (rte), and the squared end-point error (drift). All zero but ``velocity``: the
  peers' objective.

  ``trajectory_statistics`` picks the forward the trajectory terms integrate: "batch", the training
  forward itself (dropout on, BatchNorm normalising by the statistics of the batch, which a batch
  of a few segments shares along each segment, so its error integrates: results/trajloss/README.md,
  "The method"); "running", a second forward of the same parameters in eval mode (BatchNorm's
  running statistics, no dropout: the network the evaluation scores), the gradient flowing through
  both. The velocity term always takes the training forward.
  """

  velocity: float = 1.0
  ate: float = 0.0
  rte: float = 0.0
  drift: float = 0.0
  rte_seconds: float = 10.0
  trajectory_statistics: TrajectoryStatistics = "batch"

  @property
  def trajectory_weights(self) -> dict[str, float]:
    """{term: weight} of the trajectory terms with a nonzero weight."""
    return {name: w for name in ("ate", "rte", "drift") if (w := getattr(self, name))}

  @property
  def rte_samples(self) -> int:
    """The RTE term's interval in samples at 200 Hz."""
    return round(self.rte_seconds * RATE_HZ)

  def check(self) -> None:
    for name in ("velocity", "ate", "rte", "drift"):
      require(getattr(self, name) >= 0, f"loss.{name}", "weights must be >= 0")
    require(
      self.velocity > 0 or self.trajectory_weights,
      "loss.velocity",
      "at least one loss weight must be > 0",
    )
    require(self.rte_seconds > 0, "loss.rte_seconds", "must be > 0 s")


@dataclasses.dataclass
class OptimConfig(ConfigSection):
  """The paper's schedule: Adam at `lr`, decayed on plateaus of the validation MSE until `min_lr`.

  The lr decays by PyTorch's ReduceLROnPlateau rule (mode "min", relative threshold, as RoNIN and
  FDIO use it) on the per-epoch validation MSE, and training stops when the lr reaches `min_lr`.

  The rule: an epoch improves iff ``val < best * (1 - plateau_rtol)`` (then best = val and the
  count of bad epochs restarts at 0), otherwise the count grows by one; the lr is multiplied by
  `plateau_factor`, floored at `min_lr`, when the count exceeds `plateau_patience`, i.e. on the
  (plateau_patience + 1)-th consecutive bad epoch; the count then restarts, and during the next
  `plateau_cooldown` epochs bad epochs are not counted. `grad_clip` (global norm, None: off) is not
  in the paper.
  """

  lr: float = 1e-4
  plateau_factor: float = 0.1
  plateau_patience: int = 10
  plateau_rtol: float = 1e-4
  plateau_cooldown: int = 0
  min_lr: float = 1e-6
  grad_clip: float | None = None

  def check(self) -> None:
    require(self.lr > 0, "optim.lr", "must be > 0")
    require(0 < self.plateau_factor < 1, "optim.plateau_factor", "must be in (0, 1)")
    require(
      self.plateau_patience >= 0 and self.plateau_cooldown >= 0,
      "optim.plateau_patience",
      "patience and cooldown must be >= 0 epochs",
    )
    require(self.plateau_rtol >= 0, "optim.plateau_rtol", "must be >= 0")
    require(0 <= self.min_lr <= self.lr, "optim.min_lr", f"must be in [0, lr={self.lr}]")
    require(self.grad_clip is None or self.grad_clip > 0, "optim.grad_clip", "must be > 0 or None")


@dataclasses.dataclass
class TrainConfig(ConfigSection):
  """Loop settings.

  `batch_size` is global (split over processes and devices): windows, or segments where
  ``data.segment_windows`` > 0; `epochs` is the paper's 40 at most; `max_steps_per_epoch` caps an
  epoch (None: every window or segment once); checkpoints every `checkpoint_every` steps and at each
  epoch's end, the last `keep_checkpoints` kept, the best-validation state kept apart. The
  validation pass runs at ``eval.batch_size``. `init_from`: a training workdir (its best checkpoint)
  or a weights folder (`fdio export-weights`) whose model weights (parameters and BatchNorm
  statistics; not the optimizer) start a new run, e.g. to fine-tune; it must hold the same model
  with parameters of the same shapes (other model fields, such as dropout or TLIO's objective, may
  differ). A run that resumes from its own checkpoint ignores it.
  """

  seed: int = 0
  batch_size: int = 128
  epochs: int = 40
  max_steps_per_epoch: int | None = None
  log_every: int = 50
  checkpoint_every: int = 500
  keep_checkpoints: int = 3
  init_from: str | None = None

  def check(self) -> None:
    # The seed feeds grain's and NumPy's generators, which take 0 to 2**32 - 1.
    require(0 <= self.seed < 2**32, "train.seed", "must be 0 to 2**32 - 1")
    for name in ("batch_size", "epochs", "log_every", "checkpoint_every", "keep_checkpoints"):
      require(getattr(self, name) >= 1, f"train.{name}", "must be >= 1")
    require(
      self.max_steps_per_epoch is None or self.max_steps_per_epoch >= 1,
      "train.max_steps_per_epoch",
      "must be >= 1 or None",
    )


@dataclasses.dataclass
class DistributedConfig(ConfigSection):
  """`jax.distributed.initialize` settings (`fdio_jax.train.distributed.initialize`).

  Rules in docs/multihost.md: None fields come from FDIO_COORDINATOR_ADDRESS / FDIO_NUM_PROCESSES /
  FDIO_PROCESS_ID; with none of the three anywhere, from a cluster launcher JAX detects (SLURM,
  Open MPI, Kubernetes, Cloud TPU); single-process outside one.
  """

  coordinator_address: str | None = None
  num_processes: int | None = None
  process_id: int | None = None
  # Seconds a process waits for the group to form before it stops with a named error.
  join_timeout_s: int = 300

  def check(self) -> None:
    require(
      self.num_processes is None or self.num_processes >= 1,
      "distributed.num_processes",
      "must be >= 1 or None",
    )
    require(
      self.process_id is None or self.process_id >= 0,
      "distributed.process_id",
      "must be >= 0 or None",
    )
    require(self.join_timeout_s >= 1, "distributed.join_timeout_s", "must be >= 1")
    if self.coordinator_address is not None:
      check_address("distributed.coordinator_address", self.coordinator_address)


def check_address(key: str, address: str) -> None:
  """A coordinator address is HOST:PORT (``[v6 address]:PORT`` for IPv6), the port 1-65535.

  Raises:
    ConfigError: naming `key` (the field or environment variable) and the address.
  """
  host, sep, port = address.rpartition(":")
  if not (sep and host.strip("[]") and port.isdigit() and 1 <= int(port) <= 65535):
    raise ConfigError(f"{key}: {address!r} is not HOST:PORT (e.g. 10.0.0.1:1234, port 1-65535)")


@dataclasses.dataclass
class ExperimentConfig(ConfigSection):
  """Every section of an experiment; ``model`` is the chosen model's own config dataclass."""

  data: DataConfig = dataclasses.field(default_factory=DataConfig)
  model: ModelConfig = dataclasses.field(default_factory=lambda: model_config("fdio"))
  loss: LossConfig = dataclasses.field(default_factory=LossConfig)
  optim: OptimConfig = dataclasses.field(default_factory=OptimConfig)
  train: TrainConfig = dataclasses.field(default_factory=TrainConfig)
  eval: EvalConfig = dataclasses.field(default_factory=EvalConfig)
  distributed: DistributedConfig = dataclasses.field(default_factory=DistributedConfig)

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)


def default_config() -> ExperimentConfig:
  return ExperimentConfig()


def build_experiment_model(config: ExperimentConfig) -> nnx.Module:
  """The NNX model of `config` (``config.model``), initialised from ``config.train.seed``."""
  return build_model_from_config(config.model, seed=config.train.seed)


def model_to_restore(config: ExperimentConfig) -> nnx.Module:
  """The model of `config` with its RNG streams set and no initialised weights, for a restore.

  Its parameters and BatchNorm statistics are `jax.ShapeDtypeStruct` leaves of the shapes and
  dtypes `build_experiment_model` gives them (`nnx.eval_shape`: no initialiser runs, each of
  which would compile and run op by op); its RNG streams are the ones that function seeds, key
  for key (a jitted build that returns only them, so XLA drops the initialisers as unused). A
  restore (`nnx.update`) then fills the other leaves.
  """
  build = lambda: build_experiment_model(config)
  model = nnx.eval_shape(build)
  nnx.update(model, jax.jit(lambda: nnx.state(build(), nnx.RngState))())
  return model


def trained_under(config: ExperimentConfig) -> dict[str, Any]:
  """The config fields a trained network's weights hold their meaning under, flat and JSON-ready.

  Every field of the model section (``model.window``, ``model.lp_kernel``, ...: a change builds
  another network, often with the same shapes) and the orientation source of its input frame
  (``data.orientation``). Weights folders and checkpoints record it, so that an edited config.json
  is refused by name (`trained_under_difference`).
  """
  fields = {
    f"model.{k}": v for k, v in json.loads(json.dumps(dataclasses.asdict(config.model))).items()
  }
  fields["data.orientation"] = config.data.orientation
  return fields


def trained_under_difference(recorded: dict, config: ExperimentConfig) -> list[str]:
  """'field: trained A, config.json B' for each recorded field (`trained_under`) that changed.

  Only the recorded fields are compared: a field added to the schema since keeps its default.
  """
  now = trained_under(config)
  return [
    f"{key}: trained {value!r}, config.json {now.get(key, '(absent)')!r}"
    for key, value in sorted(recorded.items())
    if now.get(key, "(absent)") != value
  ]


def check_config(config: ExperimentConfig) -> ExperimentConfig:
  """Type-checks (converting ints to floats and lists to tuples) and range-checks every section.

  The model section checked itself when it was built (its dataclass is frozen).

  Raises:
    ConfigError: naming the first bad field, its expected type or range and the value.
  """
  if not isinstance(config.model, ModelConfig):
    raise ConfigError(
      f"config.model must be a model config (fdio_jax.models.model_config(name, "
      f"...)), got {type(config.model).__name__}"
    )
  for field in dataclasses.fields(config):
    if field.name != "model":
      section = getattr(config, field.name)
      check_fields(section, field.name)
      section.check()
  # What every dataset's windows and targets are (fdio_jax.data.windows).
  require(
    config.model.in_channels == 6,
    "model.in_channels",
    "must be 6: the data's windows hold gyro xyz (rad/s) and specific force xyz (m/s^2)",
  )
  require(
    config.model.out_dim == 2, "model.out_dim", "must be 2: the targets are horizontal velocities"
  )
  _check_segments(config)
  return config


def _check_segments(config: ExperimentConfig) -> None:
  """The trajectory terms need segments, and the RTE interval must fit in one."""
  data, loss = config.data, config.loss
  if loss.trajectory_weights and data.segment_windows == 0:
    raise ConfigError(
      f"loss.{next(iter(loss.trajectory_weights))} > 0 needs segments to integrate: set "
      "data.segment_windows >= 2 (e.g. 60 windows, data.segment_stride=200: 60 s)"
    )
  if loss.rte and data.segment_windows:
    samples = segment_samples(data.segment_windows, data.segment_stride, config.model.window)
    if loss.rte_samples >= samples:
      raise ConfigError(
        f"loss.rte_seconds={loss.rte_seconds} is not shorter than a segment "
        f"({samples / RATE_HZ:.2f} s): the RTE term would have no interval"
      )


# Keys of older config.json files: where their value goes now (None: dropped, its role merged).
_RETIRED_KEYS = {"data.window": "model.window", "train.eval_batch_size": None}


def from_dict(raw: dict) -> ExperimentConfig:
  """Inverse of `ExperimentConfig.to_dict` (e.g. a workdir's config.json); unknown keys raise.

  Older files are read too: a model section ``{"name", "options": {...}}`` and the retired keys
  (`_RETIRED_KEYS`) map onto the current fields.
  """
  raw = {section: dict(fields) for section, fields in raw.items()}
  model = raw.pop("model", {})
  fields = dict(model.get("options", {}), **{k: v for k, v in model.items() if k != "options"})
  for old, new in _RETIRED_KEYS.items():
    section, field = old.split(".")
    value = raw.get(section, {}).pop(field, None)
    if new is not None and value is not None:
      fields.setdefault(new.split(".")[1], value)
  config = default_config()
  config.model = model_config(fields.pop("name", "fdio"), **fields)
  for section, values in raw.items():
    for field, value in values.items():
      _set(config, f"{section}.{field}", value)
  return check_config(config)


PRESETS_PACKAGE = "fdio_jax.presets"  # the top-level configs/ folder, installed with the package


def preset_names() -> list[str]:
  """The names ``fdio train --config NAME`` accepts: the presets installed with the package."""
  files = importlib.resources.files(PRESETS_PACKAGE).iterdir()
  return sorted(f.name[:-3] for f in files if f.name.endswith(".py") and f.name != "__init__.py")


def load_config(path_or_name: str | os.PathLike) -> ExperimentConfig:
  """Runs a preset file's `get_config()` and returns it, checked (`check_config`).

  Args:
    path_or_name: a file (``configs/quickstart.py``, any ``my_run.py``), or the bare name of an
      installed preset (``quickstart``: `preset_names`), found from any working directory.
  """
  path = pathlib.Path(path_or_name)
  if not path.is_file():
    if path.suffix or path.parent != pathlib.Path("."):
      raise ConfigError(f"--config {path}: no such file")
    preset = importlib.resources.files(PRESETS_PACKAGE) / f"{path.name}.py"
    if not preset.is_file():
      raise ConfigError(
        f"--config {path}: no such file, and no preset of that name "
        f"(presets: {', '.join(preset_names())})"
      )
    with importlib.resources.as_file(preset) as preset_path:
      return load_config(preset_path)
  if path.suffix != ".py":
    raise ConfigError(f"--config {path}: a preset is a Python file (.py) defining get_config()")
  spec = importlib.util.spec_from_file_location(f"fdio_preset_{path.stem}", path)
  module = importlib.util.module_from_spec(spec)
  try:
    spec.loader.exec_module(module)
    get_config = getattr(module, "get_config", None)
    config = None if get_config is None else get_config()
  except Exception as e:  # the preset's own code: its mistake, reported where it is
    raise ConfigError(f"--config {path}: {_preset_failure(path, e)}") from e
  if get_config is None:
    raise ConfigError(f"--config {path}: defines no get_config()")
  if not isinstance(config, ExperimentConfig):
    raise ConfigError(
      f"--config {path}: get_config() returned {type(config).__name__}, not an ExperimentConfig"
    )
  return check_config(config)


def _preset_failure(path: pathlib.Path, error: Exception) -> str:
  """What went wrong in a preset file, with its line: a syntax error, an exception, a typo.

  A field the schema lacks (``config.train.epoch = 4``) is refused by its section
  (`fdio_jax.config_fields.ConfigSection`), naming the nearest field.
  """
  if isinstance(error, SyntaxError):  # IndentationError too; raised before any line ran
    line = f"line {error.lineno}: " if error.lineno else ""
    return f"{line}{type(error).__name__}: {error.msg}"
  here = path.resolve()
  frames = [
    f for f in traceback.extract_tb(error.__traceback__) if pathlib.Path(f.filename) == here
  ]
  where = f"line {frames[-1].lineno}: " if frames else ""
  if isinstance(error, ConfigError):
    return f"{where}{error}"
  if isinstance(error, TypeError) and not frames:  # get_config's own signature
    return f"get_config() must take no arguments ({error})"
  return f"{where}{type(error).__name__}: {error}"


def describe_fields(config: ExperimentConfig | None = None) -> str:
  """Every ``--config.section.field`` of `config`, one per line with its type and value, by section.

  `config` defaults to `default_config()`; the model section lists the fields of `config`'s model.
  """
  config = default_config() if config is None else config
  lines = []
  for section in dataclasses.fields(config):
    value = getattr(config, section.name)
    if section.name == "model":
      lines.append(f"model: (the fields of model {value.name!r}; each model has its own)")
    else:
      lines.append(f"{section.name}:")
    types_ = typing.get_type_hints(type(value))
    for f in dataclasses.fields(value):
      kind = _type_name(types_[f.name])
      lines.append(f"  --config.{section.name}.{f.name}  {kind} = {getattr(value, f.name)!r}")
  return "\n".join(lines)


def _type_name(tp) -> str:
  """``int``, ``float | None``, ``tuple[int, ...]``, ``'centre' | 'ronin'`` (a Literal's values)."""
  if typing.get_origin(tp) is typing.Literal:
    return " | ".join(repr(v) for v in typing.get_args(tp))
  return tp.__name__ if isinstance(tp, type) else str(tp).replace("typing.", "")


def apply_overrides(config: ExperimentConfig, overrides: list[str]) -> ExperimentConfig:
  """Applies ``--config.section.field=value`` arguments, then checks the config.

  ``--config.model.name`` is applied first, wherever it stands, so that the other model fields
  given beside it are fields of the new model.
  """
  parsed = []
  for arg in overrides:
    if not arg.startswith("--config.") or "=" not in arg:
      raise ConfigError(
        f"unrecognised argument {arg!r}; overrides look like --config.section.field=value"
      )
    key, raw = arg[len("--config.") :].split("=", 1)
    parsed.append((key, _parse_literal(raw)))
  for key, value in sorted(parsed, key=lambda kv: kv[0] != "model.name"):
    _set(config, key, value)
  return check_config(config)


def _parse_literal(raw: str) -> Any:
  try:
    return ast.literal_eval(raw)
  except (ValueError, SyntaxError):
    return raw  # a bare string such as a path or a model name


def _set(config: ExperimentConfig, key: str, value: Any) -> None:
  parts = key.split(".")
  if len(parts) != 2:
    hint = (
      f"; model fields are set directly, as --config.model.{parts[2]}=..."
      if parts[:2] == ["model", "options"] and len(parts) == 3
      else ""
    )
    raise ConfigError(f"config key {key!r}: expected section.field{hint}")
  section_name, field = parts
  if key in _RETIRED_KEYS:
    moved = _RETIRED_KEYS[key]
    raise ConfigError(
      f"config key {key!r} is retired: "
      + (f"use {moved}" if moved else "eval.batch_size serves both passes")
    )
  if section_name == "model":
    if field == "name":
      config.model = renamed_model_config(config.model, value)
    else:
      config.model = model_config(
        config.model.name,
        **{
          **{
            f.name: getattr(config.model, f.name)
            for f in dataclasses.fields(config.model)
            if f.name != "name"
          },
          field: value,
        },
      )
    return
  section = getattr(config, section_name, None)
  if not dataclasses.is_dataclass(section):
    sections = [f.name for f in dataclasses.fields(config)]
    raise ConfigError(f"config key {key!r}: no section {section_name!r} (sections: {sections})")
  types_ = typing.get_type_hints(type(section))
  if field not in types_:
    raise ConfigError(
      f"config key {key!r}: section {section_name!r} has no field {field!r} "
      f"(fields: {sorted(types_)})"
    )
  setattr(section, field, coerce(key, value, types_[field]))


def save_config(config: ExperimentConfig, path: str | os.PathLike) -> None:
  pathlib.Path(path).write_text(json.dumps(config.to_dict(), indent=2, sort_keys=True) + "\n")


def read_config(path: str | os.PathLike) -> ExperimentConfig:
  path = pathlib.Path(path)
  try:
    return from_dict(json.loads(path.read_text()))
  # ValueError: unparsable JSON, and bytes that are not UTF-8 (UnicodeDecodeError).
  # AttributeError, TypeError: a file or a section that is not an object (a list, a number).
  except (OSError, ValueError, AttributeError, TypeError) as e:
    raise ConfigError(f"{path}: cannot read the resolved config ({e})") from e

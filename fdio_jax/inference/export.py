"""The eval-mode forward of a trained model, serialised with `jax.export`: runs with JAX alone.

An export folder (`export_forward`, ``fdio export``) holds
- ``forward.jax_export``: the serialised `jax.export.Exported` of the eval-mode forward
  (`fdio_jax.models.base.eval_forward`) with the weights and BatchNorm statistics embedded as
  constants, for a symbolic batch dimension, lowered for the platforms cpu, cuda and tpu;
- ``contract.json``: what goes in and comes out, and how the file was made:
  ``input`` shape ["batch", window, 6] float32, the channels [gyro x, y, z (rad/s), specific force
  x, y, z (m/s^2, gravity included: about +9.81 on z at rest)] rotated into the z-up,
  heading-agnostic world frame of the orientation source the model was trained with
  (``orientation``: "device", the phone's own attitude estimate, or "reference", the ground truth),
  sampled at 200 Hz, one window = ``window`` samples; ``output`` shape ["batch", 2] float32, the
  mean horizontal velocity (x, y) over the window in m/s in that same frame; the model name, the
  JAX version and calling-convention version of the export, its platforms, the size and SHA-256 of
  forward.jax_export and where it came from;
- ``config.json``: the run's resolved experiment config (as a weights folder's);
- ``mean_train_velocity.json``: the mean training-window velocity (2,) m/s (the constant
  predictor every evaluation reports beside the model).

From plain JAX (no fdio_jax; ``windows`` a (b, window, 6) float32 array as above)::

  import jax
  exported = jax.export.deserialize(open("DIR/forward.jax_export", "rb").read())
  velocity = exported.call(windows)  # (b, 2) float32, m/s

`load_exported` does the same after checking the folder: the file's SHA-256 against the contract,
the exported shapes against the contract, the platform, and each call's input shape.
"""

from __future__ import annotations

import hashlib
import json
import os
import pathlib
import shutil
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from fdio_jax.config import ExperimentConfig, read_config, save_config
from fdio_jax.data.record import RATE_HZ
from fdio_jax.errors import FdioError
from fdio_jax.eval.mean_train_velocity import MEAN_VELOCITY_JSON, load_mean_velocity
from fdio_jax.inference.weights import WEIGHTS_FILE
from fdio_jax.models.base import eval_forward

EXPORT_FILE = "forward.jax_export"
CONTRACT_FILE = "contract.json"
# jax.export lowers for all three from a CPU-only host (cross-platform lowering; checked for every
# model of the zoo on JAX 0.10.2), so one file serves a laptop, a GPU and a TPU.
PLATFORMS = ("cpu", "cuda", "tpu")
INPUT_CHANNELS = (
  ("gyro_x", "rad/s"),
  ("gyro_y", "rad/s"),
  ("gyro_z", "rad/s"),
  ("specific_force_x", "m/s^2"),
  ("specific_force_y", "m/s^2"),
  ("specific_force_z", "m/s^2"),
)
OUTPUT_CHANNELS = (("velocity_x", "m/s"), ("velocity_y", "m/s"))


def source_kind(folder: str | os.PathLike) -> str:
  """The kind of a model folder: "weights" or "workdir".

  "weights" for a weights folder (`fdio_jax.inference.export_weights`: weights.msgpack beside
  config.json), "workdir" for a training workdir (config.json and a best/ checkpoint folder).

  Raises:
    FdioError: `folder` is neither (names the folder and what it lacks).
  """
  folder = pathlib.Path(folder)
  if not folder.is_dir():
    raise FdioError(f"{folder}: not a directory")
  if not (folder / "config.json").is_file():
    raise FdioError(f"{folder}: no config.json; not a training workdir or a weights folder")
  if (folder / WEIGHTS_FILE).is_file():
    if not (folder / MEAN_VELOCITY_JSON).is_file():
      raise FdioError(f"{folder}: a weights folder without {MEAN_VELOCITY_JSON}")
    return "weights"
  if (folder / "best").is_dir():
    return "workdir"
  raise FdioError(
    f"{folder}: neither a best/ checkpoint (training workdir) nor {WEIGHTS_FILE} (weights folder)"
  )


def export_forward(
  model: nnx.Module, config: ExperimentConfig, source: str | os.PathLike, out: str | os.PathLike
) -> pathlib.Path:
  """Writes the eval-mode forward of `model` as an export folder `out` (module docstring).

  Args:
    model, config: the trained model of `source` and its config (`load_weights` for a weights
      folder; `fdio_jax.train.checkpoint.load_trained` reads either kind).
    source: the training workdir or weights folder (`fdio export-weights`) they come from, told
      apart by what it holds (`source_kind`); its mean training velocity goes along; only read.
    out: the folder to write; created, or overwritten file by file if it exists.

  Returns:
    The folder `out`. Its forward maps (b, window, 6) float32 windows [gyro rad/s, specific force
    m/s^2; z-up, heading-agnostic world frame of ``config.data.orientation``; 200 Hz] to (b, 2)
    float32 mean horizontal velocities in m/s in that frame, for any b >= 1.

  Raises:
    FdioError: `source` is neither a workdir nor a weights folder, or its model cannot be loaded.
  """
  source, out = pathlib.Path(source), pathlib.Path(out)
  kind = source_kind(source)  # refuses anything else, naming what it lacks
  window, channels = config.model.window, config.model.in_channels
  spec = jax.ShapeDtypeStruct(jax.export.symbolic_shape(f"b, {window}, {channels}"), jnp.float32)
  exported = jax.export.export(jax.jit(eval_forward(model)), platforms=PLATFORMS)(spec)
  blob = bytes(exported.serialize())
  out.mkdir(parents=True, exist_ok=True)
  (out / EXPORT_FILE).write_bytes(blob)
  save_config(config, out / "config.json")
  if kind == "workdir":
    # Computed (and cached in the workdir) for a run that predates the file.
    load_mean_velocity(config, source)
  shutil.copyfile(source / MEAN_VELOCITY_JSON, out / MEAN_VELOCITY_JSON)
  contract = _contract(config, exported, blob)
  contract["jax_version"] = jax.__version__
  contract["source"] = {"kind": kind, "name": source.resolve().name}
  (out / CONTRACT_FILE).write_text(json.dumps(contract, indent=2) + "\n")
  return out


def _contract(config: ExperimentConfig, exported: jax.export.Exported, blob: bytes) -> dict:
  """The contract of an export: what `export_forward` writes and `load_exported` checks.

  Everything but the two informational fields (``jax_version``, ``source``), from the config the
  forward was exported with and the serialised forward itself.
  """
  window, channels = config.model.window, config.model.in_channels
  return {
    "model": config.model.name,
    "input": {
      "shape": ["batch", window, channels],
      "dtype": "float32",
      "channels": [{"name": n, "unit": u} for n, u in INPUT_CHANNELS],
      "frame": (
        "z-up, heading-agnostic world frame (arbitrary yaw) of the orientation source the model "
        "was trained with; specific force includes gravity (about +9.81 m/s^2 on z at rest)"
      ),
      "orientation": config.data.orientation,
      "sample_rate_hz": RATE_HZ,
      "window_samples": window,
    },
    "output": {
      "shape": ["batch", config.model.out_dim],
      "dtype": "float32",
      "channels": [{"name": n, "unit": u} for n, u in OUTPUT_CHANNELS],
      "meaning": "mean horizontal velocity over the window, in the input's frame",
    },
    "file": EXPORT_FILE,
    "bytes": len(blob),
    "sha256": hashlib.sha256(blob).hexdigest(),
    "platforms": list(exported.platforms),
    "calling_convention_version": exported.calling_convention_version,
  }


def _differences(found: Any, expected: Any, key: str = "") -> list[str]:
  """'key: contract A, export B' for each leaf where a contract differs from the expected one."""
  if isinstance(expected, dict) and isinstance(found, dict):
    return [
      d
      for k in expected
      for d in _differences(found.get(k, "(absent)"), expected[k], f"{key}.{k}" if key else k)
    ]
  return [] if found == expected else [f"{key}: contract {found!r}, export {expected!r}"]


def load_exported(folder: str | os.PathLike) -> Callable[[jax.Array], jax.Array]:
  """The forward of an export folder, checked against its contract; builds no model.

  JAX, JSON and NumPy only.

  Returns:
    forward(windows) -> velocities: windows (b, window, 6) array, cast to float32 [gyro rad/s,
    specific force m/s^2; z-up, heading-agnostic world frame of the contract's orientation source;
    200 Hz], any b >= 1; velocities (b, 2) float32 jax.Array, mean horizontal velocity over each
    window in m/s in that frame. It raises FdioError for windows of another shape.

  Raises:
    FdioError: one line naming the file and the problem: contract.json or forward.jax_export
      missing or unreadable, a SHA-256 that differs from the contract's, exported shapes that
      differ from the contract's, or a platform or calling convention this JAX cannot run.
  """
  folder = pathlib.Path(folder)
  contract_path, export_path = folder / CONTRACT_FILE, folder / EXPORT_FILE
  for path in (contract_path, export_path, folder / "config.json"):
    if not path.is_file():
      raise FdioError(f"{path}: missing; is {folder} an export folder (`fdio export`)?")
  try:
    contract = json.loads(contract_path.read_text())
    blob = export_path.read_bytes()
  except (OSError, ValueError) as e:
    raise FdioError(f"{getattr(e, 'filename', None) or contract_path}: cannot be read ({e})") from e
  if not isinstance(contract, dict) or not isinstance(contract.get("sha256"), str):
    raise FdioError(f"{contract_path}: not an export contract (no sha256 of {EXPORT_FILE})")
  if hashlib.sha256(blob).hexdigest() != contract["sha256"]:
    raise FdioError(
      f"{export_path}: SHA-256 differs from {CONTRACT_FILE}'s (damaged or replaced file)"
    )
  try:
    exported = jax.export.deserialize(bytearray(blob))
  except Exception as e:  # flatbuffers and jax raise several unrelated types for a bad file
    raise FdioError(f"{export_path}: cannot be deserialised ({type(e).__name__}: {e})") from e
  config = read_config(folder / "config.json")
  (x_aval,), (y_aval,) = exported.in_avals, exported.out_avals
  holds = ((*x_aval.shape[1:], str(x_aval.dtype)), (*y_aval.shape[1:], str(y_aval.dtype)))
  built = (
    (config.model.window, config.model.in_channels, "float32"),
    (config.model.out_dim, "float32"),
  )
  if holds != built:
    raise FdioError(
      f"{export_path}: maps (batch, {', '.join(map(str, holds[0]))}) to (batch, "
      f"{', '.join(map(str, holds[1]))}), but {folder / 'config.json'} builds (batch, "
      f"{', '.join(map(str, built[0]))}) to (batch, {', '.join(map(str, built[1]))})"
    )
  # Every field of the contract, against what the export and its config hold.
  if diff := _differences(contract, _contract(config, exported, blob)):
    raise FdioError(
      f"{contract_path}: does not describe {EXPORT_FILE} and config.json ({'; '.join(diff)}); "
      "export the model again"
    )
  platform = jax.export.default_export_platform()
  if platform not in exported.platforms:
    raise FdioError(
      f"{export_path}: exported for {', '.join(exported.platforms)}; this JAX runs on {platform}"
    )
  version = exported.calling_convention_version
  low = jax.export.minimum_supported_calling_convention_version
  high = jax.export.maximum_supported_calling_convention_version
  if not low <= version <= high:
    raise FdioError(
      f"{export_path}: calling convention {version} (JAX {contract.get('jax_version')}); JAX "
      f"{jax.__version__} runs {low} to {high}"
    )
  expected_in = (config.model.window, config.model.in_channels)

  def forward(windows) -> jax.Array:
    if not isinstance(windows, jax.Array):  # a device array stays where it is
      try:
        windows = np.asarray(windows)
      except (TypeError, ValueError) as e:  # ragged nested lists
        raise FdioError(f"{export_path}: windows must be an array of numbers ({e})") from None
    if windows.dtype.kind not in "fiu":
      raise FdioError(f"{export_path}: windows must be real numbers, got dtype {windows.dtype}")
    windows = jnp.asarray(windows, jnp.float32)
    shape = tuple(windows.shape)
    if len(shape) != 1 + len(expected_in) or shape[1:] != expected_in or shape[0] < 1:
      raise FdioError(
        f"{export_path}: expects (batch, {', '.join(map(str, expected_in))}) windows, got {shape}"
      )
    return exported.call(windows)

  return forward

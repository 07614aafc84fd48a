"""Weights-only exports of a trained model: all a user needs to run it without the training workdir.

A weights folder holds
- ``weights.msgpack``: the eval-mode model state (parameters and BatchNorm statistics; no optimizer
  state, no RNG streams) as flax's msgpack of the state's pure dict, its floating-point arrays in
  float32 or, exported with ``dtype="float16"``, in about half the bytes (the large arrays
  rounded to float16, the small ones kept float32: `FLOAT16_MIN_SIZE`);
- ``config.json``: the run's resolved experiment config (the model section rebuilds the network;
  the data section says how its windows were made);
- ``mean_train_velocity.json``: the mean training-window velocity (the "mean_velocity" predictor
  that every evaluation reports beside the model);
- ``weights.json``: a manifest (model, parameter count, SHA-256, size and storage dtype of
  weights.msgpack, the source run's commit, best epoch and validation MSE);
- ``MODEL_CARD.md``: training data and protocol, the scores of the source run with their alignment
  and orientation source beside the zero-velocity predictor's, and the known limits.

`load_weights` rebuilds the model from it (training can start from such a folder too:
``train.init_from``); `fdio evaluate --weights DIR` scores it.
"""

from __future__ import annotations

import hashlib
import json
import os
import pathlib
import shutil

import jax
import numpy as np
from flax import nnx, serialization

from fdio_jax.choices import StorageDtype
from fdio_jax.config import (
  ExperimentConfig,
  model_to_restore,
  read_config,
  save_config,
  trained_under,
  trained_under_difference,
)
from fdio_jax.data.readers import DATASET_FACTS
from fdio_jax.errors import FdioError
from fdio_jax.eval.mean_train_velocity import (
  MEAN_VELOCITY_JSON,
  load_mean_velocity,
  read_mean_velocity,
)
from fdio_jax.metrics_log import METRICS_JSONL, read_metrics
from fdio_jax.models.summary import count_params

MANIFEST_FILE = "weights.json"
CARD_FILE = "MODEL_CARD.md"
_FLOAT16_MAX = float(np.finfo(np.float16).max)
# A float16 export rounds only the arrays of at least this many values (the weight matrices, which
# hold the bytes). The small ones stay float32: biases, norm scales and running statistics, and
# the input layer's kernel, where rounding becomes a bias on every window's velocity (the raw
# accelerometer carries gravity's 9.8 m/s^2). The scores this rule keeps: docs/inference.md.
FLOAT16_MIN_SIZE = 4096


# A weights folder's state file (`export_weights` writes the folder).
WEIGHTS_FILE = "weights.msgpack"


def weights_state(model: nnx.Module) -> nnx.State:
  """What a weights folder keeps of `model`: parameters and BatchNorm statistics.

  RNG streams are reseeded for training and unused in eval mode, so they are not part of the
  weights.
  """
  return nnx.state(model, nnx.Not(nnx.RngState))


def load_weights(folder: str | os.PathLike) -> tuple[nnx.Module, ExperimentConfig]:
  """The model of a weights folder, in eval mode, with the config it was trained under.

  Nothing is computed from an unverified file: weights.msgpack must have the SHA-256 and size
  that weights.json records, weights.json must name the model config.json builds and its
  parameter count, and every array must have the shape of that network, the dtype its storage
  records (`FLOAT16_MIN_SIZE`) and finite values.

  Raises:
    FdioError: a file of the folder is missing or unreadable, or one of the checks above fails
      (names the file and the first mismatch).

  Examples:
    The published FDIO (from the repository's root): its name and window, and one velocity
    (m/s) for one window of a phone lying still and flat (gravity's 9.81 m/s^2 on z):

    >>> import numpy as np
    >>> from fdio_jax.inference import load_weights
    >>> from fdio_jax.models.base import eval_forward
    >>> model, config = load_weights("weights/fdio-mix-s1")
    >>> config.model.name, config.model.window
    ('fdio', 200)
    >>> still = np.zeros((1, 200, 6), np.float32)
    >>> still[..., 5] = 9.81
    >>> eval_forward(model)(still).shape
    (1, 2)
  """
  folder = pathlib.Path(folder)
  for name in ("config.json", WEIGHTS_FILE, MEAN_VELOCITY_JSON):
    if not (folder / name).is_file():
      raise FdioError(f"{folder}: no {name}; is this a weights folder (`fdio export-weights`)?")
  config = read_config(folder / "config.json")
  read_mean_velocity(folder / MEAN_VELOCITY_JSON)  # the evaluations' mean-velocity predictor
  manifest = read_manifest(folder)
  path = folder / WEIGHTS_FILE
  blob = path.read_bytes()
  digest = hashlib.sha256(blob).hexdigest()
  if (digest, len(blob)) != (manifest["sha256"], manifest["bytes"]):
    raise FdioError(
      f"{path}: SHA-256 {digest[:16]}... of {len(blob)} bytes, not the "
      f"{manifest['sha256'][:16]}... of {manifest['bytes']} bytes that {folder / MANIFEST_FILE} "
      "records: the file is damaged or was changed; export the weights again"
    )
  if manifest["model"] != config.model.name:
    raise FdioError(
      f"{folder / MANIFEST_FILE}: model {manifest['model']!r}, but {folder / 'config.json'} "
      f"builds {config.model.name!r}"
    )
  if diff := trained_under_difference(manifest["trained_under"], config):
    raise FdioError(
      f"{folder / 'config.json'}: is not the config these weights were trained under "
      f"({'; '.join(diff)}, {MANIFEST_FILE} records): it would build another network; restore "
      "the folder's config.json"
    )
  model = model_to_restore(config)
  model.eval()
  if count_params(model) != manifest["params"]:
    raise FdioError(
      f"{folder / MANIFEST_FILE}: {manifest['params']:,} parameters, but the "
      f"{config.model.name} network of {folder / 'config.json'} has {count_params(model):,}"
    )
  template = weights_state(model)
  try:
    saved = serialization.msgpack_restore(blob)
  except Exception as e:  # msgpack raises several unrelated types for a damaged file
    raise FdioError(f"{path}: cannot be read as msgpack ({e})") from e
  if not isinstance(saved, dict):
    raise FdioError(f"{path}: holds a {type(saved).__name__}, not a model state")
  expected = _flat_shapes(nnx.to_pure_dict(template))
  found = _flat_shapes(saved)
  if expected != found:
    diff = sorted(set(expected.items()) ^ set(found.items()))
    raise FdioError(
      f"{path}: does not fit the {config.model.name} network of "
      f"{folder / 'config.json'} (first mismatch: {diff[0][0]})"
    )
  _check_arrays(path, saved, _flat_dtypes(nnx.to_pure_dict(template)), manifest["dtype"])
  # A float16 folder (`export_weights(..., dtype="float16")`) comes back in the network's dtypes.
  nnx.replace_by_pure_dict(template, _as_dtypes(saved, _flat_dtypes(nnx.to_pure_dict(template))))
  nnx.update(model, template)
  return model, config


def export_weights(
  model: nnx.Module,
  config: ExperimentConfig,
  workdir: str | os.PathLike,
  out: str | os.PathLike,
  *,
  dtype: StorageDtype = "float32",
) -> pathlib.Path:
  """Writes `model`, the best checkpoint of `workdir`, as a weights folder `out` (module docstring).

  Args:
    model, config: the workdir's best model and its config (`fdio_jax.train.restore_best`, which
      reads the trainer's checkpoints: this module does not).
    workdir: the training workdir they come from; its run.json, metrics.jsonl and
      eval/*/results.json reports (written at the end of training or by `fdio evaluate`) go into
      the manifest and the model card.
    out: the folder to write; created, or overwritten file by file if it exists.
    dtype: how the floating-point arrays are stored: "float32", the trained values bit for bit,
      or "float16", about half the bytes: the arrays of `FLOAT16_MIN_SIZE` values or more are
      rounded to 11 significant bits, the smaller ones kept float32 (`load_weights` turns all back
      into the network's float32). A value beyond float16's range (65504) is refused.

  Returns:
    The folder `out`.

  Raises:
    FdioError: dtype "float16" and a state value that float16 cannot hold.
  """
  workdir, out = pathlib.Path(workdir), pathlib.Path(out)
  state = _stored(nnx.to_pure_dict(weights_state(model)), dtype, workdir)
  out.mkdir(parents=True, exist_ok=True)
  blob = serialization.msgpack_serialize(state)
  (out / WEIGHTS_FILE).write_bytes(blob)
  save_config(config, out / "config.json")
  # Computed (and cached in the workdir) for a run that predates the file.
  load_mean_velocity(config, workdir)
  shutil.copyfile(workdir / MEAN_VELOCITY_JSON, out / MEAN_VELOCITY_JSON)
  run = _read_json(workdir / "run.json") or {}
  epochs = [r for r in read_metrics(workdir / METRICS_JSONL) if r.get("type") == "epoch"]
  best = min(epochs, key=lambda r: r["val_mse"]) if epochs else None
  manifest = {
    "model": config.model.name,
    "params": count_params(model),
    "trained_under": trained_under(config),
    **_storage(blob, dtype),
    "source_workdir": workdir.name,
    "source_commit": (run.get("invocations") or [{}])[0].get("commit"),
    "best_epoch": best["epoch"] if best else None,
    "best_val_mse": best["val_mse"] if best else None,
    "epochs_trained": len(epochs),
  }
  (out / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2) + "\n")
  (out / CARD_FILE).write_text(model_card(config, manifest, run, _reports(workdir)))
  return out


def convert_weights(
  folder: str | os.PathLike, out: str | os.PathLike, *, dtype: StorageDtype
) -> pathlib.Path:
  """Writes weights folder `folder` again as `out` with its arrays stored as `dtype`.

  For a folder whose training workdir is gone: the config, mean training velocity and model card
  are carried over (the card's storage line rewritten), the manifest records the new file and the
  one it came from (``converted_from``: SHA-256 and dtype). Going to float16 rounds as
  `export_weights` does; going back to float32 cannot restore the bits that rounding dropped.

  Args:
    folder: a weights folder (`export_weights`); `load_weights` must accept it.
    out: the folder to write (not `folder` itself).
    dtype: "float32" or "float16", as in `export_weights`.

  Returns:
    The folder `out`.

  Raises:
    FdioError: `folder` is not a loadable weights folder, `out` is `folder`, or a value is beyond
      float16's range.
  """
  folder, out = pathlib.Path(folder), pathlib.Path(out)
  if out.resolve() == folder.resolve():
    raise FdioError(f"{folder}: write the converted weights to another folder (--out)")
  model, config = load_weights(folder)  # checks the folder against the network its config builds
  manifest = read_manifest(folder)
  state = _stored(nnx.to_pure_dict(weights_state(model)), dtype, folder)
  blob = serialization.msgpack_serialize(state)
  out.mkdir(parents=True, exist_ok=True)
  (out / WEIGHTS_FILE).write_bytes(blob)
  for name in ("config.json", MEAN_VELOCITY_JSON):
    shutil.copyfile(folder / name, out / name)
  converted = {
    **{k: v for k, v in manifest.items() if k != "float16_min_size"},
    "trained_under": trained_under(config),  # checked against config.json by load_weights
    **_storage(blob, dtype),
    "converted_from": {
      "sha256": manifest["sha256"],
      "dtype": manifest.get("dtype", "float32"),
    },
  }
  (out / MANIFEST_FILE).write_text(json.dumps(converted, indent=2) + "\n")
  card = (folder / CARD_FILE).read_text()
  if _storage_line(manifest) not in card:
    raise FdioError(f"{folder / CARD_FILE}: its storage line does not match {MANIFEST_FILE}")
  (out / CARD_FILE).write_text(card.replace(_storage_line(manifest), _storage_line(converted)))
  return out


def _storage_line(manifest: dict) -> str:
  """The model card's line on the stored file (`model_card`, `convert_weights`)."""
  # A manifest from before the storage dtype was recorded (float32) keeps its line as written.
  line = (
    f"{manifest['params']:,} parameters; `{WEIGHTS_FILE}` {manifest['bytes'] / 1e6:.1f} MB"
    + (f" ({manifest['dtype']})" if "dtype" in manifest else "")
    + f", SHA-256 `{manifest['sha256'][:16]}...`."
  )
  if manifest.get("dtype") == "float16":
    line += (
      f" Its arrays of {manifest['float16_min_size']:,} values or more are stored rounded to "
      "float16: the scores below are the float32 weights', and this storage moves them by under "
      "1 % (measured: docs/inference.md)."
    )
  if "converted_from" in manifest:
    source = manifest["converted_from"]
    line += (
      f" Converted from the {source['dtype']} export (SHA-256 `{source['sha256'][:16]}...`) "
      "by `fdio export-weights --weights`."
    )
  return line


def _storage(blob: bytes, dtype: StorageDtype) -> dict:
  """The manifest's record of the stored file."""
  return {
    "sha256": hashlib.sha256(blob).hexdigest(),
    "bytes": len(blob),
    "dtype": dtype,
    **({"float16_min_size": FLOAT16_MIN_SIZE} if dtype == "float16" else {}),
  }


def _stored(tree: dict, dtype: StorageDtype, source: pathlib.Path) -> dict:
  """The state's pure dict with its floating-point arrays as `dtype` (`export_weights`)."""

  def cast(path, leaf):
    leaf = np.asarray(leaf)
    if leaf.dtype.kind != "f" or leaf.dtype == dtype or leaf.size < FLOAT16_MIN_SIZE:
      return leaf
    if dtype == "float16" and np.abs(leaf[np.isfinite(leaf)]).max(initial=0.0) > _FLOAT16_MAX:
      name = "/".join(str(getattr(k, "key", k)) for k in path)
      raise FdioError(
        f"{source}: {name} holds values beyond float16's range ({_FLOAT16_MAX:g}): "
        "export it as float32"
      )
    return leaf.astype(dtype)

  return jax.tree_util.tree_map_with_path(cast, tree)


def model_card(config: ExperimentConfig, manifest: dict, run: dict, reports: dict) -> str:
  """The markdown model card of a weights folder (module docstring), from the source run."""
  data, optim, train = config.data, config.optim, config.train
  datasets = data.datasets()
  invocations = run.get("invocations") or [{}]
  machine = invocations[-1].get("machine") or {}
  described = [
    f"`{d.name}` (format `{d.format}`, train split `{d.train_split}`, validation split "
    f"`{d.val_split}`, test split `{d.test_split}`"
    + (f", sampling weight {d.weight:g}" if len(datasets) > 1 else "")
    + ")"
    for d in datasets
  ]
  facts = {d.name: DATASET_FACTS.get(d.format) for d in datasets}
  known = {name: f for name, f in facts.items() if f is not None}
  augment = [
    f"random shift up to {data.max_shift} samples",
    f"random yaw {'on' if data.rotate else 'off'}",
  ]
  if tuple(data.speed_warp) != (1.0, 1.0):
    augment.append(
      f"the walk played {data.speed_warp[0]:g}-{data.speed_warp[1]:g} times faster (speed_warp)"
    )
  if tuple(data.acc_gain) != (1.0, 1.0):
    augment.append(
      f"the specific force less gravity scaled by {data.acc_gain[0]:g}-{data.acc_gain[1]:g} "
      "(acc_gain)"
    )
  if data.bias_noise or data.gravity_tilt_noise:
    augment.append(f"bias noise {data.bias_noise:g}, gravity tilt {data.gravity_tilt_noise:g} rad")
  heading = (
    "rotated once by the start heading ("
    + "; ".join(f"`{name}`: {f['start_heading']}" for name, f in known.items())
    + ")"
    if known
    else "rotated once by the start heading (docs/evaluation.md)"
  )
  lines = [
    f"# {manifest['model']} on {' + '.join(d.name for d in datasets)} "
    f"({manifest['source_workdir']})",
    "",
    _storage_line(manifest),
    "",
    "## Training data and protocol",
    "",
    f"- Data: {'; '.join(described)}; the validation "
    + (f"splits' {data.selection} MSE" if len(datasets) > 1 else "split")
    + " picked the checkpoint and drove the schedule.",
    f"- Input: {config.model.window}-sample windows (200 Hz) every {data.stride} samples, gyro "
    f"(rad/s) and accelerometer (m/s^2) rotated by the `{data.orientation}` orientation into a "
    "gravity-aligned frame; output: the window's mean horizontal velocity (m/s) in that frame.",
    f"- Augmentation: {', '.join(augment)}.",
    f"- Optimiser: Adam at {optim.lr:g}, reduce-on-plateau factor {optim.plateau_factor:g} "
    f"(patience {optim.plateau_patience}) on validation MSE, at most {train.epochs} epochs, "
    f"batch {train.batch_size}, seed {train.seed}.",
    f"- Trained {manifest['epochs_trained']} epochs; best validation MSE "
    + (
      f"{manifest['best_val_mse']:.5f} (m/s)^2 at epoch {manifest['best_epoch']}."
      if manifest["best_val_mse"] is not None
      else "not recorded."
    ),
    f"- Source: commit `{(manifest['source_commit'] or 'unknown')[:10]}`, command "
    f"`{invocations[0].get('command', 'not recorded')}`, on {machine.get('cpu', 'unknown')} "
    f"({machine.get('backend', 'unknown')}), {run.get('total_wall_s', 0) / 60:.0f} min.",
    "",
    "## Scores of the source run",
    "",
    "ATE and RTE in m (RoNIN convention: RMS over x and y; RTE over 1 minute), PDE in % of the "
    "true path length. "
    f"`start`: started at the true start, {heading}, never corrected "
    "(what a user gets); `rigid`: one rotation and translation fitted over the whole sequence "
    "(the FDIO paper's global alignment); `frame`: against the ground truth in the orientation "
    "estimate's own frame (network error alone).",
    "",
    "| split (role) | sequences | orientation | ATE start | ATE rigid | ATE frame | RTE start | "
    "PDE start (%) | zero-velocity ATE start | ratio to zero |",
    "|---|---|---|---|---|---|---|---|---|---|",
  ]
  for label, report in sorted(reports.items()):
    mean = report["mean"]
    zero = mean["baselines"]["zero_velocity"]
    cell = lambda row, key="ate_ronin_m", scale=1.0: (
      "-" if row is None else f"{scale * row[key]:.{2 if scale != 1 else 3}f}"
    )
    lines.append(
      f"| {label} ({report.get('role', '?')}) | {report['num_sequences']} | "
      f"{report['orientation']} | {cell(mean['start'])} | {cell(mean['rigid'])} | "
      f"{cell(mean['frame'])} | {cell(mean['start'], 'rte_ronin_m')} | "
      f"{cell(mean['start'], 'pde', 100.0)} | {cell(zero['start'])} | "
      f"{mean['ate_ratio_to_zero']['start']:.2f} |"
    )
  if not reports:
    lines.append("| (no evaluation report in the source workdir) | | | | | | | | | |")
  lines += [
    "",
    "## Known limits",
    "",
    f"- Trained on {len(datasets)} dataset{'s' if len(datasets) > 1 else ''} "
    f"({', '.join(f'`{d.name}`' for d in datasets)}) with one seed; scores over a few sequences "
    "(the table's count) are noisy, and the validation split's are selection numbers (it "
    "picked the checkpoint), not a held-out test.",
    f"- The `{data.orientation}` orientation: "
    + (
      "the phone's own attitude estimate, whose yaw drifts; the `start` score includes that drift."
      if data.orientation == "device"
      else "the ground-truth orientation, which a user does not have."
    ),
    "- Placements and orientation seen in training: "
    + (
      "; ".join(
        f"`{name}`: {f['placements']}, rotated by {f['device_orientation']}"
        for name, f in known.items()
      )
      if known
      else "those of the training data (docs/data.md)"
    )
    + ". Other placements (a pocket, a bag, a phone at the ear) are untested.",
    "- The network assumes 200 Hz input and the window and frame above; other rates must be "
    "resampled.",
    "",
    "## Use",
    "",
    "```",
    "fdio evaluate --weights THIS_FOLDER --data ROOT --format FORMAT --split SPLIT "
    "--out REPORT_DIR",
    "fdio predict --weights THIS_FOLDER --data ROOT --format csv --out TRACKS_DIR",
    "fdio export --weights THIS_FOLDER --out EXPORT_DIR",
    "```",
    "",
    "`fdio predict` writes a track (CSV and figure) of every recording, ground truth or not "
    "(`--format csv`: one's own phone recordings, docs/recording_format.md); `fdio export` "
    "writes the forward as a `jax.export` file that runs with JAX alone. In Python: "
    "`model, config = fdio_jax.inference.load_weights(folder)`; `model(x)` maps "
    f"(b, {config.model.window}, 6) windows to (b, 2) velocities in m/s; "
    "`fdio_jax.inference.Streamer.from_model(model, config)` runs it on samples as they arrive.",
  ]
  return "\n".join(lines) + "\n"


def read_manifest(folder: pathlib.Path) -> dict:
  """A weights folder's weights.json, its fields checked: model, params, sha256, bytes, dtype.

  Raises:
    FdioError: the file is missing, not JSON, or a field is missing or of the wrong kind.
  """
  path = pathlib.Path(folder) / MANIFEST_FILE
  if not path.is_file():
    raise FdioError(
      f"{folder}: no {MANIFEST_FILE}; is this a weights folder (`fdio export-weights`)?"
    )
  try:
    manifest = json.loads(path.read_text())
  except (ValueError, UnicodeDecodeError) as e:
    raise FdioError(f"{path}: not JSON ({e})") from e
  fields = {"model": str, "params": int, "sha256": str, "bytes": int}
  if not isinstance(manifest, dict):
    raise FdioError(f"{path}: holds a {type(manifest).__name__}, not the manifest's object")
  for key, kind in fields.items():
    if not isinstance(manifest.get(key), kind) or isinstance(manifest.get(key), bool):
      raise FdioError(f"{path}: {key}: expected a {kind.__name__}, got {manifest.get(key)!r}")
  # An older folder's manifest records no training config: its config.json is taken as it is.
  if not isinstance(manifest.setdefault("trained_under", {}), dict):
    raise FdioError(f"{path}: trained_under: expected an object, got {manifest['trained_under']!r}")
  manifest.setdefault("dtype", "float32")
  if manifest["dtype"] not in ("float32", "float16"):
    raise FdioError(f"{path}: dtype: expected 'float32' or 'float16', got {manifest['dtype']!r}")
  return manifest


def _check_arrays(path: pathlib.Path, saved: dict, network: dict[str, np.dtype], storage: str):
  """Refuse a stored array of another dtype than its storage's, or with a non-finite value."""
  for name, leaf in _flat_leaves(saved).items():
    leaf = np.asarray(leaf)
    want = network[name]
    if want.kind == "f" and storage == "float16" and leaf.size >= FLOAT16_MIN_SIZE:
      want = np.dtype("float16")
    if leaf.dtype != want:
      raise FdioError(f"{path}: {name}: stored as {leaf.dtype}, its {storage} storage holds {want}")
    if leaf.dtype.kind == "f" and not np.isfinite(leaf).all():
      raise FdioError(f"{path}: {name}: {int((~np.isfinite(leaf)).sum())} non-finite values")


def _flat_leaves(tree: dict, prefix: str = "") -> dict:
  """{"/a/b": leaf} of every leaf of a nested dict (a state's pure dict, or its msgpack)."""
  out = {}
  for key, value in tree.items():
    path = f"{prefix}/{key}"
    out.update(_flat_leaves(value, path) if isinstance(value, dict) else {path: value})
  return out


def _read_json(path: pathlib.Path) -> dict | None:
  return json.loads(path.read_text()) if path.is_file() else None


def _reports(workdir: pathlib.Path) -> dict[str, dict]:
  """{eval folder name: its results.json} for the plain splits (not the silenced-branch ones)."""
  reports = {}
  for path in sorted((workdir / "eval").glob("*/results.json")):
    if "-without-" not in path.parent.name:
      reports[path.parent.name] = json.loads(path.read_text())
  return reports


def _flat_dtypes(tree: dict) -> dict[str, np.dtype]:
  """{"/a/b": dtype} of every leaf of a nested dict (`_flat_leaves`)."""
  return {path: np.dtype(leaf.dtype) for path, leaf in _flat_leaves(tree).items()}


def _as_dtypes(tree: dict, dtypes: dict[str, np.dtype], prefix: str = "") -> dict:
  """The nested dict `tree` with each leaf cast to its path's dtype in `dtypes`."""
  return {
    key: _as_dtypes(value, dtypes, f"{prefix}/{key}")
    if isinstance(value, dict)
    else np.asarray(value, dtypes[f"{prefix}/{key}"])
    for key, value in tree.items()
  }


def _flat_shapes(tree: dict) -> dict[str, tuple]:
  """{"/a/b": shape} of every leaf of a nested dict (`_flat_leaves`)."""
  return {path: tuple(getattr(leaf, "shape", ())) for path, leaf in _flat_leaves(tree).items()}

"""The weights folders: the committed ones intact, small, loadable without a workdir.

They also score, on the real OxIOD validation split, exactly what their model cards say. Any
folder is verified when it is read: a damaged or edited one is refused by name.
"""

import hashlib
import json
import pathlib
import re
import shutil

import numpy as np
import pytest
from flax import serialization

from fdio_jax.cli import main as fdio_main
from fdio_jax.errors import FdioError
from fdio_jax.inference import load_weights
from fdio_jax.models.base import eval_forward

WEIGHTS = pathlib.Path(__file__).resolve().parents[1] / "weights"
FOLDERS = sorted(p for p in WEIGHTS.iterdir() if (p / "weights.json").is_file())
# The house's budget for everything under weights/ (the tree must travel to an accelerator).
MAX_TOTAL_BYTES = 20 * 2**20


def test_the_reproduction_weights_are_committed():
  assert {json.loads((f / "weights.json").read_text())["model"] for f in FOLDERS} >= {
    "fdio",
    "ronin_resnet18",
  }


def test_the_weights_folders_fit_the_size_budget():
  assert sum(p.stat().st_size for p in WEIGHTS.rglob("*") if p.is_file()) < MAX_TOTAL_BYTES


@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.name)
def test_weights_folder_is_intact_and_loads(folder):
  manifest = json.loads((folder / "weights.json").read_text())
  blob = (folder / "weights.msgpack").read_bytes()
  assert len(blob) == manifest["bytes"]
  assert hashlib.sha256(blob).hexdigest() == manifest["sha256"]
  model, config = load_weights(folder)
  assert config.model.name == manifest["model"]
  x = np.random.default_rng(0).normal(size=(3, config.model.window, 6)).astype(np.float32)
  y = np.asarray(eval_forward(model)(x))  # jitted, as evaluation runs it (eager compiles op by op)
  assert y.shape == (3, 2) and np.isfinite(y).all()
  card = (folder / "MODEL_CARD.md").read_text()
  for words in ("Training data and protocol", "zero-velocity", "Known limits", "rigid", "start"):
    assert words in card, words


@pytest.mark.slow
@pytest.mark.xla_defaults  # the card's scores came from a user's compilation
@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.name)
def test_the_weights_score_what_their_card_says(folder, oxiod_root, tmp_path, capsys):
  code = fdio_main(
    [
      "evaluate",
      "--weights",
      str(folder),
      "--data",
      str(oxiod_root),
      "--format",
      "oxiod",
      "--split",
      "val",
      "--out",
      str(tmp_path),
      "--no-figures",
    ]
  )
  assert code == 0, capsys.readouterr().err
  mean = json.loads((tmp_path / "oxiod-val" / "results.json").read_text())["mean"]
  row = next(
    line
    for line in (folder / "MODEL_CARD.md").read_text().splitlines()
    if line.startswith("| oxiod-val (selection)")
  )
  cells = [float(c) for c in row.strip("|").split("|")[3:6]]
  scored = [mean[k]["ate_ronin_m"] for k in ("start", "rigid", "frame")]
  if json.loads((folder / "weights.json").read_text()).get("dtype") == "float16":
    # The card gives the float32 weights' scores; rounding to float16 moves them under 1 %.
    np.testing.assert_allclose(scored, cells, rtol=0.01)
  else:
    assert cells == [round(s, 3) for s in scored]


@pytest.fixture(scope="module")
def exported(tiny_workdir, tmp_path_factory):
  """The tiny run's weights folder (float32)."""
  out = tmp_path_factory.mktemp("weights") / "tiny"
  assert fdio_main(["export-weights", "--workdir", str(tiny_workdir), "--out", str(out)]) == 0
  return out


def _copy(folder, tmp_path):
  shutil.copytree(folder, tmp_path / "w")
  return tmp_path / "w"


def _rewrite(folder, state):
  """Write `state` as the folder's weights and record its hash: a consistent, edited folder."""
  blob = serialization.msgpack_serialize(state)
  (folder / "weights.msgpack").write_bytes(blob)
  manifest = json.loads((folder / "weights.json").read_text())
  manifest.update(sha256=hashlib.sha256(blob).hexdigest(), bytes=len(blob))
  (folder / "weights.json").write_text(json.dumps(manifest))


def test_one_flipped_bit_is_refused_by_name(exported, tmp_path, capsys):
  folder = _copy(exported, tmp_path)
  blob = bytearray((folder / "weights.msgpack").read_bytes())
  blob[len(blob) // 2] ^= 0x01
  (folder / "weights.msgpack").write_bytes(bytes(blob))
  with pytest.raises(FdioError, match="weights.msgpack: SHA-256 .* damaged or was changed"):
    load_weights(folder)
  argv = ["evaluate", "--weights", str(folder), "--out", str(tmp_path / "report")]
  assert fdio_main(argv) == 2
  err = capsys.readouterr().err
  assert "weights.msgpack: SHA-256" in err and "Traceback" not in err and len(err.splitlines()) == 1
  assert not (tmp_path / "report").exists()


@pytest.mark.parametrize(
  "edit, message",
  [
    (lambda m: {**m, "model": "ronin_resnet18"}, "model 'ronin_resnet18', but .* builds"),
    (lambda m: {**m, "params": m["params"] + 1}, "parameters, but the"),
    (lambda m: {**m, "sha256": 7}, "sha256: expected a str"),
    (lambda m: {**m, "dtype": "int8"}, "dtype: expected 'float32' or 'float16'"),
    (lambda m: [m], "holds a list"),
    (lambda m: "{not json", "not JSON"),
    (None, "no weights.json"),
  ],
)
def test_a_manifest_that_does_not_describe_the_weights_is_refused(
  exported, tmp_path, edit, message
):
  folder = _copy(exported, tmp_path)
  path = folder / "weights.json"
  if edit is None:
    path.unlink()
  else:
    edited = edit(json.loads(path.read_text()))
    path.write_text(edited if isinstance(edited, str) else json.dumps(edited))
  with pytest.raises(FdioError, match=message):
    load_weights(folder)


def _a_float_leaf(tree):
  for key, value in tree.items():
    if isinstance(value, dict):
      found = _a_float_leaf(value)
      if found is not None:
        return found
    elif np.asarray(value).dtype == np.float32 and np.asarray(value).size >= 4:
      return tree, key
  return None


@pytest.mark.parametrize(
  "tamper, message",
  [
    (lambda a: np.where(np.arange(a.size).reshape(a.shape) == 3, np.nan, a), "1 non-finite values"),
    (lambda a: a.astype(np.float16), "stored as float16, its float32 storage holds float32"),
  ],
)
def test_arrays_are_checked_beyond_their_hash(exported, tmp_path, tamper, message):
  folder = _copy(exported, tmp_path)
  state = serialization.msgpack_restore((folder / "weights.msgpack").read_bytes())
  parent, key = _a_float_leaf(state)
  parent[key] = tamper(np.asarray(parent[key])).astype(
    np.float16 if "float16" in message else np.float32
  )
  _rewrite(folder, state)
  with pytest.raises(FdioError, match=message):
    load_weights(folder)


@pytest.mark.parametrize(
  "override, message",
  [
    ("--config.model.window=100", "model.window: trained 200, config.json 100"),
    ("--config.model.lp_kernel=3", "model.lp_kernel: trained 5, config.json 3"),
    ("--config.data.orientation=reference", "data.orientation: trained 'device', config.json"),
  ],
)
def test_an_edited_config_that_keeps_the_shapes_is_refused_by_name(
  exported, tiny_workdir, tmp_path, override, message
):
  from fdio_jax.config import apply_overrides, read_config, save_config
  from fdio_jax.train.checkpoint import restore_best

  edited = apply_overrides(read_config(exported / "config.json"), [override])
  folder = _copy(exported, tmp_path)
  save_config(edited, folder / "config.json")
  with pytest.raises(FdioError, match=f"config.json: is not the config these weights .*{message}"):
    load_weights(folder)
  # A workdir's config.json likewise, against the config its checkpoints recorded.
  workdir = tmp_path / "run"
  shutil.copytree(tiny_workdir, workdir)
  save_config(edited, workdir / "config.json")
  with pytest.raises(
    FdioError, match=f"config.json: is not the config its checkpoints .*{message}"
  ):
    restore_best(workdir)


@pytest.mark.parametrize(
  "content, message",
  [
    ("{not json", "cannot be read as the mean training velocity"),
    ('{"mean_velocity": [0.1, 0.2]}', "mean_velocity_mps: expected two finite velocities"),
    ('{"mean_velocity_mps": [0.1, 0.2, 0.3]}', r"got \[0.1, 0.2, 0.3\]"),
    ('{"mean_velocity_mps": "fast"}', "got 'fast'"),
    ('{"mean_velocity_mps": [NaN, 0.2]}', r"got \[nan, 0.2\]"),
    (None, "no mean_train_velocity.json; is this a weights folder"),
  ],
  ids=["garbage", "wrong-key", "three-values", "string", "nan", "missing"],
)
def test_a_mean_velocity_file_that_is_not_two_finite_velocities_is_refused(
  exported, tmp_path, capsys, content, message
):
  folder = _copy(exported, tmp_path)
  path = folder / "mean_train_velocity.json"
  if content is None:
    path.unlink()
  else:
    path.write_text(content)
  argv = ["evaluate", "--weights", str(folder), "--out", str(tmp_path / "report")]
  assert fdio_main(argv) == 2
  err = capsys.readouterr().err
  assert re.search(message, err) and "Traceback" not in err and len(err.splitlines()) == 1
  assert not (tmp_path / "report").exists()


def test_a_model_whose_velocities_are_not_finite_scores_nothing(tiny_workdir):
  from fdio_jax.data.sources import load_split
  from fdio_jax.eval import evaluate_sequences
  from fdio_jax.train.checkpoint import restore_best

  _, config = restore_best(tiny_workdir)
  sequences = load_split(config, "val")

  def broken(x):
    return np.where(np.arange(len(x))[:, None] == 2, np.nan, np.zeros((len(x), 2), np.float32))

  with pytest.raises(FdioError, match=r"the model's velocity is not finite on 1 of \d+ windows"):
    evaluate_sequences(broken, sequences, mean_velocity=np.zeros(2), window=config.model.window)

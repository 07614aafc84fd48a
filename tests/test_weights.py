"""The committed weights folders (weights/): intact, small, loadable without a workdir, and scoring
on the real OxIOD validation split exactly what their model cards say."""

import hashlib
import json
import pathlib

import numpy as np
import pytest

from fdio_jax.cli import main as fdio_main
from fdio_jax.inference import load_weights

WEIGHTS = pathlib.Path(__file__).resolve().parents[1] / "weights"
FOLDERS = sorted(p for p in WEIGHTS.iterdir() if (p / "weights.json").is_file())
MAX_BYTES = 25e6


def test_the_reproduction_weights_are_committed():
  assert {json.loads((f / "weights.json").read_text())["model"] for f in FOLDERS} >= {
    "fdio",
    "ronin_resnet18",
  }


@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.name)
def test_weights_folder_is_intact_and_loads(folder):
  manifest = json.loads((folder / "weights.json").read_text())
  blob = (folder / "weights.msgpack").read_bytes()
  assert len(blob) == manifest["bytes"] < MAX_BYTES
  assert hashlib.sha256(blob).hexdigest() == manifest["sha256"]
  model, config = load_weights(folder)
  assert config.model.name == manifest["model"]
  x = np.random.default_rng(0).normal(size=(3, config.model.window, 6)).astype(np.float32)
  y = np.asarray(model(x))
  assert y.shape == (3, 2) and np.isfinite(y).all()
  card = (folder / "MODEL_CARD.md").read_text()
  for words in ("Training data and protocol", "zero-velocity", "Known limits", "rigid", "start"):
    assert words in card, words


@pytest.mark.slow
def test_ronin_weights_score_what_their_card_says(oxiod_root, tmp_path, capsys):
  folder = WEIGHTS / "ronin_resnet18-oxiod-s0"
  code = fdio_main(
    [
      "evaluate",
      "--weights",
      str(folder),
      "--data",
      str(oxiod_root),
      "--split",
      "val",
      "--out",
      str(tmp_path),
    ]
  )
  assert code == 0, capsys.readouterr().err
  mean = json.loads((tmp_path / "val" / "results.json").read_text())["mean"]
  row = next(
    line
    for line in (folder / "MODEL_CARD.md").read_text().splitlines()
    if line.startswith("| val (selection)")
  )
  cells = [c.strip() for c in row.strip("|").split("|")]
  assert cells[3:6] == [f"{mean[k]['ate_ronin_m']:.3f}" for k in ("start", "rigid", "frame")]

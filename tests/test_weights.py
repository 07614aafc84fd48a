"""The committed weights folders (weights/): intact, small, loadable without a workdir.

They also score, on the real OxIOD validation split, exactly what their model cards say.
"""

import hashlib
import json
import pathlib

import numpy as np
import pytest

from fdio_jax.cli import main as fdio_main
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
def test_ronin_weights_score_what_their_card_says(oxiod_root, tmp_path, capsys):
  folder = WEIGHTS / "ronin_resnet18-mix-s1"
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

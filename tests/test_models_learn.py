"""Every model of the zoo learns across batches.

Trained briefly on the quickstart's data with the project's own train and eval steps, its validation
MSE (eval mode: BatchNorm's running statistics, no dropout) never blows up (no epoch above twice the
best before it) and ends at least 10 % under the untrained model's and under the constant
predictor's.

Why not "lower every epoch": healthy models at lr 1e-3 wobble once they near their floor here (up to
+45 % between the last two of 3 short epochs, measured on fdio_conv_only), and RoNIN ResNet's
eval-mode BatchNorm rises for two epochs at the CPU protocol's rate on OxIOD as well.

This is the check that caught the Mamba-only ablation: it fitted one fixed batch but never learned
across batches, and its eval-mode forward blew up (docs/fdio.md, "The Mamba branch's input norm").
"""

import jax
import numpy as np
import pytest

from fdio_jax.config import OptimConfig
from fdio_jax.data import ensure_synthetic, load_sequences, pipeline, prepare
from fdio_jax.eval.mean_train_velocity import mean_window_velocity
from fdio_jax.models import MODEL_NAMES, build_model
from fdio_jax.train.state import init_state
from fdio_jax.train.step import build_steps, make_mesh

# End to end: 13 models trained for 120 steps each (the slow tier, pyproject.toml's markers),
# compiled as users' runs are: whether a model learns in 120 steps is what those must show.
pytestmark = [pytest.mark.slow, pytest.mark.xla_defaults]

FDIO_SMALL = {"widths": (16, 32, 64, 128)}  # the quickstart's widths
# Narrow variants (full width is tested elsewhere); the same schedule for every model.
SMALL = {
  "fdio": FDIO_SMALL,
  "fdio_conv_only": FDIO_SMALL,
  "fdio_mamba_only": FDIO_SMALL,
  "ronin_resnet18": dict(base_plane=16, trans_planes=32, fc_dim=64),
  "tlio_resnet": dict(base_plane=16, trans_planes=32, fc_dim=64),
  "rnin": dict(base_plane=16, code_planes=16, lstm_size=32, fc_dim=32),
  "imunet": dict(stem_width=16, widths=(16, 32, 32, 64, 64)),
  "deepils": dict(base_plane=16, trans_planes=16, fc_dim=64),
  "ctin": dict(width=8, num_heads=2, ff_dim=16, share_planes=4, decoder_layers=1),
  "mobilenetv4_s": dict(width_multiplier=0.25),
  "repvit_m0_6": dict(widths=(16, 32, 64, 128), depths=(1, 1, 1, 1)),
  "tartan_imu": dict(base_plane=16, code_planes=16, lstm_size=32, fc_dim=32),
  "imot": dict(encoder_layers=1, decoder_layers=1, particles=8, num_heads=2, ff_dim=64),
}
EPOCHS, STEPS, BATCH = 3, 40, 64


@pytest.fixture(scope="module")
def splits(tmp_path_factory):
  # The quickstart's dataset (configs/quickstart.py): 10 one-minute dual-device walks, seed 0.
  root = ensure_synthetic(tmp_path_factory.mktemp("quickstart"), sequences=10, minutes=1.0, seed=0)
  return {
    split: [prepare(r) for r in load_sequences(root, "synthetic", split)]
    for split in ("train", "val")
  }


def validation_mse(fns, state, sequences) -> float:
  total = count = 0.0
  for batch in pipeline.eval_batches(sequences, batch_size=512):
    out = fns.eval_step(state, fns.shard_batch(batch))
    total, count = total + float(out["sq_error_sum"]), count + float(out["count"])
  return total / count / 2  # per axis, as the training loss


def test_every_model_has_a_small_variant_here():
  assert sorted(SMALL) == sorted(MODEL_NAMES)


@pytest.mark.parametrize("name", sorted(SMALL))
def test_validation_mse_falls_without_a_blow_up(name, splits):
  optim = OptimConfig(lr=1e-3)
  graphdef, state = init_state(build_model(name, seed=0, **SMALL[name]), optim)
  fns = build_steps(graphdef, state, optim, make_mesh(jax.devices()[:1]))
  state, rng = fns.replicate((state, jax.random.key(0)))
  data = iter(pipeline.train_dataset(splits["train"], batch_size=BATCH, seed=0))
  val = [validation_mse(fns, state, splits["val"])]
  for _ in range(EPOCHS):
    for _ in range(STEPS):
      state, metrics = fns.train_step(state, fns.shard_batch(next(data)), rng)
      assert bool(metrics["finite"])
    val.append(validation_mse(fns, state, splits["val"]))
  targets = np.concatenate(
    [b["targets"][b["mask"]] for b in pipeline.eval_batches(splits["val"], batch_size=512)]
  )
  constant = float(np.mean((targets - mean_window_velocity(splits["train"])) ** 2))
  assert all(np.isfinite(val)), val
  assert all(v <= 2 * min(val[:i]) for i, v in enumerate(val) if i), (val, constant)
  assert val[-1] < 0.9 * val[0] and val[-1] < constant, (val, constant)

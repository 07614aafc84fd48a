"""Quickstart: FDIO (reduced widths) on built-in synthetic dual-device walks, in a few minutes.

Command:   fdio train --config configs/quickstart.py --workdir runs/quickstart
Hardware:  the project's 2-core CPU machine (no accelerator).
Expected:  generates 10 one-minute walks (20 sequences: chest-fixed and freely carried devices)
           into runs/data/quickstart, trains 4 short epochs and evaluates the best checkpoint on
           the validation split; see docs/quickstart.md for the measured wall time and metrics.
"""

from fdio_jax.config import default_config
from fdio_jax.models import model_config


def get_config():
  config = default_config()
  config.data.format = "synthetic"
  config.data.root = "runs/data/quickstart"
  config.data.synthetic_walks = 10
  config.data.synthetic_minutes = 1.0
  # A quarter of the paper's widths: the paper's structure at a size a laptop trains in minutes.
  config.model = model_config("fdio", widths=(16, 32, 64, 128))
  config.train.batch_size = 64
  config.train.epochs = 4
  config.train.max_steps_per_epoch = 60
  config.train.log_every = 20
  config.train.checkpoint_every = 60
  config.optim.lr = 1e-3  # a short schedule needs a larger step than the paper's 1e-4
  config.optim.plateau_patience = 1
  return config

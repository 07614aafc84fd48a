"""A preset small enough for tests.

3 synthetic 30 s walks, a two-stage width-8 FDIO, 3 epochs of 4 steps. Two stages (the paper has
four) hold every part of the model, a stage transition included, and compile much faster: the
training tests are about the loop, not the architecture (test_models_fdio.py is).
Its evaluations draw no figures (``eval.figures``), the slowest part of its reports.

The data root is given on the command line: --config.data.root=DIR.
"""

from fdio_jax.config import default_config
from fdio_jax.models import model_config


def get_config():
  config = default_config()
  config.data.format = "synthetic"
  config.data.synthetic_walks = 3
  config.data.synthetic_minutes = 0.5
  config.data.synthetic_seed = 1
  config.model = model_config("fdio", widths=(8, 8), depths=(1, 1), dropout=0.1)
  config.train.batch_size = 8
  config.train.epochs = 3
  config.train.max_steps_per_epoch = 4
  config.train.log_every = 1
  config.train.checkpoint_every = 2
  config.train.keep_checkpoints = 3
  config.optim.lr = 1e-3
  config.eval.batch_size = 64
  # The tests that read the figures switch them back on.
  config.eval.figures = False
  return config

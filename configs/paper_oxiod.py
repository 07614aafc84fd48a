"""Reproduction, the paper's protocol, OxIOD: Adam 1e-4, plateau to 1e-6, at most 40 epochs.

Command:   fdio train --config configs/paper_oxiod.py --workdir runs/paper/oxiod/<model>-s<seed> \
               --config.model.name=<model> --config.train.seed=<seed>
Hardware:  meant for an accelerator: on the project's 2-core CPU an FDIO run of this schedule takes
           up to about 6 h (configs/repro_oxiod.py is the CPU protocol).
Protocol:  the paper's training (Adam at 1e-4, learning rate decayed on plateau of the validation
           MSE, training stopped when it reaches 1e-6 or after 40 epochs); the plateau patience is
           the project's default (10 epochs: PyTorch's default, the paper gives none). Data, split
           and orientation as configs/repro_oxiod.py.
"""

from fdio_jax.config import default_config


def get_config():
  config = default_config()
  config.data.format = "oxiod"
  config.data.root = "../shared/data/oxiod"
  config.data.orientation = "device"
  config.optim.lr = 1e-4
  config.optim.min_lr = 1e-6
  config.train.epochs = 40
  return config

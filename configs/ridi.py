"""FDIO on RIDI (Yan et al., 2018): processed/data.csv per sequence.

Command:   fdio train --config configs/ridi.py --workdir runs/ridi --config.data.root=DIR \
             --config.data.train_split=LIST --config.data.val_split=LIST --config.data.test_split=LIST
Hardware:  written for one GPU (the paper's protocol: 40 epochs at most); runs anywhere JAX does.
Data:      no split lists are packaged for RIDI: pass list files (one sequence folder per line).
Expected:  not yet run by this project (the paper reports ATE 1.750 m / RTE 1.996 m for FDIO).
"""

from fdio_jax.train.config import default_config


def get_config():
  config = default_config()
  config.data.format = "ridi"
  config.data.root = "data/ridi"
  return config

"""FDIO on RIDI (Yan et al., 2018): processed/data.csv per sequence.

Command:   fdio train --config configs/ridi.py --workdir runs/ridi --config.data.root=DIR
Hardware:  written for one GPU (the paper's protocol: 40 epochs at most); runs anywhere JAX does.
Data:      RIDI's published train/test lists (packaged), val = 5 sequences held out
           of the published training list by this project.
Expected:  not yet run by this project (the paper reports ATE 1.750 m / RTE 1.996 m for FDIO).
"""

from fdio_jax.config import default_config


def get_config():
  config = default_config()
  config.data.format = "ridi"
  config.data.root = "data/ridi"
  return config

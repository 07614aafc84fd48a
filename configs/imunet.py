"""FDIO on IMUNet's dataset (Zeinali et al., 2024): RIDI-like processed/data.csv.

Command:   fdio train --config configs/imunet.py --workdir runs/imunet --config.data.root=DIR
Hardware:  written for one GPU (the paper's protocol: 40 epochs at most); runs anywhere JAX does.
Data:      IMUNet's published train/test lists (packaged; one sequence listed in both
           is kept in train only), val = 4 sequences held out of the training list by this project.
Expected:  not yet run by this project (the paper reports ATE 5.303 m / RTE 3.882 m for FDIO).
"""

from fdio_jax.config import default_config


def get_config():
  config = default_config()
  config.data.format = "imunet"
  config.data.root = "data/imunet"
  return config

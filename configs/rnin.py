"""FDIO on the RNIN-VIO dataset (Chen et al., 2021): SenseINS.csv per sequence.

Command:   fdio train --config configs/rnin.py --workdir runs/rnin --config.data.root=DIR \
             --config.data.train_split=LIST --config.data.val_split=LIST \
             --config.data.test_split=LIST
Hardware:  written for one GPU (the paper's protocol: 40 epochs at most); runs anywhere JAX does.
Data:      no split lists are packaged for RNIN: pass list files (one sequence folder per line).
Expected:  not yet run by this project (the paper reports ATE 3.002 m / RTE 2.166 m for FDIO).
"""

from fdio_jax.config import default_config


def get_config():
  config = default_config()
  config.data.format = "rnin"
  config.data.root = "data/rnin"
  return config

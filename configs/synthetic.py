"""The paper's full protocol on simulated dual-device walks (FDIO at the paper's widths).

Command:   fdio train --config configs/synthetic.py --workdir runs/synthetic
Hardware:  written for one GPU. 40 walks of 5 minutes (80 sequences: each walk's chest-fixed and
           freely carried device), about 190 k training windows an epoch: on the project's 2-core
           CPU machine that is hours per epoch at the paper's widths.
Expected:  Adam 1e-4, reduce-on-plateau (factor 0.1, patience 10) on validation MSE, stop at
           lr 1e-6 or 40 epochs; the report in runs/synthetic/eval/val. No figure has been
           measured for this preset yet.
"""

from fdio_jax.config import default_config


def get_config():
  config = default_config()
  config.data.format = "synthetic"
  config.data.root = "runs/data/synthetic"
  config.data.synthetic_walks = 40
  config.data.synthetic_minutes = 5.0
  return config

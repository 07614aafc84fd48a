"""FDIO on RoNIN (Herath et al., 2020): data.hdf5 + info.json per sequence.

Command:   fdio train --config configs/ronin.py --workdir runs/ronin --config.data.root=DIR
Hardware:  written for one GPU (the paper's protocol: 40 epochs at most); runs anywhere JAX does.
Data:      RoNIN's released sequences under DIR/<name>/; splits: RoNIN's published lists (packaged;
           test = their seen + unseen test lists). The final evaluation also reports test_seen
           (subjects in the training split) and test_unseen (subjects in none) apart, as RoNIN's
           paper does, each in WORKDIR/eval/<subset>/.
Expected:  not yet run by this project (the paper reports ATE 4.480 m / RTE 3.726 m for FDIO).
"""

from fdio_jax.config import default_config


def get_config():
  config = default_config()
  config.data.format = "ronin"
  config.data.root = "data/ronin"
  config.eval.test_subsets = ("test_seen", "test_unseen")
  return config

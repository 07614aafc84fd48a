"""FDIO on OxIOD (Chen et al., 2018): the 12 sequences of ../shared/data/oxiod, resampled 100 -> 200 Hz.

Command:   fdio train --config configs/oxiod.py --workdir runs/oxiod
           (from the repository root; another location: --config.data.root=DIR)
Hardware:  the project's 2-core CPU machine for the figures in README (time per epoch); the full
           40-epoch schedule is meant for a GPU.
Data:      train = 10 sequences, val = handheld/data1/4 and trolley/data2/5 (the project's default
           split, ../shared/data/README.md); targets in the phone's attitude frame after the
           per-sequence Vicon yaw alignment (`fdio data check ... --format oxiod` reports it).
Expected:  see README "Results" for the measured wall time per epoch on this machine; no full
           schedule has been run yet (the paper reports ATE 1.568 m / RTE 0.980 m for FDIO on OxIOD).
"""

from fdio_jax.train.config import default_config


def get_config():
  config = default_config()
  config.data.format = "oxiod"
  config.data.root = "../shared/data/oxiod"
  return config

"""FDIO on OxIOD (Chen et al., 2018): 12 sequences of ../shared/data/oxiod, resampled 100 -> 200 Hz.

Command:   fdio train --config configs/oxiod.py --workdir runs/oxiod
           (from the repository root; another location: --config.data.root=DIR)
Hardware:  the project's 2-core CPU machine for the figures in results/oxiod/README.md (time
           per epoch); the full 40-epoch schedule is meant for a GPU.
Data:      train = 10 sequences, val = handheld/data1/4 and trolley/data2/5 (the project's default
           split); with --config.data.orientation=device (default) the targets are in the phone's
           attitude frame after the per-sequence Vicon yaw alignment, with =reference in Vicon's
           frame; scoring is always against the Vicon track (docs/evaluation.md).
Expected:  results/oxiod/README.md, "FDIO at the paper's widths after one epoch": one epoch,
           scored start / rigid / frame beside the zero-velocity predictor
           (results/oxiod_fdio_1epoch_device/); no full schedule has been run yet (the paper
           reports ATE 1.568 m / RTE 0.980 m for FDIO on OxIOD, after a rigid alignment;
           `fdio data check` gives the floor of each alignment).
"""

from fdio_jax.config import default_config


def get_config():
  config = default_config()
  config.data.format = "oxiod"
  config.data.root = "../shared/data/oxiod"
  return config

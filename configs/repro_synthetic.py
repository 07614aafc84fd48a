"""Reproduction, CPU protocol, simulated data: configs/repro_oxiod.py's schedule on simulated walks.

The schedule of configs/repro_oxiod.py on one fixed dual-device dataset of the built-in simulator.

Command:   fdio train --config configs/repro_synthetic.py \
               --workdir runs/repro/synthetic/<model>-s<seed> \
               --config.model.name=<model> --config.train.seed=<seed>
Data:      generated on first use into runs/data/repro_synthetic (the same as
           `fdio simulate --out runs/data/repro_synthetic --sequences 10 --minutes 2 --seed 0`):
           10 walks of 2 minutes, each recorded by a chest-fixed and a freely carried phone
           (20 sequences, about OxIOD's size), split 8:1:1 by walk so that both phones of one walk
           stay in one split; scored on the test split (the validation split picks the checkpoint).
Hardware:  the project's 2-core CPU; every run fits in one working session.
Protocol:  configs/repro_oxiod.py's, loaded from it (Adam 1e-3, plateau patience 2, <= 10 epochs,
           batch 128, stride 10, device orientation).
"""

import pathlib

from fdio_jax.config import load_config


def get_config():
  # The protocol is configs/repro_oxiod.py's, kept in one place; only the data differ.
  config = load_config(pathlib.Path(__file__).with_name("repro_oxiod.py"))
  config.data.format = "synthetic"
  config.data.root = "runs/data/repro_synthetic"
  config.data.synthetic_walks = 10
  config.data.synthetic_minutes = 2.0
  config.data.synthetic_seed = 0
  return config

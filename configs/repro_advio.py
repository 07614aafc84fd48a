"""Cross-dataset, CPU protocol: ADVIO alone, under `repro_oxiod`'s schedule.

Command:   fdio train --config configs/repro_advio.py --workdir RUNS/advio/<model>-s<seed> \
               --config.model.name=<model> --config.train.seed=<seed>
           models: fdio, ronin_resnet18 (paper widths, defaults). RUNS outside the checkout.
Hardware:  the project's 2-core CPU; ADVIO's training split holds about 0.7x OxIOD's windows
           (each run's run.json under results/advio/).
Protocol:  `repro_oxiod`'s, unchanged: one schedule for every model and training set.
Data:      the 16 shared ADVIO walks, the packaged split (train 10 walks, validation advio-05 and
           advio-18, test advio-09 and advio-22; advio-04 and advio-23 excluded by the reader's
           checks), ARKit's orientation (docs/advio.md). Validation picks the checkpoint
           ("selection"); the test split is scored at the end.
Expected:  results/advio/<model>-s<seed>/ and the README's cross-dataset table (`fdio compare`).
"""

import pathlib

from fdio_jax.config import load_config


def get_config():
  # The reproduction's CPU protocol, kept in one place.
  config = load_config(pathlib.Path(__file__).with_name("repro_oxiod.py"))
  config.data.format = "advio"
  config.data.root = "../shared/data/advio"
  return config

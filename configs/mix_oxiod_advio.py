"""Cross-dataset, CPU protocol: OxIOD and ADVIO trained together, each validated apart.

Command:   fdio train --config configs/mix_oxiod_advio.py --workdir RUNS/mix/<model>-s<seed> \
               --config.model.name=<model> --config.train.seed=<seed>
           models: fdio, ronin_resnet18 (paper widths, defaults). RUNS outside the checkout.
Hardware:  the project's 2-core CPU; the mixture holds about 1.7x OxIOD's training windows, so an
           epoch takes about 1.7x a `repro_oxiod` epoch (each run's run.json under results/mix/).
Protocol:  `repro_oxiod`'s, unchanged (Adam at 1e-3, ReduceLROnPlateau factor 0.1, patience 2, at
           most 10 epochs, batch 128, stride 10, random yaw and +-5 sample shift): one schedule for
           every model and every training set, so that the cross-dataset table compares data, not
           tuning.
Data:      two sources of equal weight, so every batch is half OxIOD, half ADVIO windows (64 + 64);
           each source cycles through its own windows, and an epoch is (OxIOD's + ADVIO's training
           windows) // 128 steps (`fdio_jax.data.pipeline`, "mixture"). OxIOD: the 12 shared
           sequences, default split, the phone's own attitude. ADVIO: the 16 shared walks, the
           packaged split (two walks excluded by the reader's checks), ARKit's orientation (the
           "device" source of that reader; docs/advio.md). The schedule and the best checkpoint
           follow the mean of the two validation MSEs (data.selection = "mean"); the final
           evaluation scores each dataset's validation split (selection) and ADVIO's test split.
Expected:  results/mix/<model>-s<seed>/ and the README's cross-dataset table (`fdio compare`).
"""

import pathlib

from fdio_jax.config import DataSource, load_config


def get_config():
  # The reproduction's CPU protocol, kept in one place.
  config = load_config(pathlib.Path(__file__).with_name("repro_oxiod.py"))
  config.data.sources = (
    DataSource(name="oxiod", format="oxiod", root="../shared/data/oxiod"),
    DataSource(name="advio", format="advio", root="../shared/data/advio"),
  )
  config.data.selection = "mean"
  return config

"""Reproduction, CPU protocol, OxIOD: the same schedule for every model.

Command:   fdio train --config configs/repro_oxiod.py --workdir runs/repro/oxiod/<model>-s<seed> \
               --config.model.name=<model> --config.train.seed=<seed>
           models: fdio, fdio_conv_only, fdio_mamba_only, ronin_resnet18 (paper widths, defaults).
Hardware:  the project's 2-core CPU: ronin_resnet18 took 27.5 min, an FDIO epoch 8.5-10 min, both
           with other jobs on the machine (each run's run.json under results/oxiod/).
Protocol:  Adam at 1e-3 (the paper's 1e-4 needs up to 40 epochs, about 6 h per FDIO run on the
           project's 2-core CPU), PyTorch's ReduceLROnPlateau on validation MSE (factor 0.1,
           patience 2), at most 10 epochs, batch 128, stride 10, RoNIN's augmentations (random yaw,
           start shift +-5 samples). One learning rate for every model: no per-model tuning.
Data:      the 12 shared OxIOD sequences, the default split (10 train, 2 validation), device
           orientation (the phone's own attitude, as a user has it). The validation split picks the
           checkpoint and drives the schedule, so its scores are reported as "val (selection)";
           the packaged test split lists sequences outside the shared copy and is skipped.
Expected:  results/oxiod/<model>-s<seed>/ and the README's reproduction table (`fdio compare`).
See also:  configs/paper_oxiod.py, the paper's own schedule, for accelerators.
"""

from fdio_jax.config import default_config


def get_config():
  config = default_config()
  config.data.format = "oxiod"
  config.data.root = "../shared/data/oxiod"
  config.data.orientation = "device"
  config.optim.lr = 1e-3
  config.optim.plateau_factor = 0.1
  config.optim.plateau_patience = 2
  config.train.epochs = 10
  config.train.batch_size = 128
  config.data.stride = 10
  return config

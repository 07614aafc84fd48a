"""Cross-dataset, the speed arm: OxIOD alone, with the walk played faster and the shaking varied.

Command:   fdio train --config configs/speed_oxiod.py --workdir RUNS/speed/<model>-s<seed> \
               --config.model.name=<model> --config.train.seed=<seed>
           then fdio evaluate --workdir RUNS/speed/<model>-s<seed> --format advio \
               --data ../shared/data/advio --split test
           models: ronin_resnet18, fdio (paper widths, defaults). RUNS outside the checkout.
Why:       trained on OxIOD alone, both networks walk ADVIO's walks at under half their speed
           (results/cross_dataset/README.md). `python benchmarks/speed_cues.py
           oxiod=../shared/data/oxiod advio=../shared/data/advio` shows why: OxIOD's training
           windows stop at 1.1 m/s (one of 8,484 above it) where 40 % of ADVIO's walking windows
           (over 0.5 m/s) are faster (up to 2.0 m/s), and at 0.8-1.1 m/s ADVIO's phone shakes less
           (horizontal specific force RMS 0.76 against 1.08 m/s^2), so a network that reads speed
           from the shaking alone reads ADVIO's walks as slow. This arm widens the speeds
           (data.speed_warp: each window the walk played 0.8-1.6 times faster, gyro, specific force
           and target scaled as the kinematics say, so OxIOD's 0.5-1.1 m/s reach 0.4-1.8) and varies
           the shaking at one speed (data.acc_gain 0.5-1.5 on the specific force less gravity,
           target kept), so that cadence, not amplitude alone, carries the speed. One setting,
           chosen from the measurement above, not tuned on any score.
Protocol:  `repro_oxiod`'s, unchanged (Adam at 1e-3, ReduceLROnPlateau factor 0.1, patience 2, at
           most 10 epochs, batch 128, stride 10, random yaw and +-5 sample shift), so it compares
           with the OxIOD-only rows of the cross-dataset table.
Hardware:  the project's 2-core CPU; each run's run.json under results/speed/.
Expected:  results/speed/<model>-s<seed>/ and the cross-dataset table (`fdio compare --cross`).
           RoNIN ResNet, seed 0 (15 min on the 2-core AMD EPYC): ADVIO test median speed error
           0.49 m/s and ATE start 0.58x standing still, against 0.63 m/s and 0.66x without the
           arm; OxIOD validation 2.24 m (1.05x) against 2.12 m.
"""

import pathlib

from fdio_jax.config import load_config


def get_config():
  # The reproduction's CPU protocol, kept in one place.
  config = load_config(pathlib.Path(__file__).with_name("repro_oxiod.py"))
  config.data.speed_warp = (0.8, 1.6)
  config.data.acc_gain = (0.5, 1.5)
  return config

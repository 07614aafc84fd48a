"""Trajectory losses, simulated data: fine-tuning the reproduction's simulated velocity-only run.

configs/trajloss_oxiod.py's segments, weights and schedule on the reproduction's simulated dataset,
fine-tuning that dataset's velocity-only run.


Commands:  first the velocity-only run it starts from (issue 11's protocol):
             fdio train --config configs/repro_synthetic.py --workdir runs/repro/synthetic/fdio-s0
           trajectory arm:
             fdio train --config configs/trajloss_synthetic.py \
                 --workdir runs/trajloss/synthetic/fdio-traj
           control arm: add --config.loss.ate=0 --config.loss.rte=0 and another --workdir;
           RoNIN ResNet: --config.model.name=ronin_resnet18 \
                 --config.train.init_from=runs/repro/synthetic/ronin_resnet18-s0;
           from scratch: as in configs/trajloss_oxiod.py.
Data:      runs/data/repro_synthetic (configs/repro_synthetic.py: 10 two-minute dual-device walks,
           split 8:1:1 by walk), scored on its test split.
Hardware:  the project's 2-core CPU (Intel Xeon or AMD EPYC, no accelerator); each run's wall
           time and machine in its run.json and in results/README.md.
Expected:  results/trajloss/synthetic/<model>-<arm>[-lr1e-5][-s<seed>]/ and the README's
           trajectory-loss tables (test walk, ATE start). At this preset's lr 1e-4 both RoNIN
           ResNet arms end worse than the start point (0.871 m with the terms, 0.968 m without,
           from 0.793 m). With --config.optim.lr=1e-5 and fine-tuning seeds 0-2 the ResNet
           trajectory arm beats its control on every seed (0.769 +- 0.207 against 0.989 +- 0.244
           m); FDIO's (seeds 0, 1) does on one (0.888 against 1.263 m, then 1.732 against 1.530 m).
           From scratch: RoNIN ResNet (seeds 0-2) 2.353 +- 1.260 m with the terms against
           2.328 +- 1.703 m without, better on seeds 0 and 1, worse on seed 2; FDIO (seed 0)
           4.376 against 1.490 m, its terms trained mostly against BatchNorm's statistics of
           the segment batch (benchmarks/segment_terms_by_mode.py, results/trajloss/README.md); with
           --config.loss.trajectory_statistics=running 1.813 m.
"""

import dataclasses
import pathlib

from fdio_jax.config import load_config

CONFIGS = pathlib.Path(__file__).parent


def get_config():
  config = load_config(CONFIGS / "trajloss_oxiod.py")
  synthetic = load_config(CONFIGS / "repro_synthetic.py")
  segments = {
    k: getattr(config.data, k) for k in ("segment_windows", "segment_stride", "max_shift")
  }
  config.data = dataclasses.replace(synthetic.data, **segments)
  config.train.init_from = "runs/repro/synthetic/fdio-s0"
  return config

"""Trajectory losses, OxIOD: a velocity-trained model trained along 60 s segments.

With the trajectory terms (this preset) or without them (the control arm, same segments and steps).

Commands:  trajectory arm:
             fdio train --config configs/trajloss_oxiod.py --workdir runs/trajloss/oxiod/fdio-traj
           control arm (velocity loss only, on the same segments, for the same steps):
             fdio train --config configs/trajloss_oxiod.py --workdir runs/trajloss/oxiod/fdio-vel \
                 --config.loss.ate=0 --config.loss.rte=0
           RoNIN ResNet: add --config.model.name=ronin_resnet18 \
                 --config.train.init_from=runs/repro/oxiod/ronin_resnet18-s0 (the reproduction
                 run of configs/repro_oxiod.py: its weights folder gave way in weights/ to the
                 mixture-trained one)
           from scratch: add --config.train.init_from=None --config.optim.lr=1e-3 \
                 --config.train.epochs=10 (the schedule of configs/repro_oxiod.py)
Start:     runs/repro/oxiod/fdio-s0, the reproduction run of configs/repro_oxiod.py (seed 0: best
           validation epoch 6 of 10, found at lr 1e-4), so the fine-tune continues at that lr;
           train it first. The committed runs started from its weights folder, which gave way
           in weights/ to the mixture-trained FDIO (the same state: results/oxiod/README.md).
Segments:  60 windows 1 s apart (61 s of samples), 8 per step (480 windows), one random yaw and
           start shift (+-100 samples) per segment; 191 steps per epoch on the 10 training
           sequences, 2 epochs.
Weights:   velocity 1 (the model's MSE), ate 0.02, rte 0.1 over 10 s, drift 0: each weighted
           trajectory term starts at about the velocity term's size. In the committed FDIO run
           (results/trajloss/oxiod/fdio-traj/metrics.jsonl, medians over epoch 0's logged steps,
           training mode) the velocity term is 0.0051 m^2/s^2, the ATE term 0.43 m^2 (weighted
           0.0087) and the RTE term 0.085 m^2 (weighted 0.0085).
Hardware:  the project's 2-core CPU (Intel Xeon or AMD EPYC, no accelerator); each run's wall
           time and machine in its run.json and in results/README.md.
Expected:  results/trajloss/oxiod/<model>-<arm>[-lr1e-5]/ and the README's trajectory-loss table
           (validation walks, ATE start, one seed per arm; the best epoch is still picked on
           validation velocity MSE). At this preset's lr 1e-4 every fine-tune but ResNet's control
           ends worse than its start point: FDIO 2.482 m with the terms and 2.870 m without,
           from 1.667 m; RoNIN ResNet 2.915 and 1.996 m, from 2.119 m. With
           --config.optim.lr=1e-5 they stay near it: FDIO 1.706 and 1.783 m, ResNet 1.920 and
           2.092 m, the trajectory arm ahead of its control in both models. From scratch (RoNIN
           ResNet): 2.671 m with the terms, worse than standing still (2.122 m), 1.647 m without;
           FDIO (--config.model.name=fdio) 6.201 m with the terms, 2.215 m without.
"""

import pathlib

from fdio_jax.config import load_config


def get_config():
  # Data, orientation and plateau rule of the reproduction's CPU protocol, kept in one place.
  config = load_config(pathlib.Path(__file__).with_name("repro_oxiod.py"))
  config.train.init_from = "runs/repro/oxiod/fdio-s0"
  config.optim.lr = 1e-4
  config.train.epochs = 2
  config.train.batch_size = 8
  config.train.log_every = 10
  config.train.checkpoint_every = 50
  config.data.segment_windows = 60
  config.data.segment_stride = 200
  config.data.max_shift = 100
  config.loss.velocity = 1.0
  config.loss.ate = 0.02
  config.loss.rte = 0.1
  config.loss.rte_seconds = 10.0
  return config

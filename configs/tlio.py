"""FDIO on TLIO-format data (Liu et al., 2020): imu0_resampled.npy + description json.

Command:   fdio train --config configs/tlio.py --workdir runs/tlio --config.data.root=DIR \
             --config.data.train_split=LIST --config.data.val_split=LIST \
             --config.data.test_split=LIST
Hardware:  written for one GPU (the paper's protocol: 40 epochs at most); runs anywhere JAX does.
Data:      no split lists are packaged for TLIO: pass list files (one sequence folder per line).
           TLIO's own network is --config.model.name=tlio_resnet (Gaussian NLL loss).
Augment:   TLIO's own, beside the random yaw: a constant bias per window, accelerometer
           U(+-0.2) m/s^2 and gyro U(+-0.05) rad/s (data.bias_noise), and a tilt of gravity by up
           to 5 degrees about a random horizontal axis (data.gravity_tilt_noise, in rad).
Expected:  not yet run by this project (the paper does not evaluate on TLIO's data).
"""

import math

from fdio_jax.config import default_config


def get_config():
  config = default_config()
  config.data.format = "tlio"
  config.data.root = "data/tlio"
  config.data.bias_noise = 0.2  # m/s^2 accelerometer; the gyro's range is a quarter (rad/s)
  config.data.gravity_tilt_noise = math.radians(5.0)
  return config

"""The filter's config section (`FilterConfig`): its update rate and noise model, TLIO's defaults.

Defaults are those TLIO's filter runs with (Liu et al., "TLIO: Tight Learned Inertial Odometry",
RA-L 2020; public code CathIAS/TLIO, the argparse defaults of ``src/main_filter.py``, which override
the class defaults of ``src/tracker/scekf.py`` where the two differ: initial attitude sigma 1 deg,
not 10; initial accelerometer-bias sigma 0.02 m/s^2, not 0.2; measurement-covariance scale 10, not
1). Two fields are this project's: `vertical_sigma`, as the networks here predict no vertical
motion (TLIO's predicts a 3-D displacement), and the gravity value, the data's own
`fdio_jax.data.record.GRAVITY` (9.81 m/s^2, also TLIO's ``g_norm``). The section is not part of
`fdio_jax.config.ExperimentConfig` yet.
"""

from __future__ import annotations

import dataclasses
import math

from fdio_jax.config_fields import ConfigSection, require
from fdio_jax.data.record import GRAVITY, STRIDE, WINDOW


@dataclasses.dataclass
class FilterConfig(ConfigSection):
  """The stochastic-cloning EKF's settings (`fdio_jax.filter`; design in docs/filter.md).

  Noise densities are per IMU sample at 200 Hz, as TLIO's are: `gyro_noise` and `acc_noise` are
  the standard deviations of one sample's white noise; the bias walks are the random walks' rates.

  Attributes:
    update_every: samples between two updates (and between two clones), dividing the 200-sample
      window; 10 = 20 Hz, TLIO's ``update_freq``. The window spans window / update_every updates,
      which is the number of clones the filter keeps.
    gyro_noise: rad/s, TLIO's ``sigma_ng`` (sqrt(1e-4)).
    acc_noise: m/s^2, TLIO's ``sigma_na`` (sqrt(1e-3)).
    gyro_bias_walk: rad/s/sqrt(s), TLIO's ``ita_bg`` (1e-6); 0: a constant bias.
    acc_bias_walk: m/s^2/sqrt(s), TLIO's ``ita_ba`` (1e-4); 0: a constant bias.
    init_tilt_sigma: rad, the initial roll and pitch sigma, TLIO's ``init_attitude_sigma`` (1 deg).
    init_yaw_sigma: rad, TLIO's ``init_yaw_sigma`` (0.1 deg).
    init_vel_sigma: m/s, TLIO's ``init_vel_sigma`` (1 m/s: the filter starts from rest).
    init_pos_sigma: m, TLIO's ``init_pos_sigma`` (1 mm: the start defines the origin).
    init_gyro_bias_sigma: rad/s, TLIO's ``init_bg_sigma`` (1e-4).
    init_acc_bias_sigma: m/s^2, TLIO's ``init_ba_sigma`` (0.02).
    meas_cov_scale: the factor on the network's variances, TLIO's ``meascov_scale`` (10): the
      inflation that accounts for the errors of overlapping windows being correlated, which the
      filter otherwise takes as independent.
    vertical_sigma: m, sigma of the zero-vertical-displacement pseudo-measurement over each window
      (ours; 0.1 m: flat walking, whose vertical bounce stays within a few centimetres; stairs and
      ramps need more).
    gravity: m/s^2, the magnitude of gravity, along -z of the world frame.
  """

  update_every: int = STRIDE
  gyro_noise: float = math.sqrt(1e-4)
  acc_noise: float = math.sqrt(1e-3)
  gyro_bias_walk: float = 1e-6
  acc_bias_walk: float = 1e-4
  init_tilt_sigma: float = math.radians(1.0)
  init_yaw_sigma: float = math.radians(0.1)
  init_vel_sigma: float = 1.0
  init_pos_sigma: float = 0.001
  init_gyro_bias_sigma: float = 1e-4
  init_acc_bias_sigma: float = 0.02
  meas_cov_scale: float = 10.0
  vertical_sigma: float = 0.1
  gravity: float = GRAVITY

  def check(self) -> None:
    require(
      1 <= self.update_every <= WINDOW and WINDOW % self.update_every == 0,
      "filter.update_every",
      f"must divide the window of {WINDOW} samples",
    )
    # The white noises and initial sigmas must be > 0 for the covariance to be positive definite;
    # a bias may be constant (walk 0).
    positive = [f.name for f in dataclasses.fields(self) if f.name.startswith(("init_", "meas_"))]
    for name in ["gyro_noise", "acc_noise", "vertical_sigma", *positive]:
      value = getattr(self, name)
      require(math.isfinite(value) and value > 0, f"filter.{name}", "must be a finite number > 0")
    for name in ("gyro_bias_walk", "acc_bias_walk"):
      value = getattr(self, name)
      require(math.isfinite(value) and value >= 0, f"filter.{name}", "must be a finite number >= 0")
    # Surface gravity on Earth is 9.76-9.84 m/s^2; anything else is a unit or sign mistake.
    require(9.7 <= self.gravity <= 9.9, "filter.gravity", "must be Earth's, 9.7 to 9.9 m/s^2")

"""TLIO's network: RoNIN's ResNet trunk with a mean head and a log-std head, Gaussian NLL training.

Source: W. Liu, D. Caruso, E. Ilg, J. Dong, A. Mourikis, K. Daniilidis, V. Kumar, J. Engel,
"TLIO: Tight Learned Inertial Odometry", IEEE RA-L 2020; public code CathIAS/TLIO
(``src/network/model_resnet.py``: ResNet1D with ``output_block1`` (mean) and ``output_block2``
(log sigma), both ``FcBlock``; ``src/network/losses.py``: ``loss_distribution_diag``,
``get_loss``; ``src/network/train.py``: ``in_dim = window // 32 + 1``).

Architecture, on (b, 200, 6): the same input block and residual groups as RoNIN's ResNet
(Conv k7 s2 + BN + ReLU + MaxPool k3 s2, BasicBlocks [2, 2, 2, 2], planes 64..512) -> (b, 7, 512);
two independent heads, each Conv 1x1 512->128 (no bias) + BN, flatten (128 x 7),
FC 512 + ReLU + Dropout 0.5, FC 512 + ReLU + Dropout 0.5, FC out_dim. One head gives the mean, the
other log sigma per axis (diagonal covariance, sigma^2 = exp(2 log sigma)). Initialisation as TLIO's
``_initialize`` (the same as RoNIN's). 2 outputs per head: 5,423,620 trainable parameters
(TLIO's own 3-output network: 5,424,646).

Loss (TLIO's ``loss_distribution_diag``): mean over batch and axes of
(mu - v)^2 / (2 sigma^2) + log sigma.

Choices where the source differs from this project's contract or is silent:
- Output: TLIO regresses the 3D displacement over the 1 s window (m) in a gravity-aligned frame;
  here the 2D mean velocity (m/s) over the same 1 s, i.e. the horizontal displacement divided by 1 s
  (the same numbers for a 1 s window); the vertical axis is dropped as everywhere in this project.
- Loss schedule: TLIO trains with MSE for the first 10 epochs, then with the NLL. The training step
  of this project calls ``model.loss(x, target)`` with no epoch, so the schedule is a config field:
  ``objective="nll"`` (default: TLIO's loss after its warm-up) or ``"mse"`` (the warm-up loss);
  a warm-up is two runs, the second built with ``objective="nll"`` and started from the first's
  weights (``--config.model.objective=nll --config.train.init_from=FIRST_WORKDIR``).
- No clamp on log sigma (TLIO's ``get_loss`` uses none either); the aux dict logs the MSE and the
  mean sigma so that a collapsing variance shows in the metrics.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
from flax import nnx

from fdio_jax.models.base import Objective, VelocityModel
from fdio_jax.models.losses import gaussian_nll, mse
from fdio_jax.models.resnet1d import ResNet1DTrunk, ResNetConfig, TransitionFCHead


@dataclasses.dataclass(frozen=True, kw_only=True)
class TLIOConfig(ResNetConfig):
  """TLIO ResNet hyper-parameters (defaults: the released ``arch="resnet"`` network, 2D output).

  objective: "nll" (TLIO's Gaussian NLL) or "mse" (its first-10-epochs warm-up loss).
  """

  trans_planes: int = 128
  objective: Literal["nll", "mse"] = "nll"


class TLIOResNet(VelocityModel):
  """TLIO: (b, window, 6) IMU [gyro rad/s, acc m/s^2] -> (b, 2) velocity (m/s); also log sigma."""

  def __init__(self, config: TLIOConfig, *, rngs: nnx.Rngs):
    self.config = config
    self.trunk = ResNet1DTrunk(
      config.in_channels,
      base_plane=config.base_plane,
      group_sizes=config.group_sizes,
      stem_pool=True,
      rngs=rngs,
    )
    head = dict(
      length=self.trunk.output_length(config.window),
      trans_planes=config.trans_planes,
      fc_dim=config.fc_dim,
      dropout=config.dropout,
      rngs=rngs,
    )
    self.mean_head = TransitionFCHead(self.trunk.out_channels, config.out_dim, **head)
    self.log_std_head = TransitionFCHead(self.trunk.out_channels, config.out_dim, **head)

  def predict(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(b, window, 6) -> (mean (b, 2) in m/s, log sigma (b, 2), sigma in m/s)."""
    self.check_windows(x, self.config.window, self.config.in_channels)
    features = self.trunk(x)
    return self.mean_head(features), self.log_std_head(features)

  def __call__(self, x: jax.Array) -> jax.Array:
    return self.predict(x)[0]

  def velocity_and_sigma(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(b, window, 6) -> (velocity (b, 2) m/s, sigma = exp(log sigma) (b, 2) m/s).

    The method of `fdio_jax.models.base.SigmaModel`.
    """
    mean, log_std = self.predict(x)
    return mean, jnp.exp(log_std)

  def loss(self, x: jax.Array, target: jax.Array) -> Objective:
    """Gaussian NLL (or MSE, per `config.objective`) on (b, 2) target velocities in m/s."""
    mean, log_std = self.predict(x)
    mean, log_std = mean.astype(jnp.float32), log_std.astype(jnp.float32)
    target = target.astype(jnp.float32)
    squared = mse(mean, target)
    nll = jnp.mean(gaussian_nll(mean, target, log_std=log_std))
    aux = {"mse": squared, "nll": nll, "sigma_mean": jnp.mean(jnp.exp(log_std))}
    return Objective(nll if self.config.objective == "nll" else squared, aux, mean)

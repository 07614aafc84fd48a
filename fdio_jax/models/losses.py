"""The error measures of the model zoo, written once.

Squared error, MSE, the Gaussian NLL and the distribution of a mean of Gaussian estimates.

`squared_error` and `mse` take NumPy or JAX arrays and compute in NumPy when both arguments are
NumPy arrays (so the evaluation keeps float64), in JAX otherwise (the models' losses, under jit);
a caller casts to the precision it wants first. All arguments share one shape, in the target's
unit (m/s here).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def _namespace(*arrays):
  return np if all(isinstance(a, np.ndarray) for a in arrays) else jnp


def squared_error(pred, target):
  """Per-element (pred - target)^2."""
  return _namespace(pred, target).square(pred - target)


def mse(pred, target):
  """Mean of `squared_error` over every element (batch and axes): a scalar, the unit squared."""
  return _namespace(pred, target).mean(squared_error(pred, target))


def gaussian_nll(mean, target, *, log_std=None, log_var=None):
  """Per-element Gaussian negative log-likelihood, constant dropped.

  (y - mu)^2 / (2 sigma^2) + log sigma.

  JAX arrays of one shape, in the target's unit. Sigma is given as exactly one of `log_std`
  (log sigma: TLIO's head, its ``loss_distribution_diag``) or `log_var` (log sigma^2: RNIN-VIO's
  cumulative variance); each is evaluated in its own parameterisation, so that values and
  gradients are those of the source's formula.
  """
  if (log_std is None) == (log_var is None):
    raise ValueError("gaussian_nll takes exactly one of log_std and log_var")
  if log_var is not None:
    return squared_error(mean, target) * 0.5 * jnp.exp(-log_var) + 0.5 * log_var
  return squared_error(mean, target) * 0.5 * jnp.exp(-2.0 * log_std) + log_std


def mean_of_gaussians(means, log_stds, *, axis: int = 1):
  """The mean of S independent Gaussian estimates, and its log variance.

  RNIN-VIO's (and Tartan IMU's) window velocity is the mean of its S sub-window velocities; with
  independent per-step errors its variance is sum_i sigma_i^2 / S^2. That sum is taken in log
  space (logsumexp of 2 log sigma_i), so that small sigmas neither underflow nor give log(0).

  Args:
    means: JAX array (..., S, ...) of estimates, in the target's unit (m/s here).
    log_stds: log sigma of each estimate, the shape of `means`.
    axis: the axis of the S estimates.

  Returns:
    (mean, log_var): the mean over `axis` and log sigma^2 of that mean (log of the unit squared),
    both with `axis` removed.
  """
  count = means.shape[axis]
  log_var = jax.nn.logsumexp(2.0 * log_stds, axis=axis) - 2.0 * jnp.log(float(count))
  return jnp.mean(means, axis=axis), log_var

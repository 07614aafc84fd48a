"""Every registered model at its full, published size: initialised and run forward (jitted).

The run is on two windows; the output is finite and of its shape.

The fast tier checks the full-size networks' parameter counts and output shapes without running
them (`baselines_helpers.abstract_model`); the narrow variants there check the values.
"""

import jax
import numpy as np
import pytest
from baselines_helpers import synthetic_batch

from fdio_jax.models import MODEL_NAMES, build_model

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_full_size_forward_is_finite(name):
  # Built and run in one jitted call: one compilation instead of one per initialiser shape.
  def build_and_run(x):
    model = build_model(name)
    model.eval()
    return model(x)

  y = np.asarray(jax.jit(build_and_run)(synthetic_batch(batch=2)[0]))
  assert y.shape == (2, 2) and y.dtype == np.float32
  assert np.all(np.isfinite(y))

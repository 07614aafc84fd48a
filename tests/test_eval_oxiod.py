"""Ground-truth window velocities of the real OxIOD validation sequences through both placements.

Skips cleanly where the data is absent (see conftest.oxiod_root).
"""

import jax.numpy as jnp
import numpy as np
import pytest

from fdio_jax.data import load_sequences, prepare, window_starts, window_targets
from fdio_jax.eval import evaluate_batch, pad_batch


@pytest.fixture(scope="module")
def replayed(oxiod_root):
  """ATE (RoNIN convention, m) per validation sequence for each placement, from true velocities."""
  seqs = [prepare(r) for r in load_sequences(oxiod_root, "oxiod", "val")]
  starts = [window_starts(len(s.t)) for s in seqs]
  vel, num_windows = pad_batch([window_targets(s, st) for s, st in zip(seqs, starts)])
  t, num_samples = pad_batch([s.t - s.t[0] for s in seqs])
  gt, _ = pad_batch([s.position for s in seqs])
  out = {}
  for placement in ("centre", "ronin"):
    _, metrics = evaluate_batch(jnp.asarray(vel), jnp.asarray(t, jnp.float32),
                                jnp.asarray(num_windows), jnp.asarray(gt, jnp.float32),
                                jnp.asarray(num_samples), placement=placement)
    out[placement] = np.asarray(metrics["ate_ronin"])
  return out


def test_centre_placement_reproduces_the_walks(replayed):
  assert replayed["centre"].shape == (2,)
  assert np.all(replayed["centre"] < 0.05), replayed["centre"]


def test_ronin_placement_shows_its_floor(replayed):
  # Measured here: about 0.28 m per sequence (walks of 160 m at 0.75 m/s), ten times the centre's.
  assert np.all(replayed["ronin"] > 0.2), replayed["ronin"]
  assert np.all(replayed["ronin"] > 10 * replayed["centre"]), replayed

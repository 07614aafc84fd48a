"""ATE / RTE / PDE against evo (float64), RoNIN's rules, and masked batches against the loop."""

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from absl.testing import parameterized
from jaxtyping import TypeCheckError

from fdio_jax.array_types import unchecked
from fdio_jax.eval import align_rigid, ate, pde, rte, trajectory_metrics, trajectory_metrics_batch
from fdio_jax.eval.align import frame_transform, place, rigid_transform, start_transform
from fdio_jax.eval.metrics import placed_metrics

evo_metrics = pytest.importorskip("evo.core.metrics")
from evo.core.trajectory import PoseTrajectory3D  # noqa: E402
from evo.main_ape import ape as evo_ape  # noqa: E402
from evo.main_rpe import rpe as evo_rpe  # noqa: E402

RTOL = 1e-9


def random_pair(seed: int, n: int = 400):
  """A random planar walk (m) and an estimate of it: rotated, shifted, rescaled and noisy.

  The estimate is a proper rigid (+scale) image of the truth plus noise, so the best alignment is a
  rotation: evo aligns in 3D and could otherwise flip z to mirror the plane (see `umeyama_2d`).
  """
  rng = np.random.default_rng(seed)
  gt = np.cumsum(rng.normal(0.0, 0.1, size=(n, 2)), axis=0)
  angle, scale = rng.uniform(-np.pi, np.pi), rng.uniform(0.8, 1.2)
  rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
  est = scale * gt @ rot.T + rng.normal(0.0, 2.0, size=2) + rng.normal(0.0, 0.3, size=(n, 2))
  return est, gt


def evo_traj(xy: np.ndarray) -> PoseTrajectory3D:
  """Planar positions as an evo trajectory: z = 0, identity orientations, 200 Hz stamps."""
  n = len(xy)
  quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
  return PoseTrajectory3D(
    positions_xyz=np.c_[xy, np.zeros(n)],
    orientations_quat_wxyz=quat,
    timestamps=np.arange(n) / 200.0,
  )


def evo_ape_rmse(est, gt, *, align=False, correct_scale=False):
  result = evo_ape(
    evo_traj(gt),
    evo_traj(est),
    evo_metrics.PoseRelation.translation_part,
    align=align,
    correct_scale=correct_scale,
  )
  return result.stats["rmse"]


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize(
  "align,evo_kwargs",
  [
    (None, {}),
    ("umeyama", {"align": True}),
    ("umeyama_scale", {"align": True, "correct_scale": True}),
  ],
)
def test_ate_matches_evo_ape(seed, align, evo_kwargs):
  est, gt = random_pair(seed)
  expected = evo_ape_rmse(est, gt, **evo_kwargs)
  with jax.enable_x64(True):
    norm = float(ate(jnp.asarray(est), jnp.asarray(gt), convention="norm", align=align))
    ronin = float(ate(jnp.asarray(est), jnp.asarray(gt), convention="ronin", align=align))
  np.testing.assert_allclose(norm, expected, rtol=RTOL)
  np.testing.assert_allclose(ronin, expected / np.sqrt(2.0), rtol=RTOL)


@pytest.mark.parametrize("seed,delta", [(0, 1), (1, 37), (2, 250)])
def test_rte_matches_evo_rpe_all_pairs(seed, delta):
  est, gt = random_pair(seed)
  result = evo_rpe(
    evo_traj(gt),
    evo_traj(est),
    evo_metrics.PoseRelation.translation_part,
    delta=delta,
    delta_unit=evo_metrics.Unit.frames,
    all_pairs=True,
  )
  expected = result.stats["rmse"]
  with jax.enable_x64(True):
    norm = float(rte(jnp.asarray(est), jnp.asarray(gt), delta=delta, convention="norm"))
    ronin = float(rte(jnp.asarray(est), jnp.asarray(gt), delta=delta, convention="ronin"))
  np.testing.assert_allclose(norm, expected, rtol=RTOL)
  np.testing.assert_allclose(ronin, expected / np.sqrt(2.0), rtol=RTOL)


def ronin_rte_reference(est, gt, delta):
  """RoNIN's compute_ate_rte RTE branch, re-derived in NumPy (scale rule for short sequences)."""
  n = len(est)
  d = n - 1 if n <= delta else delta
  err = est[d:] + gt[:-d] - est[:-d] - gt[d:]
  return np.sqrt(np.mean(err**2)) * (delta / n if n <= delta else 1.0)


class ByHandTest(chex.TestCase):
  """RoNIN's rules and hand-computed values, eagerly and under jit."""

  @chex.variants(with_jit=True, without_jit=True)
  @parameterized.parameters((400, 399), (400, 400), (400, 1000), (400, 12000))
  def test_rte_short_sequence_rule(self, n, delta):
    est, gt = random_pair(3, n)
    with jax.enable_x64(True):
      value = self.variant(functools.partial(rte, delta=delta))(jnp.asarray(est), jnp.asarray(gt))
    chex.assert_trees_all_close(value, ronin_rte_reference(est, gt, delta), rtol=RTOL, atol=0)

  @chex.variants(with_jit=True, without_jit=True)
  def test_pde_and_unaligned_ate_by_hand(self):
    gt = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])
    est = np.array([[0.0, 0.0], [3.0, 1.0], [6.0, 8.0]])
    with jax.enable_x64(True):
      both = self.variant(lambda e, g: {"pde": pde(e, g), "ate": ate(e, g)})
      got = both(jnp.asarray(est), jnp.asarray(gt))
    chex.assert_trees_all_close(
      got, {"pde": 5.0 / 7.0, "ate": np.sqrt((1.0 + 9.0 + 16.0) / 6.0)}, rtol=RTOL, atol=0
    )


def test_alignment_recovers_a_similarity_exactly():
  _, gt = random_pair(4)
  angle = 2.5
  rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
  est = 1.3 * gt @ rot.T + np.array([5.0, -2.0])
  with jax.enable_x64(True):
    assert float(ate(jnp.asarray(est), jnp.asarray(gt), align="umeyama_scale")) < 1e-12
    assert float(ate(jnp.asarray(est), jnp.asarray(gt), align="umeyama")) > 0.1


def test_masked_batch_equals_per_sequence_loop():
  lengths = [400, 250, 31]
  pairs = [random_pair(s, n) for s, n in enumerate(lengths)]
  size = max(lengths)
  est = np.stack([np.pad(e, ((0, size - len(e)), (0, 0)), constant_values=7.0) for e, _ in pairs])
  gt = np.stack([np.pad(g, ((0, size - len(g)), (0, 0)), constant_values=-3.0) for _, g in pairs])
  mask = np.arange(size)[None] < np.array(lengths)[:, None]
  batch = trajectory_metrics_batch(
    jnp.asarray(est, jnp.float32), jnp.asarray(gt, jnp.float32), jnp.asarray(mask), rte_delta=100
  )
  for b, (e, g) in enumerate(pairs):
    single = trajectory_metrics(
      jnp.asarray(e, jnp.float32),
      jnp.asarray(g, jnp.float32),
      jnp.ones(len(e), bool),
      rte_delta=100,
    )
    chex.assert_trees_all_close({k: v[b] for k, v in batch.items()}, single, rtol=2e-5, atol=0)


def test_shape_errors_name_the_shape():
  with pytest.raises(ValueError, match=r"\(N, 2\).*\(5, 3\)"):
    unchecked(ate)(jnp.zeros((5, 3)), jnp.zeros((5, 3)))
  # Under the test suite's checker (`fdio_jax.array_types.typed`), its error comes first.
  with pytest.raises(TypeCheckError, match="parameter 'est'"):
    ate(jnp.zeros((5, 3)), jnp.zeros((5, 3)))
  with pytest.raises(ValueError, match="convention"):
    ate(jnp.zeros((5, 2)), jnp.zeros((5, 2)), convention="l2")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_one_pass_metrics_equal_the_direct_ones_in_float64(seed):
  # trajectory_metrics' closed-form sums against the per-metric functions (themselves against evo).
  est, gt = random_pair(seed)
  with jax.enable_x64(True):
    e, g = jnp.asarray(est), jnp.asarray(gt)
    got = trajectory_metrics(e, g, jnp.ones(len(est), bool), rte_delta=37)
    expected = {
      "ate_ronin": ate(e, g),
      "ate_norm": ate(e, g, convention="norm"),
      "rte_ronin": rte(e, g, delta=37),
      "rte_norm": rte(e, g, delta=37, convention="norm"),
      "pde": pde(e, g),
    }
    chex.assert_trees_all_close({k: got[k] for k in expected}, expected, rtol=1e-9, atol=0)


def test_one_pass_metrics_keep_float32_accuracy_on_a_long_drifting_walk():
  # Ten minutes at 200 Hz, 1 km from the start, heading drift of 10 degrees: the moment sums must
  # not cancel in float32 (float64 direct functions are the reference).
  n = 120_000
  rng = np.random.default_rng(5)
  heading = np.cumsum(rng.normal(0.0, 0.01, n))
  gt = 1000.0 + np.cumsum(np.stack([np.cos(heading), np.sin(heading)], -1), axis=0) / 200.0
  drift = np.deg2rad(10.0) * np.arange(n) / n
  steps = np.diff(gt, axis=0, prepend=gt[:1])
  est = (
    gt[0]
    + np.cumsum(
      np.stack(
        [
          np.cos(drift) * steps[:, 0] - np.sin(drift) * steps[:, 1],
          np.sin(drift) * steps[:, 0] + np.cos(drift) * steps[:, 1],
        ],
        -1,
      ),
      axis=0,
    )
    + rng.normal(0.0, 0.05, (n, 2))
  )
  e32, g32 = jnp.asarray(est, jnp.float32), jnp.asarray(gt, jnp.float32)
  got = trajectory_metrics(e32, g32, jnp.ones(n, bool), rte_delta=12000)
  # The "rigid" alignment in float32, then the same one-pass metrics.
  got["ate_rigid_norm"] = trajectory_metrics(
    align_rigid(e32, g32)[0], g32, jnp.ones(n, bool), rte_delta=12000
  )["ate_norm"]
  with jax.enable_x64(True):
    e, g = jnp.asarray(est), jnp.asarray(gt)
    expected = {
      "ate_norm": ate(e, g, convention="norm"),
      "ate_rigid_norm": ate(e, g, convention="norm", align="umeyama"),
      "rte_norm": rte(e, g, delta=12000, convention="norm"),
      "pde": pde(e, g),
    }
  chex.assert_trees_all_close({k: got[k] for k in expected}, expected, rtol=1e-4, atol=0)


@pytest.mark.parametrize("short", [False, True])
def test_placed_metrics_equal_the_metrics_of_each_placed_track_in_float64(short):
  # One pass for several placements against two tracks equals placing each copy and scoring it
  # (RoNIN's short-sequence RTE rule included: rte_delta past the walk's length).
  est, gt = random_pair(7)
  _, other = random_pair(8)
  rte_delta = 1000 if short else 37
  with jax.enable_x64(True):
    e, g, o = map(jnp.asarray, (est, gt, other))
    placements = [
      (g, start_transform(g, 0.7)),
      (g, rigid_transform(e, g)),
      (o, frame_transform(o)),
      (o, None),
    ]
    got = placed_metrics(
      e[:, 0],
      e[:, 1],
      [(t[:, 0], t[:, 1], p) for t, p in placements],
      len(est),
      rte_delta=rte_delta,
    )
    for scores, (track, placement) in zip(got, placements):
      placed = e if placement is None else place(e, placement)
      expected = trajectory_metrics(placed, track, jnp.ones(len(est), bool), rte_delta=rte_delta)
      chex.assert_trees_all_close(scores, expected, rtol=1e-9, atol=0)
  # The rigid placement is the best rotation and shift: it beats the start placement's.
  assert got[1]["ate_norm"] < got[0]["ate_norm"]


def test_rigid_fit_and_placed_metrics_keep_float32_accuracy_far_from_the_origin():
  # The one-pass Umeyama sums are centred on approximate means: 10 km from the origin, float32.
  est, gt = random_pair(9, 20_000)
  est, gt = est + 1e4, gt + 1e4
  e32, g32 = jnp.asarray(est, jnp.float32), jnp.asarray(gt, jnp.float32)
  fit = rigid_transform(e32, g32)
  (got,) = placed_metrics(
    e32[:, 0], e32[:, 1], [(g32[:, 0], g32[:, 1], fit)], len(est), rte_delta=500
  )
  with jax.enable_x64(True):
    e, g = jnp.asarray(est), jnp.asarray(gt)
    expected_fit = rigid_transform(e, g)
    expected = {
      "ate_norm": ate(e, g, convention="norm", align="umeyama"),
      "rte_norm": rte(place(e, expected_fit), g, delta=500, convention="norm"),
    }
  np.testing.assert_allclose(float(fit.angle), float(expected_fit.angle), atol=1e-5)
  chex.assert_trees_all_close({k: got[k] for k in expected}, expected, rtol=1e-4, atol=0)

"""The drift path end to end on OxIOD's layout, and the orientation sources of the other readers.

On OxIOD's layout, a simulated walk whose attitude turns against the Vicon frame at a known,
time-varying rate.
"""

import numpy as np
import pytest
from eval_reference import ate_ronin, centre_trapezoid_positions, circular_mean, rotate
from test_data_readers import VICON_YAW, write_oxiod, write_ronin

from fdio_jax.data import load_sequences, prepare, window_starts, window_targets
from fdio_jax.data.simulate import Walk, kinematics
from fdio_jax.data.world_frame import align_vicon, marker_to_imu
from fdio_jax.errors import ConfigError
from fdio_jax.eval import score_velocities

DURATION_S = 60.0


def drift(t):
  """The attitude's yaw against the truth, rad: a rate of 1.7 deg/s and a 30 s wander of 9 deg."""
  return 0.4 + 0.03 * t + 0.15 * np.sin(2 * np.pi * t / 30.0)


def _walk(rate=100.0):
  walk = Walk(np.random.default_rng(3), DURATION_S + 1.0)
  t = np.arange(int(DURATION_S * rate)) / rate
  return t, kinematics(walk.md, t)


@pytest.fixture(scope="module")
def drifting(tmp_path_factory):
  root = tmp_path_factory.mktemp("oxiod_drift")
  t, k = _walk()
  write_oxiod(root, "handheld/data1/2", t, k, attitude_drift=drift(t))
  (record,) = load_sequences(root, "oxiod")
  return record


def _wrap(angle):
  return np.angle(np.exp(1j * angle))


def test_alignment_recovers_the_known_drift(drifting):
  alignment = align_vicon(drifting, marker_to_imu(drifting))
  # Vicon -> attitude is the drift less the Vicon frame's own yaw; the 2 s smoothing is unbiased
  # away from the ends (where it holds the nearest value).
  inner = (drifting.t > 8.0) & (drifting.t < DURATION_S - 8.0)
  err = np.degrees(_wrap(alignment.yaw - (drift(drifting.t) - VICON_YAW)))
  assert np.abs(err[inner]).max() < 1.0
  seq = prepare(drifting)
  head = drifting.t <= 2.0
  assert (
    np.degrees(abs(_wrap(seq.start_yaw - circular_mean(VICON_YAW - drift(drifting.t[head]))))) < 0.2
  )


def test_start_scoring_counts_the_drift_and_frame_does_not(drifting):
  seq = prepare(drifting)
  true = window_targets(seq, window_starts(len(seq.t)))
  (row,), _ = score_velocities([seq], [true])
  # Independent: the true velocities integrated in float64, turned once by the known start yaw
  # (1 %: the frame targets carry the 2 s smoothing of the drift, the start yaw its estimate).
  head = drifting.t <= 2.0
  yaw0 = circular_mean(VICON_YAW - drift(drifting.t[head]))
  vicon = seq.reference_position
  expected = ate_ronin(vicon[0] + rotate(centre_trapezoid_positions(seq.t, true), yaw0), vicon)
  assert row["start"]["ate_ronin_m"] == pytest.approx(expected, rel=1e-2)
  assert row["frame"]["ate_ronin_m"] < 0.05
  assert row["start"]["ate_ronin_m"] > 20 * row["frame"]["ate_ronin_m"]
  assert row["start"]["heading_err_deg"] > 20.0 and row["frame"]["heading_err_deg"] < 1.0


def test_without_drift_start_and_frame_agree(tmp_path):
  t, k = _walk()
  write_oxiod(tmp_path, "handheld/data1/2", t, k)
  (record,) = load_sequences(tmp_path, "oxiod")
  for source in ("device", "reference"):
    seq = prepare(record, orientation=source)
    (row,), _ = score_velocities([seq], [window_targets(seq, window_starts(len(seq.t)))])
    assert row["start"]["ate_ronin_m"] < 0.05, source


def test_reference_orientation_is_the_imu_truth(drifting):
  seq = prepare(drifting, orientation="reference")
  assert seq.start_yaw == 0.0 and seq.frame_position is seq.reference_position
  # Features rotated by the Vicon orientation of the IMU: gravity along +z, norms kept.
  f = seq.features.astype(np.float64)
  np.testing.assert_allclose(
    np.linalg.norm(f[:, 3:], axis=1), np.linalg.norm(drifting.acc, axis=1), rtol=1e-5
  )
  assert abs(f[:, 5].mean() - 9.81) < 0.1


def test_ronin_has_no_frame_track_and_refuses_the_reference(tmp_path):
  t, k = _walk(200.0)
  write_ronin(tmp_path, "a000_1", t[:4000], {key: v[:4000] for key, v in k.items()})
  (record,) = load_sequences(tmp_path, "ronin")
  seq = prepare(record)
  assert seq.frame_position is None and seq.start_yaw == 0.0
  np.testing.assert_array_equal(seq.position, seq.reference_position)
  with pytest.raises(ConfigError, match="Tango"):
    prepare(record, orientation="reference")

"""The real OxIOD validation sequences scored with their true window velocities (the floor).

The `start` score is checked against an independent float64 computation: the Vicon track, the
orientation-to-reference yaw of the first 2 s, a NumPy integration and RoNIN's ATE. Skips cleanly
where the data is absent (see conftest.oxiod_root).
"""

import pytest
from eval_reference import ate_ronin, centre_trapezoid_positions, circular_mean, rotate
from scipy.spatial.transform import Rotation

from fdio_jax.data import load_sequences, prepare, window_starts, window_targets
from fdio_jax.data.world_frame import marker_to_imu
from fdio_jax.eval import score_velocities
from fdio_jax.eval.config import EvalConfig


@pytest.fixture(scope="module")
def records(oxiod_root):
  return load_sequences(oxiod_root, "oxiod", "val")


def _true_velocities(seqs):
  return [window_targets(s, window_starts(len(s.t))) for s in seqs]


@pytest.fixture(scope="module")
def device(records):
  seqs = [prepare(r) for r in records]
  return seqs, score_velocities(seqs, _true_velocities(seqs))[0]


def test_frame_alignment_reproduces_the_walks(device):
  _, rows = device
  assert len(rows) == 2
  for row in rows:
    assert row["frame"]["ate_ronin_m"] < 0.05, row["frame"]


def test_start_alignment_equals_a_float64_computation(records, device):
  seqs, rows = device
  for record, seq, row in zip(records, seqs, rows):
    vicon_imu = Rotation.from_quat(record.gt_orientation, scalar_first=True) * marker_to_imu(record)
    attitude = Rotation.from_quat(record.orientation, scalar_first=True)
    head = record.t <= record.t[0] + 2.0
    yaw0 = circular_mean((vicon_imu[head] * attitude[head].inv()).as_euler("ZYX")[:, 0])
    vicon_xy = record.gt_position[:, :2]
    est = centre_trapezoid_positions(record.t, window_targets(seq, window_starts(len(seq.t))))
    expected = ate_ronin(vicon_xy[0] + rotate(est, yaw0), vicon_xy)
    assert row["start"]["ate_ronin_m"] == pytest.approx(expected, rel=1e-5), record.name
    # The attitude's drift is what separates start from frame on these walks.
    assert row["start"]["ate_ronin_m"] > 10 * row["frame"]["ate_ronin_m"]
    assert row["rigid"]["ate_ronin_m"] < row["start"]["ate_ronin_m"]


def test_reference_orientation_has_no_drift_floor(records):
  seqs = [prepare(r, orientation="reference") for r in records]
  rows, _ = score_velocities(seqs, _true_velocities(seqs))
  for row in rows:
    assert row["start"]["ate_ronin_m"] < 0.1, row["start"]
    assert row["start"]["heading_err_deg"] < 1.0


def test_ronin_placement_shows_its_floor(device):
  seqs, rows = device
  ronin, _ = score_velocities(
    seqs, _true_velocities(seqs), evaluation=EvalConfig(placement="ronin")
  )
  # Measured here: about 0.28 m per sequence (walks of 160 m at 0.75 m/s), ten times the centre's.
  for r, c in zip(ronin, rows):
    assert r["frame"]["ate_ronin_m"] > 0.2
    assert r["frame"]["ate_ronin_m"] > 10 * c["frame"]["ate_ronin_m"]

"""Real ADVIO, skipped where the shared data is absent (docs/advio.md).

Each convention of the reader confirmed on the walks themselves, the exclusions, the split lists and
the refusals.
"""

import json
import shutil

import numpy as np
import pytest

from fdio_jax.cli import main
from fdio_jax.data import load_sequences, prepare, world_frame
from fdio_jax.data.readers import advio, check_orientation_source, split_names
from fdio_jax.data.readers._io import read_csv
from fdio_jax.data.record import RATE_HZ, rotations
from fdio_jax.errors import ConfigError, DataError, ExcludedSequence

EXCLUDED = {"advio-04", "advio-23"}
# Walks the convention tests read: indoor (01, 08, 18) and outdoor (20).
WALKS = ("advio-01", "advio-08", "advio-18", "advio-20")


@pytest.fixture(scope="module")
def measured(advio_root):
  """(record, checks) of every shared walk, read once for the whole module."""
  return {name: advio.measure(advio_root, name) for name in advio.discover(advio_root)}


# Samples (0.1 s) over which orientation increments are compared with the gyro: ARKit's 60 Hz
# poses are slerped onto the 200 Hz grid, so single-sample increments carry that interpolation.
STEP = 20


def _rates(record) -> tuple[np.ndarray, np.ndarray]:
  """(M, 3) rad/s each: the angular rate of the record's orientation, and the gyro's mean.

  The rate is in the body frame over `STEP` samples (the right increment R_k^-1 R_k+STEP), the
  gyro's mean over the same span.
  """
  r = rotations(record.orientation)
  ark = (r[:-STEP].inv() * r[STEP:]).as_rotvec() * (RATE_HZ / STEP)
  total = np.cumsum(np.concatenate([np.zeros((1, 3)), record.gyro]), axis=0)
  return ark, (total[STEP:] - total[:-STEP])[: len(ark)] / STEP


def test_discover_finds_the_sixteen_walks(measured):
  assert len(measured) == 16
  assert all(name.startswith("advio-") for name in measured)


@pytest.mark.parametrize("name", WALKS)
def test_clock_offset_aligns_arkit_with_the_gyro(measured, name):
  """After the offset (arkit.csv's first stamp) ARKit's angular rate and the gyro's line up.

  The offset is 0.29-0.33 s; the cross-correlation peaks within +-0.02 s (the offset itself is 60
  samples).
  """
  record, _ = measured[name]
  assert 0.25 < record.meta["convention_checks"]["clock_offset_s"] < 0.35
  ark, gyro = _rates(record)
  lags = np.arange(-100, 101)
  m = len(ark) - 200
  score = [np.sum(ark[100 + k : 100 + k + m] * gyro[100 : 100 + m]) for k in lags]
  best = lags[int(np.argmax(score))] / RATE_HZ
  assert abs(best) <= 0.02, best


@pytest.mark.parametrize("name", WALKS)
def test_arkit_orientation_increments_match_the_gyro(measured, name):
  """With camera = M device, ARKit's 0.1 s increments are the gyro's; without M they are not.

  With M the median error is below 0.02 rad/s; without it the increments are taken in the camera
  frame.
  """
  record, _ = measured[name]
  ark, gyro = _rates(record)
  assert np.median(np.linalg.norm(ark - gyro, axis=1)) < 0.02
  in_camera = advio.DEVICE_TO_CAMERA.apply(ark)
  assert np.median(np.linalg.norm(in_camera - gyro, axis=1)) > 0.05


def _unmirrored_truth(advio_root, record) -> np.ndarray:
  """(N, 2) m: pose.csv's positions on the record's clock, turned z-up without the reader's mirror.

  They are turned by the proper rotation alone.
  """
  _, pose = read_csv(advio_root / record.name / "ground-truth" / "pose.csv", header=False)
  t = pose[:, 0] - record.meta["convention_checks"]["clock_offset_s"]
  p = np.stack([np.interp(record.t, t, pose[:, j]) for j in (1, 2, 3)], axis=1)
  return advio.Y_UP_TO_Z_UP.apply(p)[:, :2]


@pytest.mark.parametrize("name", WALKS)
def test_ground_truth_is_mirrored(advio_root, measured, name):
  """Fitting ARKit's track onto the raw ground truth over the walk, a reflection beats any rotation.

  It wins by 2-3x; after the reader's mirror a rotation fits to under 5 % of the path.
  """
  record, _ = measured[name]
  ark = record.frame_position[:, :2]
  raw = _unmirrored_truth(advio_root, record)
  _, rotation_raw = world_frame.track_fit(raw, ark)
  _, reflection_raw = world_frame.track_fit(raw, ark * [1.0, -1.0])
  assert reflection_raw < 0.5 * rotation_raw, (reflection_raw, rotation_raw)
  truth = record.gt_position[:, :2]
  _, rotation_mirrored = world_frame.track_fit(truth, ark)
  path = np.linalg.norm(np.diff(truth, axis=0), axis=1).sum()
  assert rotation_mirrored < 0.05 * path, (rotation_mirrored, path)


def test_world_specific_force_averages_gravity(measured):
  for name, (record, _) in measured.items():
    if name in EXCLUDED:
      continue
    mean = rotations(record.orientation).apply(record.acc).mean(axis=0)
    np.testing.assert_allclose(mean, [0.0, 0.0, 9.8], atol=0.2, err_msg=name)


@pytest.mark.parametrize("name", WALKS)
def test_rotated_specific_force_matches_the_reference_at_path_scale(measured, name):
  """At path scale the rotated specific force follows the mirrored ground truth's acceleration.

  Path scale is below 0.2 Hz; the force is taken minus gravity and turned into the reference frame
  by the heading yaw. It follows with correlation 0.28-0.81 on the 14 usable walks, and a reflection
  of it does not (-0.57-0.20).
  """
  record, checks = measured[name]
  force = rotations(record.orientation).apply(record.acc)
  force -= force.mean(axis=0)
  felt = advio.lowpass(world_frame.rotate_z(force[:, :2], checks.heading_yaw), RATE_HZ, 0.2)
  truth = advio.second_derivative(record.gt_position, RATE_HZ)[:, :2]
  seen = advio.lowpass(truth, RATE_HZ, 0.2)
  corr = np.corrcoef(felt.ravel(), seen.ravel())[0, 1]
  reflected = np.corrcoef((felt * [1.0, -1.0]).ravel(), seen.ravel())[0, 1]
  assert corr > 0.3 and corr > reflected + 0.2, (corr, reflected)


def test_prepare_lays_out_the_tracks(measured):
  """Reference: the mirrored ground truth; frame (targets): ARKit's track.

  Start yaw within 20 degrees of the 60 s heading fit (10 m of walking is a short span).
  """
  for name in WALKS:
    record, checks = measured[name]
    seq = prepare(record)
    np.testing.assert_array_equal(seq.reference_position, record.gt_position[:, :2])
    np.testing.assert_array_equal(seq.position, record.frame_position[:, :2])
    error = np.angle(np.exp(1j * (seq.start_yaw - checks.heading_yaw)))
    assert abs(np.degrees(error)) < 20.0, name


def test_true_window_velocities_rebuild_the_frame_track(measured):
  """The windowing alone (no convention) leaves the frame floor under 0.1 m."""
  from fdio_jax.eval import sequence_floors

  records = [measured[name][0] for name in ("advio-08", "advio-18")]
  for floor in sequence_floors(records):
    assert floor["device"]["frame"]["ate_ronin_m"] < 0.1
    assert floor["reference"] is None and "advio" in floor["unavailable"]["reference"]


def test_orientation_reference_is_refused(measured):
  with pytest.raises(ConfigError, match="advio"):
    check_orientation_source("advio", "reference")
  with pytest.raises(ConfigError, match="ground-truth orientation"):
    prepare(measured["advio-08"][0], orientation="reference")


def test_exclusions_catch_04_and_23_only(advio_root, measured):
  excluded = {name for name, (_, checks) in measured.items() if checks.exclusion()}
  assert excluded == EXCLUDED
  assert measured["advio-23"][1].vertical_force < advio.MIN_VERTICAL_FORCE
  assert measured["advio-04"][1].arkit_agreement < advio.MIN_ARKIT_AGREEMENT
  for name in EXCLUDED:
    with pytest.raises(ExcludedSequence, match=name) as info:
      advio.read(advio_root, name)
    assert info.value.name == name and "ARKit" in info.value.reason


def test_load_sequences_skips_excluded_walks(advio_root, tmp_path, capsys):
  mixed = tmp_path / "mixed.txt"
  mixed.write_text("advio-04\nadvio-15\n")
  assert [r.name for r in load_sequences(advio_root, "advio", mixed)] == ["advio-15"]
  assert "excluded advio-04: ARKit's positions fail" in capsys.readouterr().err
  only = tmp_path / "only.txt"
  only.write_text("advio-23\n")
  with pytest.raises(DataError, match="every advio sequence listed is excluded"):
    load_sequences(advio_root, "advio", only)


def _copy(advio_root, tmp_path, *names):
  root = tmp_path / "advio"
  for name in names:
    shutil.copytree(advio_root / name, root / name)
  return root


def test_check_cli_lists_excluded_walks_and_exits_0(advio_root, tmp_path, capsys):
  root = _copy(advio_root, tmp_path, "advio-04", "advio-15")
  assert main(["data", "check", str(root), "--format", "advio", "--json"]) == 0
  out = json.loads(capsys.readouterr().out)
  assert [s["name"] for s in out["sequences"]] == ["advio-15"] and out["errors"] == []
  assert [e["name"] for e in out["excluded"]] == ["advio-04"]
  assert "ARKit" in out["excluded"][0]["reason"]
  assert out["sequences"][0]["floor"]["device"]["frame"]["ate_ronin_m"] < 0.1
  checks = out["sequences"][0]["convention_checks"]
  assert 0.25 < checks["clock_offset_s"] < 0.35
  assert abs(checks["specific_force_mps2"] - 9.8) < 0.2 and checks["arkit_imu_agreement"] >= 0.3
  assert main(["data", "check", str(root), "--format", "advio"]) == 0
  assert "EXCLUDED advio-04: ARKit's positions fail" in capsys.readouterr().out
  # A corrupt file still fails the check, beside the exclusion.
  (root / "advio-15" / "iphone" / "gyro.csv").write_text("0.0,nan,0,0\n0.01,0,0,0\n")
  assert main(["data", "check", str(root), "--format", "advio", "--json"]) == 1


@pytest.mark.parametrize(
  "file, content, field",
  [
    ("iphone/gyro.csv", None, "file"),
    ("iphone/arkit.csv", "0.3,0,0,0,1,0,0\n0.4,0,0,0,1,0,0\n", "columns"),
    ("iphone/accelerometer.csv", "0.0,1,2,3\n0.01,nan,2,3\n", "acc"),
    ("ground-truth/pose.csv", "0.0,0,0,0,1,0,0,0\n0.01,inf,0,0,1,0,0,0\n", "pose"),
  ],
)
def test_bad_files_name_the_file_and_field(advio_root, tmp_path, file, content, field):
  root = _copy(advio_root, tmp_path, "advio-15")
  path = root / "advio-15" / file
  if content is None:
    path.unlink()
  else:
    path.write_text(content)
  with pytest.raises(DataError, match=f"{path.name}: {field}: ") as info:
    advio.read(root, "advio-15")
  assert not isinstance(info.value, ExcludedSequence)


def test_split_lists(advio_root, measured):
  splits = {s: split_names(advio_root, "advio", s) for s in ("train", "val", "test")}
  assert splits["val"] == ["advio-05", "advio-18"]
  assert splits["test"] == ["advio-09", "advio-22"]
  names = [n for s in splits.values() for n in s]
  assert len(names) == len(set(names)) == 14
  assert set(names) == set(measured) - EXCLUDED

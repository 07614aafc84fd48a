"""Simulator physics and the paper's Fig. 3 contrast; the written dataset reads back byte-stably."""

import hashlib

import numpy as np
import pytest
from scipy.signal import welch
from scipy.spatial.transform import Rotation

from fdio_jax.cli import main
from fdio_jax.data import ensure_synthetic, load_sequences
from fdio_jax.data.record import GRAVITY
from fdio_jax.data.simulate import MODES, Walk, _log_near, kinematics
from fdio_jax.errors import DataError


def _walk(seed=1, seconds=40.0):
  walk = Walk(np.random.default_rng(seed), seconds + 1.0)
  return walk, np.arange(int(seconds * 200)) / 200.0


def test_double_integration_reproduces_position():
  walk, t = _walk()
  for pose in (walk.fd, walk.md):
    sel = slice(2000, 4001)  # 10 s in the middle of the walk
    k = kinematics(pose, t[sel])
    a = Rotation.from_quat(k["orientation"], scalar_first=True).apply(k["acc"]) - [0, 0, GRAVITY]
    dt = 1 / 200.0
    v = k["velocity"][0] + np.concatenate([[np.zeros(3)], np.cumsum((a[1:] + a[:-1]) / 2 * dt, 0)])
    p = k["position"][0] + np.concatenate([[np.zeros(3)], np.cumsum((v[1:] + v[:-1]) / 2 * dt, 0)])
    path = np.linalg.norm(np.diff(k["position"], axis=0), axis=1).sum()
    assert path > 4.0
    assert np.linalg.norm(p - k["position"], axis=1).max() < 0.01 * path


def test_log_near_is_continuous_where_the_angle_crosses_pi():
  angles = np.linspace(3.0, 3.3, 61)  # rad, about one axis: crosses pi half way
  axis = np.array([0.6, 0.0, 0.8])
  rotations = Rotation.from_rotvec(angles[:, None] * axis)
  logs = _log_near(rotations, Rotation.from_rotvec(3.0 * axis))
  np.testing.assert_allclose(logs, angles[:, None] * axis, atol=1e-9)
  principal = rotations.as_rotvec()  # what the blend used: it flips sides past pi
  assert np.linalg.norm(np.diff(principal, axis=0), axis=1).max() > 6.0
  np.testing.assert_allclose(np.linalg.norm(_log_near(Rotation.identity(1), rotations[:1])), 0.0)


def _blend_extremes(walk, start):
  """(largest |gyro| rad/s, largest rotation rad between 200 Hz samples) over the 2 s blend.

  The blend is the one into the md mode that starts at `start`.
  """
  k = kinematics(walk.md, start + np.arange(400) / 200.0)
  r = Rotation.from_quat(k["orientation"], scalar_first=True)
  return np.linalg.norm(k["gyro"], axis=1).max(), (r[:-1].inv() * r[1:]).magnitude().max()


def test_md_mode_blends_are_smooth():
  # The second walk of `fdio simulate --sequences 10 --minutes 2 --seed 0` (the data of
  # configs/repro_synthetic.py), derived the way simulate() seeds it: its calling -> swing blend
  # crossed the principal log's branch cut, a 1.03e4 rad/s gyro spike at 99.615 s (and
  # orientation jumps of up to 3 rad between samples in 4 of that dataset's 10 md walks).
  walk_seed = np.random.default_rng(0).integers(0, 2**63, size=10)[1]
  walk = Walk(np.random.default_rng(int(walk_seed)), 119.995)
  start, mode = walk.md_schedule[4]
  assert (walk.md_schedule[3][1], mode) == ("calling", "swing")
  peak, step = _blend_extremes(walk, start)
  assert peak < 15.0 and step < 0.1  # measured 4.95 rad/s, 0.024 rad
  # Every ordered pair of modes, blended at the same point of this walk.
  for before in MODES:
    for after in (m for m in MODES if m != before):
      walk.md_schedule = [(0.0, before), (start, after)]
      peak, step = _blend_extremes(walk, start)
      assert peak < 15.0 and step < 0.1, (before, after, peak, step)


def _high_band_fraction(k):
  x = np.concatenate([k["gyro"], k["acc"]], axis=1)
  f, psd = welch(x - x.mean(0), fs=200.0, nperseg=1024, axis=0)
  return psd[f > 3.0].sum(), psd.sum()


def test_md_has_more_energy_above_3hz_than_fd():
  walk, t = _walk(seed=2, seconds=60.0)
  fd_high, _ = _high_band_fraction(kinematics(walk.fd, t))
  md_high, _ = _high_band_fraction(kinematics(walk.md, t))
  # Measured 6.0x for this walk (seed 2); 4x leaves margin for changes to the gait model.
  assert md_high > 4.0 * fd_high


def _digest(folder):
  h = hashlib.sha256()
  for p in sorted(folder.rglob("*")):
    if p.is_file():
      h.update(p.relative_to(folder).as_posix().encode() + p.read_bytes())
  return h.hexdigest()


def test_cli_writes_same_bytes_and_ronin_reader_reads_it(tmp_path):
  args = ["--sequences", "3", "--minutes", "0.1", "--seed", "4"]
  assert main(["simulate", "--out", str(tmp_path / "a"), *args]) == 0
  assert main(["simulate", "--out", str(tmp_path / "b"), *args]) == 0
  assert _digest(tmp_path / "a") == _digest(tmp_path / "b")
  splits = {s: (tmp_path / "a" / f"{s}.txt").read_text().split() for s in ("train", "val", "test")}
  assert sorted(sum(splits.values(), [])) == sorted(
    f"walk{i:03d}_{d}" for i in range(3) for d in ("fd", "md")
  )
  recs = load_sequences(tmp_path / "a", "synthetic", "train")
  assert [r.meta["device"] for r in recs] == ["fd", "md"]
  assert len(recs[0].t) == 1200


def test_ensure_synthetic_generates_once(tmp_path):
  root = tmp_path / "syn"
  assert ensure_synthetic(root, sequences=3, minutes=0.05, seed=1) == root
  before = _digest(root)
  ensure_synthetic(root, sequences=3, minutes=0.05, seed=1)
  assert _digest(root) == before
  with pytest.raises(DataError, match="synthetic.json"):
    ensure_synthetic(root, sequences=4, minutes=0.05, seed=1)


@pytest.mark.parametrize(
  ("args", "message"),
  [
    (["--sequences", "100000000"], "sequences: 100000000 walks: need 3 (one per split) to 999"),
    (["--sequences", "2"], "sequences: 2 walks: need 3"),
    (["--minutes", "nan"], "minutes: nan min per walk: need 2 s"),
    (["--minutes", "inf"], "minutes: inf min per walk"),
    (["--minutes", "1e9"], "minutes: 1000000000.0 min per walk"),
    (["--seed", "-1"], "seed: -1: must be >= 0"),
    (
      ["--sequences", "999", "--minutes", "600"],
      "size: 999 walks of 600.0 min take about 2997.0 GB",
    ),
  ],
  ids=["sequences-huge", "sequences-few", "nan", "inf", "minutes-huge", "seed", "disk"],
)
def test_simulate_refuses_a_request_out_of_range_before_writing(tmp_path, capsys, args, message):
  out = tmp_path / "walks"
  assert main(["simulate", "--out", str(out), *args]) == 2
  err = capsys.readouterr().err
  assert f"{out}: {message}" in err and "Traceback" not in err
  assert not out.exists()


def test_simulate_refuses_a_request_larger_than_the_free_disk(tmp_path, capsys, monkeypatch):
  import collections

  from fdio_jax.data import simulate as simulate_module

  usage = collections.namedtuple("usage", "total used free")
  monkeypatch.setattr(simulate_module.shutil, "disk_usage", lambda path: usage(0, 0, 10**9))
  out = tmp_path / "walks"
  assert main(["simulate", "--out", str(out), "--sequences", "100", "--minutes", "10"]) == 2
  err = capsys.readouterr().err
  assert f"{out}: size: 100 walks of 10.0 min take about 5.0 GB, and {tmp_path} has 1.0 GB" in err
  assert not out.exists()


def test_simulate_refuses_an_out_that_is_or_lies_under_a_file(tmp_path, capsys):
  blocker = tmp_path / "notes.txt"
  blocker.write_text("the user's")
  for out in (blocker, blocker / "walks"):
    assert main(["simulate", "--out", str(out)]) == 2
  err = capsys.readouterr().err
  assert "folder: exists and is not an empty folder" in err
  assert f"folder: cannot be made: {blocker} is a file" in err
  assert blocker.read_text() == "the user's"


def test_a_long_simulation_reports_each_walk(tmp_path, capsys, monkeypatch):
  from fdio_jax.cli import simulate as simulate_cli

  monkeypatch.setattr(simulate_cli, "PROGRESS_AFTER_WALK_MINUTES", 0.1)
  args = ["--sequences", "3", "--minutes", "0.05"]
  assert main(["simulate", "--out", str(tmp_path / "walks"), *args]) == 0
  lines = capsys.readouterr().out.splitlines()
  assert lines[:3] == [f"walk {i} of 3 written" for i in (1, 2, 3)]

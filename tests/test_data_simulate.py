"""Simulator physics and the paper's Fig. 3 contrast; the written dataset reads back byte-stably."""

import hashlib

import numpy as np
import pytest
from scipy.signal import welch
from scipy.spatial.transform import Rotation

from fdio_jax.cli import main
from fdio_jax.data import ensure_synthetic, load_sequences
from fdio_jax.data.record import GRAVITY
from fdio_jax.data.simulate import Walk, kinematics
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

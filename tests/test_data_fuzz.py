"""Fuzz: random corruptions of small files in every format the readers take (issue 13).

Each case copies one small, good sequence of one format, corrupts one to three of its files (byte
flips, truncation, cells replaced by text / NaN / inf / huge values, rows dropped or duplicated,
columns dropped, blocks zeroed, HDF5 datasets turned into groups or strings, JSON values of the
wrong kind), then reads and prepares it as `fdio data check` does. Every outcome must be a
`DataError` naming one of the case's files, or a record within the physical limits of
docs/data_limits.md whose arrays (and prepared features) are finite; any other exception fails the
test, listing each case as (seed, case) for `_run_case`. Cases are seeded one by one from
(FDIO_FUZZ_SEED, case index), so any one replays alone.
"""

import json
import os
import shutil
import traceback

import h5py
import numpy as np
import pytest
from test_data_readers import write_oxiod, write_ridi, write_rnin, write_tlio

from fdio_jax.data import prepare, recording_checks
from fdio_jax.data.check import summarise
from fdio_jax.data.readers import plain_csv, reader
from fdio_jax.data.record import (
  MAX_ACC,
  MAX_GYRO,
  MAX_POSITION,
  MAX_SPEED,
  MIN_SAMPLES,
  QUAT_NORM_TOL,
  RATE_HZ,
  WINDOW,
)
from fdio_jax.data.simulate import Walk, kinematics, simulate
from fdio_jax.errors import DataError

SEED = int(os.environ.get("FDIO_FUZZ_SEED", "0"))
CASES = 1050
# Sequence name and the files (relative to the sequence's root) of each format's source.
SOURCES = {
  "ronin": ("walk000_fd", ["walk000_fd/data.hdf5", "walk000_fd/info.json"]),
  "synthetic": ("walk000_md", ["walk000_md/data.hdf5", "walk000_md/info.json"]),
  "ridi": ("seq1", ["seq1/processed/data.csv"]),
  "imunet": ("seq1", ["seq1/processed/data.csv"]),
  "rnin": ("s1", ["s1/SenseINS.csv"]),
  "tlio": ("s1", ["s1/imu0_resampled.npy", "s1/imu0_resampled_description.json"]),
  "oxiod": (
    "handheld/data1/1",
    [
      "Oxford Inertial Tracking Dataset/handheld/data1/syn/imu1.csv",
      "Oxford Inertial Tracking Dataset/handheld/data1/syn/vi1.csv",
    ],
  ),
  "csv": ("walk", ["walk.csv"]),
}
# What a corrupted cell may read.
BAD_CELLS = ["abc", "nan", "inf", "-inf", "1e300", "-1e30", "1e400", "", "0", "1e15", "-0", "0x1f"]
BAD_VALUES = [np.nan, np.inf, -np.inf, 1e300, -1e30, 1e15, 0.0, -5e3]
BAD_JSON = ["abc", None, [], [1, 2], {}, float("nan"), 1e400, -1, 1e30, [0, 0, 0, 0], True, 2.5]


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
  """One good sequence of every format, 2.5 s long (3 s at 100 Hz for OxIOD): a few hundred rows."""
  base = tmp_path_factory.mktemp("fuzz_sources")
  simulate(base / "ronin", sequences=3, minutes=2.5 / 60.0, seed=0)
  (base / "synthetic").symlink_to(base / "ronin")
  record = reader("ronin").read(base / "ronin", "walk000_md")
  plain_csv.write(base / "csv" / "walk.csv", record)
  walk = Walk(np.random.default_rng(3), 4.0)
  t = np.arange(500) / 200.0
  k = kinematics(walk.md, t)
  write_ridi(base / "ridi", "seq1", t, k)
  (base / "imunet").symlink_to(base / "ridi")
  write_rnin(base / "rnin", "s1", t, k)
  write_tlio(base / "tlio", "s1", t, k)
  t100 = np.arange(300) / 100.0
  write_oxiod(base / "oxiod", "handheld/data1/1", t100, kinematics(walk.md, t100))
  return base


# Corruptions of a CSV's text: each takes (rng, lines: list of str) and returns new lines.
def _cells(line):
  return line.split(",")


def _replace_cells(rng, lines):
  lines = list(lines)
  for _ in range(rng.integers(1, 6)):
    i = rng.integers(0, len(lines))
    cells = _cells(lines[i])
    cells[rng.integers(0, len(cells))] = str(rng.choice(BAD_CELLS))
    lines[i] = ",".join(cells)
  return lines


def _drop_rows(rng, lines):
  if rng.uniform() < 0.5:
    a = rng.integers(0, len(lines))
    return lines[:a] + lines[a + rng.integers(1, 120) :]
  keep = rng.uniform(size=len(lines)) > rng.uniform(0.0, 0.2)
  return [line for line, k in zip(lines, keep) if k]


def _duplicate_rows(rng, lines):
  out = []
  for line in lines:
    out += [line] * (2 if rng.uniform() < 0.05 else 1)
  return out


def _drop_column(rng, lines):
  j = rng.integers(0, len(_cells(lines[0])))
  which = range(len(lines)) if rng.uniform() < 0.7 else [rng.integers(0, len(lines))]
  lines = list(lines)
  for i in which:
    cells = _cells(lines[i])
    lines[i] = ",".join(cells[:j] + cells[j + 1 :])
  return lines


def _zero_block(rng, lines, header):
  lines = list(lines)
  width = len(_cells(lines[-1]))
  a, b = sorted(rng.integers(int(header), len(lines), 2))
  c, d = sorted(rng.integers(0, width, 2))
  b, d = b + rng.integers(1, 60), d + 1
  for i in range(a, min(b, len(lines))):
    cells = _cells(lines[i])
    lines[i] = ",".join("0" if c <= j < d else v for j, v in enumerate(cells))
  return lines


def _shuffle_block(rng, lines):
  lines = list(lines)
  a = rng.integers(0, len(lines) - 1)
  block = lines[a : a + rng.integers(2, 20)]
  lines[a : a + len(block)] = [block[i] for i in rng.permutation(len(block))]
  return lines


def _corrupt_bytes(rng, raw: bytes) -> bytes:
  kind = rng.integers(0, 4)
  if kind == 0:  # byte flips
    raw = bytearray(raw)
    for i in rng.integers(0, len(raw), rng.integers(1, 9)):
      raw[i] = rng.integers(0, 256)
    return bytes(raw)
  if kind == 1:  # truncation
    return raw[: rng.integers(0, len(raw))]
  if kind == 2:  # binary garbage spliced in
    i = rng.integers(0, len(raw))
    return raw[:i] + rng.integers(0, 256, rng.integers(1, 200), dtype=np.uint8).tobytes() + raw[i:]
  return rng.integers(0, 256, rng.integers(0, 3000), dtype=np.uint8).tobytes()  # all garbage


def _corrupt_csv(rng, path, header):
  if rng.uniform() < 0.25:
    path.write_bytes(_corrupt_bytes(rng, path.read_bytes()))
    return "bytes"
  lines = path.read_text().split("\n")[:-1]
  head, body = (lines[:1], lines[1:]) if header else ([], lines)
  kind = rng.integers(0, 7)
  if kind == 0:
    body, name = _replace_cells(rng, body), "cells"
  elif kind == 1:
    body, name = _drop_rows(rng, body), "drop rows"
  elif kind == 2:
    body, name = _duplicate_rows(rng, body), "duplicate rows"
  elif kind == 3:
    lines, name = _drop_column(rng, head + body), "drop column"
    head, body = (lines[:1], lines[1:]) if header else ([], lines)
  elif kind == 4:
    lines, name = _zero_block(rng, head + body, header), "zero block"
    head, body = (lines[:1], lines[1:]) if header else ([], lines)
  elif kind == 5:
    body, name = _shuffle_block(rng, body), "shuffle rows"
  elif header:
    head, name = _replace_cells(rng, head), "header cells"
  else:  # OxIOD's files have no header: more cells instead
    body, name = _replace_cells(rng, _replace_cells(rng, body)), "cells"
  path.write_text("\n".join(head + body) + "\n")
  return name


# Corruptions of numeric arrays (HDF5 datasets, the TLIO array).
def _corrupt_array(rng, a: np.ndarray):
  """A corrupted copy of a (N, k) or (N,) array, or a marker: "group", "string", None (deleted)."""
  kind = rng.integers(0, 9)
  a = np.array(a, np.float64)
  n = len(a)
  if kind == 0:
    for _ in range(rng.integers(1, 6)):
      a.reshape(n, -1)[rng.integers(0, n), rng.integers(0, a.reshape(n, -1).shape[1])] = rng.choice(
        BAD_VALUES
      )
    return a, "values"
  if kind == 1:
    lo = rng.integers(0, n)
    return np.delete(a, np.arange(lo, min(n, lo + rng.integers(1, 150))), axis=0), "drop rows"
  if kind == 2:
    return np.repeat(a, np.where(rng.uniform(size=n) < 0.05, 2, 1), axis=0), "duplicate rows"
  if kind == 3 and a.ndim == 2:
    return np.delete(a, rng.integers(0, a.shape[1]), axis=1), "drop column"
  if kind == 4:
    lo = rng.integers(0, n)
    a[lo : lo + rng.integers(1, 200)] = 0.0
    return a, "zero block"
  if kind == 5:
    return "group", "group"
  if kind == 6:
    return "string", "string"
  if kind == 7:
    return None, "delete"
  lo = rng.integers(0, n - 1)
  a[lo : lo + rng.integers(1, 100)] *= rng.choice([1e3, -1.0, 1e10, 1e-300])
  return a, "scale block"


def _corrupt_json(rng, path, keys):
  if rng.uniform() < 0.3:
    path.write_bytes(_corrupt_bytes(rng, path.read_bytes()))
    return "bytes"
  info = json.loads(path.read_text())
  key = str(rng.choice(keys))
  if rng.uniform() < 0.2:
    info.pop(key, None)
    what = f"delete {key}"
  else:
    info[key] = BAD_JSON[rng.integers(0, len(BAD_JSON))]
    what = f"{key}={info[key]!r}"
  path.write_text(json.dumps(info))
  return what


_RONIN_KEYS = ["synced/time", "synced/gyro_uncalib", "synced/acce", "synced/game_rv"]
_RONIN_KEYS += ["pose/tango_pos", "pose/tango_ori"]
_INFO_KEYS = ["start_frame", "imu_init_gyro_bias", "imu_acce_bias", "imu_acce_scale"]
_INFO_KEYS += ["start_calibration"]


def _corrupt_hdf5(rng, path):
  if rng.uniform() < 0.25:
    path.write_bytes(_corrupt_bytes(rng, path.read_bytes()))
    return "bytes"
  with h5py.File(path, "r") as f:
    arrays = {k: f[k][()] for k in _RONIN_KEYS}
  key = _RONIN_KEYS[rng.integers(0, len(_RONIN_KEYS))]
  value, name = _corrupt_array(rng, arrays[key])
  arrays[key] = value
  with h5py.File(path, "w") as f:
    for k, v in arrays.items():
      if isinstance(v, str):
        f.create_group(k) if v == "group" else f.create_dataset(k, data=[b"1.0"] * 10)
      elif v is not None:
        f[k] = v
  return f"{key}: {name}"


def _corrupt(rng, fmt, files):
  """Corrupt 1-3 of the case's files in place; returns a description of what was done."""
  done = []
  for i in sorted(set(rng.integers(0, len(files), rng.integers(1, 4)).tolist())):
    path = files[i]
    if path.suffix == ".csv":
      what = _corrupt_csv(rng, path, header=fmt != "oxiod")
    elif path.suffix == ".hdf5":
      what = _corrupt_hdf5(rng, path)
    elif path.suffix == ".json":
      what = _corrupt_json(rng, path, _INFO_KEYS if fmt in ("ronin", "synthetic") else ["num_rows"])
    elif rng.uniform() < 0.4:  # the TLIO .npy
      path.write_bytes(_corrupt_bytes(rng, path.read_bytes()))
      what = "bytes"
    else:
      value, what = _corrupt_array(rng, np.load(path))
      if isinstance(value, np.ndarray):
        np.save(path, value)
      elif value == "string":
        np.save(path, np.array(["1.0"] * 10))
      else:
        path.unlink()
    done.append(f"{path.name}: {what}")
  return "; ".join(done)


def _violations(record, seq) -> list[str]:
  """What an accepted record breaks of the documented limits (empty if nothing)."""
  out = []
  arrays = {"t": record.t, "gyro": record.gyro, "acc": record.acc, "ori": record.orientation}
  for name, a in [("gt", record.gt_position), ("gt_ori", record.gt_orientation)]:
    if a is not None:
      arrays[name] = a
  out += [f"{k} not finite" for k, v in arrays.items() if not np.isfinite(v).all()]
  if out:
    return out
  dt = np.diff(record.t)
  if len(record.t) < MIN_SAMPLES or not np.allclose(dt, 1.0 / RATE_HZ, rtol=1e-6):
    out.append(f"t: {len(record.t)} samples, steps {dt.min()}..{dt.max()} s")
  if np.linalg.norm(record.acc, axis=1).max() > MAX_ACC:
    out.append("|acc| beyond MAX_ACC")
  if (record.acc == 0).all(axis=1).any():
    out.append("acc rows of exactly zero")
  if np.linalg.norm(record.gyro, axis=1).max() > MAX_GYRO:
    out.append("|gyro| beyond MAX_GYRO")
  for name in ("ori", "gt_ori"):
    if name in arrays and np.abs(np.linalg.norm(arrays[name], axis=1) - 1).max() > QUAT_NORM_TOL:
      out.append(f"{name} not unit quaternions")
  if "gt" in arrays:
    p, t = arrays["gt"], record.t
    if np.linalg.norm(p, axis=1).max() > MAX_POSITION:
      out.append("|gt| beyond MAX_POSITION")
    speed = np.linalg.norm(p[WINDOW:] - p[:-WINDOW], axis=1) / (t[WINDOW:] - t[:-WINDOW])
    if speed.max() > MAX_SPEED:
      out.append(f"1 s speed {speed.max()} beyond MAX_SPEED")
  if seq is not None:
    if seq.features.dtype != np.float32 or not np.isfinite(seq.features).all():
      out.append("features not finite float32")
    if not np.isfinite(seq.position).all():
      out.append("prepared position not finite")
  return out


def _run_case(sources, work, case: int) -> tuple[str, str, str | None]:
  """Corrupt, read and prepare case `case`.

  Returns (what was done, "refused" or "accepted", the failure or None).
  """
  rng = np.random.default_rng([SEED, case])
  fmt = sorted(SOURCES)[case % len(SOURCES)]
  name, rel = SOURCES[fmt]
  root = work / f"case{case}"
  files = [root / r for r in rel]
  for src, dst in zip(rel, files):
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(sources / fmt / src, dst)
  what = f"{fmt}: " + _corrupt(rng, fmt, files)
  try:
    # The recording checks' refusals (a gap-riddled file, a scaled track) are named refusals.
    record = recording_checks.verify(reader(fmt).read(root, name, fmt=fmt))
    seq = None if record.gt_position is None else prepare(record)
    # What `fdio data check` does with it must not fail either (its summary's statistics).
    report = summarise(root, fmt)
  except DataError as e:
    named = e.path in {str(f) for f in files}
    return what, "refused", None if named else f"DataError names {e.path!r}, not a case file: {e}"
  except Exception as e:  # noqa: BLE001 -- any other exception is the failure this test looks for
    where = traceback.extract_tb(e.__traceback__)[-1]
    return what, "raised", f"{type(e).__name__}: {e} ({where.filename}:{where.lineno})"
  finally:
    shutil.rmtree(root, ignore_errors=True)
  broken = _violations(record, seq)
  if report.errors or len(report.sequences) != 1:
    broken.append(f"data check: {report.errors}")
  return what, "accepted", "accepted: " + ", ".join(broken) if broken else None


def test_fuzz_every_format(sources, tmp_path):
  failures, outcomes = [], []
  for case in range(CASES):
    what, outcome, failure = _run_case(sources, tmp_path, case)
    outcomes.append(outcome)
    if failure is not None:
      failures.append(f"seed={SEED} case={case} [{what}]: {failure}")
  assert not failures, f"{len(failures)} of {CASES} cases:\n" + "\n".join(failures[:40])
  # Both outcomes occur often, so the acceptance path's checks are exercised as well.
  assert outcomes.count("accepted") > CASES // 20 and outcomes.count("refused") > CASES // 20


def test_sources_are_good(sources):
  """The fuzz starts from files that read and prepare cleanly in every format."""
  for fmt, (name, _) in SOURCES.items():
    record = reader(fmt).read(sources / fmt, name, fmt=fmt)
    assert _violations(record, prepare(record)) == [], fmt

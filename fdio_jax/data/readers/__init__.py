"""Dataset readers, one module per layout, and the split-list machinery.

Packaged split lists (``fdio_jax/data/splits/<format>/{train,val,test}.txt``) exist for ronin
(RoNIN's published lists, with test_seen.txt and test_unseen.txt besides), oxiod and advio (the
project's own), ridi and imunet (their published training lists, with validation sequences held
out by this project); for rnin and tlio no published list was found, and csv (`plain_csv`, a
user's own recordings, docs/recording_format.md) has none by nature, so pass a list file as the
split (or None for every sequence under the root).

Each reader module exposes ``discover(root) -> list[str]`` (sequence names under root) and
``read(root, name) -> SequenceRecord`` (200 Hz, calibrated as that dataset's peers do; a sequence
that reads but breaks the dataset's conventions raises `fdio_jax.errors.ExcludedSequence`);
`plain_csv` also has ``write(path, record)``, the converter from any reader's record into it.
"""

from __future__ import annotations

import importlib.resources
import os
import pathlib

from fdio_jax.choices import OrientationSource, choices_of
from fdio_jax.data.readers import advio, imunet, oxiod, plain_csv, ridi, rnin, ronin, tlio
from fdio_jax.data.readers._io import read_text
from fdio_jax.errors import ConfigError, DataError

READERS = {
  "ronin": ronin,
  "ridi": ridi,
  "oxiod": oxiod,
  "rnin": rnin,
  "tlio": tlio,
  "imunet": imunet,
  "synthetic": ronin,
  "csv": plain_csv,
  "advio": advio,
}
FORMATS: tuple[str, ...] = (
  "ronin",
  "ridi",
  "oxiod",
  "rnin",
  "tlio",
  "imunet",
  "synthetic",
  "csv",
  "advio",
)
# The names looked up in the packaged lists; test_seen / test_unseen are RoNIN's two halves of its
# test list (subjects in the training split, subjects in none), which its paper reports apart.
SPLIT_NAMES = ("train", "val", "test", "test_seen", "test_unseen")

# Orientation sources (`fdio_jax.data.windows.prepare`): "device", the phone's own attitude
# estimate (CoreMotion for OxIOD, game rotation vector for RoNIN / RIDI / the simulator, ARKit's
# visual-inertial pose for ADVIO), and
# "reference", the ground-truth rotation of the IMU device itself.
ORIENTATION_SOURCES = choices_of(OrientationSource)
# Formats whose ground-truth orientation is not that of the IMU device (or that have none), and
# why: "reference" is refused for them. (OxIOD's Vicon marker sits on the phone at a fixed
# rotation that `frames` solves; the simulator writes the device's own pose; TLIO's and RNIN's
# orientation is the one they rotate the IMU with.)
NO_REFERENCE_ORIENTATION = {
  "ronin": "RoNIN's ground-truth pose is that of the body-mounted Tango phone, not of the IMU "
  "phone, which moves freely against it",
  "ridi": "RIDI's ground-truth orientation is the Tango device's; this reader cannot establish "
  "that it is the IMU's own body at a known rotation",
  "imunet": "IMUNet's ground-truth orientation is ARCore's; this reader cannot establish that it "
  "is the IMU's own body at a known rotation",
  "csv": "the CSV recording format has no ground-truth orientation columns",
  "advio": "ADVIO's ground-truth orientation fits the gyro under no component order, inversion or "
  "mirror (0.08-0.3 rad/s), so its only orientation is ARKit's, the record's own ('device')",
}


# What a model trained on a format has seen, for its model card (`fdio_jax.inference.weights`):
# the phone's placements, its own ("device") orientation source, and how the evaluation's `start`
# heading is found (`windows.prepare`). Formats not listed: docs/data.md.
DATASET_FACTS = {
  "oxiod": {
    "placements": "an iPhone held in the hand (OxIOD's handheld and multi-user walks) and on a "
    "pushed trolley, in one Vicon room",
    "device_orientation": "CoreMotion's attitude (its yaw drifts against Vicon)",
    "start_heading": "the IMU's Vicon orientation against the attitude over the first 2 s",
  },
  "advio": {
    "placements": "an iPhone on a rig held in front of the walker, in a mall, a metro station, "
    "offices and outdoors",
    "device_orientation": "ARKit's visual-inertial orientation, levelled and turned onto ARKit's "
    "track (docs/advio.md)",
    "start_heading": "ARKit's track against the ground truth over the first 10 m walked",
  },
}


def reader(fmt: str):
  """The reader module of a format name; unknown names raise `DataError`."""
  if fmt not in READERS:
    raise DataError("--format", "format", f"unknown format {fmt!r}; known: {', '.join(FORMATS)}")
  return READERS[fmt]


def check_orientation_source(fmt: str, source: str) -> None:
  """Raise `ConfigError` unless `source` is an orientation source that format `fmt` provides."""
  if source not in ORIENTATION_SOURCES:
    raise ConfigError(f"data.orientation={source!r}: expected one of {ORIENTATION_SOURCES}")
  if source == "reference" and fmt in NO_REFERENCE_ORIENTATION:
    raise ConfigError(
      f"data.orientation='reference' is not available for format {fmt!r}: "
      f"{NO_REFERENCE_ORIENTATION[fmt]}; use 'device'"
    )


def read_list(path: str | os.PathLike) -> list[str]:
  """Sequence names of a split list: one per line; blank lines and ``#`` comments skipped."""
  path = pathlib.Path(path)
  if not path.is_file():
    raise DataError(path, "file", "missing split list")
  lines = (line.strip() for line in read_text(path).splitlines())
  return [line for line in lines if line and not line.startswith("#")]


def synthetic_split_list(root: pathlib.Path, split: str) -> pathlib.Path:
  """Where the simulator writes, and `split_names` reads, a synthetic dataset's list of a split."""
  return pathlib.Path(root) / f"{split}.txt"


def split_names(root: pathlib.Path, fmt: str, split: str | os.PathLike) -> list[str]:
  """Names of a split: a path to a list file, or a split name looked up in the packaged lists.

  The packaged lists: ``fdio_jax/data/splits/<fmt>/<split>.txt``; for ``synthetic``,
  `synthetic_split_list`.

  Raises:
    DataError: a missing list file, or a split name the format has no packaged list of.
  """
  if isinstance(split, str) and split in SPLIT_NAMES:
    if fmt == "synthetic":
      return read_list(synthetic_split_list(root, split))
    packaged = importlib.resources.files("fdio_jax.data") / "splits" / fmt / f"{split}.txt"
    if not packaged.is_file():
      raise DataError(
        split,
        "split",
        f"format {fmt!r} has no packaged {split} list: pass a list file (one sequence name a "
        "line), or no split for every sequence under the root",
      )
    with importlib.resources.as_file(packaged) as p:
      return read_list(p)
  return read_list(split)

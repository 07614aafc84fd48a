"""IMUNet's own dataset: RIDI's layout (``processed/data.csv`` at 200 Hz, ARCore pose upsampled).

Read exactly as RIDI (`ridi.read`): same columns, the rotation vector aligned to the ground-truth
orientation at the first sample.
"""

from __future__ import annotations

import pathlib

from fdio_jax.data.readers import ridi
from fdio_jax.data.record import SequenceRecord

FORMAT = "imunet"
discover = ridi.discover


def read(root: pathlib.Path, name: str, *, fmt: str = FORMAT) -> SequenceRecord:
  """Read ``root/name/processed/data.csv`` (RIDI layout) -> 200 Hz `SequenceRecord`."""
  return ridi.read(root, name, fmt=fmt)

"""The floor of a dataset: the true window velocities scored like a model's.

What a perfect network would score, per sequence, under every alignment (`align`) and orientation
source (`fdio_jax.data.windows.prepare`): the part of a trajectory error that no network can
remove, and how much of it is the orientation estimate's (docs/evaluation.md).
"""

from __future__ import annotations

from collections.abc import Sequence

from fdio_jax.data import SequenceRecord, prepare, window_starts, window_targets
from fdio_jax.data.readers import ORIENTATION_SOURCES, check_orientation_source
from fdio_jax.data.record import STRIDE, WINDOW
from fdio_jax.errors import ConfigError
from fdio_jax.eval.align import ALIGNMENTS
from fdio_jax.eval.evaluate import score_velocities


def sequence_floors(
  records: Sequence[SequenceRecord], *, window: int = WINDOW, stride: int = STRIDE
) -> list[dict]:
  """The floor of each record: {source: {alignment: metrics or None} or None, "unavailable": ...}.

  Args:
    records: 200 Hz records of one format, with ground truth.
    window, stride: the windows scored (samples), as in training.

  Returns:
    One dict per record: ``floor[source][alignment]["ate_ronin_m"]`` (and every other field of
    `evaluate.METRIC_FIELDS` plus the heading error) for source in `ORIENTATION_SOURCES` and
    alignment in `ALIGNMENTS`; an alignment the reader has no track for ("frame" on RoNIN-like
    data) is None, and a source the format lacks is None with the reason under
    ``floor["unavailable"][source]``.
  """
  floors = [{"unavailable": {}} for _ in records]
  if not records:
    return floors
  for source in ORIENTATION_SOURCES:
    try:
      check_orientation_source(records[0].meta.get("format", "unknown"), source)
    except ConfigError as e:
      for f in floors:
        f[source] = None
        f["unavailable"][source] = str(e)
      continue
    seqs = [prepare(r, orientation=source) for r in records]
    true = [
      window_targets(s, window_starts(len(s.t), window=window, stride=stride), window=window)
      for s in seqs
    ]
    rows, _ = score_velocities(seqs, true, window=window, stride=stride)
    for f, row in zip(floors, rows):
      f[source] = {name: row[name] for name in ALIGNMENTS}
  return floors

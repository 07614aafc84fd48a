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

# The reason `sequence_floors` gives for a record without ground truth (one line of the table).
NO_GROUND_TRUTH = "sequences without a ground-truth position have no floor"


def sequence_floors(
  records: Sequence[SequenceRecord], *, window: int = WINDOW, stride: int = STRIDE
) -> list[dict]:
  """The floor of each record: {source: {alignment: metrics or None} or None, "unavailable": ...}.

  Args:
    records: 200 Hz records of one format; those without ground truth get no floor.
    window, stride: the windows scored (samples), as in training.

  Returns:
    One dict per record: ``floor[source][alignment]["ate_ronin_m"]`` (and every other field of
    `evaluate.METRIC_FIELDS` plus the heading error) for source in `ORIENTATION_SOURCES` and
    alignment in `ALIGNMENTS`; an alignment the reader has no track for ("frame" on RoNIN-like
    data) is None, and a source the format lacks, or every source of a record without ground
    truth, is None with the reason under ``floor["unavailable"][source]``.
  """
  floors = [{"unavailable": {}} for _ in records]
  if not records:
    return floors
  scored = [i for i, r in enumerate(records) if r.gt_position is not None]
  for source in ORIENTATION_SOURCES:
    try:
      check_orientation_source(records[0].meta.get("format", "unknown"), source)
    except ConfigError as e:
      for f in floors:
        f[source] = None
        f["unavailable"][source] = str(e)
      continue
    for f, r in zip(floors, records):
      if r.gt_position is None:
        f[source] = None
        f["unavailable"][source] = NO_GROUND_TRUTH
    if not scored:
      continue
    seqs = [prepare(records[i], orientation=source) for i in scored]
    true = [
      window_targets(s, window_starts(len(s.t), window=window, stride=stride), window=window)
      for s in seqs
    ]
    rows, _ = score_velocities(seqs, true, window=window, stride=stride)
    for i, row in zip(scored, rows):
      floors[i][source] = {name: row[name] for name in ALIGNMENTS}
  return floors

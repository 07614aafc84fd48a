"""A run's ``metrics.jsonl``: how it is read back by whoever reports on a run.

Training appends one JSON row per logged step (``{"type": "train", "step": ...}``) and per epoch
(``{"type": "epoch", ...}``). A run that resumes from a checkpoint logs again the steps it had
already logged after that checkpoint, so the file can hold two rows of one step; the later is the
history the checkpoints continue. Below every layer: training writes the file, and the
evaluation's reports, the trainer's summaries and the weights' model cards read it.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
from collections.abc import Iterable, Mapping

METRICS_JSONL = "metrics.jsonl"


def latest_rows(rows: Iterable[Mapping]) -> list[Mapping]:
  """`rows` less those a resume made stale.

  Per row type, a row whose step is not past the previous one of its type starts a resumed
  invocation, and the earlier rows of that type at or after its step are dropped (as TensorBoard
  drops a tag's points when its step goes back).
  """
  kept: list[Mapping] = []
  last: dict[str, int] = {}
  for row in rows:
    kind, step = row["type"], row["step"]
    if step <= last.get(kind, -math.inf):
      kept = [r for r in kept if r["type"] != kind or r["step"] < step]
    kept.append(row)
    last[kind] = step
  return kept


def read_metrics(path: str | os.PathLike) -> list[dict]:
  """The rows of a metrics.jsonl as the run's history has them; [] if there is no such file.

  As `latest_rows` keeps them: what a resume logged again appears once, the later row.
  """
  path = pathlib.Path(path)
  if not path.is_file():
    return []
  return latest_rows(json.loads(line) for line in path.read_text().splitlines() if line)

"""The eval section of an experiment's config (`EvalConfig`): how the best checkpoint is scored.

The same scoring runs at the end of training and in `fdio evaluate`.
`fdio_jax.config.ExperimentConfig` holds it as ``config.eval``.
"""

from __future__ import annotations

import dataclasses
import math

from fdio_jax.choices import DEFAULT_METHOD, DEFAULT_PLACEMENT, Method, Placement
from fdio_jax.config_fields import ConfigSection, require

# Windows per forward pass at most: 65,536 windows of 200 x 6 float32 are 315 MB of input alone.
MAX_BATCH_SIZE = 65_536


@dataclasses.dataclass
class EvalConfig(ConfigSection):
  """The evaluation of the best checkpoint at the end of training (`fdio_jax.eval`).

  On the validation split (marked "selection": it picked the checkpoint), on the test split and on
  each of `test_subsets`, each when every sequence it lists is present.

  Attributes:
    placement, method: how window velocities become a trajectory
      (`fdio_jax.eval.integrate_velocities`).
    batch_size: windows per forward pass, also in the validation pass of every epoch.
    rte_seconds: the RTE interval, s (RoNIN's: 60 s; TLIO reports 1 s).
    test_subsets: parts of the test split reported apart, as the peers do (RoNIN:
      ``("test_seen", "test_unseen")``, subjects in the training split or in none); role "test".
    figures: draw the report's figures (`fdio_jax.eval.write_report`: three per sequence and
      three summaries, the slowest part of a report); False writes the same tables, tracks and
      per-window files without them, for splits of many sequences or quick runs.
  """

  placement: Placement = DEFAULT_PLACEMENT
  method: Method = DEFAULT_METHOD
  batch_size: int = 1024
  rte_seconds: float = 60.0
  test_subsets: tuple[str, ...] = ()
  figures: bool = True

  def check(self) -> None:
    require(
      1 <= self.batch_size <= MAX_BATCH_SIZE, "eval.batch_size", f"must be 1 to {MAX_BATCH_SIZE}"
    )
    require(
      math.isfinite(self.rte_seconds) and self.rte_seconds > 0,
      "eval.rte_seconds",
      "must be a finite number of s > 0",
    )

"""The data section of an experiment's config: the datasets a run reads, and their windows.

The datasets a run reads (`DataSource`), how their windows are made and sampled (`DataConfig`).
`fdio_jax.config.ExperimentConfig` holds it as ``config.data``; `fdio_jax.data.sources` resolves
its splits.
"""

from __future__ import annotations

import dataclasses

from fdio_jax.choices import OrientationSource, Selection
from fdio_jax.config_fields import ConfigSection, require
from fdio_jax.data.readers import FORMATS
from fdio_jax.data.record import STRIDE


@dataclasses.dataclass(frozen=True)
class DataSource:
  """One dataset of a run: where it is, its splits, and its share of the training batches.

  Attributes:
    name: its label in logs, reports and eval/ folders (e.g. "oxiod"); unique within a run.
    format, root, train_split, val_split, test_split: as `DataConfig`'s fields of those names.
    weight: sampling weight (> 0): the source's share of every global training batch is
      weight / sum of the weights (`fdio_jax.data.pipeline`, "mixture").
  """

  name: str
  format: str
  root: str
  train_split: str = "train"
  val_split: str = "val"
  test_split: str = "test"
  weight: float = 1.0

  def check(self, key: str = "data.sources") -> None:
    require(bool(self.name), key, "a source needs a name")
    # Validation logs each source's MSE beside the selection number under these names.
    require(
      self.name != "selection", f"{key}.name", "'selection' names the run's validation number"
    )
    require(self.format in FORMATS, f"{key}.format", f"expected one of {list(FORMATS)}")
    require(self.weight > 0, f"{key}.weight", "must be > 0")


@dataclasses.dataclass
class DataConfig(ConfigSection):
  """Which sequences, and how they become windows (see `fdio_jax.data`).

  Attributes:
    format: a reader of `fdio_jax.data.FORMATS`; "synthetic" generates the simulator's data in
      `root` on first use (`synthetic_walks` walks of `synthetic_minutes`, seed `synthetic_seed`).
    root: dataset root folder (relative paths are relative to the working directory).
    train_split, val_split, test_split: split names (packaged lists) or list files.
    sources: several datasets trained together (`DataSource`s: format, root, splits, weight); when
      given they replace format, root and the three splits, and `datasets()` lists them. Each
      source is validated apart; `selection` makes the one validation number. From the command
      line: ``--config.data.sources="({'name': 'oxiod', 'format': 'oxiod', 'root': 'R1'},
      {'name': 'advio', 'format': 'advio', 'root': 'R2', 'weight': 0.5})"``.
    selection: the validation number that drives the learning-rate schedule and picks the best
      checkpoint: "mean", the mean of the sources' validation MSEs (each dataset counts alike,
      whatever its length), or "pooled", the MSE over every validation window of all sources. The
      same for one source.
    stride: samples between windows (10 = 20 Hz); a window's length is the model's
      (``model.window``, 200 = 1 s at 200 Hz).
    orientation: the frame the IMU is rotated into (`fdio_jax.choices.OrientationSource`):
      "device", the phone's own attitude estimate (what a user has; its yaw drifts), or
      "reference", the ground-truth orientation of the IMU device (OxIOD: Vicon composed with the
      solved marker-to-IMU rotation; the simulator's true pose; TLIO's and RNIN's own), refused for
      formats whose ground truth belongs to another body (RoNIN, RIDI, IMUNet).
    max_shift, rotate: RoNIN's augmentation (random shift of up to +-max_shift samples, random yaw).
    bias_noise, gravity_tilt_noise: TLIO's augmentation (m/s^2 acc bias range, tilt in rad); off.
    speed_warp: (lo, hi), each training window the walk played k ~ U(lo, hi) times faster (gyro
      x k, the specific force less gravity x k^2, the target x k): speeds beyond the training
      walks' own (`fdio_jax.data.pipeline.train_dataset`); single windows only; (1, 1) = off.
    acc_gain: (lo, hi), the specific force less gravity scaled by U(lo, hi) per training row,
      the target kept: a phone held more or less steadily at the same speed; (1, 1) = off.
    segment_windows: 0, training batches of independent windows (the peers' sampling); K >= 2,
      batches of segments of K consecutive windows of one sequence, `segment_stride` samples apart
      (`fdio_jax.data.pipeline.train_dataset`: one shift, yaw, tilt and bias per segment), what
      the trajectory losses (`LossConfig`) integrate; ``train.batch_size`` then counts segments.
    segment_stride: samples between a segment's windows and between segment starts (200 = 1 s).
    worker_count: grain worker processes for the training pipeline (0: in-process).
    accept_warnings: read recordings that fail a recording check
      (`fdio_jax.data.recording_checks`: gravity, sensors, time, ground truth) with a warning
      instead of refusing them; for an expert who knows why their recording breaks one.
  """

  format: str = "synthetic"
  root: str = "runs/data/synthetic"
  train_split: str = "train"
  val_split: str = "val"
  test_split: str = "test"
  stride: int = STRIDE
  orientation: OrientationSource = "device"
  max_shift: int = 5
  rotate: bool = True
  bias_noise: float = 0.0
  gravity_tilt_noise: float = 0.0
  speed_warp: tuple[float, ...] = (1.0, 1.0)
  acc_gain: tuple[float, ...] = (1.0, 1.0)
  segment_windows: int = 0
  segment_stride: int = 200  # 1 s at 200 Hz
  worker_count: int = 0
  accept_warnings: bool = False
  synthetic_walks: int = 10
  synthetic_minutes: float = 2.0
  synthetic_seed: int = 0
  sources: tuple[DataSource, ...] = ()
  selection: Selection = "mean"

  def datasets(self) -> tuple[DataSource, ...]:
    """The run's datasets: `sources`, or the one of format, root and the splits.

    That one is named by its format, with weight 1.
    """
    if self.sources:
      return self.sources
    return (
      DataSource(
        name=self.format,
        format=self.format,
        root=self.root,
        train_split=self.train_split,
        val_split=self.val_split,
        test_split=self.test_split,
      ),
    )

  def check(self) -> None:
    require(self.format in FORMATS, "data.format", f"expected one of {list(FORMATS)}")
    names = [s.name for s in self.sources]
    require(len(set(names)) == len(names), "data.sources", f"names must differ, got {names}")
    require(self.stride >= 1, "data.stride", "must be >= 1 sample")
    require(self.max_shift >= 0, "data.max_shift", "must be >= 0 samples")
    require(
      self.bias_noise >= 0 and self.gravity_tilt_noise >= 0,
      "data.bias_noise",
      "augmentation ranges must be >= 0",
    )
    for key, bounds, top in (
      ("speed_warp", self.speed_warp, 3.0),
      ("acc_gain", self.acc_gain, 5.0),
    ):
      require(
        len(bounds) == 2 and 0 < bounds[0] <= bounds[1] <= top,
        f"data.{key}",
        f"expected (lo, hi) with 0 < lo <= hi <= {top}, got {bounds}",
      )
    require(
      tuple(self.speed_warp) == (1.0, 1.0) or self.segment_windows == 0,
      "data.speed_warp",
      "applies to single windows; a segment's windows would each be played at another speed",
    )
    require(
      self.segment_windows == 0 or self.segment_windows >= 2,
      "data.segment_windows",
      "must be 0 (independent windows) or >= 2 windows per segment",
    )
    require(self.segment_stride >= 1, "data.segment_stride", "must be >= 1 sample")
    require(self.worker_count >= 0, "data.worker_count", "must be >= 0")
    require(
      self.synthetic_walks >= 3 and self.synthetic_minutes > 0,
      "data.synthetic_walks",
      "the simulator needs >= 3 walks (train, val, test) of a positive duration",
    )

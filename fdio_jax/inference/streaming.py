"""Real-time inference: IMU samples in as they arrive, a velocity and a position out every stride.

`Streamer` does online what `fdio predict` (`fdio_jax.inference.predict`) does to a whole
recording, sample for sample the same arithmetic, so that the streamed track equals the offline
one (tests/test_predict.py checks it):
1. resampling onto the readers' 200 Hz grid t0 + i / 200 s (`fdio_jax.data.record.resample`:
   vectors linearly, the orientation by slerp, between the two source samples around each grid
   time, so a sample's value never waits for more than the next source sample);
2. rotation of gyro and specific force into the orientation's z-up world frame (the features of
   `fdio_jax.data.world_frame.world_features`);
3. window k (samples k * stride .. k * stride + window - 1) runs through the batch-1 forward once
   sample k * stride + window has arrived, the same windows `fdio_jax.data.window_starts` makes;
   the host keeps each grid sample's interpolated gyro and acc in the device frame and the two
   source orientations around it with the slerp fraction, and a jitted call slerps and rotates
   the window into the world frame (`fdio_jax.ops.quaternion`) just before the forward, so that
   no per-push work goes through scipy's rotation objects (their overhead was most of the host's
   share of a window). It is a call of its own, not traced into the forward's: a traced forward
   would carry the model's weights into the compiled program as constants;
4. the position at window k's centre (its middle sample) follows from the "centre"
   reconstruction's knot recursion (`fdio_jax.eval.window_centre_positions`), which needs windows
   0..k only: p_0 = v_0 c_0, then p_k = p_{k-1} + (v_{k-1} + v_k) / 2 (c_k - c_{k-1})
   ("trapezoid"; "euler" takes v_{k-1} alone). RoNIN's placement is not offered: its step is
   the mean over the whole sequence, which a stream does not know.

Before it returns any position, the stream runs the recording checks on the IMU
(`fdio_jax.data.recording_checks`: gravity, sensors, time) over its first `STREAM_CHECK_S`
seconds, as every command does on a whole recording: windows completed before then are held and
returned by the push that passes them, and a failed check refuses that push (`RecordingRefused`)
unless the streamer was made with accept_warnings (then `warnings` lists the failed checks).

Units and frames as everywhere: t s, gyro rad/s and acc m/s^2 (gravity included, Android's sign)
in the device frame, orientation (w, x, y, z) device -> z-up world; outputs in m and m/s in that
world frame, the position (0, 0) at the first sample.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from fdio_jax.choices import DEFAULT_METHOD, Method
from fdio_jax.data import recording_checks
from fdio_jax.data.record import (
  MAX_GAP_S,
  RATE_HZ,
  STRIDE,
  WINDOW,
  SequenceRecord,
  check_finite,
  check_limits,
  check_quaternions,
  check_times,
  resample,
)
from fdio_jax.data.recording_checks import STREAM_CHECK_S
from fdio_jax.data.windows import window_centres
from fdio_jax.errors import ConfigError, DataError
from fdio_jax.eval.evaluate import Forward
from fdio_jax.models.base import eval_forward
from fdio_jax.ops import quaternion

_SOURCE = "stream"
_IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
_ROW_WIDTH = 15
# Grid times this close past the newest source sample are taken at it (the offline resampler's
# rounding of its sample count: `record.resample`).
_GRID_TOLERANCE = 1e-6


@jax.jit
def _world_window(rows: jax.Array) -> jax.Array:
  """(1, window, 15) stream rows -> (1, window, 6) float32 world-frame features.

  Each row: gyro rad/s and acc m/s^2 (device frame), the source orientations (w, x, y, z) before
  and after the sample and the slerp fraction; the attitude at the sample is their slerp, and the
  features are gyro and acc rotated by it, as `world_features` does offline.
  """
  attitude = quaternion.quat_slerp(rows[..., 6:10], rows[..., 10:14], rows[..., 14])
  return jnp.concatenate(
    [
      quaternion.quat_rotate(attitude, rows[..., 0:3]),
      quaternion.quat_rotate(attitude, rows[..., 3:6]),
    ],
    axis=-1,
  )


@dataclasses.dataclass(frozen=True)
class Emitted:
  """What one `Streamer.push` completed: K windows (K may be 0).

  Attributes:
    t: (K,) float64 s, each window's centre time on the input clock.
    position: (K, 2) float64 m at those times, world frame, (0, 0) at the first sample.
    velocity: (K, 2) float64 m/s, each window's predicted mean velocity.
  """

  t: np.ndarray
  position: np.ndarray
  velocity: np.ndarray

  def __len__(self) -> int:
    return len(self.t)


def _real_array(name: str, value) -> np.ndarray:
  """`value` as a float64 array; DataError for ragged lists, strings, complex or object values."""
  try:
    array = np.asarray(value)
  except (TypeError, ValueError) as e:  # ragged nested lists
    raise DataError(_SOURCE, name, f"not an array of numbers ({e})") from None
  if array.dtype.kind not in "fiu":
    raise DataError(_SOURCE, name, f"expected real numbers, got dtype {array.dtype}")
  return array.astype(np.float64)


class Streamer:
  """A stateful online predictor over one recording (module docstring); feed it with `push`.

  Args:
    forward: the model as a function of (1, window, 6) float32 world-frame windows -> (1, 2) m/s,
      called once per window (`from_model` gives the jitted eval-mode forward, compiled once).
    window, stride: samples, as the model was trained.
    rate_hz: the grid the model expects (200 Hz).
    method: "trapezoid" or "euler", as `fdio_jax.eval.integrate_velocities`.
    max_gap_s: a larger step between source samples is refused, as the readers refuse it.
    accept_warnings: go on where the first seconds fail a recording check, the failures kept in
      `warnings`, instead of refusing them.

  Attributes:
    warnings: the recording checks the stream's first seconds failed and accept_warnings let
      through (messages); empty otherwise.
  """

  def __init__(
    self,
    forward: Forward,
    *,
    window: int = WINDOW,
    stride: int = STRIDE,
    rate_hz: float = RATE_HZ,
    method: Method = DEFAULT_METHOD,
    max_gap_s: float = MAX_GAP_S,
    accept_warnings: bool = False,
  ):
    if method not in ("trapezoid", "euler"):
      raise ConfigError(f"method={method!r}: expected 'trapezoid' or 'euler'")
    self._forward, self._method = forward, method
    self._window, self._stride, self._rate, self._max_gap = window, stride, rate_hz, max_gap_s
    self._last: tuple[np.ndarray, ...] | None = None  # newest source sample (t, gyro, acc, q)
    self._t0: float | None = None
    self._num_samples = 0  # grid samples made so far
    self._first_row = 0  # grid index of self._rows[0]
    # Per grid sample: gyro (3) and acc (3) in the device frame, the source orientations before
    # and after it (4 + 4) and the slerp fraction between them (1): `_world_window`'s rows.
    self._rows = np.zeros((0, _ROW_WIDTH), np.float32)
    self._rel_t = np.zeros((0,), np.float64)  # grid times - t0, s, aligned with _rows
    self._next_window = 0
    self._previous: tuple[float, np.ndarray, np.ndarray] | None = None  # (c, v, p) of the last
    self._accept_warnings = accept_warnings
    # The source samples of the first STREAM_CHECK_S s, until the checks have passed (then None),
    # and the windows completed meanwhile, held back.
    self._opening: list[np.ndarray] | None = [
      np.zeros((0,)),
      *(np.zeros((0, k)) for k in (3, 3, 4)),
    ]
    self._held: list[tuple[float, np.ndarray, np.ndarray]] = []
    self.warnings: list[str] = []

  @classmethod
  def from_model(
    cls, model, config, *, method: Method = DEFAULT_METHOD, accept_warnings: bool = False
  ) -> Streamer:
    """A streamer for a trained model and its experiment config (`fdio_jax.config`).

    E.g. from `fdio_jax.inference.load_weights`; its batch-1 forward is compiled here, not on the
    first window.
    """
    if config.data.orientation != "device":
      raise ConfigError(
        f"this model was trained with data.orientation={config.data.orientation!r}: a stream "
        "has only the device's own orientation estimate"
      )
    window = config.model.window
    streamer = cls(
      eval_forward(model), window=window, method=method, accept_warnings=accept_warnings
    )
    streamer.compile()
    return streamer

  def compile(self) -> None:
    """Compiles the per-window calls (rotation, forward) now rather than at the first window."""
    rows = np.tile(np.r_[np.zeros(6), _IDENTITY, _IDENTITY, 0.0], (1, self._window, 1))
    jax.block_until_ready(self._forward(_world_window(rows.astype(np.float32))))

  def push(
    self, t: np.ndarray, gyro: np.ndarray, acc: np.ndarray, orientation: np.ndarray
  ) -> Emitted:
    """Takes M new source samples (any rate) and returns the windows they complete.

    Args:
      t: (M,) s, strictly increasing, after every earlier sample.
      gyro: (M, 3) rad/s, device frame. acc: (M, 3) m/s^2, device frame, gravity included.
      orientation: (M, 4) unit quaternions (w, x, y, z), device -> z-up world.

    Raises:
      DataError: wrong shapes, non-finite values, values beyond the readers' physical limits
        (`fdio_jax.data.record.check_limits`), times not increasing, quaternions far from unit
        norm, or a gap over `max_gap_s`; `RecordingRefused` where the first `STREAM_CHECK_S` s
        fail a recording check; the stream is left as it was before the call.
    """
    t = _real_array("t", t)
    if t.ndim != 1:
      raise DataError(_SOURCE, "t", f"expected shape (M,): one time per sample, got {t.shape}")
    arrays = {"gyro": (gyro, 3), "acc": (acc, 3), "orientation": (orientation, 4)}
    values = []
    for name, (value, width) in arrays.items():
      value = _real_array(name, value)
      if value.shape != (len(t), width):
        raise DataError(_SOURCE, name, f"expected shape ({len(t)}, {width}), got {value.shape}")
      check_finite(_SOURCE, name, value)
      values.append(value)
    if not len(t):  # nothing arrived: nothing changes
      return self._emit([])
    check_finite(_SOURCE, "t", t)
    gyro, acc, orientation = values
    # The readers' plausibility limits (a dead sensor's exact zeros, beyond any phone's range).
    check_limits(_SOURCE, _SOURCE, {"t": t, "gyro": gyro, "acc": acc})
    orientation = check_quaternions(_SOURCE, "orientation", orientation)
    if self._last is not None:
      t, gyro, acc, orientation = (
        np.concatenate([old[None], new])
        for old, new in zip(self._last, (t, gyro, acc, orientation))
      )
    check_times(_SOURCE, "t", t)
    if len(t) > 1 and np.diff(t).max() > self._max_gap:
      i = int(np.argmax(np.diff(t)))
      raise DataError(_SOURCE, "t", f"gap of {t[i + 1] - t[i]:.3f} s at t={float(t[i])!r}")
    new = (
      (t, gyro, acc, orientation)
      if self._last is None
      else (t[1:], gyro[1:], acc[1:], orientation[1:])
    )
    opening = self._check_opening(new)
    self._last = (t[-1], gyro[-1], acc[-1], orientation[-1])
    if self._t0 is None:
      self._t0 = float(t[0])
    if len(t) >= 2:
      self._resample(t, gyro, acc, orientation)
      self._held += self._complete_windows()
    self._opening = opening
    if opening is not None:
      return self._emit([])
    done, self._held = self._held, []
    return self._emit(done)

  def _check_opening(self, new) -> list[np.ndarray] | None:
    """The opening samples with new ones, or None once they span `STREAM_CHECK_S` and pass.

    Raises `RecordingRefused` (changing nothing) where they fail and warnings are not accepted.
    """
    if self._opening is None:
      return None
    opening = [np.concatenate([old, part]) for old, part in zip(self._opening, new)]
    t, gyro, acc, orientation = opening
    if t[-1] - t[0] < STREAM_CHECK_S:
      return opening
    grid_t, out, info = resample(_SOURCE, t, {"gyro": gyro, "acc": acc}, {"q": orientation})
    record = SequenceRecord(
      name=_SOURCE,
      t=grid_t,
      gyro=out["gyro"],
      acc=out["acc"],
      orientation=out["q"],
      meta={"path": _SOURCE, **info},
    )
    self.warnings = recording_checks.verify(record, accept_warnings=self._accept_warnings).meta[
      "recording_warnings"
    ]
    return None

  def _resample(self, t, gyro, acc, orientation) -> None:
    """Appends the grid samples up to the newest source time (`record.resample`'s arithmetic)."""
    last = int(np.floor((t[-1] - self._t0) * self._rate + _GRID_TOLERANCE))
    index = np.arange(self._num_samples, last + 1)
    if not len(index):
      return
    grid_t = np.minimum(self._t0 + index / self._rate, t[-1])
    vectors = [np.interp(grid_t, t, values[:, j]) for values in (gyro, acc) for j in range(3)]
    # The source interval around each grid time, as scipy's Slerp finds it.
    before = np.clip(np.searchsorted(t, grid_t) - 1, 0, len(t) - 2)
    fraction = (grid_t - t[before]) / (t[before + 1] - t[before])
    rows = np.column_stack([*vectors, orientation[before], orientation[before + 1], fraction])
    self._rows = np.concatenate([self._rows, rows.astype(np.float32)])
    self._rel_t = np.concatenate([self._rel_t, grid_t - self._t0])
    self._num_samples = last + 1

  def _complete_windows(self) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """Runs every window whose closing sample has arrived; returns their (c, p, v)."""
    done = []
    w, s = self._window, self._stride
    while self._num_samples >= self._next_window * s + w + 1:
      lo = self._next_window * s - self._first_row
      x = _world_window(self._rows[lo : lo + w][None])
      v = np.asarray(self._forward(x), np.float64).reshape(2)
      c = float(window_centres(self._rel_t, [lo], window=w)[0])
      if self._previous is None:
        p = v * c
      else:
        c_prev, v_prev, p_prev = self._previous
        step = 0.5 * (v_prev + v) if self._method == "trapezoid" else v_prev
        p = p_prev + step * (c - c_prev)
      self._previous = (c, v, p)
      done.append((c, p, v))
      self._next_window += 1
    # Rows before the next window's start are never read again.
    drop = self._next_window * s - self._first_row
    if drop > 0:
      self._rows, self._rel_t = self._rows[drop:], self._rel_t[drop:]
      self._first_row += drop
    return done

  def _emit(self, done) -> Emitted:
    return Emitted(
      t=np.array([self._t0 + c for c, _, _ in done], np.float64),
      position=np.array([p for _, p, _ in done], np.float64).reshape(-1, 2),
      velocity=np.array([v for _, _, v in done], np.float64).reshape(-1, 2),
    )

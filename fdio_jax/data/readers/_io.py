"""File helpers shared by the readers: every failure becomes a `DataError` naming file and field."""

from __future__ import annotations

import json
import pathlib

import h5py
import numpy as np

from fdio_jax.errors import DataError


def require_file(path: pathlib.Path) -> pathlib.Path:
  if not path.is_file():
    raise DataError(path, "file", "missing")
  return path


def read_json(path: pathlib.Path) -> dict:
  require_file(path)
  try:
    with open(path) as f:
      return json.load(f)
  except (json.JSONDecodeError, UnicodeDecodeError) as e:
    raise DataError(path, "json", f"unparsable ({e})") from None


def json_field(path: pathlib.Path, info: dict, key: str, default=None, *, width: int | None = None):
  """info[key] as a float64 array (of `width` values if given), or default if absent."""
  if key not in info:
    if default is None:
      raise DataError(path, key, "missing key")
    return np.asarray(default, np.float64)
  try:
    value = np.asarray(info[key], np.float64)
  except (TypeError, ValueError):
    raise DataError(path, key, f"not numeric: {info[key]!r}") from None
  if width is not None and value.size not in (1, width):
    raise DataError(path, key, f"expected {width} values, got {value.size}")
  if not np.isfinite(value).all():
    raise DataError(path, key, "non-finite value")
  return value


def h5_dataset(path: pathlib.Path, f: h5py.File, key: str, width: int | None) -> np.ndarray:
  """f[key] as float64, shape (N,) if width is None else (N, width)."""
  if key not in f:
    raise DataError(path, key, "missing dataset")
  value = np.asarray(f[key][()], np.float64)
  expected_ndim = 1 if width is None else 2
  if value.ndim != expected_ndim or (width is not None and value.shape[1] != width):
    raise DataError(
      path, key, f"expected shape (N,{'' if width is None else f' {width}'}), got {value.shape}"
    )
  return value


def read_csv(path: pathlib.Path, *, header: bool) -> tuple[list[str] | None, np.ndarray]:
  """A numeric CSV as (column names or None, (rows, columns) float64).

  Raises `DataError` naming the first unparsable row (1-based line number in the file).
  """
  require_file(path)
  with open(path) as f:
    lines = f.read().splitlines()
  names = None
  if header:
    if not lines:
      raise DataError(path, "header", "empty file")
    names = [c.strip() for c in lines[0].split(",")]
  body = lines[1:] if header else lines
  first = 2 if header else 1
  try:
    data = np.loadtxt(body, delimiter=",", dtype=np.float64, ndmin=2)
  except ValueError:
    width = len(body[0].split(",")) if body else 0
    for i, line in enumerate(body):
      cells = line.split(",")
      try:
        if len(cells) != width:
          raise ValueError(f"{len(cells)} columns, expected {width}")
        [float(c) for c in cells]
      except ValueError as e:
        raise DataError(path, f"line {i + first}", f"unparsable row ({e}): {line[:80]!r}") from None
    raise
  if data.size == 0:
    raise DataError(path, "rows", "no data rows")
  return names, data


def csv_columns(
  path: pathlib.Path, names: list[str], data: np.ndarray, wanted: list[str]
) -> np.ndarray:
  """The named columns of a headed CSV, (rows, len(wanted)); missing ones raise `DataError`."""
  index = {n: i for i, n in enumerate(names)}
  missing = [w for w in wanted if w not in index]
  if missing:
    raise DataError(path, ",".join(missing), "missing column")
  return data[:, [index[w] for w in wanted]]

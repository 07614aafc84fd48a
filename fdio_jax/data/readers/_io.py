"""File helpers shared by the readers: every failure becomes a `DataError` naming file and field.

A reader reads its files only through these helpers (or h5py / numpy calls whose errors it turns
into `DataError` itself), so that a file that is missing, unreadable (permissions, I/O), not UTF-8
text, binary garbage, or of the wrong kind or shape is refused with one message, never a traceback.
"""

from __future__ import annotations

import errno
import fnmatch
import json
import os
import pathlib
import stat

import h5py
import numpy as np

from fdio_jax.errors import DataError

# dtype kinds whose values convert to float64 exactly as numbers: bool, signed, unsigned, float.
NUMERIC_KINDS = "biuf"


def find_files(root: pathlib.Path, pattern: str) -> list[pathlib.Path]:
  """Every entry under `root` whose trailing path components match `pattern`, sorted.

  `pattern` is one or more ``/``-separated shell patterns matched against the last components of
  each file's path (``"*.csv"``, ``"syn/imu*.csv"``), at any depth, as `pathlib.Path.rglob`
  finds them. Unlike rglob, a folder that cannot be read is an error, not a silent skip.

  Raises:
    DataError: naming the first folder under `root` that cannot be listed.
  """

  def refuse(error: OSError) -> None:
    raise DataError(
      error.filename,
      "folder",
      f"cannot be read ({error.strerror or error}): the recordings in it would be left out",
    )

  want = pattern.split("/")
  found = []
  # Links to folders are not followed (as rglob); a folder whose name matches is listed too, so
  # that `require_file` names it instead of it going missing.
  for folder, folders, files in os.walk(root, onerror=refuse):
    for name in (*files, *folders):
      path = pathlib.Path(folder, name)
      parts = path.relative_to(root).parts
      tail = parts[-len(want) :]
      if len(parts) >= len(want) and all(map(fnmatch.fnmatchcase, tail, want)):
        found.append(path)
  return sorted(found)


def require_file(path: pathlib.Path) -> pathlib.Path:
  """`path` if it is a regular file (or a link to one); else `DataError` saying what it is."""
  try:
    mode = path.stat().st_mode
  except OSError as e:
    if e.errno == errno.ELOOP:
      problem = "a loop of symbolic links"
    elif path.is_symlink():
      problem = f"a symbolic link to {os.readlink(path)}, which is missing"
    elif isinstance(e, FileNotFoundError):
      problem = "missing"
    else:
      problem = f"cannot be read ({e.strerror or e})"
    raise DataError(path, "file", problem) from None
  if stat.S_ISDIR(mode):
    raise DataError(path, "file", "is a folder, not a file")
  if not stat.S_ISREG(mode):
    raise DataError(path, "file", "not a regular file (a FIFO, socket or device)")
  return path


def read_text(path: pathlib.Path) -> str:
  """The UTF-8 text of a file; a missing or unreadable file, or bytes not UTF-8, raise `DataError`.

  For bytes that are not UTF-8, the error names the line of the first bad byte.
  """
  require_file(path)
  try:
    with open(path, "rb") as f:
      raw = f.read()
  except OSError as e:
    raise DataError(path, "file", f"cannot be read ({e.strerror or e})") from None
  try:
    return raw.decode("utf-8")
  except UnicodeDecodeError as e:
    line = raw.count(b"\n", 0, e.start) + 1
    raise DataError(
      path, f"line {line}", f"not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start})"
    ) from None


def read_json(path: pathlib.Path) -> dict:
  """A JSON file holding one object, as a dict."""
  text = read_text(path)
  try:
    info = json.loads(text)
  # ValueError: json.JSONDecodeError, and integers longer than Python converts (4300 digits).
  except (ValueError, RecursionError) as e:
    raise DataError(path, "json", f"unparsable ({e})") from None
  if not isinstance(info, dict):
    raise DataError(path, "json", f"expected an object {{...}}, got {type(info).__name__}")
  return info


def json_field(path: pathlib.Path, info: dict, key: str, default=None, *, width: int | None = None):
  """info[key] as float64: shape () if width is None, else (width,) (one value is repeated).

  A missing key gives default (raises `DataError` if default is None); a value that is not
  numeric, not finite or of another size raises `DataError`.
  """
  if key not in info:
    if default is None:
      raise DataError(path, key, "missing key")
    return np.asarray(default, np.float64)
  try:
    value = np.asarray(info[key])
  except ValueError:  # ragged nesting
    raise DataError(path, key, f"not numeric: {info[key]!r}") from None
  # Strings (numpy would convert "3"), nulls, objects and integers beyond int64 are all refused.
  if value.dtype.kind not in NUMERIC_KINDS:
    raise DataError(path, key, f"not numeric: {info[key]!r}")
  value = value.astype(np.float64)
  if width is None and value.ndim != 0:
    raise DataError(path, key, f"expected one number, got {info[key]!r}")
  if width is not None:
    if value.size not in (1, width):
      raise DataError(path, key, f"expected {width} values, got {value.size}")
    value = np.broadcast_to(value.reshape(-1), (width,)).copy()
  if not np.isfinite(value).all():
    raise DataError(path, key, "non-finite value")
  return value


def h5_dataset(path: pathlib.Path, f: h5py.File, key: str, width: int | None) -> np.ndarray:
  """f[key] as float64, shape (N,) if width is None else (N, width).

  Raises `DataError` if key is missing, a group, not numeric (strings, compounds) or of another
  shape; h5py's own errors on reading (OSError) are the caller's to name.
  """
  if key not in f:
    raise DataError(path, key, "missing dataset")
  obj = f[key]
  if not isinstance(obj, h5py.Dataset):
    raise DataError(path, key, "an HDF5 group, not a dataset")
  if obj.dtype.kind not in NUMERIC_KINDS:
    raise DataError(path, key, f"not numeric (HDF5 dtype {obj.dtype})")
  value = np.asarray(obj[()], np.float64)
  expected_ndim = 1 if width is None else 2
  if value.ndim != expected_ndim or (width is not None and value.shape[1] != width):
    raise DataError(
      path, key, f"expected shape (N,{'' if width is None else f' {width}'}), got {value.shape}"
    )
  return value


def read_csv(path: pathlib.Path, *, header: bool) -> tuple[list[str] | None, np.ndarray]:
  """A numeric CSV as (column names or None, (rows, columns) float64).

  Lines end in LF, CRLF or CR alone; a UTF-8 byte-order mark is ignored. Raises `DataError` for
  a file that cannot be read or is not UTF-8, a header whose width is not the rows', no data rows,
  or the first unparsable row (1-based line number in the file).
  """
  # Spreadsheet programs start a UTF-8 CSV with a byte-order mark, which would glue to a name.
  text = read_text(path).removeprefix("\ufeff")
  if "\n" not in text:  # classic Mac line endings: CR alone
    text = text.replace("\r", "\n")
  # Split on LF only: str.splitlines also splits at form feeds and other control characters that
  # binary garbage holds, which would shift the line numbers of the errors.
  lines = [line.removesuffix("\r") for line in text.split("\n")]
  if lines and not lines[-1]:
    lines.pop()
  names = None
  if header:
    if not lines:
      raise DataError(path, "header", "empty file")
    names = [c.strip() for c in lines[0].split(",")]
  body = lines[1:] if header else lines
  first = 2 if header else 1
  if not any(body):
    raise DataError(path, "rows", "no data rows")
  try:
    # No comment character: a "#" is as unparsable here as for the row-by-row search below.
    data = np.loadtxt(body, delimiter=",", dtype=np.float64, ndmin=2, comments=None)
  except ValueError as e:
    width = len(next(line for line in body if line).split(","))
    for i, line in enumerate(body):
      if not line:  # numpy skips empty lines
        continue
      cells = line.split(",")
      try:
        if len(cells) != width:
          raise ValueError(f"{len(cells)} columns, expected {width}")
        [float(c) for c in cells]
      except ValueError as row_error:
        raise DataError(
          path, f"line {i + first}", f"unparsable row ({row_error}): {line[:80]!r}"
        ) from None
    # Every row parses as Python floats, yet numpy's parser refused one (e.g. "1_0"): its message
    # names the row (counted from 0 among the data rows).
    raise DataError(path, "rows", f"unparsable ({e})") from None
  if names is not None and len(names) != data.shape[1]:
    raise DataError(
      path, "header", f"{len(names)} column names but the rows have {data.shape[1]} values"
    )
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

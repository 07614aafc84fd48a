"""User-facing errors: the `fdio` command prints these without a traceback."""

from __future__ import annotations

import os


class FdioError(Exception):
  """A mistake in what the user gave (a file, a config, a flag), reported without a traceback."""


class DataError(FdioError):
  """A dataset file that cannot be used as given.

  The message always names the file, the field and the problem, e.g.
  ``data.hdf5: synced/gyro: 3 non-finite values (first at row 120)``.
  """

  def __init__(self, path: str | os.PathLike, field: str, problem: str):
    self.path = os.fspath(path)
    self.field = field
    self.problem = problem
    super().__init__(f"{self.path}: {field}: {problem}")


class ExcludedSequence(DataError):
  """A sequence whose files read fine but which breaks its dataset's conventions, measured.

  E.g. an ADVIO walk whose ARKit tracking was lost. It is refused by name with the reason, and
  skipped by `fdio_jax.data.load_sequences` and `fdio data check` rather than failing them.

  The message names the file, the field ``excluded`` and the reason, e.g.
  ``.../advio-23/iphone/arkit.csv: excluded: advio-23: ARKit's orientation lost (...)``.
  """

  def __init__(self, path: str | os.PathLike, name: str, reason: str):
    self.name = name
    self.reason = reason
    super().__init__(path, "excluded", f"{name}: {reason}")


class ConfigError(FdioError):
  """An experiment configuration or command-line override that cannot be used."""

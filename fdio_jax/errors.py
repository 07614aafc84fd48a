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


class ConfigError(FdioError):
  """An experiment configuration or command-line override that cannot be used."""

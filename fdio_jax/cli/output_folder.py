"""Where a subcommand writes (``--out``): never into what it reads, never over an artefact unasked.

The checks run before any work, so a refused command has changed nothing.
"""

from __future__ import annotations

import pathlib

from fdio_jax.errors import FdioError


def refuse_overlap(out: str | pathlib.Path, source: str | pathlib.Path, what: str) -> None:
  """Refuses an ``--out`` that is, holds or lies inside `source` (the folder the command reads).

  Raises:
    FdioError: naming both folders and `what` the source is ("the data folder", "the weights
      folder it reads").
  """
  resolved, read = pathlib.Path(out).resolve(), pathlib.Path(source).resolve()
  if resolved == read or read in resolved.parents or resolved in read.parents:
    raise FdioError(
      f"--out {out}: is, holds or lies inside {what} {source}: writing there would overwrite "
      "what this command reads, or be read with it next time; choose another folder"
    )


def refuse_existing(out: str | pathlib.Path, *, force: bool) -> None:
  """Refuses an ``--out`` that cannot be a new folder: a file, under a file, or not empty.

  A folder that holds files (an earlier weights folder, an export, anything of the user's) is
  written into only with `force` (``--force``), and then only the files the command writes are
  replaced.

  Raises:
    FdioError: naming the folder and what is in the way.
  """
  out = pathlib.Path(out)
  blocker = next((p for p in (out, *out.parents) if p.exists() and not p.is_dir()), None)
  if blocker is not None:
    where = "is a file" if blocker == out else f"lies under the file {blocker}"
    raise FdioError(f"--out {out}: {where}; choose a folder")
  if out.is_dir() and any(out.iterdir()) and not force:
    names = sorted(p.name for p in out.iterdir())
    shown = ", ".join(names[:4]) + (", ..." if len(names) > 4 else "")
    raise FdioError(
      f"--out {out}: already holds {shown}; choose a new folder, or pass --force to replace "
      "the files this command writes there"
    )

"""The trained model a subcommand runs: ``--workdir W`` (its best checkpoint) or ``--weights DIR``
(a weights folder, `fdio export-weights`)."""

from __future__ import annotations

import argparse
import pathlib

from fdio_jax.errors import FdioError


def add_model_source(parser: argparse.ArgumentParser) -> None:
  """Adds the required, mutually exclusive ``--workdir`` / ``--weights`` pair."""
  source = parser.add_mutually_exclusive_group(required=True)
  source.add_argument("--workdir", help="training workdir (its best checkpoint)")
  source.add_argument("--weights", help="a weights folder (`fdio export-weights`)")


def load_model_source(args: argparse.Namespace):
  """(eval-ready model, experiment config, the folder) of ``--workdir`` or ``--weights``.

  Raises:
    FdioError: the folder does not exist (or is not a workdir / weights folder: the loaders say
      which file is missing).
  """
  # Heavy imports (JAX, the model zoo, orbax) only when a subcommand runs.
  from fdio_jax.inference import load_weights
  from fdio_jax.train.checkpoint import restore_best

  folder = pathlib.Path(args.workdir or args.weights)
  if not folder.is_dir():
    flag = "--workdir" if args.workdir else "--weights"
    raise FdioError(f"{flag} {folder}: not a directory")
  model, config = restore_best(folder) if args.workdir else load_weights(folder)
  return model, config, folder

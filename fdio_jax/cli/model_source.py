"""The trained model a subcommand runs: a workdir, a weights folder or a peer's PyTorch checkpoint.

``--workdir W`` (its best checkpoint, or a kept step), ``--weights DIR`` (a weights folder,
`fdio export-weights`), or, for `fdio evaluate`, ``--torch-checkpoint NAME:FILE`` (a PyTorch
checkpoint of a peer, e.g. RoNIN's released one).
"""

from __future__ import annotations

import argparse
import pathlib

from fdio_jax.errors import FdioError


def add_batch_size(parser: argparse.ArgumentParser) -> None:
  """Adds ``--batch-size`` (windows per forward pass), range-checked as the eval config is."""
  from fdio_jax.eval.config import MAX_BATCH_SIZE

  def windows(text: str) -> int:
    try:
      value = int(text)
    except ValueError:
      raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 1 <= value <= MAX_BATCH_SIZE:
      raise argparse.ArgumentTypeError(f"{value} windows: must be 1 to {MAX_BATCH_SIZE}")
    return value

  parser.add_argument("--batch-size", type=windows, default=1024, help="windows per forward pass")


def add_model_source(parser: argparse.ArgumentParser, *, torch_checkpoint: bool = False) -> None:
  """Adds the required, mutually exclusive ``--workdir`` / ``--weights`` pair, and ``--step``.

  ``--torch-checkpoint`` goes beside the pair if asked; ``--step`` is for a workdir.
  """
  source = parser.add_mutually_exclusive_group(required=True)
  source.add_argument("--workdir", help="training workdir (its best checkpoint, or --step)")
  source.add_argument("--weights", help="a weights folder (`fdio export-weights`)")
  if torch_checkpoint:
    source.add_argument(
      "--torch-checkpoint",
      metavar="NAME:FILE",
      help="a PyTorch checkpoint of model NAME (ronin_resnet18: RoNIN's released .pt files), "
      "with the model's default config; needs --data, --format and --out, and torch",
    )
  parser.add_argument(
    "--step",
    type=int,
    default=None,
    help="with --workdir: the checkpoint of this step (any kept in checkpoints/ or best/) "
    "instead of the best",
  )


def load_model_source(args: argparse.Namespace):
  """(eval-ready model, experiment config, the folder) of the source the arguments name.

  The folder holds (or receives) the mean training velocity: the workdir, the weights folder, or
  ``--out`` for a PyTorch checkpoint.

  Raises:
    FdioError: the folder does not exist (or is not a workdir / weights folder: the loaders say
      which file is missing), --step without --workdir, or a malformed --torch-checkpoint.
  """
  # Heavy imports (JAX, the model zoo, orbax) only when a subcommand runs.
  from fdio_jax.inference import load_weights
  from fdio_jax.train.checkpoint import restore_step

  if args.step is not None and not args.workdir:
    raise FdioError("--step needs --workdir: it names one of a training workdir's checkpoints")
  if getattr(args, "torch_checkpoint", None):
    return _torch_source(args)
  folder = pathlib.Path(args.workdir or args.weights)
  if not folder.is_dir():
    flag = "--workdir" if args.workdir else "--weights"
    raise FdioError(f"{flag} {folder}: not a directory")
  model, config = restore_step(folder, args.step) if args.workdir else load_weights(folder)
  return model, config, folder


def _torch_source(args: argparse.Namespace):
  from fdio_jax.config import check_config, default_config
  from fdio_jax.models import model_config
  from fdio_jax.models.torch_interop import load_torch_checkpoint

  name, sep, path = args.torch_checkpoint.partition(":")
  if not sep or not name or not path:
    raise FdioError(f"--torch-checkpoint {args.torch_checkpoint!r}: expected NAME:FILE")
  missing = [flag for flag, value in (("--data", args.data), ("--format", args.fmt)) if not value]
  if missing or args.out is None:
    raise FdioError(
      f"--torch-checkpoint needs {', '.join(missing + (['--out'] if args.out is None else []))}:"
      " there is no training config to take them from"
    )
  if not pathlib.Path(path).is_file():
    raise FdioError(f"--torch-checkpoint {path}: no such file")
  try:
    model = load_torch_checkpoint(name, path)
  except (ImportError, ValueError) as e:
    raise FdioError(f"--torch-checkpoint {path}: {e}") from e
  config = default_config()
  config.model = model_config(name)
  config.data.root, config.data.format = args.data, args.fmt
  out = pathlib.Path(args.out)
  out.mkdir(parents=True, exist_ok=True)
  return model, check_config(config), out

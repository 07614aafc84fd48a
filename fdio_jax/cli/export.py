"""`fdio export-weights` and `fdio export`: what a user takes away from a trained model.

`fdio export-weights (--workdir W | --weights DIR) --out DIR [--dtype float16]` and
`fdio export (--workdir W | --weights DIR) --out DIR`.

`export-weights` writes the best checkpoint's eval-mode state (weights.msgpack), the resolved
config, the mean training velocity, a manifest and a model card (`fdio_jax.inference.weights`);
from a weights folder it writes that folder again at another storage dtype (`convert_weights`).
`fdio evaluate --weights DIR` scores it; `fdio_jax.inference.load_weights(DIR)` rebuilds the model
in Python.

`export` writes the eval-mode forward of a workdir's best checkpoint or of a weights folder,
serialised with `jax.export` for cpu, cuda and tpu, with its input/output contract, the config and
the mean training velocity (`fdio_jax.inference.export`); plain JAX runs it, no fdio_jax needed.
"""

from __future__ import annotations

import argparse
import json
import pathlib

from fdio_jax.choices import StorageDtype, choices_of
from fdio_jax.cli.output_folder import refuse_existing, refuse_overlap
from fdio_jax.errors import FdioError


def register(subparsers) -> None:
  parser = subparsers.add_parser(
    "export-weights",
    help="write a workdir's best model as a weights-only folder, or a weights folder at another "
    "storage dtype",
  )
  source = parser.add_mutually_exclusive_group(required=True)
  source.add_argument("--workdir", help="training workdir (its best checkpoint)")
  source.add_argument(
    "--weights", help="a weights folder to write again at --dtype (its workdir may be gone)"
  )
  parser.add_argument("--out", required=True, help="the weights folder to write (a new one)")
  _add_force(parser)
  parser.add_argument(
    "--dtype",
    default="float32",
    choices=choices_of(StorageDtype),
    help="storage of the arrays: float32 (bit for bit, default) or float16 (half the size)",
  )
  parser.set_defaults(func=_export_weights)

  parser = subparsers.add_parser(
    "export", help="write a model's eval-mode forward, serialised with jax.export"
  )
  source = parser.add_mutually_exclusive_group(required=True)
  source.add_argument("--workdir", help="training workdir (its best checkpoint)")
  source.add_argument("--weights", help="a weights folder (`fdio export-weights`)")
  parser.add_argument("--out", required=True, help="the export folder to write (a new one)")
  _add_force(parser)
  parser.set_defaults(func=_export_forward)


def _add_force(parser: argparse.ArgumentParser) -> None:
  parser.add_argument(
    "--force",
    action="store_true",
    help="write into an --out that already holds files (replacing those this command writes)",
  )


def _check_out(args: argparse.Namespace, folder: pathlib.Path, what: str) -> None:
  refuse_overlap(args.out, folder, what)
  refuse_existing(args.out, force=args.force)


def _export_weights(args: argparse.Namespace) -> int:
  from fdio_jax.inference import convert_weights, export_weights

  flag, folder = ("--workdir", args.workdir) if args.workdir else ("--weights", args.weights)
  folder = pathlib.Path(folder)
  if not folder.is_dir():
    raise FdioError(f"{flag} {folder}: not a directory")
  _check_out(
    args, folder, "the workdir it reads" if args.workdir else "the weights folder it reads"
  )
  if args.workdir:
    from fdio_jax.train.checkpoint import restore_best

    model, config = restore_best(folder)
    out = export_weights(model, config, folder, args.out, dtype=args.dtype)
  else:
    out = convert_weights(folder, args.out, dtype=args.dtype)
  size = (out / "weights.msgpack").stat().st_size
  print(f"wrote {out} ({size / 1e6:.1f} MB of weights, model card {out / 'MODEL_CARD.md'})")
  return 0


def _export_forward(args: argparse.Namespace) -> int:
  # Heavy imports (JAX, the model zoo, orbax) only when the subcommand runs.
  from fdio_jax.inference.export import CONTRACT_FILE, EXPORT_FILE, export_forward, source_kind

  flag, kind = ("--workdir", "workdir") if args.workdir else ("--weights", "weights")
  folder = pathlib.Path(args.workdir or args.weights)
  try:
    found = source_kind(folder)
  except FdioError as e:
    raise FdioError(f"{flag} {e}") from e
  if found != kind:
    what = "a weights folder" if found == "weights" else "a training workdir"
    raise FdioError(f"{flag} {folder}: is {what}; use --{found}")
  _check_out(args, folder, f"the {'weights folder' if kind == 'weights' else 'workdir'} it reads")
  from fdio_jax.train.checkpoint import load_trained

  model, config = load_trained(folder)
  out = export_forward(model, config, folder, args.out)
  platforms = ", ".join(json.loads((out / CONTRACT_FILE).read_text())["platforms"])
  print(
    f"wrote {out / EXPORT_FILE} ({(out / EXPORT_FILE).stat().st_size / 1e6:.1f} MB, for "
    f"{platforms}) and its contract {out / CONTRACT_FILE}"
  )
  return 0

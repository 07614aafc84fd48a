"""`fdio export-weights --workdir W --out DIR`: a weights-only folder a user can take.

Writes the best checkpoint's eval-mode state (weights.msgpack), the resolved config, the mean
training velocity, a manifest and a model card (`fdio_jax.inference.weights`). `fdio evaluate
--weights DIR` scores it; `fdio_jax.inference.load_weights(DIR)` rebuilds the model in Python.
"""

from __future__ import annotations

import argparse
import pathlib

from fdio_jax.errors import FdioError


def register(subparsers) -> None:
  parser = subparsers.add_parser(
    "export-weights", help="write a workdir's best model as a weights-only folder"
  )
  parser.add_argument("--workdir", required=True, help="training workdir (its best checkpoint)")
  parser.add_argument("--out", required=True, help="the weights folder to write")
  parser.set_defaults(func=_export)


def _export(args: argparse.Namespace) -> int:
  from fdio_jax.inference import export_weights

  workdir = pathlib.Path(args.workdir)
  if not workdir.is_dir():
    raise FdioError(f"--workdir {workdir}: not a directory")
  out = export_weights(workdir, args.out)
  size = (out / "weights.msgpack").stat().st_size
  print(f"wrote {out} ({size / 1e6:.1f} MB of weights, model card {out / 'MODEL_CARD.md'})")
  return 0

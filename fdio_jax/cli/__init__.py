"""The `fdio` command: thin argparse front end over importable functions.

Each subcommand lives in its own module of this package and exposes ``register(subparsers)``, which
adds its parser and sets ``func(args) -> int``. User mistakes (`FdioError`) are printed as one
line on stderr with exit status 2, never as a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from fdio_jax.errors import FdioError

# Subcommand modules, in the order `fdio --help` lists them.
_SUBCOMMAND_MODULES = (
  "models",
  "simulate",
  "data",
  "train",
  "evaluate",
  "predict",
  "compare",
  "export",
)


def build_parser() -> argparse.ArgumentParser:
  parser = argparse.ArgumentParser(prog="fdio", description=__doc__.splitlines()[0])
  subparsers = parser.add_subparsers(dest="command", required=True)
  for name in _SUBCOMMAND_MODULES:
    importlib.import_module(f"fdio_jax.cli.{name}").register(subparsers)
  return parser


def main(argv: list[str] | None = None) -> int:
  args, extra = build_parser().parse_known_args(argv)
  # Only `train` accepts free-form `--config.section.field=value` overrides.
  if extra and not getattr(args, "accepts_overrides", False):
    print(f"fdio {args.command}: unrecognised arguments: {' '.join(extra)}", file=sys.stderr)
    return 2
  args.overrides = extra
  args.argv = list(sys.argv[1:] if argv is None else argv)
  try:
    return int(args.func(args) or 0)
  except FdioError as e:
    print(f"fdio {args.command}: error: {e}", file=sys.stderr)
    return 2
  except OSError as e:  # the file system refused (permissions, a full disk, a file in the way)
    where = f"{e.filename}: " if e.filename else ""
    print(f"fdio {args.command}: error: {where}{e.strerror or e}", file=sys.stderr)
    return 2


if __name__ == "__main__":
  sys.exit(main())

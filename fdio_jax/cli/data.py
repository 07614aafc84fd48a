"""`fdio data check ROOT --format F [--split FILE] [--json]`: validate and summarise a dataset."""

from __future__ import annotations

import argparse
import json
import sys


def register(subparsers) -> None:
  parser = subparsers.add_parser("data", help="inspect datasets")
  sub = parser.add_subparsers(dest="data_command", required=True)
  check = sub.add_parser(
    "check",
    help="read every sequence, print a summary and the floor (the "
    "true velocities' ATE per orientation source and alignment), exit 1 if "
    "any is bad",
  )
  check.add_argument("root", help="dataset root folder")
  check.add_argument(
    "--format",
    required=True,
    dest="fmt",
    help="ronin, ridi, oxiod, rnin, tlio, imunet, synthetic, or csv (your own recordings, one "
    "ROOT/**/NAME.csv per sequence, ground truth optional: docs/recording_format.md)",
  )
  check.add_argument(
    "--split",
    default=None,
    help="a split name (train/val/test) or a list file; default: every sequence",
  )
  check.add_argument("--json", action="store_true", help="print JSON instead of a table")
  check.set_defaults(func=_check)


def _check(args: argparse.Namespace) -> int:
  from fdio_jax.data.check import format_table, summarise
  from fdio_jax.eval import sequence_floors

  report = summarise(
    args.root,
    args.fmt,
    args.split,
    extra=lambda records: [{"floor": f} for f in sequence_floors(records)],
  )
  if args.json:
    print(json.dumps({"sequences": report.sequences, "errors": report.errors}, indent=1))
  else:
    print(format_table(report))
  for e in report.errors:
    print(f"fdio data check: bad: {e}", file=sys.stderr)
  return 1 if report.errors else 0

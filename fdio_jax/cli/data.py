"""`fdio data check`: validate and summarise a dataset.

`fdio data check ROOT --format F [--split FILE] [--json] [--strict]`.

Every sequence is read and prepared; a bad one (any `DataError`: a file that cannot be read or
parsed, a value beyond the physical limits of docs/data_limits.md) is reported with its file,
field and problem, and the check goes on with the others; a sequence that breaks its dataset's
conventions (`ExcludedSequence`: ADVIO's advio-04 and advio-23) is listed as excluded, with the
reason, and is no failure. Exit status: 0 every sequence is good or excluded
(warnings allowed, unless --strict); 1 some sequence is bad, or with --strict has a warning; 2 a
usage error (a bad flag, an unknown format, a missing root or split list, no sequences found).
"""

from __future__ import annotations

import argparse
import json
import sys

_EXIT_CODES = (
  "exit status: 0 every sequence is good; 1 some sequence is bad (with --strict: or has a "
  "warning); 2 a usage error (bad flag, unknown format, missing root or split list, no sequences)"
)


def add_accept_warnings(parser: argparse.ArgumentParser) -> None:
  """The ``--accept-warnings`` flag of every command that reads recordings."""
  parser.add_argument(
    "--accept-warnings",
    action="store_true",
    help="read recordings that fail a recording check (gravity, sensors, time, ground truth: "
    "docs/data_limits.md) with a warning instead of refusing them",
  )


def register(subparsers) -> None:
  parser = subparsers.add_parser("data", help="inspect datasets")
  sub = parser.add_subparsers(dest="data_command", required=True)
  check = sub.add_parser(
    "check",
    help="read every sequence, print a summary and the floor (the "
    "true velocities' ATE per orientation source and alignment); a bad sequence is reported "
    "and the check goes on; exit 1 if any is bad",
    description="Read every sequence of a dataset, report each bad one (file, field, problem) "
    "and go on, and summarise the good ones with the floor (the true velocities' ATE per "
    "orientation source and alignment). Limits: docs/data_limits.md.",
    epilog=_EXIT_CODES,
  )
  check.add_argument("root", help="dataset root folder")
  check.add_argument(
    "--format",
    required=True,
    dest="fmt",
    help="ronin, ridi, oxiod, rnin, tlio, imunet, synthetic, advio (docs/advio.md), or csv "
    "(your own recordings, one ROOT/**/NAME.csv per sequence, ground truth optional: "
    "docs/recording_format.md)",
  )
  check.add_argument(
    "--split",
    default=None,
    help="a split name (train/val/test) or a list file; default: every sequence",
  )
  check.add_argument("--json", action="store_true", help="print JSON instead of a table")
  add_accept_warnings(check)
  check.add_argument(
    "--strict",
    action="store_true",
    help="count a sequence with warnings (gaps or dropouts interpolated, an implausible mean "
    "specific force or speed, no ground truth) as bad: exit 1",
  )
  check.set_defaults(func=_check)


def _check(args: argparse.Namespace) -> int:
  from fdio_jax.data.check import format_table, summarise
  from fdio_jax.eval import sequence_floors

  report = summarise(
    args.root,
    args.fmt,
    args.split,
    accept_warnings=args.accept_warnings,
    extra=lambda records: [{"floor": f} for f in sequence_floors(records)],
  )
  if args.json:
    print(
      json.dumps(
        {"sequences": report.sequences, "errors": report.errors, "excluded": report.excluded},
        indent=1,
      )
    )
  else:
    print(format_table(report))
  for e in report.errors:
    print(f"fdio data check: bad: {e}", file=sys.stderr)
  for e in report.excluded:
    print(f"fdio data check: excluded: {e['name']}: {e['reason']}", file=sys.stderr)
  warned = [s for s in report.sequences if s["warnings"]]
  if args.strict:
    for s in warned:
      print(
        f"fdio data check: warning (--strict): {s['name']}: {'; '.join(s['warnings'])}",
        file=sys.stderr,
      )
  return 1 if report.errors or (args.strict and warned) else 0

"""`fdio models`: the model zoo with parameter counts and MFLOPs per window."""

from __future__ import annotations

import json


def register(subparsers) -> None:
  p = subparsers.add_parser("models", help="list the model zoo: parameters and MFLOPs per window")
  p.add_argument("names", nargs="*", help="models to list (default: all)")
  p.add_argument("--json", action="store_true", help="print JSON instead of a table")
  p.set_defaults(func=run)


def run(args) -> int:
  from fdio_jax.models.registry import MODEL_NAMES, model_entry
  from fdio_jax.models.summary import model_table

  names = tuple(args.names) or MODEL_NAMES
  for n in names:
    model_entry(n)  # unknown names fail before any compilation
  rows = model_table(names)
  if args.json:
    print(json.dumps(rows, indent=2))
    return 0
  print(f"{'model':<20} {'parameters':>12} {'MFLOPs/window':>14}  description")
  for row in rows:
    print(
      f"{row['name']:<20} {row['params']:>12,} {row['mflops']:>14.1f}  "
      f"{model_entry(row['name']).summary}"
    )
  print(
    "(MFLOPs: XLA cost analysis of the jitted eval-mode forward on one (1, 200, 6) window, CPU)"
  )
  return 0

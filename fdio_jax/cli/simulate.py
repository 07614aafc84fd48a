"""`fdio simulate --out DIR --sequences N --minutes M --seed S`: synthetic dual-device walks."""

from __future__ import annotations

import argparse

PROGRESS_AFTER_WALK_MINUTES = 60.0


def register(subparsers) -> None:
  parser = subparsers.add_parser(
    "simulate", help="write synthetic chest-fixed (FD) + freely carried (MD) walks, RoNIN layout"
  )
  parser.add_argument("--out", required=True, help="output folder (must not exist or be empty)")
  parser.add_argument("--sequences", type=int, default=10, help="walks (two devices each)")
  parser.add_argument("--minutes", type=float, default=2.0, help="duration of each walk")
  parser.add_argument("--seed", type=int, default=0)
  parser.set_defaults(func=_simulate)


def _simulate(args: argparse.Namespace) -> int:
  from fdio_jax.data.simulate import simulate

  def progress(done: int) -> None:
    print(f"walk {done} of {args.sequences} written", flush=True)

  # Progress for work over about a minute (1 s of CPU per walk-minute, measured).
  long = args.sequences * args.minutes > PROGRESS_AFTER_WALK_MINUTES
  out = simulate(
    args.out,
    sequences=args.sequences,
    minutes=args.minutes,
    seed=args.seed,
    on_walk=progress if long else None,
  )
  print(
    f"wrote {2 * args.sequences} sequences ({args.sequences} walks x FD/MD) and "
    f"train/val/test.txt to {out}"
  )
  return 0

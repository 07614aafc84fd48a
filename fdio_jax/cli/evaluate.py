"""`fdio evaluate --workdir W [--data ROOT --format F --split NAME_OR_FILE]`: metrics and figures.

Runs the workdir's best checkpoint over every window of a split, reconstructs each trajectory and
writes W/eval/<split>/ (results.json, results.md, trajectories.npz and the figures).
"""

from __future__ import annotations

import argparse
import pathlib

from fdio_jax.errors import FdioError


def register(subparsers) -> None:
  parser = subparsers.add_parser("evaluate", help="evaluate a trained workdir on a split")
  parser.add_argument("--workdir", required=True, help="training workdir (its best checkpoint)")
  parser.add_argument("--data", default=None, help="dataset root (default: the run's config)")
  parser.add_argument("--format", default=None, dest="fmt", help="dataset format (default: config)")
  parser.add_argument("--split", default=None,
                      help="train/val/test or a list file (default: the config's validation split)")
  parser.add_argument("--placement", default="centre", choices=("centre", "ronin"),
                      help="reconstruction: window centre (default) or RoNIN's, for peer numbers")
  parser.add_argument("--method", default="trapezoid", choices=("trapezoid", "euler"),
                      help="integration between window centres (centre placement)")
  parser.add_argument("--batch-size", type=int, default=1024, help="windows per forward pass")
  parser.set_defaults(func=_evaluate)


def split_label(split: str) -> str:
  """Folder name for a split: its name, or a list file's stem."""
  path = pathlib.Path(split)
  return path.stem if path.suffix or len(path.parts) > 1 else split


def _evaluate(args: argparse.Namespace) -> int:
  # Heavy imports (JAX, the model zoo, orbax) only when the subcommand runs.
  from fdio_jax.data import load_sequences, prepare
  from fdio_jax.eval import evaluate_sequences, write_report
  from fdio_jax.train.checkpoint import restore_best

  workdir = pathlib.Path(args.workdir)
  if not workdir.is_dir():
    raise FdioError(f"--workdir {workdir}: not a directory")
  if args.batch_size < 1:
    raise FdioError(f"--batch-size must be positive, got {args.batch_size}")
  model, config = restore_best(workdir)
  data = config.data
  root = args.data if args.data is not None else data.root
  fmt = args.fmt if args.fmt is not None else data.format
  split = args.split if args.split is not None else data.val_split
  sequences = [prepare(r) for r in load_sequences(root, fmt, split)]
  results = evaluate_sequences(model, sequences, batch_size=args.batch_size, window=data.window,
                               stride=data.stride, placement=args.placement, method=args.method)
  outdir = workdir / "eval" / split_label(split)
  write_report(results, outdir, title=f"{workdir.name} on {fmt} {split_label(split)}")
  mean = results["metrics"]["mean"]
  print(f"{len(sequences)} sequences of {fmt} {split}: mean ATE {mean['ate_ronin_m']:.3f} m, "
        f"mean RTE {mean['rte_ronin_m']:.3f} m (RoNIN convention), mean PDE "
        f"{100 * mean['pde']:.2f} %; report in {outdir}")
  return 0

"""`fdio evaluate`: score a trained model over every window of a split.

`fdio evaluate (--workdir W [--step N] | --weights DIR | --torch-checkpoint NAME:FILE)
[--data ROOT --format F --split S --out OUT]`.

Runs a trained model over every window of a split: a workdir's best checkpoint (or the kept
checkpoint of step N), a weights folder's model (`fdio export-weights`), or a peer's PyTorch
checkpoint (RoNIN's released ResNet, with the model's default window and stride), reconstructs
each trajectory, scores it under the start, rigid and frame alignments beside the zero-velocity
and mean-velocity predictors, and writes W/eval/<split>/ (W/eval/step-<N>/<split>/ for a step;
OUT/<split>/ with --out): results.json, results.md, trajectories.npz, the figures and the
per-sequence files.
"""

from __future__ import annotations

import argparse
import dataclasses
import math

from fdio_jax.choices import (
  DEFAULT_METHOD,
  DEFAULT_PLACEMENT,
  Branch,
  Method,
  Placement,
  choices_of,
)
from fdio_jax.cli.data import add_accept_warnings
from fdio_jax.cli.model_source import add_batch_size, add_model_source, load_model_source
from fdio_jax.errors import FdioError


def register(subparsers) -> None:
  parser = subparsers.add_parser("evaluate", help="evaluate a trained model on a split")
  add_model_source(parser, torch_checkpoint=True)
  parser.add_argument(
    "--out",
    default=None,
    help="report parent folder (default: WORKDIR/eval, WORKDIR/eval/step-N with --step; "
    "required with --weights and --torch-checkpoint)",
  )
  parser.add_argument("--data", default=None, help="dataset root (default: the run's config)")
  parser.add_argument("--format", default=None, dest="fmt", help="dataset format (default: config)")
  parser.add_argument(
    "--split",
    default=None,
    help="train/val/test (the config's split of that role) or a list file "
    "(default: the config's validation split)",
  )
  parser.add_argument(
    "--placement",
    default=DEFAULT_PLACEMENT,
    choices=choices_of(Placement),
    help="reconstruction: window centre (default) or RoNIN's, for peer numbers",
  )
  parser.add_argument(
    "--method",
    default=DEFAULT_METHOD,
    choices=choices_of(Method),
    help="integration between window centres (centre placement)",
  )
  add_batch_size(parser)
  parser.add_argument(
    "--rte-seconds",
    type=float,
    default=None,
    help="RTE interval in s (default: the config's eval.rte_seconds, 60 s as RoNIN)",
  )
  parser.add_argument(
    "--no-figures",
    action="store_true",
    help="write the report's tables, tracks and per-window files without its figures",
  )
  parser.add_argument(
    "--silence-branch",
    default=None,
    choices=choices_of(Branch),
    help="FDIO only: zero that branch's output in every block and score what "
    "is left (report in eval/<split>-without-<branch>, with the relative change "
    "of the window velocities)",
  )
  add_accept_warnings(parser)
  parser.set_defaults(func=_evaluate)


def _evaluate(args: argparse.Namespace) -> int:
  # Heavy imports (JAX, the model zoo, orbax) only when the subcommand runs.
  from fdio_jax.data.sources import dataset_of
  from fdio_jax.eval.report import summary_line
  from fdio_jax.eval.split import evaluate_model_on_split

  if args.weights and args.out is None:
    raise FdioError("--weights needs --out (the report folder): a weights folder is not written to")
  if args.rte_seconds is not None and not (
    math.isfinite(args.rte_seconds) and args.rte_seconds > 0
  ):
    raise FdioError(f"--rte-seconds must be a finite number of s > 0, got {args.rte_seconds}")
  model, config, folder = load_model_source(args)
  config.eval = dataclasses.replace(
    config.eval,
    batch_size=args.batch_size,
    placement=args.placement,
    method=args.method,
    rte_seconds=config.eval.rte_seconds if args.rte_seconds is None else args.rte_seconds,
    figures=not args.no_figures,
  )
  if args.accept_warnings:
    config.data = dataclasses.replace(config.data, accept_warnings=True)
  if args.step is not None and args.out is None:
    args.out = folder / "eval" / f"step-{args.step}"
  results, outdir = evaluate_model_on_split(
    model,
    config,
    folder,
    dataset=dataset_of(config, root=args.data, fmt=args.fmt),
    split=args.split,
    silence_branch=args.silence_branch,
    out=args.out,
  )
  silenced = results["metrics"].get("silenced_branch")
  if silenced is not None:
    print(
      f"without the {silenced['branch']} branch the window velocities change by "
      f"{100 * silenced['output_change_rel']:.1f} % (RMS, relative to the full model's)"
    )
  print(f"{summary_line(results['metrics'])}; report in {outdir}")
  return 0

"""`fdio train --config NAME|FILE --workdir W [--config.section.field=value ...]`."""

from __future__ import annotations

import argparse
import logging


class _HelpWithFields(argparse.Action):
  """-h / --help: the usage, then every config field (type and default) and the preset names.

  They are read from the config module only when asked for, so that building the parser
  (`fdio --help`, every other subcommand) imports no JAX.
  """

  def __init__(self, option_strings, dest, **kwargs):
    super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

  def __call__(self, parser, namespace, values, option_string=None):
    from fdio_jax.config import describe_fields, preset_names

    parser.epilog = (
      f"presets (--config NAME): {', '.join(preset_names())}\n\n"
      "config fields (--config.section.field=value; defaults before any preset):\n"
      + describe_fields()
    )
    parser.print_help()
    parser.exit()


def register(subparsers) -> None:
  p = subparsers.add_parser(
    "train",
    help="train a model (resumes whatever the workdir holds), then evaluate it",
    description="Train with a preset, overriding any field with --config.section.field=value\n"
    "(e.g. --config.model.name=ronin_resnet18, --config.optim.lr=3e-4,\n"
    "--config.model.widths='(8, 8, 16, 16)'). Values are Python literals.",
    formatter_class=argparse.RawDescriptionHelpFormatter,
    add_help=False,
  )
  p.add_argument("-h", "--help", action=_HelpWithFields, help="show this help and every field")
  p.add_argument(
    "--config",
    required=True,
    help="an installed preset's name (quickstart, repro_oxiod, ...: listed below) or a preset "
    "file, e.g. configs/quickstart.py",
  )
  p.add_argument(
    "--workdir", required=True, help="checkpoints, metrics.jsonl, config.json, run.json, eval/"
  )
  p.add_argument(
    "--restart",
    action="store_true",
    help="move the run the workdir holds (checkpoints, best/, metrics, config, reports) into "
    "WORKDIR/previous/<UTC time>/ and train from the start; nothing is deleted",
  )
  p.set_defaults(func=run, accepts_overrides=True)


def run(args) -> int:
  from fdio_jax.config import apply_overrides, load_config
  from fdio_jax.train.loop import train_and_evaluate
  from fdio_jax.train.runinfo import recorded_invocation

  logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
  config = apply_overrides(load_config(args.config), args.overrides)
  with recorded_invocation(args.workdir, args.argv) as invocation:
    train_and_evaluate(
      config, args.workdir, restart=args.restart, on_workdir_ready=invocation.begin
    )
  return 0

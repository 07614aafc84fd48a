"""`fdio predict`: a trained model's trajectory of every recording, ground truth or not.

`fdio predict (--workdir W | --weights DIR) [--data ROOT --format F] [--split S | --sequence NAME]
--out DIR`.

Writes, per sequence, OUT/<name>.csv (time_s, x_m, y_m, vx_mps, vy_mps: one row per window, at
its centre, in the z-up heading-agnostic world frame of the orientation the model was trained
with, (0, 0) at the first sample) and OUT/<name>.png, and OUT/summary.json; prints one line per
sequence (duration, path length). Nothing is scored (`fdio evaluate` scores).
"""

from __future__ import annotations

import argparse
import pathlib

from fdio_jax.choices import DEFAULT_METHOD, Method, choices_of
from fdio_jax.cli.data import add_accept_warnings
from fdio_jax.cli.model_source import add_batch_size, add_model_source, load_model_source
from fdio_jax.cli.output_folder import refuse_overlap


def register(subparsers) -> None:
  parser = subparsers.add_parser(
    "predict", help="write a trained model's trajectory of recordings (no scoring)"
  )
  add_model_source(parser)
  parser.add_argument("--data", default=None, help="dataset root (default: the run's config)")
  parser.add_argument(
    "--format",
    default=None,
    dest="fmt",
    help="csv (one's own recordings), ronin, ridi, oxiod, rnin, tlio, imunet or synthetic "
    "(default: the run's config)",
  )
  which = parser.add_mutually_exclusive_group()
  which.add_argument(
    "--split",
    default=None,
    help="train/val/test (on the run's own dataset: the config's split of that role) or a list "
    "file of sequence names (default: every sequence under the root)",
  )
  which.add_argument("--sequence", default=None, help="one sequence name")
  parser.add_argument("--out", required=True, help="folder for the CSVs, figures and summary")
  parser.add_argument(
    "--method",
    default=DEFAULT_METHOD,
    choices=choices_of(Method),
    help="integration between window centres",
  )
  add_batch_size(parser)
  add_accept_warnings(parser)
  parser.set_defaults(func=_predict)


def _predict(args: argparse.Namespace) -> int:

  from fdio_jax.data import load_sequences
  from fdio_jax.data.sources import dataset_of, read_sequence, resolve_split
  from fdio_jax.eval.report import printable
  from fdio_jax.inference import predict_to_folder
  from fdio_jax.models.base import eval_forward

  model, config, _ = load_model_source(args)
  dataset = dataset_of(config, root=args.data, fmt=args.fmt)
  root, fmt = pathlib.Path(dataset.root), dataset.format
  refuse_overlap(args.out, root, "the data folder")
  if args.sequence is not None:
    records = [read_sequence(root, fmt, args.sequence, accept_warnings=args.accept_warnings)]
  else:
    split = resolve_split(dataset, args.split) if args.split else None
    records = load_sequences(root, fmt, split, accept_warnings=args.accept_warnings)
  tracks = predict_to_folder(
    eval_forward(model),
    records,
    args.out,
    orientation=config.data.orientation,
    method=args.method,
    batch_size=args.batch_size,
    window=config.model.window,
    stride=config.data.stride,
  )
  for track in tracks:
    truth = ", ground truth in the figure" if track.reference is not None else ""
    print(
      f"{printable(track.name)}: {track.duration_s:.1f} s, path {track.path_length_m:.1f} m, "
      f"ends at ({track.position[-1, 0]:.1f}, {track.position[-1, 1]:.1f}) m{truth}"
    )
  print(f"wrote {len(tracks)} tracks to {args.out} ({config.data.orientation} orientation frame)")
  return 0

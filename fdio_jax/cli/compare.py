"""`fdio compare`: evaluated runs side by side, or the reproduction or the cross-dataset table.

`fdio compare W1 W2 ... [--split NAME] [--out DIR]`: several evaluated runs in one table and plots;
`fdio compare --results DIR [--split NAME] [--out DIR]`: the reproduction table of the run folders
under DIR, grouped by model over seeds (`fdio_jax.studies.reproduction`);
`fdio compare --cross DIR [DIR ...] [--out DIR]`: the cross-dataset table of the run folders under
the DIRs, (model, training data) by each dataset's held-out split
(`fdio_jax.studies.cross_dataset`).

Reads W/eval/<split>/ as `fdio evaluate` wrote it for each workdir.
"""

from __future__ import annotations

import argparse
import pathlib

from fdio_jax.errors import FdioError


def register(subparsers) -> None:
  parser = subparsers.add_parser("compare", help="compare evaluated workdirs on one split")
  parser.add_argument("workdirs", nargs="*", help="workdirs already run through `fdio evaluate`")
  parser.add_argument(
    "--results",
    default=None,
    help="instead of workdirs: a folder of run folders (e.g. results/oxiod) for "
    "the reproduction table, models over seeds",
  )
  parser.add_argument(
    "--cross",
    nargs="+",
    default=None,
    help="instead of workdirs: folders of run folders (e.g. results/oxiod results/advio "
    "results/mix) for the cross-dataset table, training data by test data",
  )
  parser.add_argument(
    "--split",
    default=None,
    help="the split folder under W/eval (default: the only one all runs have)",
  )
  parser.add_argument("--out", default=None, help="output folder (default: ./compare_<split>)")
  parser.add_argument(
    "--labels", nargs="+", default=None, help="names of the runs (default: folder names)"
  )
  parser.set_defaults(func=_compare)


def _common_split(workdirs: list[pathlib.Path]) -> str:
  sets = [{p.parent.name for p in (w / "eval").glob("*/results.json")} for w in workdirs]
  for w, s in zip(workdirs, sets):
    if not s:
      raise FdioError(f"{w}: no eval/<split>/results.json; run `fdio evaluate --workdir {w}` first")
  common = sorted(set.intersection(*sets))
  if len(common) != 1:
    raise FdioError(
      f"the runs share the evaluated splits {common or 'none'}; choose one with --split"
    )
  return common[0]


def _labels(workdirs: list[pathlib.Path], given: list[str] | None) -> list[str]:
  if given is not None:
    if len(given) != len(workdirs):
      raise FdioError(f"--labels names {len(given)} runs, but {len(workdirs)} workdirs were given")
    return given
  names = [w.resolve().name for w in workdirs]
  # Folder names can repeat (runs/a/best, runs/b/best): fall back to the paths as given.
  return names if len(set(names)) == len(names) else [str(w) for w in workdirs]


def _reproduction(args: argparse.Namespace) -> int:
  from fdio_jax.studies.reproduction import load_runs, plot_validation_curves, reproduction_table

  runs = load_runs(args.results, args.split or "val")
  table = reproduction_table(runs)
  print(table, end="")
  if args.out is not None:
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "reproduction.md").write_text(table)
    plot_validation_curves(out / "val_mse.png", runs)
    print(f"table and validation curves in {out}")
  return 0


def _cross(args: argparse.Namespace) -> int:
  from fdio_jax.studies.cross_dataset import cross_dataset_table, load_cross_runs

  table = cross_dataset_table(load_cross_runs(args.cross))
  print(table)
  if args.out is not None:
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "cross_dataset.md").write_text(table + "\n")
    print(f"table in {out / 'cross_dataset.md'}")
  return 0


def _compare(args: argparse.Namespace) -> int:
  from fdio_jax.eval import compare_runs, load_report

  if sum((args.results is not None, args.cross is not None, bool(args.workdirs))) != 1:
    raise FdioError("give one of: workdirs, --results DIR, --cross DIR [DIR ...]")
  if args.results is not None:
    return _reproduction(args)
  if args.cross is not None:
    return _cross(args)

  workdirs = [pathlib.Path(w) for w in args.workdirs]
  split = args.split if args.split is not None else _common_split(workdirs)
  runs = {}
  for label, w in zip(_labels(workdirs, args.labels), workdirs):
    folder = w / "eval" / split
    if not (folder / "results.json").exists():
      raise FdioError(
        f"{folder}: no results.json; run `fdio evaluate --workdir {w} --split {split}`"
      )
    runs[label] = load_report(folder)
  out = pathlib.Path(args.out) if args.out is not None else pathlib.Path(f"compare_{split}")
  print(compare_runs(runs, out), end="")
  print(f"tables and figures in {out}")
  return 0

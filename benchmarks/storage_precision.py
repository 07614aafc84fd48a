"""How much a weights folder's storage moves its scores: two reports of one split, side by side.

Reads the `results.json` of two `fdio evaluate` reports of the same split (the reference, for
example the workdir's own float32 evaluation, and the candidate, the float16 weights folder's)
and prints one Markdown row: ATE start, rigid and frame, RTE start (m, RoNIN convention,
reference -> candidate) and the largest relative change over every metric of the report's mean
(ATE, RTE, their normalised forms, PDE and heading error under the three alignments, velocity
RMSE and speed error). The bar for float16 storage is under 1 % (docs/inference.md). A
measurement, not a timing.

Usage:
  fdio export-weights --workdir W --out F16 --dtype float16
  fdio evaluate --weights F16 --data ../shared/data/oxiod --format oxiod --split val --out OUT
  python benchmarks/storage_precision.py W/eval/oxiod-val OUT/oxiod-val --label "F16, OxIOD val"
"""

from __future__ import annotations

import argparse
import json
import pathlib

ALIGNMENTS = ("start", "rigid", "frame")
SHOWN = (("start", "ate_ronin_m"), ("rigid", "ate_ronin_m"), ("frame", "ate_ronin_m"))


def mean_metrics(report: pathlib.Path) -> dict[str, float]:
  """Every scalar of a report's `mean` (the model's rows, not the baselines'), by dotted name."""
  path = report / "results.json"
  try:
    mean = json.loads(path.read_text())["mean"]
  except (OSError, ValueError, KeyError) as err:
    raise SystemExit(f"{path}: not an fdio evaluate report ({err})") from None
  flat = {f"{a}.{k}": float(v) for a in ALIGNMENTS for k, v in mean[a].items()}
  flat.update({k: float(v) for k, v in mean.items() if isinstance(v, (int, float))})
  return flat


def largest_change(reference: dict[str, float], candidate: dict[str, float]) -> float:
  """The largest |candidate - reference| / |reference| over the metrics both hold (a fraction)."""
  shared = [k for k in reference if k in candidate and reference[k] != 0.0]
  return max(abs(candidate[k] - reference[k]) / abs(reference[k]) for k in shared)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("reference", type=pathlib.Path, help="report folder holding results.json")
  parser.add_argument("candidate", type=pathlib.Path, help="report folder holding results.json")
  parser.add_argument("--label", default="", help="the row's first cell")
  args = parser.parse_args()
  ref, cand = mean_metrics(args.reference), mean_metrics(args.candidate)
  cells = [f"{ref[f'{a}.{k}']:.3f} → {cand[f'{a}.{k}']:.3f}" for a, k in SHOWN]
  cells.append(f"{ref['start.rte_ronin_m']:.3f} → {cand['start.rte_ronin_m']:.3f}")
  print(f"| {args.label} | " + " | ".join(cells) + f" | {100 * largest_change(ref, cand):.2f} % |")


if __name__ == "__main__":
  main()

"""What a network sees of walking speed on each dataset: the measurement behind the speed arm.

For the training split of each dataset given, every 1 s window (every 50 samples) with its true
speed (the training targets' track) is put in a speed bin, and per bin this prints how many
windows there are and the medians of two cues a network reads speed from: the RMS of the
horizontal specific force less its window mean and the standard deviation of the vertical one
(m/s^2, the features' z-up frame). Trained on OxIOD alone, RoNIN ResNet and FDIO walk ADVIO's
walks at under half their speed (results/cross_dataset/README.md): this shows whether ADVIO's
speeds lie outside OxIOD's, and whether the phone shakes alike at one speed. A measurement, not
a timing.

Usage:
  python benchmarks/speed_cues.py oxiod=../shared/data/oxiod advio=../shared/data/advio
"""

from __future__ import annotations

import argparse

import numpy as np

from fdio_jax.data import load_sequences, prepare, window_starts

BINS = ((0.0, 0.5), (0.5, 0.8), (0.8, 1.1), (1.1, 1.4), (1.4, 2.0), (2.0, 9.9))


def cues(fmt: str, root: str, split: str = "train") -> np.ndarray:
  """(W, 3): speed m/s, horizontal RMS and vertical std of the specific force m/s^2, per window."""
  rows = []
  for record in load_sequences(root, fmt, split):
    seq = prepare(record)
    starts = window_starts(len(seq.t), stride=50)
    xy = seq.position
    speed = np.linalg.norm(xy[starts + 200] - xy[starts], axis=1) / (
      seq.t[starts + 200] - seq.t[starts]
    )
    acc = seq.features[:, 3:].astype(np.float64)
    for s, v in zip(starts, speed):
      a = acc[s : s + 200] - acc[s : s + 200].mean(axis=0)
      rows.append((v, np.sqrt((a[:, :2] ** 2).sum(axis=1).mean()), a[:, 2].std()))
  return np.array(rows)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("datasets", nargs="+", help="FORMAT=ROOT, e.g. oxiod=../shared/data/oxiod")
  args = parser.parse_args()
  print("| dataset | speed m/s | windows | horizontal RMS m/s^2 | vertical std m/s^2 |")
  print("|---|---|---|---|---|")
  for item in args.datasets:
    fmt, root = item.split("=", 1)
    table = cues(fmt, root)
    for lo, hi in BINS:
      m = (table[:, 0] >= lo) & (table[:, 0] < hi)
      if m.sum():
        h, z = np.median(table[m, 1]), np.median(table[m, 2])
        print(f"| {fmt} | {lo}-{hi} | {int(m.sum())} | {h:.2f} | {z:.2f} |")


if __name__ == "__main__":
  main()

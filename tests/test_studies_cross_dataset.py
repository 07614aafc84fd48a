"""The cross-dataset table from run folders.

Rows by model and training data over seeds, each dataset's column from the evaluation of that
dataset's split, older one-dataset reports too.
"""

import json

import pytest

from fdio_jax.cli import main as fdio_main
from fdio_jax.errors import FdioError
from fdio_jax.studies.cross_dataset import cross_dataset_table, load_cross_runs


def _run(folder, *, model, seed, data, evaluations):
  """A run folder: config.json of `data`, and eval/<label>/results.json for each evaluation.

  `data` is a format, or a list of source names = formats; each evaluation is (label, format or
  None, split list, role, ate, zero, speed).
  """
  if isinstance(data, str):
    data_section = {"format": data, "sources": []}
  else:
    data_section = {
      "format": "synthetic",
      "sources": [{"name": d, "format": d, "root": d} for d in data],
    }
  folder.mkdir(parents=True)
  config = {"model": {"name": model}, "train": {"seed": seed}, "data": data_section}
  (folder / "config.json").write_text(json.dumps(config))
  for label, fmt, split_list, role, ate, zero, speed in evaluations:
    metrics = {
      "split": label,
      "split_list": split_list,
      "role": role,
      "mean": {
        "start": {"ate_ronin_m": ate},
        "baselines": {"zero_velocity": {"start": {"ate_ronin_m": zero}}},
        "speed_err_mps": speed,
      },
    }
    if fmt is not None:
      metrics["format"] = fmt
    (folder / "eval" / label).mkdir(parents=True)
    (folder / "eval" / label / "results.json").write_text(json.dumps(metrics))


def test_rows_by_model_and_data_columns_by_dataset(tmp_path, capsys):
  # Two seeds of FDIO on OxIOD: their own validation (an older report without "format") and
  # ADVIO's test split added later.
  for seed, (ate_ox, ate_ad) in enumerate(((2.0, 20.0), (3.0, 30.0))):
    _run(
      tmp_path / "oxiod" / f"fdio-s{seed}",
      model="fdio",
      seed=seed,
      data="oxiod",
      evaluations=[
        ("val", None, "val", "selection", ate_ox, 2.5, 0.04),
        ("advio-test", "advio", "test", "test", ate_ad, 50.0, 0.6),
      ],
    )
  _run(
    tmp_path / "mix" / "fdio-s0",
    model="fdio",
    seed=0,
    data=["oxiod", "advio"],
    evaluations=[
      ("oxiod-val", "oxiod", "val", "selection", 2.2, 2.5, 0.05),
      ("advio-val", "advio", "val", "selection", 9.0, 30.0, 0.2),
      ("advio-test", "advio", "test", "test", 5.0, 50.0, 0.1),
    ],
  )
  # A third seed scored on OxIOD alone: the ADVIO cell says which seeds it holds.
  _run(
    tmp_path / "oxiod" / "fdio-s2",
    model="fdio",
    seed=2,
    data="oxiod",
    evaluations=[("val", None, "val", "selection", 2.5, 2.5, 0.04)],
  )
  table = cross_dataset_table(load_cross_runs([tmp_path / "oxiod", tmp_path / "mix"]))
  rows = {line.split(" | ")[1]: line for line in table.splitlines() if line.startswith("| fdio")}
  assert rows["oxiod"] == (
    "| fdio | oxiod | 0, 1, 2 | 2.50 +- 0.41 (2.50, 1.00x; 0.04 m/s) (sel) "
    "| 25.00 +- 5.00 (50.00, 0.50x; 0.60 m/s) [seed 0, 1] |"
  )
  assert rows["oxiod + advio"] == (
    "| fdio | oxiod + advio | 0 | 2.20 (2.50, 0.88x; 0.05 m/s) (sel) "
    "| 5.00 (50.00, 0.10x; 0.10 m/s) |"
  )
  assert fdio_main(["compare", "--cross", str(tmp_path / "mix"), "--out", str(tmp_path)]) == 0
  assert "oxiod + advio" in (tmp_path / "cross_dataset.md").read_text()
  assert "| fdio | oxiod + advio" in capsys.readouterr().out


def test_a_dataset_not_evaluated_is_a_dash_and_an_empty_folder_an_error(tmp_path):
  _run(
    tmp_path / "advio" / "ronin_resnet18-s0",
    model="ronin_resnet18",
    seed=0,
    data="advio",
    evaluations=[("test", None, "test", "test", 4.0, 40.0, 0.2)],
  )
  (line,) = [
    row
    for row in cross_dataset_table(load_cross_runs([tmp_path / "advio"])).splitlines()
    if row.startswith("| ronin")
  ]
  assert line == "| ronin_resnet18 | advio | 0 | - | 4.00 (40.00, 0.10x; 0.20 m/s) |"
  (tmp_path / "empty").mkdir()
  with pytest.raises(FdioError, match="no run folder"):
    load_cross_runs([tmp_path / "empty"])


def test_an_augmented_run_gets_a_row_of_its_own(tmp_path):
  evaluations = [("val", None, "val", "selection", 2.0, 2.12, 0.05)]
  _run(tmp_path / "r" / "plain-s0", model="m", seed=0, data="oxiod", evaluations=evaluations)
  augmented = tmp_path / "r" / "speed-s0"
  _run(augmented, model="m", seed=0, data="oxiod", evaluations=evaluations)
  config = json.loads((augmented / "config.json").read_text())
  config["data"].update(speed_warp=[0.8, 1.6], acc_gain=[1.0, 1.0], bias_noise=0.0)
  (augmented / "config.json").write_text(json.dumps(config))
  runs = load_cross_runs([tmp_path / "r"])
  assert sorted(r["data"] for r in runs) == ["oxiod", "oxiod, speed_warp 0.8-1.6"]
  table = cross_dataset_table(runs)
  assert "| m | oxiod | 0 |" in table and "| m | oxiod, speed_warp 0.8-1.6 | 0 |" in table

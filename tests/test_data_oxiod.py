"""Real OxIOD (skipped where the shared data is absent): all 12 sequences, properties, CLI check."""

import json
import shutil

import numpy as np
import pytest

from fdio_jax.cli import main
from fdio_jax.data import load_sequences
from fdio_jax.data.check import summarise


@pytest.fixture(scope="module")
def report(oxiod_root):
  return summarise(oxiod_root, "oxiod")


def test_all_twelve_sequences_read(report):
  assert report.errors == []
  assert len(report.sequences) == 12
  for s in report.sequences:
    assert s["rate_hz"] == pytest.approx(200.0)
    fx, fy, fz = s["mean_world_specific_force"]
    assert 9.6 <= fz <= 10.0, s["name"]
    assert np.hypot(fx, fy) < 0.5, s["name"]
    assert 0.4 <= s["median_speed_mps"] <= 1.5, s["name"]
    assert s["alignment_residual"] < 8.0, s["name"]  # degrees


def test_default_split(oxiod_root):
  val = load_sequences(oxiod_root, "oxiod", "val")
  assert [r.name for r in val] == ["handheld/data1/4", "trolley/data2/5"]


def test_check_cli_json_and_a_corrupted_copy(oxiod_root, tmp_path, capsys):
  copy = tmp_path / "oxiod"
  group = "Oxford Inertial Tracking Dataset/trolley/data2/syn"
  (copy / group).mkdir(parents=True)
  for k in (1, 2):
    for kind in ("imu", "vi"):
      shutil.copy(oxiod_root / group / f"{kind}{k}.csv", copy / group)
  assert main(["data", "check", str(copy), "--format", "oxiod", "--json"]) == 0
  out = json.loads(capsys.readouterr().out)
  assert [s["name"] for s in out["sequences"]] == ["trolley/data2/1", "trolley/data2/2"]
  for s in out["sequences"]:
    floor = s["floor"]
    assert set(floor) == {"device", "reference", "unavailable"} and floor["unavailable"] == {}
    for source in ("device", "reference"):
      for alignment in ("start", "rigid", "frame"):
        assert set(floor[source][alignment]) >= {
          "ate_ronin_m",
          "rte_ronin_m",
          "pde",
          "heading_err_deg",
        }, (source, alignment)
    # The attitude's drift is the floor under start; the network-only and Vicon-frame floors are
    # centimetres.
    assert floor["device"]["frame"]["ate_ronin_m"] < 0.05
    assert floor["reference"]["start"]["ate_ronin_m"] < 0.1
    assert floor["device"]["start"]["ate_ronin_m"] > 5 * floor["device"]["frame"]["ate_ronin_m"]
    assert floor["device"]["rigid"]["ate_ronin_m"] <= floor["device"]["start"]["ate_ronin_m"]
  bad = copy / group / "imu2.csv"
  lines = bad.read_text().splitlines()
  lines[500] = "1.4955e+11,nan-ish,0,0"
  bad.write_text("\n".join(lines) + "\n")
  assert main(["data", "check", str(copy), "--format", "oxiod"]) == 1
  captured = capsys.readouterr()
  assert "imu2.csv" in captured.err and "line 501" in captured.err
  assert "trolley/data2/1" in captured.out  # the good sequence is still summarised

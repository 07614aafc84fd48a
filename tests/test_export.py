"""`fdio export`: the eval-mode forward serialised with jax.export.

It is run in a fresh process by JAX alone (the module docstring's snippet) and by `load_exported`,
against the workdir's own model.
"""

import hashlib
import json
import shutil
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from fdio_jax.cli import main as fdio_main
from fdio_jax.errors import FdioError
from fdio_jax.inference import export as export_module
from fdio_jax.inference import load_exported
from fdio_jax.models.base import eval_forward
from fdio_jax.train.checkpoint import restore_best

# Outputs are float32 velocities of order 1 m/s: the exported module embeds the weights as
# constants, so XLA may fuse (and round) differently from the jitted forward by an ulp or so.
TOLERANCE = 1e-6


@pytest.fixture(scope="module")
def windows(tiny_workdir) -> dict[str, np.ndarray]:
  """Two batch sizes of random windows (b, window, 6) float32: the batch dimension is symbolic."""
  window = json.loads((tiny_workdir / "config.json").read_text())["model"]["window"]
  rng = np.random.default_rng(0)
  return {f"b{b}": rng.normal(size=(b, window, 6)).astype(np.float32) for b in (1, 5)}


@pytest.fixture(scope="module")
def reference(tiny_workdir, windows) -> dict[str, np.ndarray]:
  forward = eval_forward(restore_best(tiny_workdir)[0])
  return {key: np.asarray(forward(x)) for key, x in windows.items()}


@pytest.fixture(scope="module")
def exported(tiny_workdir, tmp_path_factory):
  out = tmp_path_factory.mktemp("export") / "forward"
  assert fdio_main(["export", "--workdir", str(tiny_workdir), "--out", str(out)]) == 0
  return out


def _plain_jax_snippet() -> str:
  """The docstring's three lines that call an export from plain JAX (``windows`` given)."""
  doc = export_module.__doc__
  block = doc.split("From plain JAX")[1].split("::\n\n")[1].split("\n\n")[0]
  return textwrap.dedent(block)


def test_the_export_runs_in_a_fresh_process_with_jax_alone(exported, windows, reference, tmp_path):
  np.savez(tmp_path / "windows.npz", **windows)
  snippet = _plain_jax_snippet().replace("DIR", str(exported))
  script = "\n".join(
    [
      "import json, sys",
      "import numpy as np",
      "inputs, outputs = np.load(sys.argv[1]), {}",
      "for key in inputs.files:",
      "  windows = inputs[key]",
      textwrap.indent(snippet, "  "),
      "  outputs[key] = np.asarray(velocity)",
      "np.savez(sys.argv[2], **outputs)",
      "print(json.dumps(sorted(m for m in sys.modules if m.split('.')[0] in "
      "('fdio_jax', 'flax', 'orbax', 'optax'))))",
    ]
  )
  done = subprocess.run(
    [sys.executable, "-c", script, str(tmp_path / "windows.npz"), str(tmp_path / "out.npz")],
    capture_output=True,
    text=True,
    timeout=300,
  )
  assert done.returncode == 0, done.stderr[-3000:]
  assert json.loads(done.stdout.splitlines()[-1]) == []  # JAX and NumPy only: no model built
  outputs = np.load(tmp_path / "out.npz")
  for key, expected in reference.items():
    assert outputs[key].shape == expected.shape and outputs[key].dtype == np.float32
    np.testing.assert_allclose(outputs[key], expected, rtol=TOLERANCE, atol=TOLERANCE)


def test_load_exported_matches_the_workdir_model(exported, windows, reference):
  forward = load_exported(exported)
  for key, x in windows.items():
    np.testing.assert_allclose(
      np.asarray(forward(x)), reference[key], rtol=TOLERANCE, atol=TOLERANCE
    )


def test_the_contract_says_what_goes_in_and_out(exported, tiny_workdir):
  contract = json.loads((exported / "contract.json").read_text())
  config = json.loads((tiny_workdir / "config.json").read_text())
  window = config["model"]["window"]
  blob = (exported / "forward.jax_export").read_bytes()
  assert contract["model"] == "fdio" == config["model"]["name"]
  assert contract["input"]["shape"] == ["batch", window, 6]
  assert contract["input"]["dtype"] == "float32" == contract["output"]["dtype"]
  assert [c["name"] for c in contract["input"]["channels"]] == [
    f"{what}_{axis}" for what in ("gyro", "specific_force") for axis in "xyz"
  ]
  assert [c["unit"] for c in contract["input"]["channels"]] == ["rad/s"] * 3 + ["m/s^2"] * 3
  assert "z-up" in contract["input"]["frame"] and "heading-agnostic" in contract["input"]["frame"]
  assert contract["input"]["orientation"] == config["data"]["orientation"] == "device"
  assert (
    contract["input"]["sample_rate_hz"] == 200 and contract["input"]["window_samples"] == window
  )
  assert contract["output"]["shape"] == ["batch", 2]
  assert [c["unit"] for c in contract["output"]["channels"]] == ["m/s", "m/s"]
  assert contract["platforms"] == ["cpu", "cuda", "tpu"]
  assert contract["jax_version"] == jax.__version__
  assert (
    jax.export.minimum_supported_calling_convention_version
    <= contract["calling_convention_version"]
    <= jax.export.maximum_supported_calling_convention_version
  )
  assert contract["sha256"] == hashlib.sha256(blob).hexdigest() and contract["bytes"] == len(blob)
  assert contract["source"] == {"kind": "workdir", "name": tiny_workdir.name}
  assert json.loads((exported / "config.json").read_text()) == config
  velocity = "mean_train_velocity.json"
  assert (exported / velocity).read_text() == (tiny_workdir / velocity).read_text()


def test_export_from_a_weights_folder(tiny_workdir, windows, reference, tmp_path, capsys):
  weights, out = tmp_path / "weights", tmp_path / "forward"
  assert fdio_main(["export-weights", "--workdir", str(tiny_workdir), "--out", str(weights)]) == 0
  capsys.readouterr()
  assert fdio_main(["export", "--weights", str(weights), "--out", str(out)]) == 0
  assert "for cpu, cuda, tpu" in capsys.readouterr().out
  assert json.loads((out / "contract.json").read_text())["source"]["kind"] == "weights"
  forward = load_exported(out)
  for key, x in windows.items():
    np.testing.assert_allclose(
      np.asarray(forward(x)), reference[key], rtol=TOLERANCE, atol=TOLERANCE
    )
  # The flag must name what the folder is.
  assert fdio_main(["export", "--workdir", str(weights), "--out", str(tmp_path / "x")]) == 2
  assert "is a weights folder; use --weights" in capsys.readouterr().err


def test_damaged_or_mismatched_exports_are_named_errors(exported, windows, tmp_path):
  folder = tmp_path / "forward"
  shutil.copytree(exported, folder)
  path, contract_path = folder / "forward.jax_export", folder / "contract.json"
  blob, contract = path.read_bytes(), json.loads(contract_path.read_text())
  forward = load_exported(folder)
  with pytest.raises(FdioError, match=r"forward.jax_export: expects \(batch, \d+, 6\) windows"):
    forward(windows["b5"][:, :-1])
  with pytest.raises(FdioError, match=r"expects .* got \(5, 6\)"):
    forward(windows["b5"][:, 0])

  path.write_bytes(blob[: len(blob) // 2])
  with pytest.raises(FdioError, match="forward.jax_export: SHA-256 differs from contract.json's"):
    load_exported(folder)
  garbage = b"not an export" * 10
  path.write_bytes(garbage)
  contract_path.write_text(json.dumps({**contract, "sha256": hashlib.sha256(garbage).hexdigest()}))
  with pytest.raises(FdioError, match="forward.jax_export: cannot be deserialised"):
    load_exported(folder)

  path.write_bytes(blob)
  window = contract["input"]["shape"][1]
  wrong = {**contract, "input": {**contract["input"], "shape": ["batch", window + 1, 6]}}
  contract_path.write_text(json.dumps(wrong))
  with pytest.raises(FdioError, match=f"input.shape: contract .*'batch', {window + 1}, 6"):
    load_exported(folder)
  contract_path.write_text("{")
  with pytest.raises(FdioError, match="contract.json: cannot be read"):
    load_exported(folder)
  contract_path.write_text("[]")
  with pytest.raises(FdioError, match="contract.json: not an export contract"):
    load_exported(folder)
  contract_path.unlink()
  with pytest.raises(FdioError, match="contract.json: missing"):
    load_exported(folder)


@pytest.mark.parametrize(
  "field, value",
  [
    ("model", "ronin_resnet18"),
    ("input.orientation", "reference"),
    ("input.sample_rate_hz", 100),
    ("input.window_samples", 400),
    ("input.dtype", "float16"),
    ("output.shape", ["batch", 3]),
    ("platforms", ["cpu"]),
    ("file", "other.jax_export"),
    ("bytes", 12),
    ("calling_convention_version", 1),
  ],
)
def test_every_field_of_the_contract_is_checked_against_the_export(
  exported, tmp_path, field, value
):
  folder = tmp_path / "forward"
  shutil.copytree(exported, folder)
  contract = json.loads((folder / "contract.json").read_text())
  *parents, key = field.split(".")
  part = contract
  for name in parents:
    part = part[name]
  was, part[key] = part[key], value
  (folder / "contract.json").write_text(json.dumps(contract))
  with pytest.raises(FdioError, match="contract.json: does not describe") as refused:
    load_exported(folder)
  assert f"{field}: contract {value!r}, export {was!r}" in str(refused.value)


@pytest.mark.parametrize(
  "windows, message",
  [
    (None, "windows must be real numbers, got dtype object"),
    ("abc", "windows must be real numbers, got dtype <U3"),
    ([[1.0, 2.0], [3.0]], "windows must be an array of numbers"),
    (np.ones((1, 200, 6), np.complex64), "windows must be real numbers, got dtype complex64"),
  ],
  ids=["none", "string", "ragged", "complex"],
)
def test_the_loaded_forward_refuses_what_is_not_windows_by_name(exported, windows, message):
  with pytest.raises(FdioError, match=message):
    load_exported(exported)(windows)


def test_bad_sources_exit_2_with_one_line(tiny_workdir, tmp_path, capsys):
  empty = tmp_path / "empty"
  empty.mkdir()
  for argv, message in (
    (["--workdir", str(tmp_path / "absent")], "absent: not a directory"),
    (["--workdir", str(empty)], "no config.json; not a training workdir or a weights folder"),
    (["--weights", str(tiny_workdir)], "is a training workdir; use --workdir"),
  ):
    assert fdio_main(["export", *argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and message in err and "Traceback" not in err
  assert not (tmp_path / "out").exists()


def _tree(folder) -> dict[str, bytes]:
  return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_exports_never_write_into_what_they_read_nor_over_a_folder_unasked(
  tiny_workdir, tmp_path, capsys
):
  weights = tmp_path / "weights"
  assert fdio_main(["export-weights", "--workdir", str(tiny_workdir), "--out", str(weights)]) == 0
  kept, workdir_kept = _tree(weights), _tree(tiny_workdir)
  capsys.readouterr()
  for command, out, message in [
    ("export", weights, "is, holds or lies inside the weights folder it reads"),
    ("export-weights", weights, "is, holds or lies inside the weights folder it reads"),
    ("export", weights / "forward", "is, holds or lies inside the weights folder it reads"),
    ("export-weights", tmp_path, "is, holds or lies inside the weights folder it reads"),
  ]:
    assert fdio_main([command, "--weights", str(weights), "--out", str(out), "--force"]) == 2
    assert message in capsys.readouterr().err, (command, out)
  out = tiny_workdir / "weights"
  assert fdio_main(["export-weights", "--workdir", str(tiny_workdir), "--out", str(out)]) == 2
  assert "lies inside the workdir it reads" in capsys.readouterr().err
  assert _tree(weights) == kept and _tree(tiny_workdir) == workdir_kept
  # A folder of the user's, a file, a path under a file: refused, each untouched.
  mine = tmp_path / "mine"
  mine.mkdir()
  (mine / "notes.txt").write_text("keep")
  (tmp_path / "file").write_text("keep")
  for out, message in [
    (mine, "already holds notes.txt; choose a new folder, or pass --force"),
    (tmp_path / "file", "is a file; choose a folder"),
    (tmp_path / "file" / "forward", f"lies under the file {tmp_path / 'file'}"),
  ]:
    for command in ("export", "export-weights"):
      assert fdio_main([command, "--weights", str(weights), "--out", str(out)]) == 2
      assert message in capsys.readouterr().err, (command, out)
  assert (mine / "notes.txt").read_text() == "keep" and (tmp_path / "file").read_text() == "keep"
  # Asked for, it writes beside the user's file and leaves it (export-weights: no compilation).
  assert (
    fdio_main(["export-weights", "--weights", str(weights), "--out", str(mine), "--force"]) == 0
  )
  assert (mine / "notes.txt").read_text() == "keep" and (mine / "weights.msgpack").is_file()

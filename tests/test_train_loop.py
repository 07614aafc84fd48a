"""The training job end to end.

Resume after SIGKILL (and its run.json record), fallback from a corrupt checkpoint, the NaN stop,
the min-lr stop, and two processes agreeing with one.
"""

import json
import os
import signal
import socket
import subprocess
import time

import jax
import numpy as np
import orbax.checkpoint as ocp
import pytest
from flax import nnx
from train_helpers import run_train, tiny_config, train_command

from fdio_jax.cli import main as fdio_main
from fdio_jax.config import read_config
from fdio_jax.errors import FdioError
from fdio_jax.train.loop import NonFiniteLoss, train_and_evaluate
from fdio_jax.train.workdir import LOCK_FILE


@pytest.fixture(scope="module")
def data_root(tiny_workdir):
  """The synthetic walks the suite's tiny run trained on (conftest.py), shared read-only."""
  return tiny_workdir.parent / "data"


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory, tiny_workdir):
  """A copy of the suite's tiny run: the reference the resumed runs must end at, bit for bit.

  The run is `fdio train` of tests/tiny_preset.py, never interrupted. A copy, as the rerun test adds
  to it.
  """
  import shutil

  workdir = tmp_path_factory.mktemp("uninterrupted") / "run"
  shutil.copytree(tiny_workdir, workdir)
  return workdir


def saved_steps(workdir):
  folder = workdir / "checkpoints"
  return (
    sorted(int(p.name) for p in folder.iterdir() if p.name.isdigit()) if folder.is_dir() else []
  )


def latest_tree(workdir):
  """The raw saved train state of the newest checkpoint, on this process's first device."""
  step = max(saved_steps(workdir))
  folder = workdir / "checkpoints" / str(step)
  checkpointer = ocp.StandardCheckpointer()
  # A target on this process's devices: the run that saved it may have had other devices.
  local = jax.sharding.SingleDeviceSharding(jax.devices()[0])
  target = jax.tree.map(
    lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=local),
    checkpointer.metadata(folder / "state").item_metadata,
  )
  tree = checkpointer.restore(folder / "state", target)
  meta = json.loads((folder / "meta" / "metadata").read_text())
  return step, tree, meta


def metrics_rows(workdir, kind):
  rows = [json.loads(line) for line in (workdir / "metrics.jsonl").read_text().splitlines()]
  return [r for r in rows if r["type"] == kind]


def test_run_leaves_checkpoints_metrics_config_and_report(uninterrupted):
  step, _, meta = latest_tree(uninterrupted)
  assert step == 12 and meta["epoch"] == 3 and meta["stopped"] == "3 epochs done"
  assert (uninterrupted / "config.json").is_file()
  first = json.loads((uninterrupted / "run.json").read_text())["invocations"][0]
  assert first["command"].startswith("fdio train --config ") and first["outcome"] == "finished"
  assert first["wall_s"] > 0 and first["machine"]["cpu_count"] >= 1
  assert first["commit"] is None or len(first["commit"]) == 40
  assert [r["epoch"] for r in metrics_rows(uninterrupted, "epoch")] == [0, 1, 2]
  train = metrics_rows(uninterrupted, "train")
  assert [r["step"] for r in train] == list(range(1, 13))
  assert all(np.isfinite(r["loss"]) and r["windows_per_s"] > 0 for r in train)
  results = json.loads((uninterrupted / "eval" / "val" / "results.json").read_text())
  assert np.isfinite(results["mean"]["start"]["ate_ronin_m"]) and results["role"] == "selection"


# Seconds of compilation or a training run each (the fast tier stays under 10 minutes).
@pytest.mark.slow
def test_rerun_of_a_finished_workdir_resumes_instead_of_restarting(uninterrupted, data_root):
  before = len(metrics_rows(uninterrupted, "train"))
  invocations = len(json.loads((uninterrupted / "run.json").read_text())["invocations"])
  out = run_train(uninterrupted, data_root)
  assert "resuming" in out.stdout and len(metrics_rows(uninterrupted, "train")) == before
  record = json.loads((uninterrupted / "run.json").read_text())
  assert len(record["invocations"]) == invocations + 1
  assert record["total_wall_s"] == pytest.approx(
    sum(e["wall_s"] for e in record["invocations"]), abs=0.2
  )


def _saving(workdir, step):
  """True while orbax writes checkpoint `step`: its temporary folder exists, the step is not."""
  folder = workdir / "checkpoints"
  try:
    names = os.listdir(folder)
  except FileNotFoundError:
    return False
  return any(n.startswith(f"{step}.") and "tmp" in n for n in names) and str(step) not in names


# Where the kill lands: any moment after a first checkpoint exists, or inside the asynchronous save
# of step 6 (a mid-epoch save of the tiny preset: checkpoint_every 2, 4 steps per epoch), seen as
# orbax's temporary folder of that step before it is renamed into place.
KILL_MOMENTS = ["after a checkpoint", "during the save of step 6"]


@pytest.mark.parametrize("moment", KILL_MOMENTS)
@pytest.mark.slow
def test_resume_after_sigkill_matches_the_uninterrupted_run(
  tmp_path, data_root, uninterrupted, moment
):
  workdir = tmp_path / "killed"
  proc = subprocess.Popen(
    train_command(workdir, data_root),
    stdout=subprocess.DEVNULL,
    stderr=subprocess.DEVNULL,
    start_new_session=True,
  )
  ready = (
    (lambda: saved_steps(workdir)) if moment == KILL_MOMENTS[0] else lambda: _saving(workdir, 6)
  )
  deadline = time.time() + 300
  while not ready() and time.time() < deadline and proc.poll() is None:
    time.sleep(0.05 if moment == KILL_MOMENTS[0] else 0.0005)
  assert proc.poll() is None, "the run ended before it could be killed"
  os.killpg(proc.pid, signal.SIGKILL)
  proc.wait()
  killed_at = saved_steps(workdir)
  assert killed_at and max(killed_at) < 12
  if moment == KILL_MOMENTS[1]:
    # Killed inside the save: step 6 never became a checkpoint, its partial folder is left behind.
    assert max(killed_at) == 4
    assert any(n.startswith("6.") for n in os.listdir(workdir / "checkpoints"))

  # The killed invocation is on record as running; the resume closes it at the last write.
  (killed,) = json.loads((workdir / "run.json").read_text())["invocations"]
  assert killed["outcome"] == "running" and "wall_s" not in killed

  out = run_train(workdir, data_root)
  assert "resuming" in out.stdout
  record = json.loads((workdir / "run.json").read_text())
  killed, resumed_run = record["invocations"]
  assert killed["outcome"].startswith("killed") and resumed_run["outcome"] == "finished"
  assert killed["started"] <= killed["finished"] <= resumed_run["started"]
  assert 0 <= killed["wall_s"] < 300 and "machine" not in killed
  assert record["total_wall_s"] == pytest.approx(killed["wall_s"] + resumed_run["wall_s"], abs=0.2)
  step, resumed, _ = latest_tree(workdir)
  step_ref, reference, _ = latest_tree(uninterrupted)
  assert step == step_ref
  for a, b in zip(jax.tree.leaves(resumed), jax.tree.leaves(reference)):
    np.testing.assert_array_equal(a, b)


# Seconds of compilation or a training run each (the fast tier stays under 10 minutes).
@pytest.mark.slow
def test_corrupt_latest_checkpoint_falls_back_to_the_previous(tmp_path, uninterrupted, data_root):
  import shutil

  workdir = tmp_path / "corrupt"
  shutil.copytree(uninterrupted, workdir)
  steps = saved_steps(workdir)
  assert steps == [8, 10, 12]  # epoch ends (every 4 steps) and mid-epoch saves (every 2)
  for path in (workdir / "checkpoints" / "12" / "state").rglob("*"):
    if path.is_file():
      path.write_bytes(b"\0garbage")
  # The run resumes from step 10, retrains steps 11-12 and ends where the original ended.
  out = run_train(workdir, data_root, check=False)
  assert out.returncode == 0, out.stderr[-3000:]
  assert "checkpoint at step 12 " in out.stderr and "unreadable" in out.stderr
  assert "resuming" in out.stdout and "from step 10 " in out.stdout
  step, tree, _ = latest_tree(workdir)
  step_ref, reference, _ = latest_tree(uninterrupted)
  assert step == step_ref == 12
  for a, b in zip(jax.tree.leaves(tree), jax.tree.leaves(reference)):
    np.testing.assert_array_equal(a, b)


def test_nan_batch_stops_cleanly_and_keeps_the_last_good_checkpoint(
  tmp_path, data_root, monkeypatch
):
  from fdio_jax.train import loop

  real = loop.pipeline.train_dataset

  def poisoned(*args, **kwargs):
    def poison(i, batch):
      return dict(batch, features=batch["features"] * np.nan) if i == 2 else batch

    return real(*args, **kwargs).map_with_index(poison)

  monkeypatch.setattr(loop.pipeline, "train_dataset", poisoned)
  workdir = tmp_path / "nan"
  with pytest.raises(NonFiniteLoss, match="non-finite loss or gradient at step 2") as err:
    train_and_evaluate(tiny_config(data_root), workdir)
  assert isinstance(err.value, FdioError)  # printed by `fdio` without a traceback
  step, tree, _ = latest_tree(workdir)
  assert step == 2
  assert all(np.all(np.isfinite(leaf)) for leaf in jax.tree.leaves(tree["params"]))


@pytest.mark.slow  # a run of its own to the end of its schedule
def test_training_stops_when_the_lr_reaches_min_lr(tmp_path, data_root):
  # rtol=1 makes every epoch a non-improvement for the plateau rule (it asks for val < 0). As in
  # PyTorch's ReduceLROnPlateau, the cut comes on the (patience + 1)-th bad epoch, the second one
  # here: one drop, 1e-5 -> 1e-6, after epoch 2, and the run stops.
  config = tiny_config(
    data_root,
    "--config.optim.lr=1e-5",
    "--config.optim.plateau_patience=1",
    "--config.optim.plateau_rtol=1.0",
    "--config.train.epochs=40",
  )
  summary = train_and_evaluate(config, tmp_path / "minlr")
  assert summary["epochs"] == 2 and summary["stopped"].startswith("learning rate reached 1.0e-06")
  assert [r["lr"] for r in metrics_rows(tmp_path / "minlr", "epoch")] == pytest.approx([1e-5, 1e-6])


def free_port():
  with socket.socket() as s:
    s.bind(("localhost", 0))
    return s.getsockname()[1]


@pytest.mark.slow
def test_two_processes_agree_with_one(tmp_path, data_root):
  overrides = ("--config.train.epochs=1",)
  one_device = {"XLA_FLAGS": "--xla_force_host_platform_device_count=1"}
  port = free_port()
  procs = [
    subprocess.Popen(
      train_command(tmp_path / "two", data_root, *overrides),
      text=True,
      stdout=subprocess.PIPE,
      stderr=subprocess.STDOUT,
      env={
        **os.environ,
        **one_device,
        "FDIO_COORDINATOR_ADDRESS": f"localhost:{port}",
        "FDIO_NUM_PROCESSES": "2",
        "FDIO_PROCESS_ID": str(i),
      },
    )
    for i in range(2)
  ]
  outputs = [p.communicate(timeout=600)[0] for p in procs]
  assert all(p.returncode == 0 for p in procs), outputs
  run_train(
    tmp_path / "one",
    data_root,
    *overrides,
    env={"XLA_FLAGS": "--xla_force_host_platform_device_count=2"},
  )
  two, one = (metrics_rows(tmp_path / name, "train") for name in ("two", "one"))
  assert [r["step"] for r in two] == [r["step"] for r in one] == [1, 2, 3, 4]
  np.testing.assert_allclose([r["loss"] for r in two], [r["loss"] for r in one], rtol=1e-5)
  for a, b in zip(
    jax.tree.leaves(latest_tree(tmp_path / "two")[1]["params"]),
    jax.tree.leaves(latest_tree(tmp_path / "one")[1]["params"]),
  ):
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_evaluate_with_a_silenced_branch_writes_its_own_report(uninterrupted, capsys):
  from fdio_jax.cli import main as fdio_main

  assert (
    fdio_main(
      ["evaluate", "--workdir", str(uninterrupted), "--silence-branch", "mamba", "--no-figures"]
    )
    == 0
  )
  assert "without the mamba branch the window velocities change by" in capsys.readouterr().out
  quiet = json.loads((uninterrupted / "eval" / "val-without-mamba" / "results.json").read_text())
  full = json.loads((uninterrupted / "eval" / "val" / "results.json").read_text())
  assert quiet["silenced_branch"]["branch"] == "mamba"
  assert quiet["silenced_branch"]["output_change_rel"] > 0
  assert quiet["mean"]["start"]["ate_ronin_m"] != full["mean"]["start"]["ate_ronin_m"]


@pytest.mark.parametrize("damage", ["checkpoints deleted", "every checkpoint unreadable"])
def test_a_history_without_a_readable_checkpoint_is_refused(tmp_path, tiny_workdir, damage):
  import shutil

  workdir = tmp_path / "damaged"
  shutil.copytree(tiny_workdir, workdir)
  if damage == "checkpoints deleted":
    shutil.rmtree(workdir / "checkpoints")
  else:
    for path in (workdir / "checkpoints").rglob("*"):
      if path.is_file():
        path.write_bytes(b"\0garbage")
  history = (workdir / "metrics.jsonl").read_bytes()
  best = sorted(p.name for p in (workdir / "best").iterdir())
  with pytest.raises(FdioError, match="has a training history .* new --workdir"):
    train_and_evaluate(read_config(workdir / "config.json"), workdir)
  # Nothing of the first run is lost or appended to.
  assert (workdir / "metrics.jsonl").read_bytes() == history
  assert sorted(p.name for p in (workdir / "best").iterdir()) == best


def test_restart_moves_the_old_run_aside_and_trains_afresh(tmp_path, tiny_workdir):
  """`fdio train --restart` on a workdir that refuses to resume.

  The old run, whole and unchanged, goes into previous/<time>/, and the new run starts from step 0
  beside it.
  """
  import shutil

  workdir = tmp_path / "damaged"
  shutil.copytree(tiny_workdir, workdir)
  shutil.rmtree(workdir / "checkpoints")
  # Everything but the lock file, which stays in the workdir (fdio_jax.train.workdir.LOCK_FILE).
  before = {
    p.relative_to(workdir): p.read_bytes()
    for p in workdir.rglob("*")
    if p.is_file() and p.name != LOCK_FILE
  }
  data_root = read_config(workdir / "config.json").data.root
  command = train_command(workdir, data_root, "--config.train.epochs=1")[3:]  # after "-m fdio_jax"
  assert fdio_main([*command, "--config.train.max_steps_per_epoch=1", "--restart"]) == 0
  (aside,) = (workdir / "previous").iterdir()
  moved = {p.relative_to(aside): p.read_bytes() for p in aside.rglob("*") if p.is_file()}
  assert moved == before
  rows = [json.loads(line) for line in (workdir / "metrics.jsonl").open()]
  assert [r["step"] for r in rows if r["type"] == "train"] == [1]


def test_an_unreadable_best_falls_back_to_the_previous_best(tmp_path, tiny_workdir, capsys):
  import shutil

  from fdio_jax.train.checkpoint import BEST_KEPT, restore_best

  workdir = tmp_path / "damaged"
  shutil.copytree(tiny_workdir, workdir)
  steps = sorted(int(p.name) for p in (workdir / "best").iterdir() if p.name.isdigit())
  assert len(steps) == BEST_KEPT, steps  # the tiny run improves on validation every epoch
  newest, _ = restore_best(workdir)
  for path in (workdir / "best" / str(steps[-1])).rglob("*"):
    if path.is_file():
      path.write_bytes(b"\0garbage")
  previous, _ = restore_best(workdir)
  # The previous best (another epoch's state) is what is restored now.
  before = jax.tree.leaves(nnx.state(newest, nnx.Param))
  after = jax.tree.leaves(nnx.state(previous, nnx.Param))
  assert any(not np.array_equal(a, b) for a, b in zip(before, after))
  for path in (workdir / "best" / str(steps[0])).rglob("*"):
    if path.is_file():
      path.write_bytes(b"\0garbage")
  with pytest.raises(FdioError, match="no readable best checkpoint"):
    restore_best(workdir)
  # The CLI says so in one line, without a traceback.
  out = tmp_path / "eval"
  assert (
    fdio_main(["evaluate", "--workdir", str(workdir), "--split", "val", "--out", str(out)]) != 0
  )
  assert "no readable best checkpoint" in capsys.readouterr().err


def _resume_state_of(config):
  import grain

  from fdio_jax.config import build_experiment_model
  from fdio_jax.train.state import init_state

  _, state = init_state(build_experiment_model(config), config.optim)
  return state, jax.random.key(0), iter(grain.MapDataset.range(4).to_iter_dataset())


def _unchanged(workdir):
  return sorted(str(p.relative_to(workdir)) for p in workdir.rglob("*"))


def test_a_checkpoint_of_another_layout_stops_and_moves_nothing(tmp_path, tiny_workdir):
  """A state layout that changed (another width, as after a code change) is not corruption."""
  import shutil

  from fdio_jax.config import apply_overrides
  from fdio_jax.train.checkpoint import Checkpoints

  workdir = tmp_path / "other_layout"
  shutil.copytree(tiny_workdir, workdir)
  before = _unchanged(workdir)
  config = apply_overrides(read_config(workdir / "config.json"), ["--config.model.widths=(8,16)"])
  ckpt = Checkpoints(workdir, keep=3)
  try:
    with pytest.raises(FdioError, match="another layout .* Nothing was moved"):
      ckpt.restore_latest(*_resume_state_of(config))
  finally:
    ckpt.close()
  assert _unchanged(workdir) == before


@pytest.mark.parametrize("error", [MemoryError(), PermissionError(13, "Permission denied")])
def test_a_machine_error_while_restoring_stops_and_moves_nothing(
  tmp_path, tiny_workdir, monkeypatch, error
):
  import shutil

  from fdio_jax.train.checkpoint import Checkpoints

  workdir = tmp_path / "machine_error"
  shutil.copytree(tiny_workdir, workdir)
  before = _unchanged(workdir)

  def fail(*args, **kwargs):
    raise error

  monkeypatch.setattr(ocp.CheckpointManager, "restore", fail)
  ckpt = Checkpoints(workdir, keep=3)
  try:
    with pytest.raises(FdioError, match="not damage to the checkpoint, so nothing was moved"):
      ckpt.restore_latest(*_resume_state_of(read_config(workdir / "config.json")))
  finally:
    ckpt.close()
  assert _unchanged(workdir) == before

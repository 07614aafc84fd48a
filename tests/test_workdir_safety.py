"""A workdir is trained by one run at a time and taken over by nothing else.

The lock (two `fdio train` on one workdir: the second refused before it writes), a killed holder
leaving nothing stuck, `--restart` acting only on a workdir and undoing a failed move, checkpoints
whose config.json was deleted resuming only under the config they recorded, and a damaged run.json
refused by name before training.
"""

from __future__ import annotations

import json
import pathlib
import shutil
import signal
import subprocess
import sys

import pytest
from train_helpers import train_command

from fdio_jax.cli import main as fdio_main
from fdio_jax.config import read_config
from fdio_jax.errors import FdioError
from fdio_jax.train.workdir import (
  LOCK_FILE,
  check_workdir_config,
  move_run_aside,
  training_lock,
)


def _files(folder: pathlib.Path) -> dict[str, bytes]:
  """Every file under `folder` (the lock file left out) by relative path, with its bytes."""
  return {
    str(p.relative_to(folder)): p.read_bytes()
    for p in sorted(folder.rglob("*"))
    if p.is_file() and p.name != LOCK_FILE
  }


def _copy(tiny_workdir: pathlib.Path, tmp_path: pathlib.Path) -> pathlib.Path:
  workdir = tmp_path / "run"
  shutil.copytree(tiny_workdir, workdir)
  return workdir


def _train_args(workdir: pathlib.Path, *overrides: str) -> list[str]:
  data_root = json.loads((workdir.parent / "config.json").read_text())["data"]["root"]
  return train_command(workdir, data_root, *overrides)[3:]  # after "python -m fdio_jax"


@pytest.fixture
def workdir(tiny_workdir, tmp_path):
  """A copy of the finished tiny run, and its config.json kept beside it for `_train_args`."""
  copy = _copy(tiny_workdir, tmp_path)
  shutil.copy(copy / "config.json", tmp_path / "config.json")
  return copy


def test_a_second_trainer_on_a_locked_workdir_is_refused_and_writes_nothing(workdir, capsys):
  before = _files(workdir)
  with training_lock(workdir):
    assert fdio_main(_train_args(workdir)) == 2
  err = capsys.readouterr().err
  assert "another fdio train is training in it (pid " in err and "Traceback" not in err
  # Neither the metrics, the checkpoints nor run.json of the run holding it were touched.
  assert _files(workdir) == before


@pytest.mark.slow  # a second process, SIGKILLed
def test_a_killed_holder_leaves_the_workdir_free(tmp_path):
  workdir = tmp_path / "run"
  holder = subprocess.Popen(
    [
      sys.executable,
      "-c",
      "import sys, time\n"
      "from fdio_jax.train.workdir import training_lock\n"
      f"with training_lock({str(workdir)!r}):\n"
      "  print('held', flush=True)\n"
      "  time.sleep(600)\n",
    ],
    stdout=subprocess.PIPE,
    text=True,
  )
  try:
    assert holder.stdout.readline().strip() == "held"
    with (
      pytest.raises(FdioError, match=rf"pid {holder.pid} on .*, started "),
      training_lock(workdir),
    ):
      pass
  finally:
    holder.send_signal(signal.SIGKILL)
    holder.wait()
  with training_lock(workdir):  # the kernel dropped the dead process's lock
    pass


def test_other_processes_of_a_run_train_under_process_zeros_lock(tmp_path):
  with training_lock(tmp_path / "run"), training_lock(tmp_path / "run", holder=False):
    pass


@pytest.mark.parametrize("where", ["a file", "under a file"])
def test_a_workdir_that_cannot_be_a_folder_is_named(tmp_path, where):
  blocker = tmp_path / "taken"
  blocker.write_text("the user's")
  target = blocker if where == "a file" else blocker / "run"
  with pytest.raises(FdioError, match=r"cannot be used as a workdir"), training_lock(target):
    pass
  assert blocker.read_text() == "the user's"


def test_restart_refuses_a_folder_that_is_not_a_workdir(tmp_path):
  folder = tmp_path / "mine"
  folder.mkdir()
  (folder / "notes.txt").write_text("keep")
  (folder / "walks").mkdir()
  with pytest.raises(FdioError, match="holds none .* nothing was moved"):
    move_run_aside(folder)
  assert sorted(p.name for p in folder.iterdir()) == ["notes.txt", "walks"]


def test_restart_refuses_a_workdir_holding_the_users_own_files(workdir):
  (workdir / "notes.txt").write_text("keep")
  before = _files(workdir)
  with pytest.raises(FdioError, match=r"also holds notes\.txt: nothing was moved"):
    move_run_aside(workdir)
  assert _files(workdir) == before and not (workdir / "previous").exists()


def test_restart_undoes_a_move_that_fails_half_way(workdir, monkeypatch):
  before = _files(workdir)
  rename = pathlib.Path.rename
  moves = []

  def failing_rename(self, target):
    if len(moves) == 2 and pathlib.Path(target).parent.parent.name == "previous":
      raise PermissionError(13, "Permission denied", str(self))
    moves.append(self)
    return rename(self, target)

  monkeypatch.setattr(pathlib.Path, "rename", failing_rename)
  with pytest.raises(FdioError, match="could not move .* everything is back where it was"):
    move_run_aside(workdir)
  monkeypatch.undo()
  assert _files(workdir) == before
  assert not any((workdir / "previous").iterdir())


def test_checkpoints_without_config_json_resume_only_under_their_recorded_config(workdir, capsys):
  (workdir / "config.json").unlink()
  before = _files(workdir)
  assert fdio_main(_train_args(workdir, "--config.optim.lr=0.5")) == 2
  err = capsys.readouterr().err
  assert "holds checkpoints of a run with another config (optim.lr: 0.001 -> 0.5)" in err
  assert _files(workdir) == before  # no config.json written for the refused experiment
  # Under the config its checkpoints recorded, the workdir is accepted (the run then resumes).
  check_workdir_config(read_config(workdir.parent / "config.json"), workdir)


def test_checkpoints_that_record_no_config_are_refused_without_config_json(workdir, capsys):
  (workdir / "config.json").unlink()
  for meta in (workdir / "checkpoints").glob("*/meta/metadata"):
    recorded = json.loads(meta.read_text())
    del recorded["config"]  # as checkpoints written before they recorded their config
    meta.write_text(json.dumps(recorded))
  assert fdio_main(_train_args(workdir)) == 2
  assert "do not record the config they were trained under" in capsys.readouterr().err
  assert not (workdir / "config.json").exists()


@pytest.mark.parametrize("content", ["{not json", "[1, 2]", '{"invocations": 3}'])
def test_a_damaged_run_json_is_refused_by_name_before_training(workdir, capsys, content):
  (workdir / "run.json").write_text(content)
  metrics = (workdir / "metrics.jsonl").read_bytes()
  assert fdio_main(_train_args(workdir)) == 2
  err = capsys.readouterr().err
  assert f"{workdir / 'run.json'}: " in err and "Traceback" not in err
  assert (workdir / "run.json").read_text() == content
  assert (workdir / "metrics.jsonl").read_bytes() == metrics


def test_a_file_system_refusal_is_one_named_line(workdir, tmp_path, capsys):
  shutil.rmtree(workdir / "eval")
  (workdir / "eval").write_text("in the way")  # the report's folder is a file
  assert fdio_main(["evaluate", "--workdir", str(workdir), "--split", "val"]) == 2
  err = capsys.readouterr().err
  assert err.count("\n") == 1 and "Traceback" not in err
  assert err.startswith(f"fdio evaluate: error: {workdir / 'eval'}")
  assert (workdir / "eval").read_text() == "in the way"


def test_a_checkpoint_holding_non_finite_weights_is_refused(tiny_workdir, monkeypatch):
  import jax
  import numpy as np

  from fdio_jax.train import checkpoint

  restore = checkpoint._restore_best_tree

  def with_a_nan(manager, target):
    tree = restore(manager, target)
    leaves, treedef = jax.tree.flatten(tree["params"])
    leaves[0] = np.full(np.shape(leaves[0]), np.nan, np.float32)
    return {**tree, "params": jax.tree.unflatten(treedef, leaves)}

  monkeypatch.setattr(checkpoint, "_restore_best_tree", with_a_nan)
  with pytest.raises(FdioError, match=r"the best/ checkpoint's .* holds \d+ non-finite values"):
    checkpoint.restore_best(tiny_workdir)

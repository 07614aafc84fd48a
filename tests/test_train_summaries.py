"""TensorBoard event files and curves.png of a training run (fdio_jax/train/summaries.py).

Read back with TensorBoard's own loaders; one tiny run is interrupted at its last epoch end and
resumed, so that the resumed invocation logs again steps the first one had logged.
"""

import json

import numpy as np
import pytest
from matplotlib import image
from tensorboard.backend.event_processing import event_accumulator, event_file_loader
from tensorboard.plugins.hparams import plugin_data_pb2
from tensorboard.util import tensor_util
from train_helpers import tiny_config

from fdio_jax.metrics_log import latest_rows, read_metrics
from fdio_jax.train import loop, summaries
from fdio_jax.train.loop import train_and_evaluate

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
TEXT_TAG = "config/text_summary"  # tensorboardX's add_text("config", ...)


class Interrupted(Exception):
  """Stands in for a crash after the last train step, before the epoch end saves a checkpoint."""


@pytest.fixture(scope="module")
def resumed(tmp_path_factory):
  """The tiny preset interrupted at the end of epoch 2, then resumed from step 10.

  The preset: 3 epochs of 4 steps, a row per step, checkpoints every 2 steps; interrupted after
  steps 9-12 were logged and step 10 saved. Returns (config, workdir, [(invocation, epoch,
  curves.png bytes after that epoch's end)]).
  """
  base = tmp_path_factory.mktemp("summaries")
  config, workdir = tiny_config(base / "data"), base / "run"
  real_end_epoch, curves, invocation = loop._end_epoch, [], [0]

  def end_epoch(run, out, epoch_start):
    if invocation[0] == 0 and run.meta["epoch"] == 2:
      raise Interrupted
    # Removed first, so that what is there afterwards was drawn by this epoch's end.
    (workdir / summaries.CURVES_PNG).unlink(missing_ok=True)
    real_end_epoch(run, out, epoch_start)
    curves.append(
      (invocation[0], run.meta["epoch"] - 1, (workdir / summaries.CURVES_PNG).read_bytes())
    )

  with pytest.MonkeyPatch.context() as mp:
    mp.setattr(loop, "_end_epoch", end_epoch)
    mp.setattr(loop, "final_evaluation", lambda *args: None)  # not what these tests are about
    with pytest.raises(Interrupted):
      train_and_evaluate(config, workdir)
    invocation[0] = 1
    train_and_evaluate(config, workdir)
  return config, workdir, curves


def _event_files(workdir):
  return sorted((workdir / summaries.TENSORBOARD_DIR).glob("events.out.tfevents.*"))


def _accumulator(workdir):
  acc = event_accumulator.EventAccumulator(
    str(workdir / summaries.TENSORBOARD_DIR),
    size_guidance={event_accumulator.SCALARS: 0, event_accumulator.TENSORS: 0},
  )
  acc.Reload()
  return acc


def _raw_rows(path):
  """metrics.jsonl's rows as written, a resume's repeated steps included."""
  return [json.loads(line) for line in path.read_text().splitlines() if line]


def test_event_files_hold_metrics_jsonl_scalars_once_per_step(resumed):
  _, workdir, _ = resumed
  rows = _raw_rows(workdir / "metrics.jsonl")
  # The resumed invocation logged steps 11 and 12 again (from the checkpoint of step 10).
  assert [r["step"] for r in rows if r["type"] == "train"] == [*range(1, 13), 11, 12]
  assert [r["epoch"] for r in rows if r["type"] == "epoch"] == [0, 1, 2]
  twice = [r for r in rows if r["type"] == "train" and r["step"] == 12]
  assert twice[0]["windows_per_s"] != twice[1]["windows_per_s"]  # the checks below tell them apart
  history = read_metrics(workdir / "metrics.jsonl")  # what reports read: each step once, the later
  assert [r["step"] for r in history if r["type"] == "train"] == [*range(1, 13)]
  assert history[-2:] == rows[-2:] and twice[1] in history and twice[0] not in history

  expected = {}  # {tag: {step: value}}: the last row of each type at each step wins
  for row in rows:
    for tag, value in summaries.scalar_tags(row).items():
      expected.setdefault(tag, {})[row["step"]] = np.float32(value)
  acc = _accumulator(workdir)
  assert {"train/loss", "train/lr", "grad_norm/model", "val/mse", "epoch/lr"} <= set(expected)
  assert set(acc.Tags()["scalars"]) == set(expected)
  for tag, by_step in expected.items():
    got = [(e.step, e.value) for e in acc.Scalars(tag)]
    assert got == sorted(by_step.items()), tag


def test_each_invocation_writes_its_own_file_closed_on_the_exception(resumed):
  _, workdir, _ = resumed
  first, second = _event_files(workdir)
  events = lambda path: list(event_file_loader.EventFileLoader(str(path)).Load())
  starts = lambda path: [e.step for e in events(path) if e.HasField("session_log")]
  logged = lambda path: [
    e.step for e in events(path) for v in e.summary.value if v.tag == "train/loss"
  ]
  # The interrupted invocation's rows all reached its file (closed on the way out); the resumed
  # one's begins with the mark after which TensorBoard drops what an earlier file logged.
  assert logged(first) == list(range(1, 13)) and starts(first) == [1]
  assert logged(second) == [11, 12] and starts(second) == [11]


def test_the_config_goes_in_once_as_text_and_hyperparameters(resumed):
  config, workdir, _ = resumed
  acc = _accumulator(workdir)
  others = [
    v.tag
    for path in _event_files(workdir)
    for e in event_file_loader.EventFileLoader(str(path)).Load()
    for v in e.summary.value
    if v.tag not in acc.Tags()["scalars"]
  ]
  assert sorted(others) == ["_hparams_/experiment", "_hparams_/session_start_info", TEXT_TAG]

  (text,) = acc.Tensors(TEXT_TAG)
  markdown = tensor_util.make_ndarray(text.tensor_proto).item().decode()
  assert json.loads(markdown) == json.loads(json.dumps(config.to_dict()))

  content = acc.PluginTagToContent("hparams")
  start = plugin_data_pb2.HParamsPluginData.FromString(
    content["_hparams_/session_start_info"]
  ).session_start_info
  flat = summaries.flat_scalars(config.to_dict())
  assert set(start.hparams) == set(flat) and "model.widths" not in flat
  assert start.hparams["model.name"].string_value == "fdio"
  assert start.hparams["optim.lr"].number_value == config.optim.lr
  assert start.hparams["data.rotate"].bool_value is config.data.rotate
  experiment = plugin_data_pb2.HParamsPluginData.FromString(
    content["_hparams_/experiment"]
  ).experiment
  assert [m.name.tag for m in experiment.metric_infos] == list(summaries.HPARAM_METRICS)


def test_curves_png_is_redrawn_at_each_epoch_end(resumed):
  _, _, curves = resumed
  assert [(i, epoch) for i, epoch, _ in curves] == [(0, 0), (0, 1), (1, 2)]
  for _, _, png in curves:
    assert png.startswith(PNG_SIGNATURE) and len(png) > 10_000
  assert len({png for _, _, png in curves}) == 3  # each epoch's figure has one more epoch


def test_curves_png_decodes_to_an_image(resumed):
  _, workdir, _ = resumed
  pixels = image.imread(workdir / summaries.CURVES_PNG)
  assert pixels.ndim == 3 and pixels.shape[0] > pixels.shape[1] > 300  # three panels, one above
  assert pixels.std() > 0


def test_latest_rows_drops_what_a_resume_logged_again():
  rows = [
    {"type": "train", "step": 1, "loss": 1.0},
    {"type": "train", "step": 2, "loss": 2.0},
    {"type": "epoch", "step": 2, "val_mse": 0.5},
    {"type": "train", "step": 3, "loss": 3.0},
    {"type": "train", "step": 4, "loss": 4.0},
    {"type": "train", "step": 3, "loss": 30.0},  # resumed from the checkpoint of step 2
    {"type": "train", "step": 4, "loss": 40.0},
    {"type": "epoch", "step": 4, "val_mse": 0.25},
  ]
  kept = latest_rows(rows)
  assert [(r["type"], r["step"], r.get("loss")) for r in kept] == [
    ("train", 1, 1.0),
    ("train", 2, 2.0),
    ("epoch", 2, None),
    ("train", 3, 30.0),
    ("train", 4, 40.0),
    ("epoch", 4, None),
  ]


def test_scalar_tags_group_the_fields_and_skip_what_is_not_a_number():
  train = {
    "type": "train",
    "step": 7,
    "epoch": 1,
    "loss": 0.5,
    "grad_norm": 2.0,
    "grad_norm_conv_branch": 0.25,
    "traj_ate": 1.5,
    "note": "text",
    "flag": True,
    "missing": None,
    "nested": {"a": 1.0},
  }
  assert summaries.scalar_tags(train) == {
    "train/epoch": 1.0,
    "train/loss": 0.5,
    "grad_norm/model": 2.0,
    "grad_norm/conv_branch": 0.25,
    "traj/ate": 1.5,
  }
  epoch = {"type": "epoch", "step": 8, "epoch": 1, "val_mse": 0.1, "best_val_mse": 0.1, "lr": 1e-3}
  assert summaries.scalar_tags(epoch) == {
    "epoch/epoch": 1.0,
    "val/mse": 0.1,
    "val/best_mse": 0.1,
    "epoch/lr": 1e-3,
  }


def test_unwritable_extras_warn_and_leave_metrics_jsonl_alone(tmp_path, resumed, caplog):
  config, workdir, _ = resumed
  target = tmp_path / "run"
  target.mkdir()
  (target / summaries.TENSORBOARD_DIR).write_text("a file where the folder would go")
  (target / summaries.CURVES_PNG).mkdir()  # a folder where the figure would go
  row = _raw_rows(workdir / "metrics.jsonl")[0]
  out = loop._Log(target, total_steps=12, initial_step=0, config=config.to_dict())
  try:
    out.record(row)
    out.end_epoch()
  finally:
    out.close()
  assert _raw_rows(target / "metrics.jsonl") == [row]
  warnings = [r.getMessage() for r in caplog.records if r.levelname == "WARNING"]
  assert any(w.startswith("no TensorBoard event files for this run") for w in warnings)
  assert any(w.startswith("curves.png not drawn") for w in warnings)

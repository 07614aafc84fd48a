"""Configs: every preset loads, overrides reach every field (the model's own fields too).

Mistakes are one-line errors when the config is built, and older config.json files still read.
"""

import dataclasses
import json
import math
import pathlib

import pytest

from fdio_jax.cli import main as fdio_main
from fdio_jax.config import (
  apply_overrides,
  default_config,
  from_dict,
  load_config,
  read_config,
  save_config,
)
from fdio_jax.data.readers import split_names
from fdio_jax.data.sources import split_role
from fdio_jax.errors import ConfigError
from fdio_jax.train.workdir import check_workdir_config

CONFIGS = pathlib.Path(__file__).resolve().parents[1] / "configs"
RESULTS = pathlib.Path(__file__).resolve().parents[1] / "results"
PRESETS = ("quickstart", "synthetic", "oxiod", "ronin", "ridi", "rnin", "imunet", "tlio")


@pytest.mark.parametrize("name", PRESETS)
def test_preset_loads_and_documents_its_command(name):
  path = CONFIGS / f"{name}.py"
  config = load_config(path)
  assert config.data.format == ("synthetic" if name in ("quickstart", "synthetic") else name)
  source = path.read_text()
  assert f"fdio train --config configs/{name}.py" in source and "Hardware:" in source


@pytest.mark.parametrize(
  "name, fmt",
  [
    ("repro_oxiod", "oxiod"),
    ("repro_synthetic", "synthetic"),
    ("paper_oxiod", "oxiod"),
    ("trajloss_oxiod", "oxiod"),
    ("trajloss_synthetic", "synthetic"),
    ("speed_oxiod", "oxiod"),
  ],
)
def test_reproduction_preset_loads_and_documents_its_command(name, fmt):
  path = CONFIGS / f"{name}.py"
  assert load_config(path).data.format == fmt
  source = path.read_text()
  assert f"fdio train --config configs/{name}.py" in source and "Hardware:" in source


def test_the_speed_arm_is_the_oxiod_protocol_with_its_two_augmentations():
  speed, repro = (load_config(CONFIGS / f"{name}.py") for name in ("speed_oxiod", "repro_oxiod"))
  assert (speed.data.speed_warp, speed.data.acc_gain) == ((0.8, 1.6), (0.5, 1.5))
  assert dataclasses.replace(speed.data, speed_warp=(1.0, 1.0), acc_gain=(1.0, 1.0)) == repro.data
  assert (speed.model, speed.optim, speed.train) == (repro.model, repro.optim, repro.train)


def test_the_cpu_protocol_is_the_same_on_both_datasets():
  oxiod, synthetic = (load_config(CONFIGS / f"repro_{d}.py") for d in ("oxiod", "synthetic"))
  assert oxiod.optim == synthetic.optim and oxiod.train == synthetic.train
  assert (oxiod.optim.lr, oxiod.optim.plateau_factor, oxiod.optim.plateau_patience) == (
    1e-3,
    0.1,
    2,
  )
  assert (oxiod.train.epochs, oxiod.train.batch_size, oxiod.data.stride) == (10, 128, 10)
  paper = load_config(CONFIGS / "paper_oxiod.py")
  assert (paper.optim.lr, paper.optim.min_lr, paper.train.epochs) == (1e-4, 1e-6, 40)


@pytest.mark.parametrize("data", ["oxiod", "synthetic"])
def test_trajectory_presets_fine_tune_the_reproduction_run_on_its_data(data):
  preset = load_config(CONFIGS / f"trajloss_{data}.py")
  repro = load_config(CONFIGS / f"repro_{data}.py")
  assert preset.loss.trajectory_weights == {"ate": 0.02, "rte": 0.1}
  assert (preset.data.segment_windows, preset.data.segment_stride) == (60, 200)
  assert dataclasses.replace(preset.data, segment_windows=0, max_shift=5) == repro.data
  assert preset.model == repro.model
  # Its control arm is the same run without the trajectory terms, on the same segments.
  control = apply_overrides(preset, ["--config.loss.ate=0", "--config.loss.rte=0"])
  assert not control.loss.trajectory_weights and control.data.segment_windows == 60
  # It starts from the reproduction run of that preset, seed 0.
  assert preset.train.init_from == f"runs/repro/{data}/fdio-s0"


def test_overrides_parse_literals_and_reach_every_section():
  config = apply_overrides(
    default_config(),
    [
      "--config.optim.lr=3e-4",
      "--config.train.epochs=2",
      "--config.data.rotate=False",
      "--config.model.name=ronin_resnet18",
      "--config.data.root=some/dir",
      "--config.model.fc_dim=256",
      "--config.optim.grad_clip=1",
      "--config.train.max_steps_per_epoch=None",
      "--config.eval.placement=ronin",
    ],
  )
  assert config.optim.lr == 3e-4 and config.train.epochs == 2 and config.data.rotate is False
  assert config.model.name == "ronin_resnet18" and config.data.root == "some/dir"
  assert config.model.fc_dim == 256 and config.model.dropout == 0.5  # ResNet's default
  assert config.optim.grad_clip == 1.0 and isinstance(config.optim.grad_clip, float)
  assert config.train.max_steps_per_epoch is None and config.eval.placement == "ronin"


def test_model_fields_are_typed_and_a_new_name_keeps_the_changed_ones():
  quickstart = load_config(CONFIGS / "quickstart.py")
  assert quickstart.model.widths == (16, 32, 64, 128)
  # Switching model keeps what the preset changed (widths) and takes the new model's defaults.
  ablation = apply_overrides(quickstart, ["--config.model.name=fdio_mamba_only"])
  assert (ablation.model.name, ablation.model.branches) == ("fdio_mamba_only", "mamba_only")
  assert ablation.model.widths == (16, 32, 64, 128)
  # The name applies first wherever it stands; a list becomes the declared tuple.
  config = apply_overrides(
    default_config(), ["--config.model.widths=[8, 8, 16, 16]", "--config.model.name=fdio_conv_only"]
  )
  assert config.model.widths == (8, 8, 16, 16) and config.model.branches == "conv_only"
  with pytest.raises(
    ConfigError, match=r"model 'ronin_resnet18' has no config field\(s\) \['widths'\]"
  ):
    apply_overrides(load_config(CONFIGS / "quickstart.py"), ["--config.model.name=ronin_resnet18"])


@pytest.mark.parametrize(
  "arg,message",
  [
    ("--config.optim.learning_rate=1", "has no field 'learning_rate'"),
    ("--config.optimizer.lr=1", "no section 'optimizer'"),
    ("--config.train.epochs=many", "expected int"),
    ("--config.train.epochs=1.5", "expected int"),
    ("--config.train.epochs=0", "'train.epochs': must be >= 1"),
    ("--config.optim.plateau_factor=1.5", "'optim.plateau_factor': must be in"),
    ("--config.eval.placement=start", r"'eval.placement': expected one of \['centre', 'ronin'\]"),
    ("--config.data.orientation=vicon", "'data.orientation': expected one of"),
    ("--config.model.name=fdio2", "unknown model 'fdio2'"),
    ("--config.model.mixer_norm=batch", r"'model.mixer_norm': expected one of \['layer', 'none'\]"),
    ("--config.model.widths=(8, 8)", "'model.widths': .* must be non-empty and of one length"),
    ("--config.model.widths=(8, 8.5, 8, 8)", r"'model.widths\[1\]': expected int"),
    ("--config.model.dropout=1.5", "'model.dropout': must be in"),
    ("--config.model.depth=2", r"model 'fdio' has no config field\(s\) \['depth'\]"),
    ("--config.model.options.widths=(8, 8, 8, 8)", "set directly, as --config.model.widths="),
    ("--config.data.window=100", "'data.window' is retired: use model.window"),
    ("--config.train.eval_batch_size=64", "eval.batch_size serves both"),
    ("--epochs=3", "unrecognised argument"),
    # The values issue 13 found accepted at config time, or failing later inside training.
    ("--config.train.batch_size=0", "'train.batch_size': must be >= 1"),
    ("--config.train.batch_size=-8", "'train.batch_size': must be >= 1"),
    ("--config.train.log_every=0", "'train.log_every': must be >= 1"),
    ("--config.train.checkpoint_every=0", "'train.checkpoint_every': must be >= 1"),
    ("--config.train.epochs=-1", "'train.epochs': must be >= 1"),
    ("--config.eval.batch_size=0", "'eval.batch_size': must be 1 to 65536"),
    ("--config.optim.lr=-1", "'optim.lr': must be > 0"),
    ("--config.model.window=0", "'model.window': must be >= 1"),
    ("--config.data.stride=0", "'data.stride': must be >= 1"),
    ("--config.eval.placement=bogus", "'eval.placement': expected one of"),
    ("--config.data.format=nosuch", "'data.format': expected one of"),
  ],
)
def test_bad_overrides_are_clear_errors(arg, message):
  with pytest.raises(ConfigError, match=message):
    apply_overrides(default_config(), [arg])


def test_a_bad_model_option_is_one_line_before_any_work(tmp_path, capsys):
  code = fdio_main(
    [
      "train",
      "--config",
      str(CONFIGS / "quickstart.py"),
      "--workdir",
      str(tmp_path / "run"),
      "--config.model.se_reduction=0",
    ]
  )
  err = capsys.readouterr().err
  assert code == 2 and err.count("\n") == 1 and "'model.se_reduction': must be >= 1" in err
  assert not (tmp_path / "run").exists()


def test_a_preset_is_checked_when_it_loads(tmp_path):
  (tmp_path / "bad.py").write_text(
    "from fdio_jax.config import default_config\n\n"
    "def get_config():\n  config = default_config()\n  config.train.batch_size = -4\n"
    "  return config\n"
  )
  with pytest.raises(ConfigError, match="'train.batch_size': must be >= 1"):
    load_config(tmp_path / "bad.py")


def test_config_json_of_older_versions_reads_and_resumes(tmp_path):
  # A committed run's config.json, written before the model section was typed: a model "options"
  # block, data.window and train.eval_batch_size.
  old = json.loads((RESULTS / "oxiod" / "fdio-s0" / "config.json").read_text())
  assert "options" in old["model"] and "window" in old["data"]
  config = from_dict(old)
  assert (config.model.name, config.model.window, config.model.widths) == (
    "fdio",
    200,
    (64, 128, 256, 512),
  )
  assert config.optim.lr == old["optim"]["lr"] and config.data.root == old["data"]["root"]
  # Resuming an old workdir with the config it was started with is not refused.
  (tmp_path / "config.json").write_text(json.dumps(old))
  check_workdir_config(config, tmp_path)
  with pytest.raises(ConfigError, match="optim.lr"):
    check_workdir_config(apply_overrides(from_dict(old), ["--config.optim.lr=0.5"]), tmp_path)


def test_resolved_config_round_trips_through_json(tmp_path):
  config = load_config(CONFIGS / "quickstart.py")
  save_config(config, tmp_path / "config.json")
  assert read_config(tmp_path / "config.json") == config
  assert from_dict(config.to_dict()) == config


def test_missing_preset_is_a_clear_error(tmp_path):
  with pytest.raises(ConfigError, match="no such file"):
    load_config(tmp_path / "nope.py")
  (tmp_path / "bad.py").write_text("x = 1\n")
  with pytest.raises(ConfigError, match="defines no get_config"):
    load_config(tmp_path / "bad.py")


@pytest.mark.parametrize(
  ("source", "message"),
  [
    ("config.train.epoch = 4", "line 5: TrainConfig has no field 'epoch'; did you mean 'epochs'?"),
    ("config.trian = None", "line 5: ExperimentConfig has no field 'trian'; did you mean 'train'?"),
    ("config.data.zzz = 1", "line 5: DataConfig has no field 'zzz' (fields: format, root, "),
    ("config.train.seed = 1 +", "line 5: SyntaxError: invalid syntax"),
    ("  config.train.seed = 1", "line 5: IndentationError: unexpected indent"),
    ("import no_such_module", "line 5: ModuleNotFoundError: No module named 'no_such_module'"),
    ("raise RuntimeError('half written')", "line 5: RuntimeError: half written"),
    ("x = 1\0", "SyntaxError: source code string cannot contain null bytes"),
  ],
  ids=[
    "field-typo",
    "section-typo",
    "unknown-field",
    "syntax",
    "indent",
    "import",
    "raises",
    "nul",
  ],
)
def test_a_preset_that_fails_is_named_with_its_line(tmp_path, source, message):
  path = tmp_path / "bad.py"
  path.write_text(
    "from fdio_jax.config import default_config\n\ndef get_config():\n"
    f"  config = default_config()\n  {source}\n  return config\n"
  )
  with pytest.raises(ConfigError) as raised:
    load_config(path)
  assert str(raised.value).startswith(f"--config {path}: ") and message in str(raised.value)


def test_a_preset_get_config_with_arguments_or_not_python_is_refused(tmp_path):
  (tmp_path / "args.py").write_text("def get_config(x):\n  return x\n")
  with pytest.raises(ConfigError, match=r"get_config\(\) must take no arguments"):
    load_config(tmp_path / "args.py")
  (tmp_path / "config.json").write_text("{}")
  with pytest.raises(ConfigError, match=r"a preset is a Python file \(\.py\)"):
    load_config(tmp_path / "config.json")


@pytest.mark.parametrize(
  "content",
  [b"\xff\xfe not utf-8", b"{not json", b"[1, 2]", b'{"train": 3}'],
  ids=["not-utf8", "not-json", "list", "section-a-number"],
)
def test_an_unreadable_resolved_config_is_a_named_error(tmp_path, content):
  path = tmp_path / "config.json"
  path.write_bytes(content)
  with pytest.raises(ConfigError, match="config.json: cannot read the resolved config"):
    read_config(path)


def test_tlio_preset_has_tlio_augmentations():
  data = load_config(CONFIGS / "tlio.py").data
  # TLIO's ranges: accelerometer bias 0.2 m/s^2, gyro bias 0.05 rad/s (a quarter), tilt 5 deg.
  assert data.bias_noise == 0.2 and data.rotate
  assert data.gravity_tilt_noise == pytest.approx(math.radians(5.0))


def test_ronin_preset_reports_seen_and_unseen_subjects_apart():
  config = load_config(CONFIGS / "ronin.py")
  assert config.eval.test_subsets == ("test_seen", "test_unseen")
  root = pathlib.Path("unused")  # packaged lists: no data needed
  seen, unseen, test, train = (
    split_names(root, "ronin", s) for s in ("test_seen", "test_unseen", "test", "train")
  )
  assert (len(seen), len(unseen)) == (32, 32) and seen + unseen == test
  subject = lambda name: name.split("_")[0]
  assert {subject(n) for n in seen} <= {subject(n) for n in train}
  assert not {subject(n) for n in unseen} & {subject(n) for n in train}
  (dataset,) = config.data.datasets()
  assert split_role(config, dataset, "test_seen") == split_role(config, dataset, "test_unseen")
  assert split_role(config, dataset, "test_seen") == "test"


def test_a_dataset_read_from_another_root_stays_the_run_own():
  from fdio_jax.data.sources import dataset_of, report_label

  config = default_config()
  config.data.format, config.data.root = "oxiod", "a"
  moved = dataset_of(config, root="elsewhere")
  assert moved.root == "elsewhere" and split_role(config, moved, "val") == "selection"
  assert report_label(config, moved, "val") == "val"
  other = dataset_of(config, fmt="advio", root="b")
  assert split_role(config, other, "val") == "other" and split_role(config, other, "test") == "test"
  assert report_label(config, other, "test") == "advio-test"


@pytest.mark.parametrize(
  "override, message",
  [
    ("--config.train.seed=-1", "'train.seed': must be 0 to 2\\*\\*32 - 1"),
    ("--config.train.seed=18446744073709551616", "'train.seed': must be 0 to 2\\*\\*32 - 1"),
    ("--config.model.in_channels=7", "'model.in_channels': must be 6: the data's windows hold"),
    ("--config.model.out_dim=3", "'model.out_dim': must be 2: the targets are horizontal"),
    ("--config.distributed.join_timeout_s=0", "'distributed.join_timeout_s': must be >= 1"),
    ("--config.distributed.process_id=-1", "'distributed.process_id': must be >= 0"),
    ("--config.eval.batch_size=100000000", "'eval.batch_size': must be 1 to 65536"),
    ("--config.eval.rte_seconds=1e999", "'eval.rte_seconds': must be a finite number of s > 0"),
  ],
)
def test_values_that_would_fail_later_are_refused_when_the_config_is_built(override, message):
  with pytest.raises(ConfigError, match=message):
    apply_overrides(default_config(), [override])

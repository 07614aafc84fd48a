"""Configs: every preset loads, overrides reach every field, mistakes are clear errors."""

import pathlib

import pytest

from fdio_jax.errors import ConfigError
from fdio_jax.train.config import (apply_overrides, default_config, from_dict, load_config,
                                   read_config, save_config)

CONFIGS = pathlib.Path(__file__).resolve().parents[1] / "configs"
PRESETS = ("quickstart", "synthetic", "oxiod", "ronin", "ridi", "rnin", "imunet", "tlio")


@pytest.mark.parametrize("name", PRESETS)
def test_preset_loads_and_documents_its_command(name):
  path = CONFIGS / f"{name}.py"
  config = load_config(path)
  assert config.data.format == ("synthetic" if name in ("quickstart", "synthetic") else name)
  source = path.read_text()
  assert f"fdio train --config configs/{name}.py" in source and "Hardware:" in source


@pytest.mark.parametrize("name, fmt", [("repro_oxiod", "oxiod"), ("repro_synthetic", "synthetic"),
                                       ("paper_oxiod", "oxiod")])
def test_reproduction_preset_loads_and_documents_its_command(name, fmt):
  path = CONFIGS / f"{name}.py"
  assert load_config(path).data.format == fmt
  source = path.read_text()
  assert f"fdio train --config configs/{name}.py" in source and "Hardware:" in source


def test_the_cpu_protocol_is_the_same_on_both_datasets():
  oxiod, synthetic = (load_config(CONFIGS / f"repro_{d}.py") for d in ("oxiod", "synthetic"))
  assert oxiod.optim == synthetic.optim and oxiod.train == synthetic.train
  assert (oxiod.optim.lr, oxiod.optim.plateau_factor, oxiod.optim.plateau_patience) == (1e-3, 0.1, 2)
  assert (oxiod.train.epochs, oxiod.train.batch_size, oxiod.data.stride) == (10, 128, 10)
  paper = load_config(CONFIGS / "paper_oxiod.py")
  assert (paper.optim.lr, paper.optim.min_lr, paper.train.epochs) == (1e-4, 1e-6, 40)


def test_overrides_parse_literals_and_reach_every_section():
  config = apply_overrides(default_config(), [
      "--config.optim.lr=3e-4", "--config.train.epochs=2", "--config.data.rotate=False",
      "--config.model.name=ronin_resnet18", "--config.data.root=some/dir",
      "--config.model.options.widths=(8, 8, 16, 16)", "--config.optim.grad_clip=1",
      "--config.train.max_steps_per_epoch=None"])
  assert config.optim.lr == 3e-4 and config.train.epochs == 2 and config.data.rotate is False
  assert config.model.name == "ronin_resnet18" and config.data.root == "some/dir"
  assert config.model.options == {"widths": (8, 8, 16, 16)}
  assert config.optim.grad_clip == 1.0 and isinstance(config.optim.grad_clip, float)
  assert config.train.max_steps_per_epoch is None


@pytest.mark.parametrize("arg,message", [
    ("--config.optim.learning_rate=1", "has no field 'learning_rate'"),
    ("--config.optimizer.lr=1", "no section 'optimizer'"),
    ("--config.train.epochs=many", "expected int"),
    ("--config.train.epochs=1.5", "expected int"),
    ("--epochs=3", "unrecognised argument"),
])
def test_bad_overrides_are_clear_errors(arg, message):
  with pytest.raises(ConfigError, match=message):
    apply_overrides(default_config(), [arg])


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

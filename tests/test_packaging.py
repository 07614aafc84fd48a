"""What an installed package carries.

Every subpackage, the presets (found by name from anywhere), py.typed, and a `fdio train --help`
that lists every config field.
"""

import dataclasses
import importlib
import pathlib
import sys
import tomllib

import pytest
import yaml

from fdio_jax.cli import main as fdio_main
from fdio_jax.config import default_config, describe_fields, load_config, preset_names
from fdio_jax.errors import ConfigError

REPO = pathlib.Path(__file__).resolve().parents[1]


def test_every_folder_of_the_package_is_listed_and_the_presets_are_configs():
  tool = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
  tree = {
    ".".join(d.relative_to(REPO).parts)
    for d in [REPO / "fdio_jax", *(REPO / "fdio_jax").rglob("*")]
    if d.is_dir() and d.name != "__pycache__"
  }
  assert set(tool["packages"]) == tree | {"fdio_jax.presets"}
  assert tool["package-dir"] == {"fdio_jax.presets": "configs"}
  assert "py.typed" in tool["package-data"]["fdio_jax"]
  assert (REPO / "fdio_jax" / "py.typed").is_file()


def test_presets_are_found_by_name_from_any_folder(tmp_path, monkeypatch):
  files = sorted(p.stem for p in (REPO / "configs").glob("*.py") if p.stem != "__init__")
  assert preset_names() == files
  monkeypatch.chdir(tmp_path)  # no configs/ here: the name resolves to the installed preset
  for name in ("quickstart", "repro_synthetic"):  # the second loads another preset beside it
    assert load_config(name) == load_config(REPO / "configs" / f"{name}.py")


@pytest.mark.parametrize(
  "arg, message",
  [
    ("no_such_preset", "no preset of that name (presets: imunet, mix_oxiod_advio, oxiod, "),
    ("configs/no_such.py", "configs/no_such.py: no such file"),
  ],
)
def test_unknown_preset_is_a_one_line_error(arg, message):
  with pytest.raises(ConfigError, match=message.replace("(", r"\(")):
    load_config(arg)


def test_train_help_lists_every_field_with_its_type_and_default(capsys):
  with pytest.raises(SystemExit) as done:
    fdio_main(["train", "--help"])
  assert done.value.code == 0
  out = capsys.readouterr().out
  config = default_config()
  for section in dataclasses.fields(config):
    for f in dataclasses.fields(getattr(config, section.name)):
      assert f"--config.{section.name}.{f.name}  " in out
  assert "--config.optim.lr  float = 0.0001" in out
  assert "--config.eval.placement  'centre' | 'ronin' = 'centre'" in out
  assert "--config.model.widths  tuple[int, ...] = (64, 128, 256, 512)" in out
  assert ", ".join(preset_names()) in out
  assert describe_fields() in out


def test_citation_file_names_the_paper_and_this_release():
  cff = yaml.safe_load((REPO / "CITATION.cff").read_text())
  project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
  # The fields CFF 1.2.0 requires, and the release they describe.
  assert {"cff-version", "message", "title", "authors"} <= set(cff)
  assert cff["cff-version"] == "1.2.0"
  assert (cff["version"], cff["license"]) == (project["version"], project["license"])
  paper = cff["preferred-citation"]
  assert paper["title"].startswith("MambaIO") and paper["authors"][0]["family-names"] == "Zhang"
  assert paper["identifiers"][0]["value"] == "arXiv:2511.15645"


def test_the_old_config_module_is_a_deprecated_alias():
  sys.modules.pop("fdio_jax.train.config", None)
  with pytest.warns(DeprecationWarning, match="import from fdio_jax.config"):
    old = importlib.import_module("fdio_jax.train.config")
  assert old.default_config is default_config and old.load_config is load_config
  assert set(old.__all__) >= {"DataSource", "ExperimentConfig", "read_config"}

"""The package's layer order holds (fdio_jax/__init__.py).

Each layer imports only those below it, and every import outside `cli/` sits at the top of its
module (lazy imports only for optional dependencies). Read from the source with `ast`, so a new
module is checked without listing it.
"""

import ast
import pathlib

import pytest

PACKAGE = pathlib.Path(__file__).resolve().parents[1] / "fdio_jax"
# Bottom up; the helper modules below every layer import none of the layers.
LAYERS = (
  "ops",
  "models",
  "data",
  "filter",
  "eval",
  "config",
  "inference",
  "train",
  "studies",
  "cli",
)
HELPERS = ("errors", "array_types", "choices", "config_fields", "metrics_log")
# Imported inside functions on purpose: optional dependencies, absent from a plain install.
OPTIONAL = ("torch", "beartype")
MODULES = sorted(PACKAGE.rglob("*.py"))


def _rank(module_path: pathlib.Path) -> int:
  top = module_path.relative_to(PACKAGE).parts[0].removesuffix(".py")
  if top in HELPERS:
    return -1
  return LAYERS.index(top) if top in LAYERS else len(LAYERS)  # __init__ / __main__: the top


def _target_rank(name: str) -> int | None:
  parts = name.split(".")
  if parts[0] != "fdio_jax" or len(parts) == 1:
    return None
  return -1 if parts[1] in HELPERS else LAYERS.index(parts[1])


def _imports(tree: ast.AST):
  """(node, imported module name, at module level?) for every import in `tree`."""
  top_level = {id(node) for node in tree.body}
  for node in ast.walk(tree):
    if isinstance(node, ast.Import):
      names = [alias.name for alias in node.names]
    elif isinstance(node, ast.ImportFrom) and node.level == 0:
      names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
      names = names[:1] if node.module != "fdio_jax" else names[1:]
    else:
      continue
    for name in names:
      yield node, name, id(node) in top_level


def test_the_layers_are_the_packages():
  present = {p.name for p in PACKAGE.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
  # Every layer is a subpackage but the experiment config, one module (config.py).
  assert present | {"config"} == set(LAYERS) and (PACKAGE / "config.py").is_file()


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_go_down_the_layers_and_sit_at_the_top(path):
  tree = ast.parse(path.read_text())
  rank = _rank(path)
  for node, name, top_level in _imports(tree):
    target = _target_rank(name)
    if target is not None:
      assert target <= rank, f"{path.name}:{node.lineno} imports {name} from a layer above"
    if not top_level and _rank(path) != LAYERS.index("cli"):
      assert name.split(".")[0] in OPTIONAL, f"{path.name}:{node.lineno} imports {name} lazily"

"""The API reference (docs/, mkdocstrings `:::` blocks) covers every name of every public `__all__`.

Static: the package's modules are parsed with `ast` (nothing imported, nothing compiled) and the
reference's `:::` identifiers and their options are read from the markdown, so no docs build runs
here; `mkdocs build --strict` (.ci/run) renders them. A name is covered by a block of its own
(`::: fdio_jax.eval.ate`) or by its module's block, which renders every name of the module's
`__all__` unless its `members` option lists others. A name the module imports from outside the
package (jaxtyping's `Float` in `fdio_jax.array_types`) renders only if that package is loaded
for the block (`preload_modules`), which is checked too.
"""

from __future__ import annotations

import ast
import pathlib
import re

import pytest
import yaml

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "fdio_jax"
DOCS = ROOT / "docs"

_BLOCK = re.compile(r"^:::\s+(\S+)\s*$")


def public_modules(package: pathlib.Path = PACKAGE) -> dict[str, ast.Module]:
  """Every public module of the package (no path part starting with "_" but `__init__`)."""
  modules = {}
  for path in sorted(package.rglob("*.py")):
    parts = path.relative_to(package.parent).with_suffix("").parts
    if parts[-1] == "__init__":
      parts = parts[:-1]
    if any(part.startswith("_") for part in parts):
      continue
    modules[".".join(parts)] = ast.parse(path.read_text(encoding="utf-8"))
  return modules


def exported_names(tree: ast.Module) -> list[str] | None:
  """The module's literal `__all__`, or None where it has none."""
  for node in tree.body:
    targets = node.targets if isinstance(node, ast.Assign) else []
    if isinstance(node, ast.AnnAssign):
      targets = [node.target]
    if any(isinstance(t, ast.Name) and t.id == "__all__" for t in targets):
      return list(ast.literal_eval(node.value))
  return None


def external_imports(tree: ast.Module, package: str = "fdio_jax") -> dict[str, str]:
  """name -> the top-level package it is imported from, for imports from outside `package`."""
  out = {}
  for node in tree.body:
    if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
      top = node.module.split(".")[0]
      if top != package:
        for alias in node.names:
          out[alias.asname or alias.name] = top
  return out


def reference_blocks(pages: dict[str, str]) -> dict[str, dict]:
  """identifier -> the options of its `:::` block, over every page's text."""
  blocks = {}
  for text in pages.values():
    lines = text.splitlines()
    for i, line in enumerate(lines):
      match = _BLOCK.match(line)
      if not match:
        continue
      body = []
      for following in lines[i + 1 :]:
        if following.strip() and not following.startswith("    "):
          break
        body.append(following[4:])
      parsed = yaml.safe_load("\n".join(body)) or {}
      blocks[match.group(1)] = dict(parsed.get("options") or {})
  return blocks


def global_options(mkdocs_yml: pathlib.Path = ROOT / "mkdocs.yml") -> dict:
  config = yaml.safe_load(mkdocs_yml.read_text(encoding="utf-8"))
  for plugin in config.get("plugins", []):
    if isinstance(plugin, dict) and "mkdocstrings" in plugin:
      handler = plugin["mkdocstrings"]["handlers"]["python"]
      return dict(handler.get("options") or {})
  raise AssertionError("mkdocs.yml has no mkdocstrings python handler")


def missing_from_reference(
  modules: dict[str, ast.Module], blocks: dict[str, dict], defaults: dict
) -> list[str]:
  """Every `module.name` of a public `__all__` the reference does not render, with the reason."""
  missing = []
  for module, tree in modules.items():
    names = exported_names(tree)
    if names is None:
      continue
    external = external_imports(tree)
    for name in names:
      own = blocks.get(f"{module}.{name}")
      options = own
      if own is None and module in blocks:
        options = {**defaults, **blocks[module]}
        members = options.get("members", True)
        if members is False or (isinstance(members, list) and name not in members):
          options = None
      if options is None:
        missing.append(f"{module}.{name}: no ::: block renders it")
        continue
      if name in external:
        preload = {**defaults, **options}.get("preload_modules") or []
        if external[name] not in preload:
          missing.append(
            f"{module}.{name}: imported from {external[name]}, which its block does not "
            "preload (preload_modules), so it would not render"
          )
  return missing


def docs_pages() -> dict[str, str]:
  return {
    str(path.relative_to(DOCS)): path.read_text(encoding="utf-8") for path in DOCS.rglob("*.md")
  }


def test_every_public_name_is_in_the_reference():
  modules = public_modules()
  with_all = [m for m, tree in modules.items() if exported_names(tree) is not None]
  # The package's public API: the subpackages that declare one, and the shape legend.
  assert {"fdio_jax.data", "fdio_jax.eval", "fdio_jax.train", "fdio_jax.array_types"} <= set(
    with_all
  )
  missing = missing_from_reference(modules, reference_blocks(docs_pages()), global_options())
  assert not missing, "names of a public __all__ missing from docs/api:\n" + "\n".join(missing)


def test_every_reference_block_names_a_module_of_the_package():
  modules = public_modules()
  for identifier in reference_blocks(docs_pages()):
    module = identifier
    while module not in modules and "." in module:
      module = module.rsplit(".", 1)[0]
    assert module in modules, f"::: {identifier} names nothing in fdio_jax"


def _fake_package(tmp_path: pathlib.Path) -> dict[str, ast.Module]:
  package = tmp_path / "fdio_jax"
  (package / "sub").mkdir(parents=True)
  (package / "_private").mkdir()
  (package / "__init__.py").write_text("")
  (package / "sub" / "__init__.py").write_text(
    "from jaxtyping import Float\nfrom fdio_jax.sub.core import f, g\n"
    "__all__ = ['Float', 'f', 'g']\n"
  )
  (package / "sub" / "core.py").write_text("def f(): ...\ndef g(): ...\n")
  (package / "_private" / "__init__.py").write_text("__all__ = ['hidden']\n")
  return public_modules(package)


def test_the_check_catches_a_missing_name(tmp_path):
  modules = _fake_package(tmp_path)
  assert set(modules) == {"fdio_jax", "fdio_jax.sub", "fdio_jax.sub.core"}
  complete = "::: fdio_jax.sub\n    options:\n      preload_modules: [jaxtyping]\n"
  assert missing_from_reference(modules, reference_blocks({"a.md": complete}), {}) == []
  # A members list that leaves g out, one name documented alone, no preload for jaxtyping.
  partial = (
    "# Sub\n\n::: fdio_jax.sub\n    options:\n      members: [f, Float]\n\n"
    "text\n\n::: fdio_jax.sub.Float\n"
  )
  missing = missing_from_reference(modules, reference_blocks({"a.md": partial}), {})
  assert missing == [
    "fdio_jax.sub.Float: imported from jaxtyping, which its block does not preload "
    "(preload_modules), so it would not render",
    "fdio_jax.sub.g: no ::: block renders it",
  ]
  # The handler's global options count: a global preload covers the block.
  missing = missing_from_reference(
    modules, reference_blocks({"a.md": "::: fdio_jax.sub\n"}), {"preload_modules": ["jaxtyping"]}
  )
  assert missing == []
  assert missing_from_reference(modules, {}, {}) == [
    f"fdio_jax.sub.{name}: no ::: block renders it" for name in ("Float", "f", "g")
  ]


@pytest.mark.parametrize("members", ["false", "[]"])
def test_a_block_without_members_covers_nothing(tmp_path, members):
  modules = _fake_package(tmp_path)
  text = f"::: fdio_jax.sub\n    options:\n      members: {members}\n"
  assert len(missing_from_reference(modules, reference_blocks({"a.md": text}), {})) == 3

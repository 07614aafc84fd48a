"""mkdocs hook: the docstring examples of the public API run during the build.

Every name in the public packages' ``__all__`` (the names the API reference documents) is searched
for ``>>>`` examples with `doctest`, and each is run from the repository's root (an example may
read `weights/`); a failing example fails the build, so an example a reader copies is one that
works. The entry points a newcomer meets first must have one (`REQUIRED`).
"""

from __future__ import annotations

import doctest
import importlib
import io
import os

from mkdocs.exceptions import PluginError

PACKAGES = (
  "fdio_jax.ops",
  "fdio_jax.models",
  "fdio_jax.config",
  "fdio_jax.data",
  "fdio_jax.eval",
  "fdio_jax.train",
  "fdio_jax.inference",
)
REQUIRED = (
  "fdio_jax.models.build_model",
  "fdio_jax.eval.evaluate_sequences",
  "fdio_jax.inference.load_weights",
)


def _examples() -> dict[str, doctest.DocTest]:
  """{public dotted name: its docstring's examples}, for the names that have any."""
  finder = doctest.DocTestFinder(recurse=False)
  found = {}
  for package in PACKAGES:
    module = importlib.import_module(package)
    for name in module.__all__:
      dotted, obj = f"{package}.{name}", getattr(module, name)
      if not getattr(obj, "__module__", "").startswith("fdio_jax"):
        continue  # a constant: its docstring is its type's (int's examples are not ours)
      for test in finder.find(obj, dotted, globs={}):
        if test.examples:
          found[dotted] = test
  return found


def on_pre_build(config) -> None:
  found = _examples()
  missing = [name for name in REQUIRED if name not in found]
  if missing:
    raise PluginError(f"docstring examples missing for: {', '.join(missing)}")
  runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
  report = io.StringIO()
  here = os.getcwd()
  os.chdir(os.path.dirname(os.path.abspath(config.config_file_path)))
  try:
    for test in found.values():
      runner.run(test, out=report.write)
  finally:
    os.chdir(here)
  failed, tried = runner.summarize(verbose=False)
  if failed:
    raise PluginError(f"{failed} of {tried} docstring examples failed:\n{report.getvalue()}")

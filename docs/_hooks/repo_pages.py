"""mkdocs hook: the repository's own pages (README.md, the study pages) built into the site.

The study pages live beside their runs (`results/<study>/README.md`, `benchmarks/README.md`) and
the README at the root, outside `docs/`, with links written for the repository (relative to the
file, as GitHub resolves them). This hook puts them into the site at their repository paths: a
file outside `docs/` keeps its path (`results/oxiod/README.md`, whose page is `results/oxiod/`),
a file of `docs/` loses the prefix (`docs/evaluation.md` is `evaluation.md`), and `README.md` at
the root is the home page.

Which files: every page the nav names that is not in `docs/`, and then, transitively, every file
of the repository a site page links to (a study page's figures, the tables `fdio compare` wrote, a
model card), the pages among them outside the nav. A link is rewritten from the repository's
layout to the site's only where its target is a site file; any other relative link stays as
written, so `mkdocs build --strict` fails on a link to a file that does not exist, exactly as for a
page of `docs/`.
"""

from __future__ import annotations

import os
import posixpath
import re

from mkdocs.structure.files import File, Files, InclusionLevel

# [text](target), ![alt](target), [text](target "title"); an <img src="target"> too.
_LINK = re.compile(r"(\]\()([^)\s]+)((?:\s+\"[^\"]*\")?\))")
_SRC = re.compile(r"(<img\s[^>]*src=\")([^\"]+)(\")")
_FENCE = re.compile(r"^(```|~~~).*?^\1", re.M | re.S)


def _repo(config) -> str:
  return os.path.dirname(os.path.abspath(config.config_file_path))


def _docs_prefix(config) -> str:
  return os.path.relpath(config.docs_dir, _repo(config)).replace(os.sep, "/") + "/"


def _site_uri(repo_path: str, config) -> str:
  prefix = _docs_prefix(config)
  return repo_path[len(prefix) :] if repo_path.startswith(prefix) else repo_path


def _repo_path(file: File, config) -> str:
  return os.path.relpath(file.abs_src_path, _repo(config)).replace(os.sep, "/")


def _targets(markdown: str):
  """The relative link targets of a page (outside fenced code), without their anchors."""
  text = _FENCE.sub("", markdown)
  for pattern in (_LINK, _SRC):
    for match in pattern.finditer(text):
      target = match.group(2)
      if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith(("/", "#")):
        continue
      yield target.split("#", 1)[0]


def _nav_paths(nav):
  if isinstance(nav, str):
    yield nav
  elif isinstance(nav, list):
    for item in nav:
      yield from _nav_paths(item)
  elif isinstance(nav, dict):
    for value in nav.values():
      yield from _nav_paths(value)


def on_files(files: Files, config) -> Files:
  repo = _repo(config)
  in_nav = {p for p in _nav_paths(config.nav or []) if files.get_file_from_path(p) is None}
  pending = [*in_nav, "README.md"]
  pending += [_repo_path(f, config) for f in files.documentation_pages()]
  seen = set()
  while pending:
    repo_path = posixpath.normpath(pending.pop())
    if repo_path in seen or repo_path.startswith("../"):
      continue
    seen.add(repo_path)
    absolute = os.path.join(repo, repo_path)
    if not os.path.isfile(absolute):
      continue
    uri = _site_uri(repo_path, config)
    if files.get_file_from_path(uri) is None:
      # A file reached by a link only (a model card, a table a study links) is a page of the
      # site but, deliberately, not of the nav.
      inclusion = InclusionLevel.UNDEFINED if uri in in_nav else InclusionLevel.NOT_IN_NAV
      files.append(File(uri, repo, config.site_dir, config.use_directory_urls, inclusion=inclusion))
    if repo_path.endswith(".md"):
      with open(absolute, encoding="utf-8") as f:
        here = posixpath.dirname(repo_path)
        pending += [posixpath.join(here, t) for t in _targets(f.read()) if t]
  return files


def on_page_markdown(markdown: str, page, config, files: Files) -> str:
  page_repo = _repo_path(page.file, config)
  here = posixpath.dirname(page_repo)
  page_dir = posixpath.dirname(page.file.src_uri)

  def rewrite(match: re.Match) -> str:
    target = match.group(2)
    if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith(("/", "#")):
      return match.group(0)
    path, hash_, anchor = target.partition("#")
    if not path:
      return match.group(0)
    uri = _site_uri(posixpath.normpath(posixpath.join(here, path)), config)
    if files.get_file_from_path(uri) is None:
      return match.group(0)
    relative = posixpath.relpath(uri, page_dir or ".")
    return match.group(1) + relative + hash_ + anchor + match.group(3)

  return _SRC.sub(rewrite, _LINK.sub(rewrite, markdown))

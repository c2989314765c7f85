"""The documentation's links: every relative link in README.md, docs/ and results/ names a
file (or directory) that is committed, not one that exists only in a working tree (results/ is
ignored but for what is added with `git add -f`)."""

import pathlib
import re
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def _tracked() -> set[str]:
  try:
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
  except (OSError, subprocess.CalledProcessError):
    pytest.skip("not a git checkout")
  files = set(out.splitlines())
  dirs = {
    str(pathlib.PurePosixPath(f).parents[i]) for f in files for i in range(len(pathlib.PurePosixPath(f).parts) - 1)
  }
  return files | dirs


def _docs() -> list[pathlib.Path]:
  return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "results").glob("**/README.md"))]


def test_every_relative_link_names_a_committed_path():
  tracked = _tracked()
  missing = []
  for doc in _docs():
    if str(doc.relative_to(ROOT)) not in tracked:
      continue  # an uncommitted README (a run in progress) is not documentation yet
    for target in LINK.findall(doc.read_text()):
      if re.match(r"[a-z]+:", target) or target.startswith("#"):
        continue  # a URL or an anchor in the same page
      path = (doc.parent / target.split("#")[0]).resolve()
      rel = str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else None
      if rel not in tracked:
        missing.append(f"{doc.relative_to(ROOT)}: {target}")
  assert not missing, "links to paths that are not committed:\n" + "\n".join(missing)

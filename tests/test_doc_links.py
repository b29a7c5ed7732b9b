"""Every relative link in README.md, docs/*.md and the results folders' READMEs points to a file the
repository tracks."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
#: A Markdown link or image: [text](target) or ![alt](target), the target up to a space or ')'.
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^\s*(```|~~~)")


def _pages() -> list[Path]:
    return [REPO_ROOT / "README.md", *sorted((REPO_ROOT / "docs").glob("*.md")),
            *sorted((REPO_ROOT / "results").glob("**/README.md"))]


def _relative_links(text: str) -> list[str]:
    """Link targets outside fenced code blocks that are neither URLs nor same-page anchors, without
    their ``#fragment``."""
    links, fenced = [], False
    for line in text.splitlines():
        if FENCE.match(line):
            fenced = not fenced
            continue
        if fenced:
            continue
        for target in LINK.findall(line):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE) or target.startswith("#"):
                continue
            links.append(target.split("#", 1)[0])
    return links


def _tracked() -> set[str]:
    try:
        done = subprocess.run(["git", "ls-files", "-z"], cwd=REPO_ROOT, capture_output=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        pytest.skip("git is not available")
    if done.returncode != 0:
        pytest.skip("not a git checkout")
    return {name for name in done.stdout.decode().split("\0") if name}


def test_link_scan_keeps_relative_links_only():
    """URLs, anchors and links inside code blocks are not checked; fragments are cut off."""
    text = ("see [a](docs/a.md#part), ![fig](images/f.png \"title\"), [web](https://x.org/y.md), "
            "[here](#top)\n```\n[code](not/checked.md)\n```\n[b](../results/r/)")
    assert _relative_links(text) == ["docs/a.md", "images/f.png", "../results/r/"]


@pytest.mark.parametrize("page", _pages(), ids=lambda p: p.relative_to(REPO_ROOT).as_posix())
def test_relative_links_resolve_to_tracked_files(page):
    """Each relative link of the page names a tracked file, or a folder that holds tracked files."""
    tracked = _tracked()
    folders = {parent.as_posix() for name in tracked for parent in Path(name).parents}
    broken = []
    for target in _relative_links(page.read_text()):
        resolved = (page.parent / target).resolve()
        try:
            name = resolved.relative_to(REPO_ROOT).as_posix()
        except ValueError:
            broken.append(f"{target} (outside the repository)")
            continue
        if name not in tracked and name not in folders:
            broken.append(target)
    assert broken == [], f"{page.relative_to(REPO_ROOT)}: links to untracked or missing paths: {broken}"

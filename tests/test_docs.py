"""The documentation holds together: README.md is a short front door, every relative link in it and in docs/
leads to a file (and heading) of the repository, docs/README.md lists every page, nothing refers outside."""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import unquote

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
PAGES = sorted(DOCS.rglob("*.md"))
FILES = [README, *PAGES]
README_MAX_LINES = 150

FENCE = re.compile(r"^(```|~~~).*?^\1[ \t]*$", re.S | re.M)
INLINE_CODE = re.compile(r"`[^`\n]*`")
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
HEADING = re.compile(r"^#{1,6}\s+(.+?)\s*#*\s*$", re.M)


def name(path: Path) -> str:
    return str(path.relative_to(ROOT))


def prose(text: str) -> str:
    """The text without code blocks and inline code, where brackets are no links."""
    return INLINE_CODE.sub("", FENCE.sub("", text))


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, markup and punctuation dropped, spaces to hyphens."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link keeps its text
    text = re.sub(r"[`*~]|<[^>]+>", "", text).strip().lower()  # underscores stay, as in sim_bridge
    return re.sub(r"[^\w\- ]", "", text).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for heading in HEADING.findall(FENCE.sub("", path.read_text())):
        base = slug(heading)
        n = seen.get(base, 0)
        seen[base] = n + 1
        out.add(base if n == 0 else f"{base}-{n}")
    return out


def relative_links(path: Path) -> list[str]:
    targets = LINK.findall(prose(path.read_text()))
    return [t for t in targets if not re.match(r"[a-z][a-z0-9+.-]*:", t, re.I)]  # http:, mailto:, ...


LINKS = [pytest.param(path, target, id=f"{name(path)} -> {target}") for path in FILES
         for target in relative_links(path)]


def test_readme_is_short():
    lines = len(README.read_text().splitlines())
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines, at most {README_MAX_LINES}: move detail into docs/"


@pytest.mark.parametrize(("path", "target"), LINKS)
def test_link_resolves(path: Path, target: str):
    file, _, anchor = target.partition("#")
    dest = path if not file else (path.parent / unquote(file)).resolve()
    assert dest.is_relative_to(ROOT), f"{name(path)}: {target} leads outside the repository"
    assert dest.exists(), f"{name(path)}: {target} -> {dest.relative_to(ROOT)} does not exist"
    if anchor and dest.suffix == ".md":
        assert anchor in anchors(dest), (f"{name(path)}: {target}: no heading #{anchor} in {name(dest)} "
                                         f"(it has {sorted(anchors(dest))})")


@pytest.mark.parametrize("page", [p for p in PAGES if p.parent == DOCS and p.name != "README.md"], ids=name)
def test_page_listed_in_index(page: Path):
    listed = {(DOCS / t.partition("#")[0]).resolve() for t in relative_links(DOCS / "README.md")}
    assert page in listed, f"docs/README.md does not list {name(page)}"


@pytest.mark.parametrize("path", FILES, ids=name)
def test_no_reference_outside_the_repository(path: Path):
    for n, line in enumerate(path.read_text().splitlines(), 1):
        assert "../shared" not in line and not re.search(r"\b(SPEC|DESIGN)\.md\b", line), (
            f"{name(path)}:{n} refers outside the repository: {line.strip()}")

"""The README and docs/ hold together: every data file is linked from a page, every relative link points at a file
that exists, and the README stays a front door (at most 250 lines). Pure file reading, well under a second."""
from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import unquote

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = ROOT / "docs"
README_MAX_LINES = 250

# [text](target) and [text](target "title"); images too. Targets with a scheme or only an anchor are not files.
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")


def pages() -> list[Path]:
    return [README, *sorted(DOCS.rglob("*.md"))]


def links(page: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", page.read_text(encoding="utf-8"), flags=re.S)  # code blocks hold no links
    return LINK.findall(text)


def local_target(page: Path, target: str) -> Path | None:
    """The file a relative link names, or None for a web link, a pure anchor or a run folder (runs/ exists only
    after a demo or a run)."""
    if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I) or target.startswith("#"):
        return None
    path = unquote(target.split("#", 1)[0])
    resolved = (page.parent / path).resolve()
    try:
        if resolved.relative_to(ROOT).parts[:1] == ("runs",):
            return None
    except ValueError:
        pass
    return resolved


def test_every_relative_link_points_at_an_existing_file():
    broken = [f"{page.relative_to(ROOT)}: ({target})" for page in pages() for target in links(page)
              if (p := local_target(page, target)) is not None and not p.exists()]
    assert not broken, "broken links:\n" + "\n".join(broken)


def test_every_data_file_is_linked_from_a_page():
    linked = {p for page in pages() for t in links(page) if (p := local_target(page, t)) is not None}
    data = sorted(p.resolve() for p in (DOCS / "data").rglob("*") if p.is_file())
    assert data, "docs/data is empty"
    unlinked = [str(p.relative_to(ROOT)) for p in data if p not in linked]
    assert not unlinked, "docs/data files no page links to:\n" + "\n".join(unlinked)


def test_the_readme_is_at_most_250_lines():
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines (at most {README_MAX_LINES}): move detail into docs/"

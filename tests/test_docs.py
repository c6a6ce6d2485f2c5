"""The user documents hold together: every page README.md links exists, the front page
stays a front page, and no page speaks of the project's issue numbers (they mean
nothing to a user)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", ROOT / "scenarios" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# [text](target) and ![alt](target); external links and in-page anchors are not files
LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")


def relative_links(page: Path) -> list[str]:
    targets = [m.group(1) for m in LINK.finditer(page.read_text(encoding="utf-8"))]
    return [t.split("#")[0] for t in targets if not re.match(r"^[a-z]+:", t) and not t.startswith("#")]


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_linked_file_exists(page):
    missing = [t for t in relative_links(page) if not (page.parent / t).exists()]
    assert not missing, f"{page.relative_to(ROOT)} links to missing files: {missing}"


def test_the_readme_is_a_front_page_that_links_its_pages():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 300  # what is it, two pictures, two commands, a tour, links
    linked = set(relative_links(ROOT / "README.md"))
    for page in ("docs/recording.png", "docs/drive.png", "scenarios/README.md", "docs/REPORT.md", "docs/receiver.md",
                 "docs/vlc.md", "docs/results.md", "docs/reliability.md", "docs/performance.md", "docs/design.md"):
        assert page in linked, page


def _anchors(page: Path) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens."""
    heads = re.findall(r"^#+ (.+)$", page.read_text(encoding="utf-8"), re.M)
    return {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in heads}


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_linked_heading_exists(page):
    text = page.read_text(encoding="utf-8")
    bad = []
    for target in (m.group(1) for m in LINK.finditer(text)):
        path, _, anchor = target.partition("#")
        if anchor and not re.match(r"^[a-z]+:", target):
            linked = page if not path else page.parent / path
            if anchor not in _anchors(linked):
                bad.append(target)
    assert not bad, f"{page.relative_to(ROOT)} links to missing headings: {bad}"


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_no_issue_numbers_in_user_documents(page):
    hits = [line for line in page.read_text(encoding="utf-8").splitlines() if re.search(r"issue\s*#?\d+", line, re.I)]
    assert not hits, hits

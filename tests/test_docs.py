"""The README and docs/: short enough to read first, and every link and path they give exists."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")
#: Team files that live beside the checkout, never in it: a user has none of them.
OUTSIDE = ("RIDER.md", "DESIGN.md", "research/", "../shared", "seed/000_")


def test_the_readme_is_at_most_250_lines_and_maps_the_layout_near_the_top():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 250
    assert any(line.startswith("## Where things are") for line in lines[:60])


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_of_a_page_exists(page):
    for target in LINK.findall(page.read_text()):
        if "://" in target or target.startswith("mailto:"):
            continue
        assert (page.parent / target).exists(), f"{page.relative_to(ROOT)} links a missing {target}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_page_refers_to_a_file_outside_the_repository(page):
    text = page.read_text()
    assert not [name for name in OUTSIDE if name in text]


def test_no_module_refers_to_a_file_outside_the_repository():
    sources = [*(ROOT / "xgo_gym").rglob("*.py"), *(ROOT / "train").glob("*.py")]
    found = {
        str(path.relative_to(ROOT)): name for path in sources for name in OUTSIDE if name in path.read_text()
    }
    assert not found


def test_the_architecture_page_names_every_module():
    """docs/architecture.md is the map of the package: a module it does not name is one a reader
    cannot find from it."""
    page = (ROOT / "docs" / "architecture.md").read_text()
    unnamed = [
        str(path.relative_to(ROOT))
        for path in (ROOT / "xgo_gym").rglob("*.py")
        if path.name != "__init__.py" and path.name not in page
    ]
    assert unnamed == []

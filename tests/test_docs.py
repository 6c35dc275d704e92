"""The README and docs/: short enough to read first, and every link and path they give exists."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")
#: A project document named on its own (``README.md``): upper case, not the end of a longer path
#: (a source in another repository is cited with its path, e.g. ``training/docs/PIPELINE.md``).
PROJECT_DOCUMENT = re.compile(r"(?<![\w./-])([A-Z][A-Z0-9_-]*(?:\.[a-z-]+)?\.md)\b")
#: A relative path that climbs out of the folder it is written in.
CLIMBING_PATH = re.compile(r"(?<![\w.])((?:\.\./)+[\w.-]+(?:/[\w.-]+)*)")
SKIPPED = {".venv", "build", ".git"}
DOCUMENTS = {
    path.name
    for path in ROOT.rglob("*.md")
    if not SKIPPED & set(path.relative_to(ROOT).parts) and "egg-info" not in str(path)
}


def outside_references(text: str, folder: Path) -> list[str]:
    """The files ``text`` (written in ``folder``) names that a clone of the repository lacks:
    project documents that are not in it, and relative paths that climb out of it or to nothing."""
    missing = [name for name in PROJECT_DOCUMENT.findall(text) if name not in DOCUMENTS]
    for climbing in CLIMBING_PATH.findall(text):
        target = (folder / climbing.rstrip(".")).resolve()
        if ROOT.resolve() not in target.parents or not target.exists():
            missing.append(climbing)
    return missing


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
    assert outside_references(page.read_text(), page.parent) == []


def test_no_module_refers_to_a_file_outside_the_repository():
    sources = [*(ROOT / "xgo_gym").rglob("*.py"), *(ROOT / "train").glob("*.py")]
    found = {
        str(path.relative_to(ROOT)): outside_references(path.read_text(), path.parent) for path in sources
    }
    assert {path: names for path, names in found.items() if names} == {}


def test_the_outside_check_finds_a_missing_document_and_a_path_out_of_the_checkout():
    text = "See DESIGN_NOTES.md and ../../elsewhere/facts.md; README.md and ../LICENSE are here."
    assert outside_references(text, ROOT / "docs") == ["DESIGN_NOTES.md", "../../elsewhere/facts.md"]


def test_the_tilt_limits_the_docs_quote_are_the_task_files():
    import gymnasium as gym

    import xgo_gym  # noqa: F401 - registers the ids
    from xgo_gym.envs.rider_env import RiderEnv

    limits = {
        name: gym.make(f"XGO/Rider{name}-v1").unwrapped.task.max_tilt
        for name in ("Balance", "Velocity", "Waypoints")
    }
    assert limits["Velocity"] == limits["Waypoints"]
    quoted = f"{limits['Balance']:g} rad balance, {limits['Velocity']:g}"
    for text in (
        ROOT.joinpath("docs/environments.md").read_text(),
        RiderEnv.__doc__,
        ROOT.joinpath("README.md").read_text(),
    ):
        assert quoted in text

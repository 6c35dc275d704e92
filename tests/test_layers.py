"""The package's layers: imports point downwards only, no cycles, and nothing imports the root.

The contracts are in ``pyproject.toml`` (``[tool.importlinter]``); ``make lint`` runs the same check.
"""

import subprocess
import sys
from pathlib import Path

import grimp
import pytest

ROOT = Path(__file__).parents[1]


@pytest.fixture(scope="module")
def graph():
    return grimp.build_graph("xgo_gym", exclude_type_checking_imports=True)


def test_the_import_contracts_are_kept():
    result = subprocess.run(
        [str(Path(sys.executable).parent / "lint-imports"), "--no-cache"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stdout[-3000:]
    assert "2 kept, 0 broken" in result.stdout


def test_no_module_imports_the_package_root(graph):
    """The root registers the ids and re-exports the errors: a module that imports it would import
    every layer above its own."""
    assert graph.find_modules_that_directly_import("xgo_gym") == set()


def test_the_contract_lists_every_top_level_module(graph):
    """A new top-level module must be given its layer (the contract is exhaustive)."""
    top = {m.split(".")[1] for m in graph.modules if m.count(".") >= 1}
    text = (ROOT / "pyproject.toml").read_text()
    layers = text.split("layers = [")[1].split("]")[0]
    named = {
        name.strip() for line in layers.splitlines() for name in line.strip(' ",').split("|") if name.strip()
    }
    assert top - {"__main__"} == named


def test_no_test_imports_a_script():
    """Scripts are command lines over the library: a test runs them as a user does, and tests the
    library's functions directly."""
    offenders = [
        path.name
        for path in (ROOT / "tests").glob("*.py")
        if path.resolve() != Path(__file__).resolve() and "sys.path.insert" in path.read_text()
    ]
    assert offenders == []


def test_the_wheel_carries_every_package():
    """pyproject.toml lists the packages by hand (two of them are mapped from top-level folders):
    a package missing from the list is missing from every install but a checkout's."""
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    packages = {
        ".".join(path.parent.relative_to(ROOT).parts) for path in (ROOT / "xgo_gym").rglob("__init__.py")
    }
    assert packages <= listed, packages - listed

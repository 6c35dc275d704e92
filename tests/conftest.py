"""Shared fixtures."""

import os

# Headless rendering: must be chosen before MuJoCo's GL context is first created.
os.environ.setdefault("MUJOCO_GL", "egl")

import pytest  # noqa: E402
from fakes import FakeBoard, Script  # noqa: E402


@pytest.fixture
def board_factory():
    """Make fake boards on ptys; all are closed at the end of the test."""
    boards = []

    def make(script: Script | None = None) -> FakeBoard:
        board = FakeBoard(script)
        boards.append(board)
        return board

    yield make
    for board in boards:
        board.close()

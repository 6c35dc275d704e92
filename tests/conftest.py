"""Shared fixtures."""

import pytest
from fakes import FakeBoard, Script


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

"""A link to an in-process virtual Rider, on the simulation's clock.

Writes reach the virtual board's input; reads advance the simulation, tick by tick, until the board
has sent something or the timeout has passed **in simulated time**. No wall-clock time passes:
simulation runs as fast as the CPU allows, and a reply that would take 2 ms on a real line takes
2 ms of simulated time here only when the wire-time model is on. (Host-to-board latency is the
board's: :attr:`~xgo_gym.sim.VirtualRider.latency`.)
"""

from __future__ import annotations

from collections import deque
from typing import Protocol

from xgo_gym.errors import LinkClosedError
from xgo_gym.link.base import DEFAULT_BAUDRATE, Link


class Board(Protocol):
    """What :class:`SimLink` needs of a virtual board."""

    tick_time: float
    time: float

    def receive(self, data: bytes) -> None:
        """Take bytes from the host."""

    def take_output(self) -> bytes:
        """Hand over the bytes sent since the last call."""

    def tick(self) -> None:
        """Advance one control period of simulated time."""

    def run_until(self, deadline: float) -> None:
        """Tick until the board has sent something or its time has reached ``deadline``."""


class SimLink(Link):
    """Bytes to and from a virtual board, in virtual time.

    Args:
        board: the virtual board (a :class:`~xgo_gym.sim.VirtualRider`).
        baudrate: line speed for the wire-time model and for read deadlines.
        wire_time: if true, each byte costs ``10 / baudrate`` s each way.
    """

    response_margin = 0.01

    def __init__(
        self,
        board: Board,
        *,
        baudrate: int = DEFAULT_BAUDRATE,
        wire_time: bool = False,
    ) -> None:
        self.board = board
        self.baudrate = int(baudrate)
        self.wire_time = bool(wire_time)
        self._open = True
        self._to_board: deque[tuple[float, bytes]] = deque()
        self._from_board: deque[tuple[float, bytes]] = deque()

    @property
    def is_open(self) -> bool:
        return self._open

    def clock(self) -> float:
        return self.board.time

    def _check_open(self) -> None:
        if not self._open:
            raise LinkClosedError("simulated link is closed")

    def write(self, frame: bytes) -> None:
        self._check_open()
        delay = len(frame) * self.byte_time if self.wire_time else 0.0
        if delay <= 0.0 and not self._to_board:
            self.board.receive(frame)
        else:
            self._to_board.append((self.board.time + delay, bytes(frame)))

    def _deliver(self) -> None:
        board = self.board
        now = board.time
        to_board = self._to_board
        while to_board and to_board[0][0] <= now:
            board.receive(to_board.popleft()[1])
        if board.output:
            output = board.take_output()
            delay = len(output) * self.byte_time if self.wire_time else 0.0
            self._from_board.append((now + delay, output))

    def read(self, timeout: float) -> bytes:
        self._check_open()
        board = self.board
        if not (self.wire_time or self._to_board or self._from_board):
            # Nothing in flight and no delays to model: the board runs until it says something.
            board.run_until(board.time + max(0.0, timeout))
            return board.take_output()
        deadline = board.time + max(0.0, timeout)
        from_board = self._from_board
        while True:
            self._deliver()
            now = board.time
            if from_board and from_board[0][0] <= now:
                chunks = []
                while from_board and from_board[0][0] <= now:
                    chunks.append(from_board.popleft()[1])
                return b"".join(chunks)
            if now >= deadline:
                return b""
            board.tick()

    def clear(self) -> None:
        """Drop bytes still on their way in either direction (a fresh start of the line)."""
        self._to_board.clear()
        self._from_board.clear()

    def close(self) -> None:
        self._open = False

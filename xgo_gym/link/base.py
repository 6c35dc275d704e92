"""The link interface: a byte pipe to a Rider's driver board, with its own clock."""

from __future__ import annotations

from abc import ABC, abstractmethod

#: Serial line settings of every XGO board: 115200 baud, 8 data bits, no parity, 1 stop bit.
DEFAULT_BAUDRATE = 115200
#: Bits on the line per byte at 8N1: start bit, 8 data bits, stop bit.
BITS_PER_BYTE = 10


class Link(ABC):
    """Moves bytes between the host and a driver board.

    A link knows bytes and time, nothing of what the bytes mean. Its :meth:`clock` is wall time for
    a serial port and virtual time for the simulator: everything above measures deadlines with it,
    so the same client code runs against both.
    """

    baudrate: int = DEFAULT_BAUDRATE

    @property
    def byte_time(self) -> float:
        """Seconds one byte takes on the line."""
        return BITS_PER_BYTE / self.baudrate

    @abstractmethod
    def write(self, frame: bytes) -> None:
        """Send one frame (the link may pace frames apart)."""

    @abstractmethod
    def read(self, timeout: float) -> bytes:
        """Return the bytes received, waiting up to ``timeout`` seconds for the first one.

        Returns ``b""`` if nothing arrived in time.
        """

    @abstractmethod
    def clock(self) -> float:
        """The link's current time in seconds (monotonic)."""

    @abstractmethod
    def close(self) -> None:
        """Release the link. Calling it again does nothing."""

    @property
    @abstractmethod
    def is_open(self) -> bool:
        """Whether the link can still carry bytes."""

    def reply_timeout(self, request_bytes: int, reply_bytes: int) -> float:
        """How long to wait for a reply: both frames' time on the line plus a fixed margin."""
        return (request_bytes + reply_bytes) * self.byte_time + self.response_margin

    response_margin: float = 0.05
    """Seconds allowed beyond line time for the board to answer (firmware work, USB latency)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

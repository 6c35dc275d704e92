"""XGO frames: layout, checksum and encoders.

Every message on the wire, in both directions, has the same shape::

    55 00 | LEN | TYPE | ADDR | payload ... | CHK | 00 AA

``LEN`` is the length of the whole frame (8 + payload length) and
``CHK = 255 - (LEN + TYPE + ADDR + sum(payload)) mod 256``. The vendor document says "add all bytes
of the length and data"; every implementation (the vendor's libraries and its ESP32 firmware) sums
LEN, TYPE, ADDR and the payload, which is what is done here.

This module only turns values into bytes. Parsing a byte stream lives in :mod:`.parser`.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from functools import lru_cache

from xgo_gym.errors import ProtocolError

HEADER = b"\x55\x00"
TAIL = b"\x00\xaa"
#: Bytes of a frame that are not payload: header, LEN, TYPE, ADDR, CHK, tail.
OVERHEAD = 8
MIN_FRAME_LENGTH = OVERHEAD + 1
#: Longest frame the parser accepts. No register of the Rider exceeds 24 bytes and the declared
#: feedback frame is 66 bytes long; 128 leaves room for a layout captured on hardware while bounding
#: how long a corrupted LEN byte can hold the parser before it rescans.
MAX_FRAME_LENGTH = 128
MAX_PAYLOAD_LENGTH = MAX_FRAME_LENGTH - OVERHEAD


class FrameType(IntEnum):
    """The TYPE byte."""

    WRITE = 0x00
    """Write, no response (the vendor document)."""
    WRITE_ALT = 0x01
    """Write as the vendor's Rider library sends it; firmware treats it as :attr:`WRITE`."""
    READ = 0x02
    """Read request; the payload is one byte, the number of bytes to read."""
    READ_REPLY = 0x12
    """Reply to a read request (and, in this project's layout, the feedback stream)."""


WRITE_TYPES = frozenset({FrameType.WRITE, FrameType.WRITE_ALT})


def other_write_type(write_type: int) -> int:
    """The write TYPE that is not ``write_type`` (0x00 for 0x01, and 0x01 for 0x00)."""
    return int(FrameType.WRITE_ALT if write_type == FrameType.WRITE else FrameType.WRITE)


#: TYPE and ADDR of a bare frame, ``55 00 | payload | 00 AA`` with no LEN, TYPE, ADDR or checksum:
#: how the one public XGO stream parser (the Mini2 dog's) reads the 0x08 stream, so a Rider's may
#: be framed so too. Not a byte: no framed frame has it.
BARE = -1
#: Bytes of a bare frame that are not payload: header and tail.
BARE_OVERHEAD = 4


class Framing:
    """How a frame is built around its payload. One class per framing (as pymodbus has one framer
    per wire format), so that code asks a framing what it needs rather than testing its name.

    Attributes:
        name: the name a robot profile gives it (``"framing"`` of a stream layout).
        head_bytes: bytes before the payload.
        tail_bytes: bytes after the payload.
        checked: whether a frame carries LEN, TYPE, ADDR and a checksum, which the parser checks.
    """

    name: str
    head_bytes: int
    tail_bytes: int
    checked: bool

    @property
    def overhead(self) -> int:
        """Bytes of a frame that are not payload."""
        return self.head_bytes + self.tail_bytes

    def encode(self, frame_type: int, addr: int, payload: bytes) -> bytes:
        """A whole frame holding ``payload``."""
        raise NotImplementedError

    def describe(self, frame_type: int, addr: int, payload_size: int) -> str:
        """How its frames look on the wire, for messages."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"

    def __eq__(self, other: object) -> bool:
        return type(self) is type(other)

    def __hash__(self) -> int:
        return hash(type(self))


class CheckedFraming(Framing):
    """``55 00 LEN TYPE ADDR payload CHK 00 AA``: every frame of the vendor document."""

    name, head_bytes, tail_bytes, checked = "framed", 5, 3, True

    def encode(self, frame_type: int, addr: int, payload: bytes) -> bytes:
        return encode_frame(frame_type, addr, payload)

    def describe(self, frame_type: int, addr: int, payload_size: int) -> str:
        return f"TYPE 0x{frame_type:02X} ADDR 0x{addr:02X} LEN {payload_size + self.overhead}"


class BareFraming(Framing):
    """``55 00 payload 00 AA``, with no LEN, TYPE, ADDR or checksum: the stock firmware's 0x08
    stream, and how the one public XGO stream parser (the Mini2 dog's) reads it. Its frames' TYPE
    and ADDR are :data:`BARE`."""

    name, head_bytes, tail_bytes, checked = "bare", 2, 2, False

    def encode(self, frame_type: int, addr: int, payload: bytes) -> bytes:
        return HEADER + bytes(payload) + TAIL

    def describe(self, frame_type: int, addr: int, payload_size: int) -> str:
        size = payload_size + self.overhead
        return f"bare frames of {size} bytes (55 00, {payload_size} payload bytes, 00 AA)"


#: The framings by the name a robot profile gives them.
FRAMINGS: dict[str, Framing] = {f.name: f for f in (CheckedFraming(), BareFraming())}


def framing_of(frame_type: int) -> Framing:
    """The framing a parsed frame came in: bare frames carry the TYPE :data:`BARE`."""
    return FRAMINGS["bare" if frame_type == BARE else "framed"]


@dataclass(frozen=True, slots=True)
class Frame:
    """One decoded frame: its TYPE, first address and payload."""

    type: int
    addr: int
    payload: bytes

    def encode(self) -> bytes:
        """The frame's bytes on the wire, in the framing it came in."""
        return framing_of(self.type).encode(self.type, self.addr, self.payload)


def checksum(length: int, frame_type: int, addr: int, payload: bytes) -> int:
    """The XGO checksum: the low byte of LEN + TYPE + ADDR + payload, inverted."""
    return 255 - ((length + frame_type + addr + sum(payload)) & 0xFF)


def _check_byte(name: str, value: int) -> None:
    if not isinstance(value, int) or not 0 <= value <= 0xFF:
        raise ProtocolError(f"{name} must be an integer in 0..255, got {value!r}")


def encode_frame(frame_type: int, addr: int, payload: bytes) -> bytes:
    """Build one frame from its TYPE, first address and payload.

    Raises:
        ProtocolError: TYPE or ADDR is not a byte, or the payload is empty or longer than
            :data:`MAX_PAYLOAD_LENGTH`.
    """
    _check_byte("TYPE", frame_type)
    _check_byte("ADDR", addr)
    payload = bytes(payload)
    if not 1 <= len(payload) <= MAX_PAYLOAD_LENGTH:
        raise ProtocolError(f"payload must hold 1..{MAX_PAYLOAD_LENGTH} bytes, got {len(payload)}")
    length = OVERHEAD + len(payload)
    chk = checksum(length, frame_type, addr, payload)
    return b"".join((HEADER, bytes((length, frame_type, addr)), payload, bytes((chk,)), TAIL))


def encode_write(addr: int, data: bytes, frame_type: int = FrameType.WRITE) -> bytes:
    """A write frame: ``data`` is written from ``addr`` on, no reply is sent.

    ``frame_type`` is :attr:`FrameType.WRITE` (0x00, documented) or :attr:`FrameType.WRITE_ALT`
    (0x01, what the vendor's Rider library sends).
    """
    if frame_type not in WRITE_TYPES:
        raise ProtocolError(f"a write uses TYPE 0x00 or 0x01, not {frame_type!r}")
    return encode_frame(frame_type, addr, data)


def encode_read_request(addr: int, count: int) -> bytes:
    """A read request for ``count`` bytes from ``addr``."""
    if not isinstance(count, int) or not 1 <= count <= MAX_PAYLOAD_LENGTH:
        raise ProtocolError(f"read count must be in 1..{MAX_PAYLOAD_LENGTH}, got {count!r}")
    _check_byte("ADDR", addr)
    return _read_request_frame(addr, count)


@lru_cache(maxsize=1024, typed=True)
def _read_request_frame(addr: int, count: int) -> bytes:
    # Built once per address and count (checked first: only hashable ints reach the cache): a
    # stock robot's status and odometry are read every step.
    return encode_frame(FrameType.READ, addr, bytes((count,)))


def encode_read_reply(addr: int, data: bytes) -> bytes:
    """The board's reply to a read request: ``data`` read from ``addr``."""
    return encode_frame(FrameType.READ_REPLY, addr, data)

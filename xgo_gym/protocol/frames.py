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


@dataclass(frozen=True, slots=True)
class Frame:
    """One decoded frame: its TYPE, first address and payload."""

    type: int
    addr: int
    payload: bytes

    def encode(self) -> bytes:
        """The frame's bytes on the wire."""
        if self.type == BARE:
            return HEADER + self.payload + TAIL
        return encode_frame(self.type, self.addr, self.payload)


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
    return encode_frame(FrameType.READ, addr, bytes((count,)))


def encode_read_reply(addr: int, data: bytes) -> bytes:
    """The board's reply to a read request: ``data`` read from ``addr``."""
    return encode_frame(FrameType.READ_REPLY, addr, data)

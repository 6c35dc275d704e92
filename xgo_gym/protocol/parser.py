"""An incremental, resynchronizing parser for XGO frames.

Bytes arrive from a serial port in arbitrary chunks, mixed with line noise. :class:`FrameParser`
takes them as they come, returns every complete valid frame, keeps a partial frame for the next
call, and never raises. On any defect (LEN out of range, bad tail, bad checksum) it drops exactly one
byte and hunts again for ``55 00``: a corrupted frame never swallows the good frame behind it, which
is the failure of the vendor's parser and of the older MAVLink parsers. A frame cut short is given
up as soon as a complete valid frame is found inside its claimed length, so a truncated frame does
not delay the reply behind it until LEN more bytes happen to arrive.

Told a bare payload size, it also takes bare frames of that size (``55 00 | payload | 00 AA``,
:data:`~xgo_gym.protocol.frames.BARE`): where a header starts no valid framed frame, a bare one
ends in the tail exactly that many bytes on. With no checksum to check, only the tail (and the
plausibility check downstream) tells a bare frame from noise.
"""

from __future__ import annotations

from dataclasses import dataclass

from xgo_gym.counters import Counters
from xgo_gym.protocol.frames import (
    BARE,
    BARE_OVERHEAD,
    HEADER,
    MAX_FRAME_LENGTH,
    MAX_PAYLOAD_LENGTH,
    MIN_FRAME_LENGTH,
    TAIL,
    Frame,
    checksum,
)


@dataclass(slots=True)
class ParserCounters(Counters):
    """What a :class:`FrameParser` has seen since it was created (or reset)."""

    frames_ok: int = 0
    bad_checksum: int = 0
    bad_tail: int = 0
    bad_length: int = 0
    truncated: int = 0
    """Incomplete frames given up because a complete valid frame started inside them."""
    bytes_discarded: int = 0
    """Bytes dropped while hunting for a frame: noise plus the bytes of rejected frames."""
    bytes_fed: int = 0


class FrameParser:
    """Turns a byte stream into :class:`Frame` values.

    Args:
        max_frame_length: the longest LEN accepted; longer LEN bytes are treated as corruption.
            Memory held between calls is bounded by this number.
        bare_payload_size: also take bare frames with this many payload bytes (``None``: none).

    Example:
        >>> parser = FrameParser()
        >>> parser.feed(bytes.fromhex("ff55000900 30ff c700aa"))
        [Frame(type=0, addr=48, payload=b'\\xff')]
        >>> parser.counters.bytes_discarded
        1
    """

    def __init__(
        self, max_frame_length: int = MAX_FRAME_LENGTH, bare_payload_size: int | None = None
    ) -> None:
        if not MIN_FRAME_LENGTH <= max_frame_length <= 255:
            raise ValueError(f"max_frame_length must be in {MIN_FRAME_LENGTH}..255")
        if bare_payload_size is not None and not 1 <= bare_payload_size <= MAX_PAYLOAD_LENGTH:
            raise ValueError(f"bare_payload_size must be in 1..{MAX_PAYLOAD_LENGTH}")
        self.max_frame_length = max_frame_length
        self.bare_payload_size = bare_payload_size
        self.counters = ParserCounters()
        self._buffer = bytearray()

    @property
    def pending(self) -> int:
        """Bytes held back, waiting for the rest of a frame."""
        return len(self._buffer)

    def reset(self) -> None:
        """Forget any partial frame and zero the counters."""
        self._buffer.clear()
        self.counters = ParserCounters()

    def feed(self, data: bytes) -> list[Frame]:
        """Add received bytes; return the frames they complete, oldest first."""
        counters = self.counters
        counters.bytes_fed += len(data)
        buf = self._buffer
        max_length = self.max_frame_length
        if not buf and len(data) >= MIN_FRAME_LENGTH and data[2] == len(data):
            # The common case, one whole frame per read: the same checks, without the search.
            if data[:2] == HEADER and frame_defect(data, 0, len(data), max_length) is None:
                counters.frames_ok += 1
                return [Frame(data[3], data[4], bytes(data[5:-3]))]
        bare = self.bare_payload_size
        buf += data
        frames: list[Frame] = []
        start = 0  # consumed prefix, deleted once at the end: one memmove per call
        end = len(buf)
        while True:
            found = buf.find(HEADER, start)
            if found < 0:
                # Keep a trailing first header byte: it may be the first half of a header.
                keep_from = end - 1 if end > start and buf[end - 1] == HEADER[0] else end
                counters.bytes_discarded += keep_from - start
                start = keep_from
                break
            counters.bytes_discarded += found - start
            start = found
            defect = frame_defect(buf, start, end, max_length)
            if defect is not None and bare is not None:
                bare_defect = bare_frame_defect(buf, start, end, bare)
                if bare_defect is None:
                    stop = start + bare + BARE_OVERHEAD
                    frames.append(Frame(BARE, BARE, bytes(buf[start + 2 : stop - 2])))
                    counters.frames_ok += 1
                    start = stop
                    continue
                if bare_defect is INCOMPLETE:
                    defect = INCOMPLETE  # it may still end as a bare frame
            if defect is INCOMPLETE:
                # A frame cut short on the line would hold every frame behind it until LEN bytes
                # have arrived. If a complete valid frame already starts inside it, the cut
                # frame is the garbage: skip to that frame now.
                later = self._next_valid_frame(start + 1, end)
                if later < 0:
                    break
                counters.truncated += 1
                counters.bytes_discarded += later - start
                start = later
                continue
            if defect is not None:  # drop one byte and hunt for the next header
                setattr(counters, defect, getattr(counters, defect) + 1)
                counters.bytes_discarded += 1
                start += 1
                continue
            stop = start + buf[start + 2]
            frames.append(Frame(buf[start + 3], buf[start + 4], bytes(buf[start + 5 : stop - 3])))
            counters.frames_ok += 1
            start = stop
        del buf[:start]
        return frames

    def _next_valid_frame(self, start: int, end: int) -> int:
        """Index of the first complete, valid frame in ``buffer[start:end]``, or -1."""
        buf = self._buffer
        bare = self.bare_payload_size
        while (start := buf.find(HEADER, start, end)) >= 0:
            if frame_defect(buf, start, end, self.max_frame_length) is None:
                return start
            if bare is not None and bare_frame_defect(buf, start, end, bare) is None:
                return start
            start += 1
        return -1


#: :func:`frame_defect`'s answer for a frame whose LEN bytes have not all arrived yet.
INCOMPLETE = "incomplete"


def frame_defect(buf, start: int, end: int, max_length: int = MAX_FRAME_LENGTH) -> str | None:
    """What is wrong with the frame whose header starts at ``buf[start]`` (``buf[:end]`` received):
    ``None`` for a valid frame, :data:`INCOMPLETE` if it is not all there yet, else the name of
    the counter of its defect (``"bad_length"``, ``"bad_tail"``, ``"bad_checksum"``). The one
    definition of a valid frame."""
    if end - start < 3:
        return INCOMPLETE
    length = buf[start + 2]
    if length < MIN_FRAME_LENGTH or length > max_length:
        return "bad_length"
    stop = start + length
    if stop > end:
        return INCOMPLETE
    if buf[stop - 2 : stop] != TAIL:
        return "bad_tail"
    if buf[stop - 3] != checksum(length, buf[start + 3], buf[start + 4], buf[start + 5 : stop - 3]):
        return "bad_checksum"
    return None


def bare_frame_defect(buf, start: int, end: int, payload_size: int) -> str | None:
    """:func:`frame_defect` for a bare frame of ``payload_size`` bytes whose header starts at
    ``buf[start]``: ``None`` if it ends in the tail, :data:`INCOMPLETE` if it is not all there,
    else ``"bad_tail"``."""
    stop = start + payload_size + BARE_OVERHEAD
    if stop > end:
        return INCOMPLETE
    return None if buf[stop - 2 : stop] == TAIL else "bad_tail"

"""Frames of one fixed size for many robots at once: numpy arrays of bytes, one frame per row.

A batched simulator (:class:`~xgo_gym.sim.board_batch.BoardBatch`) keeps the wire as the single
path between host and board: its boards' feedback frames are encoded and checksummed byte by byte,
as :mod:`.frames` does for one robot, only for N robots in one call.

:class:`LayoutArrays` is a :class:`~xgo_gym.protocol.feedback.FeedbackLayout`'s payload as a numpy
structured type: values in :data:`~xgo_gym.protocol.feedback.FEEDBACK_FIELDS` order in, payload
bytes out, and back, with the layout's own arithmetic (so that row ``i`` decodes to the very floats
``layout.decode`` gives).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from xgo_gym.errors import ProtocolError
from xgo_gym.protocol.feedback import FEEDBACK_FIELDS, FeedbackLayout
from xgo_gym.protocol.frames import HEADER, TAIL

__all__ = ["LayoutArrays", "decode_fields", "frame_is_valid", "layout_fields", "read_field"]

_HEADER = np.frombuffer(HEADER, dtype=np.uint8)
_TAIL = np.frombuffer(TAIL, dtype=np.uint8)


#: Field type codes of :func:`layout_fields`, in struct's characters, and their sizes.
FIELD_CODES = "bBhHiIf"
_SIZES = np.array([1, 1, 2, 2, 4, 4, 4])
_LOWS = np.array([-(2**7), 0, -(2**15), 0, -(2**31), 0, 0.0])
_HIGHS = np.array([2**7 - 1, 2**8 - 1, 2**15 - 1, 2**16 - 1, 2**31 - 1, 2**32 - 1, 0.0])
_FLOAT32_MAX = float(np.finfo(np.float32).max)


def layout_fields(layout: FeedbackLayout) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A stream layout as arrays for the compiled codec: each field's byte offset in the payload,
    type code (:data:`FIELD_CODES`), scale and ``FEEDBACK_FIELDS`` column (-1: a placeholder)."""
    codes = [FIELD_CODES.index(field.type) for field in layout.fields]
    scales = [field.scale for field in layout.fields]
    columns = [FEEDBACK_FIELDS.index(f.name) if f.name in FEEDBACK_FIELDS else -1 for f in layout.fields]
    return np.array(layout.offsets), np.array(codes), np.array(scales), np.array(columns)


@njit(cache=True)
def read_field(frame, offset, code, big_endian, scratch):
    """The number a field of type ``code`` holds at ``offset`` of ``frame``, as struct unpacks it."""
    size = _SIZES[code]
    bits = 0
    for j in range(size):
        bits = (bits << 8) | frame[offset + (j if big_endian else size - 1 - j)]
    if code == 6:
        scratch[0] = bits
        return np.float64(scratch.view(np.float32)[0])
    if code % 2 == 0 and bits >= 1 << (8 * size - 1):  # b, h, i: signed
        bits -= 1 << (8 * size)
    return np.float64(bits)


@njit(cache=True)
def _write_field(frame, offset, code, big_endian, wire, scratch) -> bool:
    """Store ``wire`` as struct packs it (integers rounded half to even, non-finite as 0); whether
    it fits the type."""
    size = _SIZES[code]
    if code == 6:
        if wire == wire and abs(wire) != np.inf and abs(wire) > _FLOAT32_MAX:
            return False
        bits = np.int64(np.float32(wire).view(np.uint32))
    else:
        value = np.rint(wire) if wire == wire and abs(wire) != np.inf else 0.0
        if value < _LOWS[code] or value > _HIGHS[code]:
            return False
        bits = np.int64(value) & ((1 << (8 * size)) - 1)
    for j in range(size):
        frame[offset + (size - 1 - j if big_endian else j)] = (bits >> (8 * j)) & 0xFF
    return True


@njit(cache=True)
def frame_is_valid(frame, framed, frame_type, addr) -> bool:
    """Whether ``frame`` is a whole frame of the layout: header and tail, and when framed LEN,
    TYPE, ADDR and checksum, as the parser checks them."""
    length = frame.shape[0]
    if not (
        frame[0] == 0x55 and frame[1] == 0x00 and frame[length - 2] == 0x00 and frame[length - 1] == 0xAA
    ):
        return False
    if not framed:
        return True
    total = 0
    for j in range(2, length - 3):
        total += frame[j]
    return (
        frame[2] == length
        and frame[3] == frame_type
        and frame[4] == addr
        and frame[length - 3] == 255 - (total & 0xFF)
    )


@njit(cache=True)
def _encode(values, frames, framed, frame_type, addr, offsets, codes, big_endian, inverses, columns, scratch):
    length = frames.shape[1]
    header = 5 if framed else 2
    for i in range(values.shape[0]):
        frame = frames[i]
        frame[0], frame[1], frame[length - 2], frame[length - 1] = 0x55, 0x00, 0x00, 0xAA
        for k in range(offsets.shape[0]):
            wire = values[i, columns[k]] * inverses[k] if columns[k] >= 0 else 0.0
            if not _write_field(frame, header + offsets[k], codes[k], big_endian, wire, scratch):
                return i
        if framed:
            frame[2], frame[3], frame[4] = length, frame_type, addr
            total = 0
            for j in range(2, length - 3):
                total += frame[j]
            frame[length - 3] = 255 - (total & 0xFF)
    return -1


@njit(cache=True)
def decode_fields(frame, header, offsets, codes, big_endian, scales, columns, row, scratch):
    """``row`` (``FEEDBACK_FIELDS`` order) set to the values ``frame`` holds, as
    :meth:`FeedbackLayout.decode` gives them: each field times its scale, NaN for those it lacks."""
    row[:] = np.nan
    for k in range(offsets.shape[0]):
        if columns[k] >= 0:
            row[columns[k]] = (
                read_field(frame, header + offsets[k], codes[k], big_endian, scratch) * scales[k]
            )


@njit(cache=True)
def _decode(frames, framed, frame_type, addr, offsets, codes, big_endian, scales, columns, values, scratch):
    header = 5 if framed else 2
    valid = np.zeros(frames.shape[0], dtype=np.bool_)
    for i in range(frames.shape[0]):
        valid[i] = frame_is_valid(frames[i], framed, frame_type, addr)
        decode_fields(frames[i], header, offsets, codes, big_endian, scales, columns, values[i], scratch)
    return valid


class LayoutArrays:
    """A stream layout's frames for many robots: values to frame bytes and back, row by row.

    Args:
        layout: the stream layout (framed or bare).
    """

    def __init__(self, layout: FeedbackLayout) -> None:
        self.layout = layout
        self.frame_size = layout.frame_size
        self.framed = layout.framing.checked
        self.frame_type, self.addr = max(layout.frame_type, 0), max(layout.addr, 0)
        self.offsets, self.codes, self.scales, self.columns = layout_fields(layout)
        self.inverses = 1.0 / self.scales
        self.big_endian = layout.byte_order == ">"
        self._scratch = np.zeros(1, dtype=np.uint32)

    def frames(self, values: np.ndarray) -> np.ndarray:
        """Whole feedback frames ``(n, frame_size)`` for values ``(n, 16)`` in ``FEEDBACK_FIELDS``
        order: each field times its inverse scale, integers rounded half to even (non-finite as 0),
        as :meth:`FeedbackLayout.encode_frame`; a value out of its type's range is an error."""
        frames = np.empty((len(values), self.frame_size), dtype=np.uint8)
        bad = _encode(
            np.ascontiguousarray(values, dtype=np.float64), frames, self.framed, self.frame_type, self.addr,
            self.offsets, self.codes, self.big_endian, self.inverses, self.columns, self._scratch,
        )  # fmt: skip
        if bad >= 0:
            raise ProtocolError(
                f"feedback value out of range for the layout: row {bad} {values[bad].tolist()}"
            )
        return frames

    def check(self, frames: np.ndarray) -> np.ndarray:
        """Which rows are whole feedback frames of this layout."""
        return self.decode(frames)[1]

    def values(self, frames: np.ndarray) -> np.ndarray:
        """The values ``(n, 16)`` in ``FEEDBACK_FIELDS`` order held by feedback frames (NaN for the
        fields the layout does not carry), as :meth:`FeedbackLayout.decode` gives them."""
        return self.decode(frames)[0]

    def decode(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`values` and :meth:`check` at once."""
        values = np.empty((len(frames), len(FEEDBACK_FIELDS)))
        valid = _decode(
            np.ascontiguousarray(frames), self.framed, self.frame_type, self.addr, self.offsets, self.codes,
            self.big_endian, self.scales, self.columns, values, self._scratch,
        )  # fmt: skip
        return values, valid

"""Frames of one fixed size for many robots at once: numpy arrays of bytes, one frame per row.

A batched simulator (:class:`~xgo_gym.sim.board_batch.BoardBatch`) keeps the wire as the single
path between host and board: the host's set-point writes and the board's feedback frames are still
encoded, checksummed and checked byte by byte, as :mod:`.frames` and :mod:`.parser` do for one
robot, only for N robots in one numpy call. The bytes are the same: row ``i`` of
:func:`encode_frames` is ``encode_frame(frame_type, addr, payloads[i])``.

:class:`LayoutArrays` is a :class:`~xgo_gym.protocol.feedback.FeedbackLayout`'s payload as a numpy
structured type: values in :data:`~xgo_gym.protocol.feedback.FEEDBACK_FIELDS` order in, payload
bytes out, and back, with the layout's own arithmetic (so that row ``i`` decodes to the very floats
``layout.decode`` gives).
"""

from __future__ import annotations

import numpy as np

from xgo_gym.errors import ProtocolError
from xgo_gym.protocol.feedback import FEEDBACK_FIELDS, FeedbackLayout
from xgo_gym.protocol.frames import HEADER, MAX_PAYLOAD_LENGTH, OVERHEAD, TAIL

__all__ = ["LayoutArrays", "check_frames", "encode_frames"]

_HEADER = np.frombuffer(HEADER, dtype=np.uint8)
_TAIL = np.frombuffer(TAIL, dtype=np.uint8)
_INTEGER_RANGES = {t: (np.iinfo(np.dtype(t)).min, np.iinfo(np.dtype(t)).max) for t in "bBhHiI"}
_NUMPY_TYPES = {"b": "i1", "B": "u1", "h": "i2", "H": "u2", "i": "i4", "I": "u4", "f": "f4"}


def encode_frames(frame_type: int, addr: int, payloads: np.ndarray) -> np.ndarray:
    """One frame per row of ``payloads`` (``(n, p)`` bytes): ``(n, p + 8)`` bytes."""
    payloads = np.asarray(payloads, dtype=np.uint8)
    n, size = payloads.shape
    if not 1 <= size <= MAX_PAYLOAD_LENGTH:
        raise ProtocolError(f"payload must hold 1..{MAX_PAYLOAD_LENGTH} bytes, got {size}")
    length = OVERHEAD + size
    frames = np.empty((n, length), dtype=np.uint8)
    frames[:, :2] = _HEADER
    frames[:, 2:5] = (length, frame_type, addr)
    frames[:, 5:-3] = payloads
    frames[:, -3] = 255 - ((length + frame_type + addr + payloads.sum(axis=1, dtype=np.int64)) & 0xFF)
    frames[:, -2:] = _TAIL
    return frames


def check_frames(frames: np.ndarray, frame_types, addresses) -> np.ndarray:
    """Which of ``frames`` (``(..., length)`` bytes) are valid frames of one of ``frame_types`` at
    ``addresses`` (a number, or one per frame): header, LEN, TYPE, ADDR, checksum and tail as the
    parser checks them; a bool per frame."""
    length = frames.shape[-1]
    head_sum = frames[..., 2:-3].sum(axis=-1, dtype=np.int64)
    kind = frames[..., 3]
    if np.ndim(frame_types):
        valid = np.zeros(kind.shape, dtype=bool)
        for frame_type in np.asarray(frame_types).tolist():
            valid |= kind == frame_type
    else:
        valid = kind == frame_types
    valid &= (frames[..., 0] == HEADER[0]) & (frames[..., 1] == HEADER[1]) & (frames[..., 2] == length)
    valid &= (frames[..., 4] == addresses) & (frames[..., -3] == 255 - (head_sum & 0xFF))
    return valid & (frames[..., -2] == TAIL[0]) & (frames[..., -1] == TAIL[1])


class LayoutArrays:
    """A stream layout's frames for many robots: values to frame bytes and back, row by row.

    Args:
        layout: the stream layout (framed or bare).
    """

    def __init__(self, layout: FeedbackLayout) -> None:
        self.layout = layout
        order = layout.byte_order
        self.dtype = np.dtype([(f"f{i}", order + _NUMPY_TYPES[f.type]) for i, f in enumerate(layout.fields)])
        if self.dtype.itemsize != layout.payload_size:
            raise ProtocolError(f"layout payload of {layout.payload_size} bytes has no numpy type")
        self.bare = layout.framing == "bare"
        self.frame_size = layout.frame_size
        position = {name: i for i, name in enumerate(FEEDBACK_FIELDS)}
        # Runs of consecutive fields of one type, each copied as one (n, k) block.
        runs: list = []
        offset = 0
        for f in layout.fields:
            wire_type = np.dtype(order + _NUMPY_TYPES[f.type])
            if runs and runs[-1][1] == f.type:
                run = runs[-1]
            else:
                run = (offset, f.type, [], [], [])
                runs.append(run)
            run[2].append(position.get(f.name))
            run[3].append(f.scale)
            run[4].append(1.0 / f.scale)
            offset += wire_type.itemsize
        self._runs = [
            (start, kind, np.dtype(order + _NUMPY_TYPES[kind]), columns, np.array(scales), np.array(inverses))
            for start, kind, columns, scales, inverses in runs
        ]
        self._decoders = []
        for start, _, wire_type, columns, scales, _ in self._runs:
            kept = [k for k, column in enumerate(columns) if column is not None]
            targets = [columns[k] for k in kept]
            if targets == list(range(targets[0], targets[0] + len(targets))) if targets else False:
                targets = slice(targets[0], targets[0] + len(targets))
            if len(kept) == len(columns):
                kept = slice(None)
            self._decoders.append((start, wire_type, len(columns), scales, kept, targets))
        decoded = {c for _, _, _, columns, _, _ in self._runs for c in columns if c is not None}
        self._absent = [i for i in range(len(FEEDBACK_FIELDS)) if i not in decoded]

    def frames(self, values: np.ndarray) -> np.ndarray:
        """Whole feedback frames ``(n, frame_size)`` for values ``(n, 16)`` in ``FEEDBACK_FIELDS``
        order: each field times its inverse scale, integers rounded half to even (non-finite as 0),
        as :meth:`FeedbackLayout.encode_values`; out of an integer type's range is an error."""
        n = len(values)
        frames = np.zeros((n, self.frame_size), dtype=np.uint8)
        header = 2 if self.bare else 5
        for start, kind, wire_type, columns, _, inverses in self._runs:
            wire = values[:, [0 if c is None else c for c in columns]] * inverses
            if None in columns:
                wire[:, [c is None for c in columns]] = 0.0
            if kind != "f":
                wire = np.where(np.isfinite(wire), np.rint(wire), 0.0)
                low, high = _INTEGER_RANGES[kind]
                if (wire < low).any() or (wire > high).any():
                    raise ProtocolError(f"feedback value out of range for the layout's {kind!r} fields")
            self._field_view(frames, header + start, wire_type, len(columns))[...] = wire
        frames[:, :2] = _HEADER
        frames[:, -2:] = _TAIL
        if not self.bare:
            layout = self.layout
            frames[:, 2:5] = (self.frame_size, layout.frame_type, layout.addr)
            total = self.frame_size + layout.frame_type + layout.addr
            payload_sum = frames[:, 5:-3].sum(axis=1, dtype=np.int64)
            frames[:, -3] = 255 - ((total + payload_sum) & 0xFF)
        return frames

    @staticmethod
    def _field_view(frames: np.ndarray, offset: int, wire_type: np.dtype, count: int) -> np.ndarray:
        """``count`` fields of ``wire_type`` from byte ``offset`` of every frame (a strided view)."""
        n, length = frames.shape
        return np.ndarray((n, count), wire_type, frames, offset=offset, strides=(length, wire_type.itemsize))

    def check(self, frames: np.ndarray) -> np.ndarray:
        """Which rows are whole feedback frames of this layout."""
        if self.bare:
            return (frames[:, :2] == _HEADER).all(axis=1) & (frames[:, -2:] == _TAIL).all(axis=1)
        return check_frames(frames, self.layout.frame_type, self.layout.addr)

    def values(self, frames: np.ndarray) -> np.ndarray:
        """The values ``(n, 16)`` in ``FEEDBACK_FIELDS`` order held by feedback frames (NaN for the
        fields the layout does not carry), as :meth:`FeedbackLayout.decode` gives them."""
        header = 2 if self.bare else 5
        frames = np.ascontiguousarray(frames)
        n = len(frames)
        values = np.empty((n, len(FEEDBACK_FIELDS)))
        for begin, wire_type, count, scales, kept, targets in self._decoders:
            # The run's fields where they lie in the frames' bytes (a strided view, no copy).
            values[:, targets] = (self._field_view(frames, header + begin, wire_type, count) * scales)[
                :, kept
            ]
        values[:, self._absent] = np.nan
        return values

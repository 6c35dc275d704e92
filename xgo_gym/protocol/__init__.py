"""The XGO serial protocol: frames, the incremental parser, the register map and value codecs.

Pure data in, data out: nothing here does I/O or knows about time, MuJoCo or Gymnasium.

* :mod:`.frames` -- frame layout, checksum, encoders for writes, read requests and replies.
* :mod:`.parser` -- :class:`FrameParser`, which recovers frames from a noisy byte stream.
* :mod:`.codecs` -- conversions between SI values and register bytes.
* :mod:`.registers` -- the Rider's register table.
* :mod:`.feedback` -- :class:`Feedback` and the layout of the automatic feedback stream.
"""

from xgo_gym.protocol.feedback import DEFAULT_LAYOUT, Feedback, FeedbackLayout, LayoutField
from xgo_gym.protocol.frames import (
    MAX_FRAME_LENGTH,
    Frame,
    FrameType,
    checksum,
    encode_frame,
    encode_read_reply,
    encode_read_request,
    encode_write,
)
from xgo_gym.protocol.parser import FrameParser, ParserCounters
from xgo_gym.protocol.registers import (
    BY_ADDRESS,
    BY_NAME,
    REGISTERS,
    Access,
    Register,
    RiderStatus,
    register,
)

__all__ = [
    "Access",
    "BY_ADDRESS",
    "BY_NAME",
    "DEFAULT_LAYOUT",
    "Feedback",
    "FeedbackLayout",
    "Frame",
    "FrameParser",
    "FrameType",
    "LayoutField",
    "MAX_FRAME_LENGTH",
    "ParserCounters",
    "REGISTERS",
    "Register",
    "RiderStatus",
    "checksum",
    "encode_frame",
    "encode_read_reply",
    "encode_read_request",
    "encode_write",
    "register",
]

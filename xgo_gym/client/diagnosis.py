"""What a robot answers: whether it replies to reads, obeys a write TYPE, balances; and why
nothing usable has come (no bytes, the wrong baud rate, a stream framed otherwise)."""

from __future__ import annotations

from collections.abc import Callable

from xgo_gym.client.feedback_sources import STREAM_DETECT_TIME
from xgo_gym.errors import (
    FeedbackError,
    ReadTimeoutError,
)
from xgo_gym.link.base import DEFAULT_BAUDRATE
from xgo_gym.protocol.frames import (
    Frame,
)
from xgo_gym.protocol.registers import (
    RiderMode,
)

#: Bytes in no frame, after 0x08 = 1, that tell a stream framed otherwise from line noise (a
#: 50 Hz stream of 10-byte frames sends 150 in :data:`STREAM_DETECT_TIME`).
UNFRAMED_STREAM_BYTES = 100


class Diagnosis:
    """Questions to the robot and the diagnosis of silence. Part of :class:`~xgo_gym.rider.Rider`."""

    def wait_for_balancing(
        self, timeout: float, wait_out: tuple[int, ...] = (RiderMode.WAITING_UPRIGHT,)
    ) -> int:
        """Read the mode (0x02) every 0.1 s of link time while it is one of ``wait_out`` (the stock
        start, 253, by default), for at most ``timeout`` s; returns the last mode read (1 once the
        robot balances). Stream feedback keeps arriving meanwhile."""
        deadline = self.link.clock() + timeout
        while True:
            mode = self.read_status()
            if mode not in wait_out or self.link.clock() >= deadline:
                return mode
            self.wait(min(0.1, max(0.0, deadline - self.link.clock())))

    def obeys_write_type(
        self,
        write_type: int,
        wait: float = STREAM_DETECT_TIME,
        is_stream_frame: Callable[[Frame], bool] | None = None,
    ) -> bool:
        """Whether the robot obeys writes of TYPE ``write_type``, tested on its running stream: the
        stream is switched off with that TYPE (it must fall silent within ``wait`` s) and on again
        (a frame must arrive within ``wait``). The stream runs afterwards either way, and the
        client's own :attr:`write_type` is unchanged. ``is_stream_frame`` tells the stream's
        frames (default: those of the profile's layout; the probe, which has no layout yet,
        passes its own)."""
        if is_stream_frame is None:
            layout = self.layout
            if layout is None:
                raise FeedbackError("the write test needs a stream, and the robot profile declares none")

            def is_stream_frame(frame: Frame) -> bool:
                return layout.matches(frame.type, frame.addr, frame.payload)

        arrived = 0
        listener = self.frame_listener

        def count(frame: Frame, t: float) -> None:
            nonlocal arrived
            arrived += is_stream_frame(frame)
            if listener is not None:
                listener(frame, t)

        kept = self.write_type
        self.use_write_type(write_type)
        self.frame_listener = count
        try:
            self.set_feedback(False)
            self.wait(wait)  # frames already on their way, and the firmware's own latency
            before = arrived
            self.wait(wait)
            if arrived != before:
                return False
            self.set_feedback(True)
            deadline = self.link.clock() + wait
            while arrived == before and (remaining := deadline - self.link.clock()) > 0:
                self._take_in(remaining)
            return arrived != before
        finally:
            self.frame_listener = listener
            self.use_write_type(kept)

    def answers_reads(self, retries: int | None = None) -> bool:
        """Whether the robot answers a read (of its status); ``retries`` overrides
        :attr:`read_retries`."""
        status = self.register("status")
        try:
            status.decode(self.read_raw(status.address, status.size, retries=retries))
        except ReadTimeoutError:
            return False
        return True

    def _diagnose(self, seen: dict[str, float], answers_reads: bool, unframed_bytes: int = 0) -> str:
        expected = self.layout.describe_frames() if self.layout is not None else "none"
        if seen:
            arrived = ", ".join(f"{key} at {rate:.0f}/s" for key, rate in sorted(seen.items()))
            return (
                f"frames arrive that match no layout of the robot profile ({arrived}; the profile "
                f"expects {expected}): run `xgo-gym probe --port PORT --out robot.json` and pass that profile"
            )
        if answers_reads and unframed_bytes >= UNFRAMED_STREAM_BYTES:
            return (
                f"the robot replies to reads, but after 0x08 = 1 {unframed_bytes} bytes arrived that form no "
                f"frame the profile expects ({expected}): its stream is framed otherwise (bare frames, say): "
                "run `xgo-gym probe --port PORT --out robot.json` and pass that profile, or use feedback='polled'"
            )
        if answers_reads:
            return (
                "the robot replies to reads but sends no stream after 0x08 = 1: use feedback='polled' "
                "(or feedback='auto')"
            )
        return self.silence_diagnosis()

    def silence_diagnosis(self) -> str:
        """Why nothing usable has come from the robot: no bytes at all (port, power, baud rate), or
        bytes that form no valid frame (most likely a baud rate other than the robot's)."""
        counters = self.parser.counters
        baud = getattr(self.link, "baudrate", DEFAULT_BAUDRATE)
        if counters.bytes_fed and not counters.frames_ok:
            return (
                f"{counters.bytes_fed} bytes arrived from the robot but not one valid frame among them: "
                f"the line probably runs at another baud rate than this port's {baud} (the Rider's "
                f"default is {DEFAULT_BAUDRATE}; try the robot's with --baud / baudrate=), or another "
                "device is on this port"
            )
        rate = (
            str(baud)
            if baud == DEFAULT_BAUDRATE
            else f"this port's {baud}; the Rider's default is {DEFAULT_BAUDRATE}"
        )
        return f"no bytes at all from the robot: check the port, the power switch and the baud rate ({rate})"

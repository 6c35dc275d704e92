"""A scripted fake driver board on a pseudo-terminal, for tests of the link and the client.

It is deliberately not the virtual Rider: it answers reads from a fixed table and records writes,
so that a test states exactly what the board does.
"""

from __future__ import annotations

import os
import pty
import select
import threading
import time
import tty
from dataclasses import dataclass, field

from xgo_gym.protocol.feedback import Feedback
from xgo_gym.protocol.frames import WRITE_TYPES, FrameType, encode_frame, encode_read_reply
from xgo_gym.protocol.parser import FrameParser
from xgo_gym.protocol.profile import RICH_PROFILE


@dataclass
class Script:
    """What the fake board does besides answering reads from ``registers``."""

    registers: dict[int, bytes] = field(default_factory=dict)
    drop_replies: int = 0
    """Ignore this many read requests before answering."""
    foreign_frame_before_reply: bytes | None = None
    """Send these bytes before every reply (a wrong-address reply, garbage, ...)."""
    stream_feedback: Feedback | None = None
    """Stream this feedback every 20 ms."""
    ack_firmware_update: bool = False


class FakeBoard:
    """A thread that plays a driver board on the master side of a pty."""

    def __init__(self, script: Script | None = None) -> None:
        self.script = script or Script()
        self.master, self.slave = pty.openpty()
        tty.setraw(self.slave)
        self.device = os.ttyname(self.slave)
        self.writes: list[tuple[int, int, bytes]] = []
        self.read_requests: list[tuple[int, int]] = []
        self._parser = FrameParser()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _send(self, data: bytes) -> None:
        os.write(self.master, data)

    def _run(self) -> None:
        next_feedback = time.monotonic()
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.master], [], [], 0.005)
                if ready:
                    self._handle(os.read(self.master, 4096))
                if self.script.stream_feedback is not None and time.monotonic() >= next_feedback:
                    next_feedback += 0.02
                    payload = RICH_PROFILE.stream.encode(self.script.stream_feedback)
                    self._send(
                        encode_frame(RICH_PROFILE.stream.frame_type, RICH_PROFILE.stream.addr, payload)
                    )
            except OSError:
                return

    def _handle(self, data: bytes) -> None:
        for frame in self._parser.feed(data):
            if frame.type in WRITE_TYPES:
                self.writes.append((frame.type, frame.addr, frame.payload))
                if frame.addr == 0x05 and self.script.ack_firmware_update:
                    self._send(encode_frame(FrameType.READ_REPLY, 0x05, b"\x55"))
            elif frame.type == FrameType.READ:
                count = frame.payload[0]
                self.read_requests.append((frame.addr, count))
                if self.script.drop_replies > 0:
                    self.script.drop_replies -= 1
                    continue
                if self.script.foreign_frame_before_reply is not None:
                    self._send(self.script.foreign_frame_before_reply)
                if frame.addr in self.script.registers:
                    self._send(encode_read_reply(frame.addr, self.script.registers[frame.addr][:count]))

    def written(self, addr: int) -> list[bytes]:
        """Payloads written to ``addr``, oldest first."""
        return [payload for _, a, payload in self.writes if a == addr]

    def wait_for_writes(self, count: int, timeout: float = 2.0) -> None:
        """Block until at least ``count`` writes have arrived."""
        deadline = time.monotonic() + timeout
        while len(self.writes) < count and time.monotonic() < deadline:
            time.sleep(0.002)

    def unplug(self) -> None:
        """Close the master side, as if the USB adapter were pulled out."""
        self._stop.set()
        self._thread.join()
        os.close(self.master)
        self.master = -1

    def close(self) -> None:
        """Stop the thread and release the pty."""
        self._stop.set()
        self._thread.join()
        for fd in (self.master, self.slave):
            if fd >= 0:
                os.close(fd)
        self.master = self.slave = -1

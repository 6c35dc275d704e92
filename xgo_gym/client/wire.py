"""The client's wire: registers by name or address, writes, reads (retried, checked), and taking
in whatever arrives (stream feedback kept). :class:`~xgo_gym.rider.Rider` is built on it."""

from __future__ import annotations

from contextlib import contextmanager
from functools import cache
from typing import Any

from xgo_gym.errors import (
    ReadTimeoutError,
    RegisterError,
)
from xgo_gym.protocol.frames import (
    OVERHEAD,
    Frame,
    FrameType,
    encode_read_request,
    encode_write,
)
from xgo_gym.protocol.parser import FrameParser
from xgo_gym.protocol.registers import (
    BY_NAME,
    Access,
    Register,
)


@cache
def _setpoint_frames(write_type: int) -> dict[str, tuple[bytes, ...]]:
    """Every frame a one-byte set-point write can be, by register, built once per write type:
    writes are the hot path, and a client is built per replay of a calibration fit."""
    return {
        name: tuple(encode_write(BY_NAME[name].address, bytes((b,)), write_type) for b in range(256))
        for name in ("speed", "yaw_rate", "height", "roll")
    }


class RegisterWire:
    """Registers, writes and reads over the client's link, and the receive loop that keeps stream
    feedback current. Part of :class:`~xgo_gym.rider.Rider` (it sets the attributes used here)."""

    def register(self, key: int | str) -> Register:
        """This robot's register by name or address; raises :class:`RegisterError` if unknown."""
        table = self.registers if isinstance(key, str) else self.profile.registers_by_address
        try:
            return table[key]
        except (KeyError, TypeError):
            shown = f"0x{key:02X}" if isinstance(key, int) and not isinstance(key, bool) else repr(key)
            raise RegisterError(f"unknown register {shown}") from None

    def write(self, key: int | str, value: Any) -> None:
        """Write one register by name or address, after encoding ``value`` with its codec.

        Registers that can harm the robot (calibration, firmware update, Bluetooth name) are
        refused here: use their dedicated methods.
        """
        reg = self.register(key)
        if reg.explicit_only:
            raise RegisterError(
                f"register 0x{reg.address:02X} ({reg.name}) is only written by its dedicated method"
            )
        if reg.name in self._setpoint_frames:
            self._set_point(reg.name, value)  # the safety caps hold for generic writes too
        else:
            self._write(reg, value)

    def take_bare_frames(self, payload_size: int) -> None:
        """Parse bare frames of ``payload_size`` bytes from now on (``55 00 | payload | 00 AA``,
        :data:`~xgo_gym.protocol.frames.BARE`), besides framed ones: for the probe, which finds
        how a stream is framed before it knows its layout."""
        counters = self.parser.counters
        self.parser = FrameParser(bare_payload_size=payload_size)
        self.parser.counters = counters

    def use_write_type(self, write_type: int) -> None:
        """Send every write from now on with TYPE ``write_type`` (0x00 or 0x01)."""
        self.write_type = int(write_type)
        self._setpoint_frames = _setpoint_frames(self.write_type)

    def _write(self, reg: Register, value: Any) -> None:
        self.write_raw(reg.address, reg.encode(value))

    def write_raw(self, addr: int, data: bytes) -> None:
        """Send a write frame of raw bytes (no register checks: for experiments)."""
        self.link.write(encode_write(addr, data, self.write_type))
        self.counters.writes += 1

    def read(self, key: int | str) -> Any:
        """Read and decode one readable register by name or address.

        Raises:
            RegisterError: the register is unknown or write-only.
            ReadTimeoutError: no valid reply after ``1 + read_retries`` attempts.
        """
        reg = self.register(key)
        if reg.access is not Access.READ:
            raise RegisterError(f"register 0x{reg.address:02X} ({reg.name}) is write-only")
        return reg.decode(self.read_raw(reg.address, reg.size))

    def read_raw(
        self, addr: int, count: int, *, retries: int | None = None, also_accept: int | None = None
    ) -> bytes:
        """Request ``count`` bytes from ``addr`` and return the reply's payload.

        ``also_accept`` is a second reply length taken as an answer (a board that answers a
        spanning read with the first register only); ``retries`` overrides :attr:`read_retries`.
        """
        request = encode_read_request(addr, count)
        timeout = self.link.reply_timeout(len(request), count + OVERHEAD)
        self.counters.reads += 1
        attempts = 1 + (self.read_retries if retries is None else retries)
        lengths = (count, also_accept)
        for attempt in range(attempts):
            if attempt:
                self.counters.read_retries += 1
            self.link.write(request)
            deadline = self.link.clock() + timeout
            while (remaining := deadline - self.link.clock()) > 0:
                for frame in self._receive(remaining):
                    if (
                        frame.type == FrameType.READ_REPLY
                        and frame.addr == addr
                        and len(frame.payload) in lengths
                    ):
                        if self._reply_log is not None:
                            self._reply_log.append(frame.encode())
                        return frame.payload
                    self.counters.unexpected_frames += 1
        self.counters.read_failures += 1
        raise ReadTimeoutError(
            f"no valid reply to a read of {count} bytes at 0x{addr:02X} after {attempts} "
            f"attempts of {timeout * 1e3:.0f} ms (parser: {self.parser.counters.as_dict()})"
        )

    def read_many(self, names: tuple[str, ...] | list[str], *, retries: int | None = None) -> dict[str, Any]:
        """Read and decode several readable registers with as few round trips as the board allows
        (see :meth:`read_many_raw`)."""
        raw = self.read_many_raw(names, retries=retries)
        return {name: self.registers[name].decode(data) for name, data in raw.items()}

    def read_many_raw(
        self, names: tuple[str, ...] | list[str], *, retries: int | None = None
    ) -> dict[str, bytes]:
        """Several readable registers' bytes, with as few round trips as the board allows.

        Registers at adjacent addresses are read in one request that spans them, as the vendor
        document describes reads ("continuously read data starting from the first address"). A
        board that answers such a read with the first register only is remembered, and from then
        on each register is read on its own.
        """
        regs = sorted((self.register(name) for name in names), key=lambda r: r.address)
        for reg in regs:
            if reg.access is not Access.READ:
                raise RegisterError(f"register 0x{reg.address:02X} ({reg.name}) is write-only")
        values: dict[str, bytes] = {}
        for group in _adjacent_groups(regs):
            if len(group) == 1 or self._span_reads is False:
                for reg in group:
                    values[reg.name] = self.read_raw(reg.address, reg.size, retries=retries)
                continue
            total = sum(reg.size for reg in group)
            payload = self.read_raw(group[0].address, total, retries=retries, also_accept=group[0].size)
            if len(payload) == total:
                self._span_reads = True
                values.update(self.profile.split_reply(group[0].address, payload))
            else:
                self._span_reads = False
                values[group[0].name] = payload
                for reg in group[1:]:
                    values[reg.name] = self.read_raw(reg.address, reg.size, retries=retries)
        return values

    @property
    def latest_feedback_bytes(self) -> bytes:
        """Every frame :attr:`latest_feedback` was built from, as wire bytes (the stream frame and
        the read replies that completed it, or the replies of a poll)."""
        if self._feedback_bytes is not None:
            return self._feedback_bytes
        return self.latest_feedback_frame.encode() if self.latest_feedback_frame is not None else b""

    @property
    def span_reads(self) -> bool | None:
        """Whether the board answers reads that span adjacent registers (None: not tried yet)."""
        return self._span_reads

    @contextmanager
    def _logging_replies(self, first: bytes = b""):
        """Within the block, the read replies received are logged (after ``first``) in the list
        it yields: the bytes a polled or completed packet is built from. The caller makes them
        :attr:`latest_feedback_bytes` only for a packet it keeps, so that a poll that timed out or
        was implausible leaves the bytes of the packet still current."""
        self._reply_log = [first] if first else []
        try:
            yield self._reply_log
        finally:
            self._reply_log = None

    def wait(self, duration: float) -> None:
        """Let ``duration`` seconds of link time pass, taking in whatever arrives (stream feedback
        stays current). On the simulator this advances simulated time; on a port, wall time."""
        deadline = self.link.clock() + duration
        while (remaining := deadline - self.link.clock()) > 0:
            self._take_in(remaining)

    def poll(self) -> None:
        """Take in whatever bytes have arrived, without waiting (updates :attr:`latest_feedback`)."""
        self._take_in(0.0)

    def _take_in(self, timeout: float) -> None:
        """Read once: stream feedback is kept, any other frame counted as unexpected."""
        self.counters.unexpected_frames += len(self._receive(timeout))

    def _receive(self, timeout: float) -> list[Frame]:
        """Read once from the link; keep stream feedback, return every other frame."""
        others = []
        layout = self.layout
        listener = self.frame_listener
        data = self.link.read(timeout)
        if self.byte_listener is not None:
            self.byte_listener(data)
        for frame in self.parser.feed(data):
            if listener is not None:
                listener(frame, self.link.clock())
            if layout is not None and layout.matches(frame.type, frame.addr, frame.payload):
                feedback = layout.decode(frame.payload)
                now = self.link.clock()
                if not self.plausibility.accept(feedback, now):
                    self.counters.implausible_feedback += 1
                    continue
                self.latest_feedback = feedback
                self.latest_feedback_time = now
                self.latest_feedback_frame = frame
                self._feedback_bytes = None  # encoded only when asked for: this is the hot path
                self.counters.feedback_frames += 1
            else:
                others.append(frame)
        return others

    def link_counters(self) -> dict[str, int]:
        """Parser and client counters in one flat dict."""
        return {**self.parser.counters.as_dict(), **self.counters.as_dict()}


def _adjacent_groups(regs: list[Register]) -> list[list[Register]]:
    """Registers (sorted by address) in runs of consecutive addresses."""
    groups: list[list[Register]] = []
    for reg in regs:
        if groups and reg.address == groups[-1][-1].address + 1:
            groups[-1].append(reg)
        else:
            groups.append([reg])
    return groups

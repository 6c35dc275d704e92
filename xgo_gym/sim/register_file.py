"""The board's side of the wire: frames in, register memory, replies out.

A :class:`RegisterFile` parses the host's bytes, holds each written register's raw bytes, hands
decoded values to the firmware's handler for that register, and answers reads from memory or
from the sensors. It knows no physics: the firmware (:class:`~xgo_gym.sim.virtual_rider.VirtualRider`)
gives it a handler per register and a sensor reader.

* Writes with TYPE 0x00 and 0x01 both work; a write longer than its register continues at the
  next address; malformed frames, unknown addresses and invalid values are counted and ignored.
* A write takes effect :attr:`RegisterFile.latency` seconds after it arrives (the firmware applies
  due writes at the start of each tick); reads are answered at once.
* How a read is answered is the profile's ``read_replies``: ``"fixed"`` (the stock firmware),
  the address's own register, whatever count was asked, and nothing at all for an address that
  is not a readable register; ``"spanning"``, ``count`` bytes from the first address on,
  continuing through the registers that follow (as the vendor document describes reads; a count
  no larger than the first register gets that register's own bytes).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from xgo_gym.counters import Counters
from xgo_gym.errors import ProtocolError
from xgo_gym.protocol.frames import MAX_PAYLOAD_LENGTH, FrameType, encode_frame
from xgo_gym.protocol.parser import FrameParser
from xgo_gym.protocol.profile import RobotProfile
from xgo_gym.protocol.registers import BY_NAME, Access

#: Registers whose value is checked against its codec before anything is stored.
_VALIDATED_BEFORE_STORING = frozenset({"action", "performance_mode", "set_origin", "firmware_update"})

#: What the firmware does when a register is written: ``handler(addr, raw, value)``.
WriteHandler = Callable[[int, bytes, object], None]


@dataclass
class BoardCounters(Counters):
    """What the virtual board has received and done."""

    frames_received: int = 0
    writes_applied: int = 0
    writes_rejected: int = 0
    reads_answered: int = 0
    reads_rejected: int = 0
    frames_ignored: int = 0
    feedback_sent: int = 0


class RegisterFile:
    """Register memory behind a frame parser, as one robot profile lays it out.

    Args:
        profile: the wire format (register table and codecs).
        handlers: the firmware's reaction to a write, by register name.
        read_sensor: the encoded bytes of a read-only register, by name.
        counters: where frames, reads and writes are counted.
    """

    def __init__(
        self,
        profile: RobotProfile,
        handlers: dict[str, WriteHandler],
        read_sensor: Callable[[str], bytes],
        counters: BoardCounters,
    ) -> None:
        self._by_address = profile.registers_by_address
        self._fixed_reads = profile.read_replies == "fixed"
        self.write_types = frozenset(profile.write_types)
        """The write TYPEs this board obeys (a write frame of another TYPE is ignored)."""
        self._handlers = handlers
        self._read_sensor = read_sensor
        self.counters = counters
        self.parser = FrameParser()
        self.memory: dict[int, bytes] = {}
        """The raw bytes of every register written (or initialized), by address."""
        self.output = bytearray()
        """Bytes the board has sent and nobody has taken yet."""
        self.latency = 0.0
        """Host-to-board latency, s: a write takes effect this long after it arrives."""
        self._delayed_writes: deque[tuple[float, int, bytes]] = deque()

    def reset(self) -> None:
        """Power-on: registers at their initial values, nothing pending, nothing unsent."""
        self.memory.clear()
        self.memory.update({r.address: r.initial for r in self._by_address.values() if r.initial is not None})
        self.output.clear()
        self._delayed_writes.clear()
        self.parser.reset()

    def receive(self, data: bytes, now: float) -> None:
        """Bytes from the host at simulated time ``now``: act on every complete frame."""
        for frame in self.parser.feed(data):
            self.counters.frames_received += 1
            if frame.type in self.write_types:
                if self.latency > 0.0:
                    self._delayed_writes.append((now + self.latency, frame.addr, frame.payload))
                else:
                    self.write(frame.addr, frame.payload)
            elif frame.type == FrameType.READ:
                self._read(frame.addr, frame.payload[0] if len(frame.payload) == 1 else 0)
            else:
                self.counters.frames_ignored += 1

    def apply_due_writes(self, now: float) -> None:
        """Apply the writes whose latency has passed by ``now``."""
        delayed = self._delayed_writes
        while delayed and delayed[0][0] <= now + 1e-9:
            _, addr, payload = delayed.popleft()
            self.write(addr, payload)

    @property
    def writes_pending(self) -> bool:
        """Whether writes are waiting out their latency."""
        return bool(self._delayed_writes)

    def pending_writes(self) -> list[tuple[float, int, bytes]]:
        """The writes waiting out their latency, oldest first: (due time, address, payload)."""
        return list(self._delayed_writes)

    def replace_pending_writes(self, writes: list[tuple[float, int, bytes]]) -> None:
        """Wait out ``writes`` (oldest first, as :meth:`pending_writes` gives them) instead."""
        self._delayed_writes = deque(writes)

    def send(self, frame_type: int, addr: int, payload: bytes) -> None:
        """Queue a frame for the host."""
        self.output += encode_frame(frame_type, addr, payload)

    def take_output(self) -> bytes:
        """The bytes the board has sent since the last call."""
        data = bytes(self.output)
        self.output.clear()
        return data

    def write(self, addr: int, data: bytes) -> None:
        """Store and act on ``data`` written at ``addr``, continuing at the next address once a
        register is full."""
        position = 0
        while position < len(data):
            reg = self._by_address.get(addr)
            if reg is None or reg.access is not Access.WRITE:
                self.counters.writes_rejected += 1
                position += 1
                addr += 1
                continue
            size = len(data) - position if reg.name == "bluetooth_name" else reg.size
            chunk = data[position : position + size]
            position += size
            addr += 1
            try:
                value = reg.decode(chunk)
                if reg.name in _VALIDATED_BEFORE_STORING:
                    BY_NAME[reg.name].codec.encode(value)
                self.memory[reg.address] = chunk
                handler = self._handlers.get(reg.name)
                if handler is not None:
                    handler(reg.address, chunk, value)
            except ProtocolError:
                self.counters.writes_rejected += 1
                continue
            self.counters.writes_applied += 1

    def _read(self, addr: int, count: int) -> None:
        reg = self._by_address.get(addr)
        if reg is None or (self._fixed_reads and reg.access is not Access.READ):
            self.counters.reads_rejected += 1
            return
        data = self._register_bytes(reg)
        if self._fixed_reads:
            count = 0
        next_address = addr + 1
        while len(data) < count:
            following = self._by_address.get(next_address)
            if following is None or len(data) + following.size > min(count, MAX_PAYLOAD_LENGTH):
                break
            data += self._register_bytes(following)
            next_address += 1
        self.send(FrameType.READ_REPLY, addr, data)
        self.counters.reads_answered += 1

    def _register_bytes(self, reg) -> bytes:
        if reg.access is Access.READ:
            return self._read_sensor(reg.name)
        return self.memory.get(reg.address, bytes(reg.size))

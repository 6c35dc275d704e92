"""Fault injection: what a real serial line does to bytes, on purpose and reproducibly.

:class:`FaultInjector` corrupts a byte stream (drops, bit flips, duplicates, bursts of noise) with
per-byte rates and a seed, and counts exactly what it did. :class:`FaultyLink` wraps any link with
one injector per direction, can hold bytes back (delay) and can disconnect after a while. Use it
in tests, in the simulator (``gym.make(..., faults={...})``) and in the soak benchmark.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, fields

import numpy as np

from xgo_gym.counters import Counters
from xgo_gym.errors import LinkDisconnectedError
from xgo_gym.link.base import Link


@dataclass(frozen=True)
class FaultProfile:
    """Rates of each fault; all default to none.

    Attributes:
        drop: probability that a byte is lost.
        flip: probability that a byte has one random bit flipped.
        duplicate: probability that a byte arrives twice.
        burst: probability, per byte, that a burst of random noise is inserted before it.
        burst_length: (shortest, longest) burst, bytes.
        delay: probability, per read, that the bytes received are held back for ``delay_time``.
        delay_time: seconds (of the link's clock) delayed bytes are held.
        disconnect_after: seconds of the link's clock after which the link fails for good.
        seed: seeds every random choice.
    """

    drop: float = 0.0
    flip: float = 0.0
    duplicate: float = 0.0
    burst: float = 0.0
    burst_length: tuple[int, int] = (1, 16)
    delay: float = 0.0
    delay_time: float = 0.05
    disconnect_after: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("drop", "flip", "duplicate", "burst", "delay"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"fault rate {name} must be in [0, 1], got {value!r}")
        low, high = self.burst_length
        if not 1 <= low <= high:
            raise ValueError(f"burst_length must be 1 <= shortest <= longest, got {self.burst_length}")

    @classmethod
    def from_dict(cls, data: dict) -> FaultProfile:
        """A profile from plain data (unknown keys are an error)."""
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ValueError(f"unknown fault(s) {sorted(unknown)}; known: {sorted(known)}")
        values = dict(data)
        if "burst_length" in values:
            values["burst_length"] = tuple(values["burst_length"])
        return cls(**values)


@dataclass
class FaultCounters(Counters):
    """What an injector did."""

    bytes_in: int = 0
    bytes_out: int = 0
    dropped: int = 0
    flipped: int = 0
    duplicated: int = 0
    bursts: int = 0
    burst_bytes: int = 0
    delays: int = 0


@dataclass
class FaultInjector:
    """Corrupts byte chunks according to a :class:`FaultProfile`."""

    profile: FaultProfile
    rng: np.random.Generator = field(init=False)
    counters: FaultCounters = field(default_factory=FaultCounters)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.profile.seed)

    @property
    def active(self) -> bool:
        """Whether any byte fault is configured."""
        p = self.profile
        return bool(p.drop or p.flip or p.duplicate or p.burst)

    def apply(self, data: bytes) -> bytes:
        """The chunk as the faulty line delivers it."""
        return self.apply_with_map(data)[0]

    def apply_with_map(self, data: bytes) -> tuple[bytes, np.ndarray]:
        """The corrupted chunk, and which input bytes a fault touched (a boolean per byte)."""
        n = len(data)
        counters = self.counters
        counters.bytes_in += n
        touched = np.zeros(n, dtype=bool)
        if n == 0 or not self.active:
            counters.bytes_out += n
            return bytes(data), touched
        p, rng = self.profile, self.rng
        values = np.frombuffer(bytes(data), dtype=np.uint8).copy()
        draws = rng.random((4, n))
        flip = draws[1] < p.flip
        values[flip] ^= (1 << rng.integers(0, 8, int(flip.sum()))).astype(np.uint8)
        drop = draws[0] < p.drop
        duplicate = (draws[2] < p.duplicate) & ~drop
        burst = draws[3] < p.burst
        touched |= flip | drop | duplicate | burst
        counters.flipped += int(flip.sum())
        counters.dropped += int(drop.sum())
        counters.duplicated += int(duplicate.sum())
        repeats = np.where(drop, 0, np.where(duplicate, 2, 1))
        out = np.repeat(values, repeats)
        if burst.any():
            pieces, start = [], 0
            output_index = np.concatenate([[0], np.cumsum(repeats)])
            for i in np.flatnonzero(burst):
                cut = output_index[i]
                pieces.append(out[start:cut])
                length = int(rng.integers(p.burst_length[0], p.burst_length[1] + 1))
                pieces.append(rng.integers(0, 256, length, dtype=np.uint8))
                counters.bursts += 1
                counters.burst_bytes += length
                start = cut
            pieces.append(out[start:])
            out = np.concatenate(pieces)
        result = out.tobytes()
        counters.bytes_out += len(result)
        return result, touched


class FaultyLink(Link):
    """A link whose bytes suffer a :class:`FaultProfile`, in both directions.

    Args:
        inner: the link to wrap (serial or simulated).
        receive: faults on bytes from the board.
        send: faults on bytes to the board (default: the same rates, another seed).
    """

    def __init__(self, inner: Link, receive: FaultProfile, send: FaultProfile | None = None) -> None:
        self.inner = inner
        self.baudrate = inner.baudrate
        self.response_margin = inner.response_margin
        self.receive_faults = FaultInjector(receive)
        if send is None:
            send = FaultProfile(**{**receive.__dict__, "seed": receive.seed + 1})
        self.send_faults = FaultInjector(send)
        self._held: deque[tuple[float, bytes]] = deque()
        self._started = inner.clock()
        self._disconnected = False

    def restart(self, rng: np.random.Generator) -> None:
        """Draw fresh fault sequences from ``rng`` and drop held-back bytes (a new episode)."""
        for injector in (self.receive_faults, self.send_faults):
            injector.rng = np.random.default_rng(int(rng.integers(2**63)))
        self._held.clear()

    def _check(self) -> None:
        after = self.receive_faults.profile.disconnect_after
        if self._disconnected or (after is not None and self.inner.clock() - self._started >= after):
            self._disconnected = True
            raise LinkDisconnectedError("the link was cut (fault injection: disconnect_after)")

    @property
    def is_open(self) -> bool:
        return not self._disconnected and self.inner.is_open

    def clock(self) -> float:
        return self.inner.clock()

    def reply_timeout(self, request_bytes: int, reply_bytes: int) -> float:
        delay = self.receive_faults.profile.delay_time if self.receive_faults.profile.delay else 0.0
        return self.inner.reply_timeout(request_bytes, reply_bytes) + delay

    def write(self, frame: bytes) -> None:
        self._check()
        data = self.send_faults.apply(frame)
        if data:
            self.inner.write(data)

    def read(self, timeout: float) -> bytes:
        self._check()
        now = self.inner.clock()
        if self._held and self._held[0][0] <= now:
            return self._held.popleft()[1]
        data = self.inner.read(timeout)
        if not data:
            return b""
        data = self.receive_faults.apply(data)
        profile = self.receive_faults.profile
        if profile.delay and self.receive_faults.rng.random() < profile.delay:
            self.receive_faults.counters.delays += 1
            self._held.append((self.inner.clock() + profile.delay_time, data))
            return b""
        return data

    def close(self) -> None:
        self.inner.close()

    def counters(self) -> dict[str, dict[str, int]]:
        """What was injected, per direction."""
        return {
            "receive": self.receive_faults.counters.as_dict(),
            "send": self.send_faults.counters.as_dict(),
        }

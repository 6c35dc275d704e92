"""The probe's read-only part: registers, read latency, and the 0x08 stream."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np

from xgo_gym.errors import ProbeError, ReadTimeoutError
from xgo_gym.link.base import DEFAULT_BAUDRATE
from xgo_gym.probe.motions import LISTEN
from xgo_gym.protocol.frames import (
    BARE,
    BARE_OVERHEAD,
    FRAMINGS,
    HEADER,
    MAX_PAYLOAD_LENGTH,
    TAIL,
    WRITE_TYPES,
    FrameType,
    framing_of,
    other_write_type,
)
from xgo_gym.protocol.parser import FrameParser
from xgo_gym.protocol.profile import RobotProfile
from xgo_gym.protocol.registers import (
    BY_NAME,
    REGISTERS,
    Access,
)
from xgo_gym.rider import Rider

#: Line speeds the probe tries, in this order, when it is not told one: the Rider's default first,
#: then the common UART rates.
COMMON_BAUDRATES = (DEFAULT_BAUDRATE, 230400, 460800, 921600, 1000000, 500000, 57600, 38400, 19200, 9600)


#: Frame types only a host sends.
HOST_FRAME_TYPES = frozenset((*WRITE_TYPES, FrameType.READ))


# ---------------------------------------------------------------- the line speed


def find_baudrate(open_rider: Callable[[int], Rider], rates: tuple[int, ...] = COMMON_BAUDRATES) -> Rider:
    """A client at the first of ``rates`` at which the robot answers a read (reads only: nothing
    moves). ``open_rider(rate)`` opens the port at ``rate``; each rate that gets no answer is closed
    again. :class:`ProbeError` if none does, with what the first rate saw."""
    first_diagnosis = None
    for rate in rates:
        rider = open_rider(rate)
        if rider.answers_reads(retries=1):
            return rider
        first_diagnosis = first_diagnosis or rider.silence_diagnosis()
        rider.close()
    raise ProbeError(
        f"nothing answers on this port at {', '.join(map(str, rates))} baud (at {rates[0]}: {first_diagnosis})"
    )


# ---------------------------------------------------------------- the read-only part


def read_only(rider: Rider, profile: RobotProfile, latency_reads: int = 50) -> dict[str, Any]:
    """Firmware (``None`` if 0x07 does not answer), battery, status, every readable register, read
    latency, and the stream."""
    link = rider.link
    try:
        firmware = rider.read("firmware")
    except ReadTimeoutError as exc:
        if not rider.answers_reads():
            raise ProbeError(f"nothing answers on this port ({exc}): {rider.silence_diagnosis()}") from None
        firmware = None  # a robot that answers reads, but not of its version
    report: dict[str, Any] = {"firmware": firmware}
    registers = {}
    for reg in REGISTERS:
        if reg.access is Access.READ:
            try:
                raw = rider.read_raw(reg.address, reg.size)
                registers[f"0x{reg.address:02X} {reg.name}"] = raw.hex(" ")
            except ReadTimeoutError:
                registers[f"0x{reg.address:02X} {reg.name}"] = None
    report["registers"] = registers
    report["battery"] = rider.read("battery")
    report["status"] = rider.read("status")
    times = []
    for _ in range(latency_reads):
        started = link.clock()
        rider.read_raw(BY_NAME["status"].address, 1)
        times.append(link.clock() - started)
    report["read_latency_ms"] = {
        "p50": round(float(np.percentile(times, 50)) * 1e3, 2),
        "p99": round(float(np.percentile(times, 99)) * 1e3, 2),
        "reads": latency_reads,
    }
    report["span_reads"] = _check_span_reads(rider)
    report["stream"] = listen_to_stream(rider, profile)
    return report


def _check_span_reads(rider: Rider) -> bool:
    rider.read_many_raw(("battery", "status"))
    return bool(rider.span_reads)


def listen_to_stream(rider: Rider, profile: RobotProfile, duration: float = LISTEN) -> dict[str, Any]:
    """Switch 0x08 on for ``duration`` s: which frames arrive, how often, whether they match; and
    which write TYPEs the robot obeys, tested on its stream.

    A robot that sends nothing after 0x08 = 1 written as the client's TYPE is asked again with
    the other TYPE (firmware that takes only one of the two would otherwise look streamless).
    The client writes with the first TYPE obeyed from then on.
    """
    original = rider.write_type
    try:
        groups, stream = _listen_for_frames(rider, profile, duration)
        if not any(not g["echo"] for g in groups):
            rider.use_write_type(other_write_type(original))
            groups, stream = _listen_for_frames(rider, profile, duration)
            if stream is None:
                rider.use_write_type(original)
        write_types = _test_write_types(rider, stream)
        if write_types["value"]:
            rider.use_write_type(write_types["value"][0])
    finally:
        rider.set_feedback(False)
        rider.wait(0.05)
    return {"groups": groups, "stream": stream, "write_types": write_types}


def _listen_for_frames(
    rider: Rider, profile: RobotProfile, duration: float
) -> tuple[list[dict[str, Any]], dict | None]:
    """:func:`_listen`; if bytes arrived but formed no frame, they are searched for bare frames
    (:func:`find_bare_frames`): found, the same bytes are parsed as such, and so is everything
    the client receives from then on."""
    groups, stream, raw, elapsed = _listen(rider, profile, duration)
    if stream is not None or any(not g["echo"] for g in groups):
        return groups, stream
    payload_size = find_bare_frames(raw)
    if payload_size is None:
        return groups, stream
    rider.take_bare_frames(payload_size)
    seen = Counter(
        (f.type, f.addr, len(f.payload)) for f in FrameParser(bare_payload_size=payload_size).feed(raw)
    )
    return _groups(seen, elapsed, profile)


def find_bare_frames(data: bytes, min_frames: int = 5) -> int | None:
    """The payload size of the bare frames (``55 00 | payload | 00 AA``) that follow one another
    in ``data``, if at least ``min_frames`` do; else ``None``. The size that chains the most
    headers into back-to-back frames wins."""
    headers = []
    position = data.find(HEADER)
    while position >= 0:
        headers.append(position)
        position = data.find(HEADER, position + 1)
    starts = set(headers)
    best, best_count = None, min_frames - 1
    for size in range(1, MAX_PAYLOAD_LENGTH + 1):
        span = size + BARE_OVERHEAD
        count = sum(
            1
            for p in headers
            if data[p + span - 2 : p + span] == TAIL and (p + span in starts or p + span == len(data))
        )
        if count > best_count:
            best, best_count = size, count
    return best


def stream_key(stream: dict[str, Any]) -> tuple[int, int, int]:
    """(TYPE, ADDR, payload size) of the frames of a stream the probe heard (a group of
    :func:`listen_to_stream`)."""
    framing = FRAMINGS[stream["framing"]]
    if not framing.checked:
        return BARE, BARE, stream["len"] - framing.overhead
    return int(stream["type"], 16), int(stream["addr"], 16), stream["len"] - framing.overhead


def _listen(
    rider: Rider, profile: RobotProfile, duration: float
) -> tuple[list[dict[str, Any]], dict | None, bytes, float]:
    """0x08 = 1 as the client's write TYPE, then ``duration`` s of listening (the stream stays
    on): the groups of frames heard, the stream among them, the raw bytes, the time listened."""
    seen: Counter[tuple[int, int, int]] = Counter()
    raw = bytearray()
    rider.frame_listener = lambda frame, t: seen.update([(frame.type, frame.addr, len(frame.payload))])
    rider.byte_listener = raw.extend
    try:
        rider.set_feedback(True)
        started = rider.link.clock()
        rider.wait(duration)
        elapsed = rider.link.clock() - started
    finally:
        rider.frame_listener = rider.byte_listener = None
    return (*_groups(seen, elapsed, profile), bytes(raw), elapsed)


def _groups(
    seen: Counter[tuple[int, int, int]], elapsed: float, profile: RobotProfile
) -> tuple[list[dict[str, Any]], dict | None]:
    """The frames heard, by (TYPE, ADDR, payload size), and the stream among them (or None)."""
    groups = []
    for (t, a, n), count in seen.most_common():
        framing = framing_of(t)
        groups.append(
            {
                "framing": framing.name,
                "type": f"0x{t:02X}" if framing.checked else "none",
                "addr": f"0x{a:02X}" if framing.checked else "none",
                "len": n + framing.overhead,
                "frames_per_s": round(count / elapsed, 1),
                "matches_profile": profile.stream is not None
                and (t, a, n)
                == (profile.stream.frame_type, profile.stream.addr, profile.stream.payload_size),
                # A board answers and streams; writes and read requests are the host's own frames,
                # which only a line that echoes (a half-duplex adapter's loopback) brings back.
                "echo": t in HOST_FRAME_TYPES,
            }
        )
    board_groups = [g for g in groups if not g["echo"]]
    stream = board_groups[0] if board_groups and board_groups[0]["frames_per_s"] >= 10 else None
    return groups, stream


def _test_write_types(rider: Rider, stream: dict | None) -> dict[str, Any]:
    """The write TYPEs the stream follows (switched off and on again with each), the client's first."""
    if stream is None:
        return {"value": None, "evidence": "not tested: no stream to switch off and on"}
    key = stream_key(stream)

    def is_stream_frame(frame) -> bool:
        return (frame.type, frame.addr, len(frame.payload)) == key

    first = rider.write_type
    obeyed = [
        t
        for t in (first, other_write_type(first))
        if rider.obeys_write_type(t, is_stream_frame=is_stream_frame)
    ]
    if not obeyed:
        return {"value": None, "evidence": "the stream follows 0x08 written as neither TYPE (always on?)"}
    shown = " and ".join(f"0x{t:02X}" for t in obeyed)
    return {
        "value": obeyed,
        "evidence": f"the stream stopped and started again on 0x08 written as TYPE {shown}",
    }

"""Push feedback frames through a faulty line into the parser and account for every one.

The stream is the robot profile's (default: the stock firmware's bare 45-byte packet, which has no
checksum: every corrupted packet whose header and trailer survive reaches the decoder). Each frame
carries its sequence number (in the odometer field, or the stock odometry's x, 1e-4 a frame, so
that the frames stay physically plausible: every other field moves smoothly within a Rider's
range), so the soak knows which frames the injected faults touched. It checks: no exception; every
untouched frame recovered, in order; the parser's byte accounting equal to what the faulty line
delivered; the frames the parser accepted equal to the untouched frames plus the touched ones it
could not have told apart; the parser's buffer bounded; the process's memory flat from the first
tenth of the run to the end; and the client's plausibility check (value ranges, attitude and
odometer jumps) rejecting fewer than one sent frame in 10^5. It reports how many corrupted frames the
framing (and a framed stream's 8-bit checksum) let through, how many of those the plausibility
check then caught, and how many of the rest are further from the sent frame than a sensor's own
resolution (:data:`HARMLESS`). ``train/soak.py`` prints the figures
and exits with status 1 if any check fails.
"""

from __future__ import annotations

import resource
import time

import numpy as np

from xgo_gym.errors import XgoError
from xgo_gym.link.faults import FaultInjector, FaultProfile
from xgo_gym.protocol.feedback import FEEDBACK_FIELDS, FeedbackLayout
from xgo_gym.protocol.frames import MAX_FRAME_LENGTH
from xgo_gym.protocol.parser import FrameParser
from xgo_gym.protocol.plausibility import PlausibilityCheck
from xgo_gym.protocol.profile import resolve_profile

__all__ = ["HARMLESS", "soak"]

#: Sequence step per frame: tells the frames apart (exact enough in float32 up to 10**6 frames).
SEQUENCE_STEP = 1e-4
#: How far a decoded value may be from the sent one and still be no worse than the sensor that
#: measured it: its resolution, about (battery 1 %, angles 0.5 deg, acceleration 0.2 m/s^2,
#: rates 0.05 rad/s). A corrupted packet within all of these is counted apart, as harmless.
HARMLESS = {
    "battery": 1.0, "status": 0.0, "left_leg": 0.0087, "right_leg": 0.0087, "left_wheel_speed": 0.05,
    "right_wheel_speed": 0.05, "roll": 0.0087, "pitch": 0.0087, "yaw": 0.0087, "accel_x": 0.2,
    "accel_y": 0.2, "accel_z": 0.2, "gyro_x": 0.05, "gyro_y": 0.05, "gyro_z": 0.05, "odometer": 1e-3,
    "odom_x": 1e-3, "odom_y": 1e-3,
}  # fmt: skip


def sequence_field(layout: FeedbackLayout) -> str:
    """The field that carries the sequence number: the odometer, or the stock odometry's x."""
    names = {f.name for f in layout.fields}
    for name in ("odometer", "odom_x"):
        if name in names:
            return name
    raise XgoError("the soak needs a stream with an odometer or the stock odometry (odom_x)")


def values_for(index: int, sequence: str) -> dict[str, float]:
    """The plausible values of frame ``index``: every field moving smoothly, ``sequence`` counting."""
    phase = 2.0 * np.pi * index / 97.0
    wave = float(np.sin(phase))
    values = {
        "battery": 95.0, "status": 1.0, "left_leg": 0.5 + 0.1 * wave, "right_leg": 0.5 - 0.1 * wave,
        "left_wheel_speed": 5.0 * wave, "right_wheel_speed": -5.0 * wave, "roll": 0.05 * wave,
        "pitch": 0.05 * float(np.cos(phase)), "yaw": 0.5 * wave, "accel_x": 0.2 * wave, "accel_y": -0.2 * wave,
        "accel_z": 9.81 + 0.1 * wave, "gyro_x": 0.3 * wave, "gyro_y": -0.3 * wave, "gyro_z": 0.5 * wave,
        "odometer": 0.0, "odom_x": 0.0, "odom_y": 0.01 * wave, "heading": 0.0, "distance": 0.0,
    }  # fmt: skip
    values[sequence] = index * SEQUENCE_STEP
    return values


def frame_for(index: int, layout: FeedbackLayout, sequence: str) -> bytes:
    """A plausible feedback frame whose ``sequence`` field holds ``index`` steps of :data:`SEQUENCE_STEP`."""
    values = values_for(index, sequence)
    return layout.encode_frame(tuple(values[name] for name in FEEDBACK_FIELDS))


def index_of(value: float) -> int:
    """The sequence number a decoded sequence field holds (-1 if none)."""
    return int(round(value / SEQUENCE_STEP)) if np.isfinite(value) and abs(value) < 1e3 else -1


def harmful(feedback, index: int, layout: FeedbackLayout, sequence: str) -> bool:
    """Whether ``feedback`` is further from frame ``index`` than :data:`HARMLESS` allows anywhere."""
    sent = values_for(index, sequence)
    for field in layout.fields:
        if field.name.startswith("_"):
            continue
        error = abs(getattr(feedback, field.name) - sent[field.name])
        if not error <= HARMLESS[field.name]:  # NaN is harmful too
            return True
    return False


def max_rss_mib() -> float:
    """Peak resident memory of this process so far, MiB."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def soak(frames: int, profile: FaultProfile, chunk_frames: int = 1000, seed: int = 0, robot=None) -> dict:
    """Run the soak on ``robot``'s stream (a robot profile; default: the shipped one); returns its
    figures (``ok`` says whether every check passed)."""
    layout = resolve_profile(robot).stream
    if layout is None:
        raise XgoError("the robot profile streams nothing: there is no stream to soak")
    sequence = sequence_field(layout)
    injector = FaultInjector(profile)
    parser = FrameParser(bare_payload_size=layout.bare_payload_size)
    rng = np.random.default_rng(seed)
    size = layout.frame_size
    head = layout.framing.head_bytes
    period = 1.0 / layout.rate_hz
    untouched_total = recovered_untouched = recovered_touched = 0
    spurious = spurious_bytes = spurious_harmful = 0
    plausibility = PlausibilityCheck(frozenset(f.name for f in layout.fields))
    spurious_caught = good_rejected = 0
    in_order = True
    last_index = -1
    max_pending = 0
    rss_after_warmup = None
    started = time.perf_counter()
    for first in range(0, frames, chunk_frames):
        count = min(chunk_frames, frames - first)
        chunk = b"".join(frame_for(i, layout, sequence) for i in range(first, first + count))
        corrupted, touched = injector.apply_with_map(chunk)
        untouched = ~touched.reshape(count, size).any(axis=1)
        untouched_total += int(untouched.sum())
        # Arbitrary read sizes, as a serial port delivers them.
        position = 0
        while position < len(corrupted):
            step = int(rng.integers(1, 200))
            for frame in parser.feed(corrupted[position : position + step]):
                local, plausible, feedback = -1, False, None
                if layout.matches(frame.type, frame.addr, frame.payload):
                    feedback = layout.decode(frame.payload)
                    index = index_of(getattr(feedback, sequence))
                    local = index - first
                    # Arrival time as the client would see it: where in the line the frame ended.
                    plausible = plausibility.accept(feedback, (first + (position + step) / size) * period)
                sent = frame_for(index, layout, sequence) if 0 <= local < count else b""
                if sent and frame.payload == sent[head : head + layout.payload_size]:
                    good_rejected += not plausible
                    if untouched[local]:
                        recovered_untouched += 1
                    else:
                        recovered_touched += 1  # a fault hit it but left it valid (a 1-in-256 sum)
                    in_order &= index > last_index
                    last_index = index
                else:
                    spurious += 1  # accepted yet not a sent frame: the framing's (and checksum's) blind spot
                    spurious_bytes += len(frame.encode())
                    spurious_caught += not plausible
                    # Harm against the frame it most likely was, the one after the last recovered.
                    if plausible and feedback is not None:
                        spurious_harmful += harmful(feedback, last_index + 1, layout, sequence)
            position += step
            max_pending = max(max_pending, parser.pending)
        if rss_after_warmup is None and first + count >= frames // 10:
            rss_after_warmup = max_rss_mib()
    elapsed = time.perf_counter() - started
    c = parser.counters
    figures = {
        "stream": layout.describe_frames(),
        "frames_sent": frames,
        "bytes_sent": frames * size,
        "injected": injector.counters.as_dict(),
        "frames_untouched": untouched_total,
        "untouched_recovered": recovered_untouched,
        "touched_but_valid": recovered_touched,
        "spurious_frames": spurious,
        "frames_hit": frames - untouched_total,
        "spurious_caught_by_plausibility": spurious_caught,
        "spurious_accepted_harmful": spurious_harmful,
        "sent_frames_rejected_by_plausibility": good_rejected,
        "parser": c.as_dict(),
        "max_pending_bytes": max_pending,
        "seconds": elapsed,
        "frames_per_second": frames / elapsed,
        "rss_after_first_tenth_mib": rss_after_warmup,
        "rss_at_end_mib": max_rss_mib(),
    }
    # Bare frames have no length or checksum: a false header in a corrupted frame whose 44th byte
    # on happens to read 00 AA is a frame, and may swallow the next one (1e-5 of frames measured).
    lost = untouched_total - recovered_untouched
    checks = {
        "every untouched frame recovered"
        + ("" if layout.framing.checked else " (bare framing: but < 1e-4 of them)"): lost == 0
        or (not layout.framing.checked and lost < 1e-4 * frames),
        "recovered frames in order": in_order,
        "parser saw every delivered byte": c.bytes_fed == injector.counters.bytes_out,
        "bytes accounted (frames + discarded + pending == fed)": c.bytes_fed
        == (recovered_untouched + recovered_touched) * size
        + spurious_bytes
        + c.bytes_discarded
        + parser.pending,
        "frames accepted == recovered + spurious": c.frames_ok
        == recovered_untouched + recovered_touched + spurious,
        "parser buffer bounded": max_pending < MAX_FRAME_LENGTH,
        # A plausible corrupted frame can become the baseline that the next sent frame is then
        # judged against: a few sent frames may go (a stale step each), never more than 1 in 10^5.
        "plausibility check rejects < 1e-5 of the sent frames": good_rejected < 1e-5 * frames,
        "memory flat (< 5 MiB growth)": figures["rss_at_end_mib"] - (rss_after_warmup or 0) < 5.0,
    }
    figures["checks"] = checks
    figures["ok"] = all(checks.values())
    return figures

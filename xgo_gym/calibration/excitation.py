"""The excitation run: a fixed, documented, capped sequence of set-points that shows the robot's
dynamics, recorded for the calibration (:mod:`xgo_gym.calibration.fitting`).

The sequence (version :data:`SEQUENCE_VERSION`, 20 s at 50 Hz; :data:`SEGMENTS` is the table):

| from (s) | segment | speed (m/s) | yaw rate (rad/s) | height (m) | shows |
|---|---|---|---|---|---|
| 0.0 | rest | 0 | 0 | 0.090 | static lean: centre-of-mass offset |
| 2.0 | speed step | 0.2 | 0 | 0.090 | balance gains, mass, motor strength |
| 4.5 | speed reversal | -0.2 | 0 | 0.090 | the same, harder; latency |
| 6.5 | step to the cap | 0.3 | 0 | 0.090 | the motors nearer their limit |
| 8.0 | stop | 0 | 0 | 0.090 | settling, odometer |
| 10.0 | yaw step | 0 | 1.0 | 0.090 | yaw loop: motor strength, latency |
| 11.5 | yaw reversal | 0 | -1.0 | 0.090 | the same |
| 13.0 | yaw stop | 0 | 0 | 0.090 | |
| 14.0 | crouch | 0 | 0 | 0.066 | servo delay, mass height |
| 15.5 | stretch | 0 | 0 | 0.114 | the same |
| 17.0 | middle, speed chirp | 0.15 sin, 0.5 to 3 Hz | 0 | 0.090 | the balance loop across frequencies |

Every set-point is within :data:`MAX_SPEED` and :data:`MAX_YAW_RATE` (a test checks the table).
Set-point ``k`` is written right after feedback packet ``k`` arrives, the way a policy acts: the
replay in simulation (:func:`drive`) does the same, so recorded and simulated packet ``k`` line up.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from xgo_gym.errors import FeedbackError, XgoError
from xgo_gym.hardware import RIDER_FIRMWARE_PREFIX, EpisodeRecorder, Watchdog, preflight
from xgo_gym.protocol.feedback import FEEDBACK_FIELDS, Feedback
from xgo_gym.rider import FEEDBACK_PERIOD, Rider

#: Bump when the sequence changes: recordings say which one they ran.
SEQUENCE_VERSION = 1
#: The caps of every excitation set-point: m/s and rad/s.
MAX_SPEED = 0.3
MAX_YAW_RATE = 1.0
#: Body heights of the sequence, m (the height register spans 0.060-0.120 m).
MIDDLE_HEIGHT, LOW_HEIGHT, HIGH_HEIGHT = 0.090, 0.066, 0.114
#: Speed chirp: amplitude (m/s) and its frequency sweep (Hz).
CHIRP_AMPLITUDE = 0.15
CHIRP_FREQUENCIES = (0.5, 3.0)
#: Consecutive packets the run may miss before it stops the robot.
MAX_MISSED_PACKETS = 10
#: What an excitation recording's metadata says it is (``"kind"``).
EXCITATION_KIND = "excitation"


@dataclass(frozen=True)
class Segment:
    """One piece of the sequence: constant set-points, or a speed chirp."""

    name: str
    seconds: float
    speed: float = 0.0
    yaw_rate: float = 0.0
    height: float = MIDDLE_HEIGHT
    chirp: bool = False


SEGMENTS: tuple[Segment, ...] = (
    Segment("rest", 2.0),
    Segment("speed step", 2.5, speed=0.2),
    Segment("speed reversal", 2.0, speed=-0.2),
    Segment("step to the cap", 1.5, speed=MAX_SPEED),
    Segment("stop", 2.0),
    Segment("yaw step", 1.5, yaw_rate=MAX_YAW_RATE),
    Segment("yaw reversal", 1.5, yaw_rate=-MAX_YAW_RATE),
    Segment("yaw stop", 1.0),
    Segment("crouch", 1.5, height=LOW_HEIGHT),
    Segment("stretch", 1.5, height=HIGH_HEIGHT),
    Segment("middle, speed chirp", 3.0, chirp=True),
)


def sequence() -> np.ndarray:
    """The set-points, one row per 20 ms step: speed (m/s), yaw rate (rad/s), height (m)."""
    return segment_setpoints(SEGMENTS)


def segment_setpoints(segments: tuple[Segment, ...] | list[Segment]) -> np.ndarray:
    """Segments' set-points, one row per 20 ms step, answered last with neutral set-points."""
    rows = []
    for segment in segments:
        steps = round(segment.seconds / FEEDBACK_PERIOD)
        for k in range(steps):
            speed = segment.speed
            if segment.chirp:
                # A linear sweep: the phase integrates the frequency; it starts and ends near zero.
                t, duration = k * FEEDBACK_PERIOD, segment.seconds
                f0, f1 = CHIRP_FREQUENCIES
                phase = 2.0 * math.pi * (f0 * t + 0.5 * (f1 - f0) * t * t / duration)
                speed = CHIRP_AMPLITUDE * math.sin(phase) * (1.0 - k / steps)
            rows.append((speed, segment.yaw_rate, segment.height))
    rows.append((0.0, 0.0, MIDDLE_HEIGHT))  # the last packet is answered with neutral
    return np.array(rows, dtype=np.float64)


def feedback_row(packet: Feedback | None) -> np.ndarray:
    """A packet as a row of :data:`~xgo_gym.protocol.feedback.FEEDBACK_FIELDS` (NaN: missing)."""
    if packet is None:
        return np.full(len(FEEDBACK_FIELDS), np.nan)
    return np.array([getattr(packet, name) for name in FEEDBACK_FIELDS], dtype=np.float64)


def drive(
    rider: Rider,
    setpoints: np.ndarray,
    on_step: Callable[[int, Feedback | None, np.ndarray], None] | None = None,
    *,
    rows: np.ndarray | None = None,
    timeout: float | None = None,
) -> np.ndarray:
    """Send set-point row ``k`` right after feedback packet ``k``; returns the packets as rows
    (into ``rows`` if given, so that what came before an exception is kept). ``on_step(k, packet,
    row)`` runs after each packet.

    Only the set-points that change are written. The feedback source must have been started. More
    than :data:`MAX_MISSED_PACKETS` missing packets in a row stop the robot and raise
    :class:`~xgo_gym.errors.FeedbackError`.
    """
    if rows is None:
        rows = np.full((len(setpoints), len(FEEDBACK_FIELDS)), np.nan)
    last = (None, None, None)
    missed = 0
    for k, (speed, yaw_rate, height) in enumerate(setpoints):
        packet = rider.next_feedback(timeout)
        missed = 0 if packet is not None else missed + 1
        if missed > MAX_MISSED_PACKETS:
            rider.stop()
            raise FeedbackError(f"no feedback for {missed} packets in a row at step {k}: stopped the robot")
        rows[k] = feedback_row(packet)
        if on_step is not None:
            on_step(k, packet, rows[k])
        if speed != last[0]:
            rider.set_speed(float(speed))
        if yaw_rate != last[1]:
            rider.set_yaw_rate(float(yaw_rate))
        if height != last[2]:
            rider.set_height(float(height))
        last = (speed, yaw_rate, height)
    return rows


def run_excitation(
    rider: Rider,
    out: str | Path,
    *,
    feedback: str = "auto",
    min_battery: int = 30,
    firmware_prefix: str = RIDER_FIRMWARE_PREFIX,
    watchdog: float | None = 3 * FEEDBACK_PERIOD,
    confirm: Callable[[str], bool] | None = None,
    metadata: dict[str, Any] | None = None,
    telemetry=None,
    segments: tuple[Segment, ...] | None = None,
) -> Path | None:
    """Run the sequence on the robot behind ``rider`` and record it into ``out``; returns the
    recording's path (``None`` if the operator did not confirm: nothing was sent).

    The hardware evaluation's safety: a preflight (firmware starting with ``firmware_prefix``,
    battery, balancing), the operator's
    confirmation (``confirm(question)``; ``None``: confirmed), a watchdog that sends neutral
    set-points when the loop stalls for ``watchdog`` s of wall time (``None``: none, for a robot
    in simulated time), and neutral set-points on every exit (Ctrl-C included). An interrupted
    run still writes what it recorded. ``telemetry`` (a :class:`~xgo_gym.telemetry.Telemetry`)
    also gets every step: the feedback and the set-points sent. ``segments`` (a designed plan's,
    :mod:`~xgo_gym.calibration.design`) run instead of the fixed :data:`SEGMENTS`.
    """
    state = preflight(rider, min_battery, firmware_prefix)
    designed = segments is not None
    segments = SEGMENTS if segments is None else tuple(segments)
    if confirm is not None and not confirm(
        f"run the {sum(s.seconds for s in segments):g} s excitation {'plan' if designed else 'sequence'} "
        f"(<= {MAX_SPEED} m/s, <= {MAX_YAW_RATE} rad/s) on the robot?"
    ):
        return None
    started = rider.start_feedback(feedback)
    rider.set_origin()
    recorder = EpisodeRecorder(
        out,
        {
            **(metadata or {}),
            "kind": EXCITATION_KIND,
            "sequence": "designed" if designed else SEQUENCE_VERSION,
            **({"segments": [asdict(s) for s in segments]} if designed else {}),
            "feedback_source": started.source,
            "robot_profile": rider.profile.to_dict(),
            "preflight": state,
            "fields": list(FEEDBACK_FIELDS),
            "action_fields": ["speed (m/s)", "yaw rate (rad/s)", "height (m)"],
        },
    )
    setpoints = segment_setpoints(segments)
    recorder.start()
    guard = Watchdog(rider, deadline=watchdog) if watchdog is not None else None
    end_reason = "interrupted"

    def record(k: int, packet: Feedback | None, row: np.ndarray) -> None:
        if guard is not None:
            guard.kick()
        recorder.step(row, setpoints[k], 0.0, rider.latest_feedback_bytes if packet else None)
        if telemetry is not None:
            telemetry.log_step(k * FEEDBACK_PERIOD, packet, tuple(setpoints[k]), packet is None, None)

    try:
        drive(rider, setpoints, record)
        end_reason = "completed"
    except XgoError as exc:
        end_reason = f"error: {exc}"
        raise
    finally:
        if guard is not None:
            guard.close()
        try:
            if rider.link.is_open:
                rider.stop()
        except XgoError:
            pass  # the link is gone: nothing more can be sent
        path = recorder.finish(
            {
                "end_reason": end_reason,
                "link": rider.link_counters(),
                "watchdog_trips": guard.trips if guard is not None else 0,
            }
        )
    return path

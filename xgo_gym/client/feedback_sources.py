"""Where feedback comes from: the 0x08 stream (completed by reads where it lacks a field), polled
registers, or whichever works; and the 20 ms grid that paces it."""

from __future__ import annotations

import math
import warnings
from collections import Counter
from dataclasses import dataclass, field

from xgo_gym.errors import (
    FeedbackError,
    FeedbackFallbackWarning,
    FeedbackRateWarning,
    ReadTimeoutError,
    WriteTypeWarning,
)
from xgo_gym.protocol.feedback import (
    POLLED_REGISTERS,
    Feedback,
    feedback_from_registers,
    fill_from_registers,
    registers_for,
)
from xgo_gym.protocol.frames import (
    OVERHEAD,
    other_write_type,
)
from xgo_gym.protocol.plausibility import PlausibilityCheck

#: One control step: the client delivers a feedback packet every 20 ms, as the board streams
#: them (a faster stream is paced down to it: see :meth:`Rider.next_feedback`).
FEEDBACK_PERIOD = 0.02
#: How early a stream packet may arrive and still be the next step's, s.
PACING_TOLERANCE = FEEDBACK_PERIOD / 4
#: Where feedback comes from: the 0x08 stream, polled documented registers, or whichever works.
FEEDBACK_SOURCES = ("stream", "polled", "auto")
#: How long ``auto`` (and a stream start) waits for frames that match the profile's layout, s.
STREAM_DETECT_TIME = 0.3


@dataclass
class FeedbackStart:
    """How :meth:`Rider.start_feedback` resolved the feedback source, and what it saw."""

    source: str
    """``"stream"`` or ``"polled"``."""
    reason: str
    completed_by: tuple[str, ...] = ()
    """Registers polled after each stream frame for fields the stream lacks."""
    seen: dict[str, float] = field(default_factory=dict)
    """Frames that arrived while waiting for the stream: ``"TYPE 0x12 ADDR 0x08 LEN 66"`` -> per s."""


class FeedbackSources:
    """Starting a feedback source and delivering its packets on a 20 ms grid. Part of
    :class:`~xgo_gym.rider.Rider`."""

    def read_feedback_polled(self, *, retries: int | None = None, also: tuple[str, ...] = ()) -> Feedback:
        """A :class:`Feedback` built from documented read registers only.

        Fields no documented register holds (legs, wheels, odometer) are NaN. Two round trips on a
        board that answers spanning reads (0x01-0x02 and 0x62-0x65, 72 bytes, about 6 ms of line
        time at 115200 baud), six otherwise.
        """
        names = POLLED_REGISTERS + tuple(r for r in registers_for(also) if r not in POLLED_REGISTERS)
        if self.profile.imu_order == "accel_attitude":  # 0x65 holds the attitude: one read, not four
            names = tuple(n for n in names if n not in ("roll_angle", "pitch_angle", "yaw_angle"))
        return feedback_from_registers(self.read_many(names, retries=retries), self.profile.imu_order)

    def start_feedback(
        self, source: str = "stream", wait: float = STREAM_DETECT_TIME, also: tuple[str, ...] = ()
    ) -> FeedbackStart:
        """Choose and start the feedback source; :meth:`next_feedback` then delivers from it.

        * ``"stream"``: switch the 0x08 stream on and wait up to ``wait`` s for a frame of the
          profile's layout. Fields the layout lacks but a documented register holds are read
          after every stream frame (:attr:`FeedbackStart.completed_by`), and so are the fields
          ``also`` names that the stream lacks (the stock odometry of 0x0B, say).
        * ``"polled"``: switch the stream off and read the documented registers every 20 ms.
        * ``"auto"``: the stream if frames of the profile's layout arrive within ``wait``, else
          polled, with one :class:`FeedbackFallbackWarning` that says what arrived instead.

        Raises:
            FeedbackError: nothing usable arrives; the message tells "no bytes at all" (port,
                power, baud) from "bytes but no valid frame" (the baud rate) from "frames that
                match no layout" (run ``xgo-gym probe``) from "replies to reads but no stream"
                (use ``feedback="polled"``).
        """
        if source not in FEEDBACK_SOURCES:
            raise FeedbackError(
                f"feedback source must be one of {', '.join(FEEDBACK_SOURCES)}; got {source!r}"
            )
        self.feedback_source = None
        self.plausibility = PlausibilityCheck(self.profile.streamed_fields)
        if source in ("stream", "auto") and self.layout is not None:
            discarded = self.parser.counters.bytes_discarded
            seen = self._start_stream(wait)
            if self.feedback_source == "stream":
                missing = (self.profile.documented_fields | set(also)) - self.profile.streamed_fields
                self._completion = registers_for(missing)
                self._step_due = self.latest_feedback_time + FEEDBACK_PERIOD
                self._warn_if_slow()
                return FeedbackStart(
                    "stream", "frames of the profile's layout arrive", self._completion, seen
                )
            self.set_feedback(False)
            answers = self.answers_reads()
            reason = self._diagnose(seen, answers, self.parser.counters.bytes_discarded - discarded)
            if source == "stream" or not answers:
                raise FeedbackError(reason)
            warnings.warn(
                f"feedback='auto' falls back to polling: {reason}", FeedbackFallbackWarning, stacklevel=2
            )
            return self._start_polling(reason, seen, also)
        if source == "stream":
            raise FeedbackError(
                "the robot profile says this robot streams nothing (\"stream\": null): use feedback='polled'"
            )
        self.set_feedback(False)
        if not self.answers_reads():
            raise FeedbackError(self._diagnose({}, answers_reads=False))
        reason = "the profile declares no stream" if source == "auto" else "polled feedback was asked for"
        return self._start_polling(reason, {}, also)

    def _start_polling(
        self, reason: str, seen: dict[str, float], also: tuple[str, ...] = ()
    ) -> FeedbackStart:
        self.feedback_source = "polled"
        self._polled_also = tuple(also)
        self.plausibility = PlausibilityCheck(self.profile.documented_fields | set(also))
        self._completion = ()
        self._last_poll_start = -math.inf
        return FeedbackStart("polled", reason, (), seen)

    def _start_stream(self, wait: float) -> dict[str, float]:
        """:meth:`_wait_for_stream`; if nothing at all arrives, the same with the other write TYPE,
        kept only if the robot obeys it (:meth:`obeys_write_type`): a robot whose firmware takes
        only one of the two TYPEs must not stay deaf to every write of an unprobed profile."""
        seen = self._wait_for_stream(wait)
        if self.feedback_source == "stream" or seen or not self.answers_reads(retries=0):
            return seen
        original = self.write_type
        other = other_write_type(original)
        self.use_write_type(other)
        seen = self._wait_for_stream(wait)
        if self.feedback_source != "stream" or not self.obeys_write_type(other, wait):
            # Silent either way, or a stream that was only slow to follow the first TYPE's switch.
            self.use_write_type(original)
            return seen
        warnings.warn(
            f"the robot started its stream only when 0x08 = 1 was written as TYPE 0x{other:02X}, not "
            f'0x{original:02X}: every write now goes as TYPE 0x{other:02X} (put "write_types": '
            f"[{other}] in the robot profile; xgo-gym probe writes it)",
            WriteTypeWarning,
            stacklevel=3,
        )
        return seen

    def _wait_for_stream(self, wait: float) -> dict[str, float]:
        """Switch the stream on, wait for a frame of the layout; the frames that came instead."""
        self.set_feedback(True)
        arrived, others = self._await_feedback_frame(wait)
        if arrived:
            self.feedback_source = "stream"
        return others

    def _await_feedback_frame(self, wait: float) -> tuple[bool, dict[str, float]]:
        """Whether a frame of the layout arrives within ``wait`` s, and the rate of every other
        kind of frame that came meanwhile."""
        others: Counter[str] = Counter()
        started = self.link.clock()
        before = self.counters.feedback_frames
        deadline = started + wait
        while self.counters.feedback_frames == before:
            remaining = deadline - self.link.clock()
            if remaining <= 0:
                break
            for frame in self._receive(remaining):
                self.counters.unexpected_frames += 1
                others[
                    f"TYPE 0x{frame.type:02X} ADDR 0x{frame.addr:02X} LEN {len(frame.payload) + OVERHEAD}"
                ] += 1
        elapsed = max(self.link.clock() - started, 1e-9)
        return self.counters.feedback_frames > before, {key: n / elapsed for key, n in others.items()}

    @property
    def packet_period(self) -> float:
        """The time between two feedback packets, s: a step (20 ms), or the stream's own period
        where it streams more slowly (a stock robot's 47 a second)."""
        layout = self.layout
        if layout is None or self.feedback_source == "polled":
            return FEEDBACK_PERIOD
        return max(FEEDBACK_PERIOD, 1.0 / layout.rate_hz)

    def next_feedback(self, timeout: float | None = None) -> Feedback | None:
        """The next feedback packet from the started source; ``None`` if none arrives in ``timeout``.

        Streamed: waits for the next step's frame (and reads the registers that complete it). The
        steps keep a 20 ms grid: a frame that arrives more than :data:`PACING_TOLERANCE` before
        its step's time is passed over for a later one, so that a robot streaming faster than 50 Hz
        still gives a packet every 20 ms (the newest), as on the robots a policy trained on; a
        frame late by more than a step moves the grid to it. At 50 Hz every frame is a step's.
        Polled: waits until 20 ms after the previous poll began, then reads the documented
        registers. Before :meth:`start_feedback`, it waits for a stream frame of the profile's
        layout. ``timeout`` defaults to two and a half :attr:`packet_period`.
        """
        if timeout is None:
            timeout = 2.5 * self.packet_period
        if self.feedback_source == "polled":
            return self._next_polled(timeout)
        deadline = self.link.clock() + timeout
        while True:
            seen = self.counters.feedback_frames
            while self.counters.feedback_frames == seen:
                remaining = deadline - self.link.clock()
                if remaining <= 0:
                    return None
                self._take_in(remaining)
            if self._is_due(self.latest_feedback_time):
                break
        if self._completion:
            packet, frame, arrival = (
                self.latest_feedback,
                self.latest_feedback_frame,
                self.latest_feedback_time,
            )
            with self._logging_replies(frame.encode()) as replies:
                try:
                    completion = self.read_many(self._completion, retries=0)
                except ReadTimeoutError:
                    return None
            # A stream frame that came in during the reads is newer than the packet they complete:
            # this step's packet stays the one its bytes hold (the newer frame is passed over).
            self.latest_feedback, self.latest_feedback_frame, self.latest_feedback_time = (
                packet,
                frame,
                arrival,
            )
            fill_from_registers(packet, completion, self.profile.imu_order)
            self._feedback_bytes = b"".join(replies)
        return self.latest_feedback

    def _is_due(self, arrival: float) -> bool:
        """Whether a stream frame received at ``arrival`` is the next step's (and if so, the grid
        moves on a step)."""
        due = self._step_due
        # On a clock that runs forward a frame is never more than a step early: earlier still, the
        # clock was set back (a simulated board's reset). That frame, or one late by more than a
        # step, starts the grid again.
        on_grid = (
            due is not None and due - FEEDBACK_PERIOD - PACING_TOLERANCE <= arrival <= due + FEEDBACK_PERIOD
        )
        if on_grid and arrival < due - PACING_TOLERANCE:
            return False
        self._step_due = (due if on_grid else arrival) + FEEDBACK_PERIOD
        return True

    def _warn_if_slow(self) -> None:
        rate = self.layout.rate_hz
        if rate < 0.9 / FEEDBACK_PERIOD:
            warnings.warn(
                f"the robot profile says this robot streams {rate:g} frames per second, fewer than the "
                f"{1 / FEEDBACK_PERIOD:g} a step of {FEEDBACK_PERIOD * 1000:g} ms needs: each step waits "
                "for a frame, so a policy runs slower here than it was trained to (or use feedback='polled')",
                FeedbackRateWarning,
                stacklevel=3,
            )

    def _next_polled(self, timeout: float) -> Feedback | None:
        link = self.link
        self.wait(self._last_poll_start + FEEDBACK_PERIOD - link.clock())
        self._last_poll_start = link.clock()
        with self._logging_replies() as replies:
            try:
                feedback = self.read_feedback_polled(retries=0, also=self._polled_also)
            except ReadTimeoutError:
                return None
        if not self.plausibility.accept(feedback, link.clock()):
            self.counters.implausible_feedback += 1
            return None
        self._feedback_bytes = b"".join(replies)
        self.latest_feedback = feedback
        self.latest_feedback_time = link.clock()
        self.latest_feedback_frame = None
        self.counters.feedback_frames += 1
        return feedback

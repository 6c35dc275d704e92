"""The stream layout the probe infers: each field's offset, type, byte order and scale, matched
against the polled registers, the motions and the turn (see the package docstring)."""

from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np

from xgo_gym.errors import ProbeError
from xgo_gym.probe.decodings import Assignment, Decoding, candidate_decodings, overlaps
from xgo_gym.probe.evidence import (
    FIELD_UNITS,
    MARGIN_FOR_A_NOISY_FIELD,
    Item,
    PolledRegisters,
    smooth,
    snap,
    trimmed_rms,
)
from xgo_gym.probe.kinematics import KinematicFits
from xgo_gym.probe.motions import ProbeRecording
from xgo_gym.probe.readonly import stream_key
from xgo_gym.protocol.feedback import FeedbackLayout, LayoutField
from xgo_gym.protocol.profile import NAMED_PROFILES
from xgo_gym.protocol.registers import (
    DEG,
)

#: A pause between two stream frames longer than this is not counted in the stream's rate, s.
STREAM_GAP = 0.1


class StreamInference(KinematicFits):
    """Infers a stream layout from recorded payloads and what explains them (see the module docstring)."""

    def __init__(
        self, recording: ProbeRecording, stream: dict[str, Any], polled: PolledRegisters, imu: dict[str, Item]
    ):
        frame_type, addr, length = stream_key(stream)
        self.frame_type, self.addr, self.framing = frame_type, addr, stream["framing"]
        frames = [
            (t, f)
            for t, f in recording.frames
            if (f.type, f.addr, len(f.payload)) == (frame_type, addr, length)
        ]
        if len(frames) < 50:
            raise ProbeError(f"only {len(frames)} stream frames were recorded during the motions")
        self.t = np.array([t for t, _ in frames])
        self.payloads = np.frombuffer(b"".join(f.payload for _, f in frames), dtype=np.uint8).reshape(
            len(frames), length
        )
        self.length = length
        self.recording = recording
        self.polled = polled
        order = imu["imu_order"].value
        accel_scale = imu["imu_accel_scale"].value or 1.0
        gyro_scale = (imu["imu_gyro_scale"].value or DEG) * imu.get("_gyro_sign", Item(1, "", "")).value
        accel_wire, gyro_wire = polled.triples(order)
        accel = accel_wire * accel_scale
        gyro = gyro_wire * (1.0 if order == "accel_attitude" else gyro_scale)
        no_gyro = order == "accel_attitude"
        self.references = {
            "battery": polled.battery,
            "status": polled.status,
            "roll": polled.angles["roll"],
            "pitch": polled.angles["pitch"],
            "yaw": polled.angles["yaw"],
            **{f"accel_{a}": accel[:, k] for k, a in enumerate("xyz")},
            **({} if no_gyro else {f"gyro_{a}": gyro[:, k] for k, a in enumerate("xyz")}),
        }
        if polled.odometry is not None:  # at the polls' instants, as every other reference
            for k, name in enumerate(("odom_x", "odom_y")):
                self.references[name] = np.interp(polled.t, polled.odometry_t, polled.odometry[:, k])
        self.gyro = gyro

    def _at_polls(self, values: np.ndarray) -> np.ndarray:
        return np.interp(self.polled.t, self.t, values)

    def infer(self) -> tuple[FeedbackLayout | None, dict[str, Any]]:
        """The layout (or None if nothing fits) and per-field evidence."""
        best: tuple[float, str, list[Assignment]] | None = None
        for byte_order in ("<", ">"):
            assigned = self._assign(candidate_decodings(self.payloads, byte_order), byte_order)
            score = sum(1.0 - min(a.residual, 1.0) for a in assigned)
            if best is None or score > best[0]:
                best = (score, byte_order, assigned)
        _, byte_order, assigned = best
        if not assigned:
            return None, {
                "byte_order": byte_order,
                "fields": {},
                "unexplained_bytes": list(range(self.length)),
            }
        assigned.sort(key=lambda a: a.candidate.offset)
        fields, covered, position = [], set(), 0
        for a in assigned:
            # Bytes nothing explained: one placeholder each, so that the offsets stay right.
            fields.extend(LayoutField(f"_byte_{i}", "B") for i in range(position, a.candidate.offset))
            fields.append(LayoutField(a.name, a.candidate.type, a.scale, a.unit or ""))
            covered.update(range(a.candidate.offset, a.candidate.offset + a.candidate.size))
            position = a.candidate.offset + a.candidate.size
        fields.extend(LayoutField(f"_byte_{i}", "B") for i in range(position, self.length))
        rate, rate_evidence = self.rate()
        layout = FeedbackLayout(
            fields,
            frame_type=self.frame_type,
            addr=self.addr,
            byte_order=byte_order,
            rate_hz=rate,
            framing=self.framing,
        )
        evidence = {
            "byte_order": byte_order,
            "rate_hz": rate,
            "rate_evidence": rate_evidence,
            "fields": {
                a.name: {
                    "offset": a.candidate.offset,
                    "type": a.candidate.type,
                    "scale": a.scale,
                    "unit": a.unit,
                    "relative_residual": round(a.residual, 4),
                    "confidence": a.confidence,
                    "evidence": a.evidence,
                }
                for a in assigned
            },
            "unexplained_bytes": [i for i in range(self.length) if i not in covered],
        }
        return layout, evidence

    def rate(self) -> tuple[float, str]:
        """Frames per second of the stream (0.1 Hz): frames over the time they span, leaving out
        any gap longer than :data:`STREAM_GAP` (a pause of the stream, frames lost in a burst).
        Frame times are when the host read them, so frames read together count by their number."""
        intervals = np.diff(self.t)
        kept = intervals[intervals <= STREAM_GAP]
        rate = round(len(kept) / float(np.sum(kept)), 1)
        return rate, f"{len(kept) + 1} frames over {float(np.sum(kept)):.2f} s"

    # The order matters: the most distinctive signals claim their bytes first, constants last;
    # within a sensor the axis that the motions move most (gravity, for the accelerometer) fixes
    # the unit of the other two when they have the same type (0.01 m/s^2 and mg are 2 % apart).
    _REGISTER_ORDER = ("yaw", "roll", "pitch", "gyro_z", "gyro_x", "gyro_y", "accel_z", "accel_y",
                       "accel_x", "odom_x", "odom_y", "battery", "status")  # fmt: skip
    _UNIT_LEADERS = {"roll": "yaw", "pitch": "yaw", "gyro_x": "gyro_z", "gyro_y": "gyro_z",
                     "accel_x": "accel_z", "accel_y": "accel_z"}  # fmt: skip

    def _assign(self, candidates: list[Decoding], byte_order: str) -> list[Assignment]:
        taken: set[int] = set()
        assigned: list[Assignment] = []

        def free(c: Decoding) -> bool:
            return not any(i in taken for i in range(c.offset, c.offset + c.size))

        def claim(a: Assignment) -> None:
            assigned.append(a)
            taken.update(range(a.candidate.offset, a.candidate.offset + a.candidate.size))

        by_name: dict[str, Assignment] = {}
        for name in self._REGISTER_ORDER:
            if name not in self.references:  # a robot without a gyroscope
                continue
            leader = by_name.get(self._UNIT_LEADERS.get(name, ""))
            choice = self._best_register_fit(name, [c for c in candidates if free(c)], leader)
            if choice is not None:
                claim(choice)
                by_name[name] = choice
        for a in self._legs([c for c in candidates if free(c)]):
            claim(a)
        wheels = self._wheels([c for c in candidates if free(c)])
        for a in wheels:
            claim(a)
        if wheels:
            odometer = self._odometer([c for c in candidates if free(c)], wheels)
            if odometer is not None:
                claim(odometer)
        assigned = [self._widened(a, candidates, taken) for a in assigned]
        return assigned + self._completed_from_a_shipped_layout(assigned, candidates, byte_order)

    def _completed_from_a_shipped_layout(
        self, assigned: list[Assignment], candidates: list[Decoding], byte_order: str
    ) -> list[Assignment]:
        """The fields the motions could not tell apart, where a shipped profile's stream of this
        frame puts them, if every field the probe did place is where that profile has it (a stock
        robot's forward acceleration chatters with its wheel commands at each 6 ms tick, so the
        stream and the polls, a few ms apart, disagree on it)."""
        if not assigned:
            return []
        placed = {a.name: (a.candidate.offset, a.candidate.type) for a in assigned}
        taken = {
            i for a in assigned for i in range(a.candidate.offset, a.candidate.offset + a.candidate.size)
        }
        for name, profile in NAMED_PROFILES.items():
            layout = profile.stream
            if layout is None or (
                layout.frame_type, layout.addr, layout.payload_size, layout.framing.name, layout.byte_order
            ) != (self.frame_type, self.addr, self.length, self.framing, byte_order):  # fmt: skip
                continue
            offsets = {f.name: (offset, f.type, f) for offset, f in zip(layout.offsets, layout.fields)}
            if any(offsets.get(n, (None, None))[:2] != where for n, where in placed.items()):
                continue
            added = []
            for field_name, (offset, kind, field) in offsets.items():
                size = struct.calcsize(kind)
                if (
                    field_name in placed
                    or field_name.startswith("_")
                    or taken & set(range(offset, offset + size))
                ):
                    continue
                decoding = next((c for c in candidates if (c.offset, c.type) == (offset, kind)), None)
                if decoding is None:
                    continue
                added.append(
                    Assignment(
                        field_name,
                        decoding,
                        field.scale,
                        field.wire_unit or None,
                        1.0,
                        "low",
                        f"not told apart by the motions; where the shipped {name!r} profile puts it, "
                        f"and every one of the {len(placed)} fields placed is where that profile has it",
                    )  # fmt: skip
                )
            return added
        return []

    def _widened(self, a: Assignment, candidates: list[Decoding], taken: set[int]) -> Assignment:
        """An integer whose neighbouring free bytes are its sign extension in every frame is the
        wider integer (int8 -> int16 -> int32): small values leave the high bytes constant."""
        wider = {"b": "h", "B": "H", "h": "i", "H": "I"}
        while a.candidate.type in wider:
            c = a.candidate
            own = set(range(c.offset, c.offset + c.size))
            for wide in candidates:
                if wide.type != wider[c.type] or not wide.offset <= c.offset < wide.offset + wide.size:
                    continue
                extra = set(range(wide.offset, wide.offset + wide.size)) - own
                if not extra & (taken - own) and np.array_equal(wide.values, c.values):
                    taken |= extra
                    a = Assignment(
                        a.name, wide, a.scale, a.unit, a.residual, a.confidence,
                        a.evidence + f"; widened from {c.type} to {wide.type}: the bytes beside it are its sign "
                        "extension in every frame (the narrower type decodes the same over this probe)",
                    )  # fmt: skip
                    break
            else:
                return a
        return a

    def _best_register_fit(
        self, name: str, candidates: list[Decoding], leader: Assignment | None = None
    ) -> Assignment | None:
        """The candidate that a polled register explains best, at a round unit if one fits.

        Each candidate is tried at every round unit of the field (both signs) with the scale held
        fixed, which is immune to the noise that biases a fitted scale; the stream and the polls
        sample the IMU at different instants, so both are smoothed over 0.18 s first.
        """
        reference = self.references[name]
        if np.ptp(reference) < 1e-9:
            return self._constant_fit(name, reference[0], candidates)
        smoothed = smooth(reference)
        norm = float(smoothed @ smoothed)
        null = trimmed_rms(smoothed - smoothed.mean()) / norm
        scored = []
        for c in candidates:
            if np.ptp(c.values) == 0:
                continue
            if (
                leader is not None
                and leader.unit is not None
                and (c.type == "f") == (leader.candidate.type == "f")
            ):
                units = {leader.unit: abs(leader.scale)}
            else:
                units = FIELD_UNITS[name]
            values = smooth(self._at_polls(c.values))
            for unit, u in units.items():
                for signed in (u, -u):
                    error = trimmed_rms(smoothed - signed * values) / norm
                    scored.append((error, c.size if c.type != "f" else 0, c.offset, c, signed, unit))
        if not scored:
            return None
        scored.sort(key=lambda entry: (round(entry[0], 4), entry[1], entry[2]))
        error, _, _, c, scale, unit = scored[0]
        explained = 1.0 - error / null if null > 0 else 0.0
        # Either most of the variation is explained, or (a nearly constant signal such as gravity)
        # the value itself is matched to within a few percent.
        offset_dominated = abs(float(smoothed.mean())) > 3.0 * float(smoothed.std())
        if explained < 0.6 and not (offset_dominated and error < 0.003):
            return None
        explained = max(explained, 0.0)
        residual = math.sqrt(error)
        # The runner-up is the best candidate elsewhere in the frame: one sharing the winner's bytes
        # (the same bytes read as a wider or unsigned type) says nothing about where the field is.
        runner_up = next((e for e in scored[1:] if not overlaps(e[3], c)), None)
        margin = (runner_up[0] / max(error, 1e-12)) if runner_up else math.inf
        confidence = (
            "high"
            if (explained > 0.9 or error < 1e-3) and margin > 2
            else "medium"
            # A mostly-noise field (a sideways acceleration) is explained only in part by polls
            # taken at other instants, but a field nothing else in the frame comes near is found.
            if explained > 0.75 or error < 3e-3 or margin > MARGIN_FOR_A_NOISY_FIELD
            else "low"
        )
        return Assignment(
            name,
            c,
            scale,
            unit,
            residual,
            confidence,
            f"at {unit or 'unit scale'} it explains {100 * explained:.1f} % of the polled register's variation "
            f"(the next best candidate leaves {margin:.1f}x the error)",
        )

    def _constant_fit(self, name: str, value: float, candidates: list[Decoding]) -> Assignment | None:
        """A register that did not change (battery, status): a constant field equal to it at a round unit."""
        for c in sorted(candidates, key=lambda c: (c.size, c.offset)):
            if np.ptp(c.values) != 0 or c.values[0] == 0:
                continue
            scale, unit = snap(value / c.values[0], FIELD_UNITS[name], 1e-6)
            if unit is not None:
                return Assignment(
                    name,
                    c,
                    scale,
                    unit,
                    0.0,
                    "medium",
                    f"constant {c.values[0]:g} on the wire while the register read {value:g} throughout: "
                    f"the smallest free field that equals it ({unit or 'unit scale'}); constant, so "
                    "told from other constant bytes only by position",
                )
        return None

    def _steady(self, t: np.ndarray, register: str) -> np.ndarray:
        """Samples at least 0.4 s after the last change of ``register`` (servo delay and slew are over)."""
        changes = np.array(
            [time for time, name, _ in self.recording.commands if name == register] or [-math.inf]
        )
        last = np.array([changes[changes <= x].max(initial=-math.inf) for x in t])
        return t - last > 0.4

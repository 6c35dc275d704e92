"""What the probe infers from its recording: the IMU's order and units, the set-point signs, the
int16 attitude scale, and the stream layout (see the package docstring for how)."""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from xgo_gym.errors import ProbeError
from xgo_gym.geometry import LEG_LEVER_ARM, LEG_TRAVEL, TRACK_WIDTH, WHEEL_RADIUS, wheel_travel
from xgo_gym.probe.motions import POLLED, SETTLE, SPEED_LSB, YAW_RATE_LSB, ProbeRecording
from xgo_gym.probe.readonly import stream_key
from xgo_gym.protocol.codecs import NEUTRAL_BYTE
from xgo_gym.protocol.feedback import FeedbackLayout, LayoutField
from xgo_gym.protocol.profile import RobotProfile
from xgo_gym.protocol.registers import (
    DEG,
    HEIGHT_CODEC,
)

#: Standard gravity, m/s^2.
GRAVITY = 9.80665

#: Relative tolerances within which a fitted scale snaps to a round unit.
REGISTER_TOLERANCE = 0.02
MODEL_TOLERANCE = 0.2

_ANGLE_UNITS = {"rad": 1.0, "0.01 rad": 0.01, "deg": DEG, "0.1 deg": 0.1 * DEG, "0.01 deg": 0.01 * DEG, "mrad": 1e-3,
                "0.1 mrad": 1e-4, "int16 half-turn": math.pi / 32768}  # fmt: skip
_RATE_UNITS = {"rad/s": 1.0, "deg/s": DEG, "0.1 deg/s": 0.1 * DEG, "0.01 deg/s": 0.01 * DEG,
               "0.01 rad/s": 0.01, "0.001 rad/s": 1e-3, "rpm": 2 * math.pi / 60,
               "LSB (250 dps)": DEG / 131.0, "LSB (500 dps)": DEG / 65.5, "LSB (2000 dps)": DEG / 16.4}  # fmt: skip
_ACCEL_UNITS = {"m/s^2": 1.0, "g": GRAVITY, "mg": GRAVITY / 1000, "0.01 m/s^2": 0.01,
                "LSB (2 g)": GRAVITY / 16384, "LSB (4 g)": GRAVITY / 8192, "LSB (8 g)": GRAVITY / 4096}  # fmt: skip
_LENGTH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 1e-3, "0.1 mm": 1e-4}
FIELD_UNITS: dict[str, dict[str, float]] = {
    "battery": {"%": 1.0, "0.1 %": 0.1},
    "status": {"": 1.0},
    **{name: _ANGLE_UNITS for name in ("roll", "pitch", "yaw", "left_leg", "right_leg")},
    **{name: _RATE_UNITS for name in ("gyro_x", "gyro_y", "gyro_z", "left_wheel_speed", "right_wheel_speed")},
    **{name: _ACCEL_UNITS for name in ("accel_x", "accel_y", "accel_z")},
    "odometer": _LENGTH_UNITS,
    # The stock odometry's own units (protocol.feedback.ODOMETRY_FIELDS), as 0x0B reads them.
    **{name: {"stock odometry units": 1.0} for name in ("odom_x", "odom_y")},
}

#: How many times the error of the best candidate elsewhere in the frame must exceed the chosen
#: one's for a partly explained field to rate medium rather than low.
MARGIN_FOR_A_NOISY_FIELD = 3.0

#: Candidate encodings of one stream field: struct character and size.
_TYPES = (("B", 1), ("b", 1), ("h", 2), ("H", 2), ("i", 4), ("I", 4), ("f", 4))


# ---------------------------------------------------------------- inference helpers


def snap(value: float, units: dict[str, float], tolerance: float) -> tuple[float, str | None]:
    """The round unit nearest ``value`` (sign kept) if within ``tolerance``, else ``value``."""
    if not math.isfinite(value) or value == 0:
        return value, None
    best = min(units.items(), key=lambda item: abs(math.log(abs(value) / item[1])))
    if abs(abs(value) / best[1] - 1.0) <= tolerance:
        return math.copysign(best[1], value), best[0]
    return value, None


@dataclass
class Item:
    """One inferred item: its value, a confidence and the evidence."""

    value: Any
    confidence: str
    evidence: str

    def as_dict(self) -> dict[str, Any]:
        return {"value": self.value, "confidence": self.confidence, "evidence": self.evidence}


class _Polled:
    """The polled register samples as arrays."""

    def __init__(self, recording: ProbeRecording) -> None:
        polls = [(t, v) for t, v in recording.polls if all(name in v for name in POLLED)]
        if len(polls) < 20:
            raise ProbeError(
                f"only {len(polls)} complete register polls were recorded: too few to infer anything"
            )
        self.t = np.array([t for t, _ in polls])
        self.battery = np.array([v["battery"][0] for _, v in polls], dtype=float)
        self.status = np.array([v["status"][0] for _, v in polls], dtype=float)
        angles = {}
        for name in ("roll", "pitch", "yaw"):
            angles[name] = np.array([struct.unpack("<f", v[name + "_angle"])[0] for _, v in polls]) * DEG
            angles[name + "_int16"] = np.array(
                [struct.unpack(">h", v[name + "_angle_int16"])[0] for _, v in polls], dtype=float
            )
        self.angles = angles
        self.imu_wire = np.array([struct.unpack("<6f", v["imu"]) for _, v in polls])
        # 0x0B, where the robot answers it (the stock firmware's odometry): x and y.
        answered = [(t, v["odometry"]) for t, v in polls if "odometry" in v]
        self.odometry = None
        if len(answered) >= 20 and len(answered) >= len(polls) // 2:
            self.odometry_t = np.array([t for t, _ in answered])
            self.odometry = np.array([struct.unpack("<4f", raw)[:2] for _, raw in answered])

    def triples(self, order: str) -> tuple[np.ndarray, np.ndarray]:
        """0x65's accelerometer and gyroscope triples in wire units, for ``order``; where 0x65 holds
        the attitude instead (``"accel_attitude"``), the gyroscope is the polled attitude's rate of
        change, rad/s (its scale is then 1)."""
        wire = self.imu_wire
        if order == "accel_attitude":
            rates = [np.gradient(np.unwrap(self.angles[name]), self.t) for name in ("roll", "pitch", "yaw")]
            return wire[:, :3], np.stack(rates, axis=1)
        if order == "accel_gyro":
            return wire[:, :3], wire[:, 3:]
        return wire[:, 3:], wire[:, :3]


def _phase(recording: ProbeRecording, name: str) -> tuple[float, float]:
    for phase, start, end in recording.phases:
        if phase == name:
            return start, end
    raise ProbeError(f"the recording has no {name!r} phase (interrupted?)")


def _mask(t: np.ndarray, span: tuple[float, float]) -> np.ndarray:
    return (t >= span[0]) & (t < span[1])


def _smooth(values: np.ndarray, width: int = 9) -> np.ndarray:
    """A centred running median (spikes out: a fast servo motion shakes the IMU for a few samples,
    which the stream and the polls catch at different instants), then a running mean (noise out)."""
    padded = np.pad(values, width // 2, mode="edge")
    median = np.median(np.lib.stride_tricks.sliding_window_view(padded, width), axis=1)
    kernel = np.ones(width)
    return np.convolve(median, kernel, mode="same") / np.convolve(np.ones_like(median), kernel, mode="same")


def _trimmed(residual: np.ndarray, keep: float = 0.95) -> float:
    """Sum of squares of the smallest ``keep`` of the residuals: the stream and the polls catch the
    brief spikes of a fast leg motion at different instants, and those must not decide a fit."""
    squares = residual * residual
    count = max(1, int(keep * squares.size))
    return float(np.sum(np.partition(squares, count - 1)[:count]))


def _integrate(t: np.ndarray, y: np.ndarray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t))) if len(t) > 1 else 0.0


# ---------------------------------------------------------------- IMU, signs, int16


def infer_imu(polled: _Polled, recording: ProbeRecording) -> dict[str, Item]:
    """Order and units of 0x65, from gravity at rest and the turn."""
    still = _mask(polled.t, _phase(recording, "still"))
    first, second = polled.imu_wire[still, :3], polled.imu_wire[still, 3:]
    norm_first = float(np.linalg.norm(first.mean(axis=0)))
    norm_second = float(np.linalg.norm(second.mean(axis=0)))
    accel_first = norm_first > norm_second
    order = "accel_gyro" if accel_first else "gyro_accel"
    # The stock firmware puts the attitude, in degrees, where a gyroscope would be: the second
    # triple then reads what 0x62-0x64 read, at every poll.
    attitude_deg = np.stack([polled.angles[n] / DEG for n in ("roll", "pitch", "yaw")], axis=1)
    attitude_residual = float(np.median(np.abs(polled.imu_wire[:, 3:] - attitude_deg)))
    attitude_spread = float(np.std(attitude_deg))
    holds_attitude = accel_first and attitude_residual < 0.05 and attitude_spread > 0.5
    if holds_attitude:
        order = "accel_attitude"
    gyro_wire = polled.triples(order)[1]
    gravity_wire = max(norm_first, norm_second)
    ratio = max(norm_first, norm_second) / max(min(norm_first, norm_second), 1e-9)
    items = {
        "imu_order": Item(
            order,
            "high" if ratio > 20 else "medium" if ratio > 3 else "low",
            f"at rest the {'first' if accel_first else 'second'} triple of 0x65 has magnitude "
            f"{gravity_wire:.4g} (gravity), the other {min(norm_first, norm_second):.3g}; the second "
            f"triple differs from the attitude registers 0x62-0x64 (deg) by {attitude_residual:.3g} "
            f"(median; the attitude spans {attitude_spread:.3g} deg): "
            + ("it is the attitude, and 0x65 holds no gyroscope" if holds_attitude else "not the attitude"),
        )
    }
    accel_scale, unit = snap(GRAVITY / gravity_wire, _ACCEL_UNITS, REGISTER_TOLERANCE)
    items["imu_accel_scale"] = Item(
        accel_scale,
        "high" if unit else "medium",
        f"gravity reads {gravity_wire:.4g} wire units at rest -> {GRAVITY / gravity_wire:.5g} m/s^2 per unit"
        + (f", snapped to {unit}" if unit else ", no round unit within 2 %"),
    )
    if holds_attitude:
        items["imu_gyro_scale"] = Item(None, "unsettled", "0x65 holds no gyroscope: no scale to infer")
        return items
    turn = _phase(recording, "turn")
    window = (turn[0], turn[1] + SETTLE)
    inside = _mask(polled.t, window)
    yaw = np.unwrap(polled.angles["yaw"][inside])
    t = polled.t[inside]
    axis = int(np.argmax(np.abs([_integrate(t, gyro_wire[inside, k]) for k in range(3)])))
    integral = _integrate(t, gyro_wire[inside, axis])
    change = float(yaw[-1] - yaw[0]) if len(yaw) > 1 else 0.0
    if axis != 2 or abs(change) < 10 * DEG or integral == 0:
        items["imu_gyro_scale"] = Item(
            None,
            "unsettled",
            f"the turn moved yaw by {math.degrees(change):.1f} deg; gyro axis {axis} turned most",
        )
        return items
    raw_scale = abs(change / integral)
    gyro_scale, unit = snap(raw_scale, _RATE_UNITS, 0.05)
    items["imu_gyro_scale"] = Item(
        gyro_scale,
        "high" if unit else "medium",
        f"over the turn the yaw register changed {math.degrees(change):.1f} deg while the gyro z integrated "
        f"to {integral:.4g} wire units -> {raw_scale:.5g} rad/s per unit"
        + (f", snapped to {unit}" if unit else ""),
    )
    items["_gyro_sign"] = Item(1 if change * integral > 0 else -1, "high", "gyro z against the yaw register")
    return items


def infer_signs(polled: _Polled, recording: ProbeRecording, imu: dict[str, Item]) -> dict[str, Item]:
    """Set-point signs: forward = toward the IMU's +x, left = +z about the IMU's up axis."""
    accel_wire, gyro_wire = polled.triples(imu["imu_order"].value)
    still = _mask(polled.t, _phase(recording, "still"))
    up = 1.0 if accel_wire[still, 2].mean() > 0 else -1.0
    items: dict[str, Item] = {}
    turn = _phase(recording, "turn")
    inside = _mask(polled.t, turn)
    rate = float(np.mean(gyro_wire[inside, 2])) * up if inside.any() else 0.0
    spread = float(np.std(gyro_wire[still, 2])) or 1e-9
    items["yaw_rate_sign"] = Item(
        1 if rate > 0 else -1,
        "high" if abs(rate) > 10 * spread else "low",
        f"byte 0x{NEUTRAL_BYTE + YAW_RATE_LSB:02X} on 0x32 turned the robot at {rate:+.4g} wire units about the IMU's "
        f"up axis (z {'up' if up > 0 else 'down'}; noise at rest {spread:.2g})",
    )
    votes = []
    for name, expected in (("forward", 1), ("backward", -1)):
        start, _ = _phase(recording, name)
        early = _mask(polled.t, (start, start + 0.4))
        lean = _integrate(polled.t[early], gyro_wire[early, 1]) * expected
        votes.append(lean)
    agree = votes[0] * votes[1] > 0
    lean = votes[0] + votes[1]
    items["speed_sign"] = Item(
        1 if lean > 0 else -1,
        "high" if agree else "low",
        f"a balancing robot leans into its acceleration: in the first 0.4 s after byte 0x{NEUTRAL_BYTE + SPEED_LSB:02X} "
        f"(and 0x{NEUTRAL_BYTE - SPEED_LSB:02X}, negated) on 0x30 the gyro y integrated to {votes[0]:+.3g} and "
        f"{votes[1]:+.3g} wire units (positive: leaning toward +x)" + ("" if agree else "; the two disagree"),
    )
    return items


def infer_int16_scale(polled: _Polled) -> Item:
    """Scale of 0x66-0x68 against the float attitude registers."""
    floats = np.concatenate([polled.angles[n] for n in ("roll", "pitch", "yaw")])
    counts = np.concatenate([polled.angles[n + "_int16"] for n in ("roll", "pitch", "yaw")])
    if np.ptp(floats) < 5 * DEG or not np.any(counts):
        return Item(None, "unsettled", "the attitude did not move enough to compare 0x66-0x68 with 0x62-0x64")
    slope = float(counts @ floats / (counts @ counts))
    residual = float(np.sqrt(np.mean((floats - slope * counts) ** 2)))
    value, unit = snap(slope, _ANGLE_UNITS, REGISTER_TOLERANCE)
    return Item(
        value,
        "high" if unit and residual < 0.5 * DEG else "medium",
        f"int16 counts against the float registers over {math.degrees(np.ptp(floats)):.0f} deg of attitude: "
        f"{slope:.5g} rad per count (residual {math.degrees(residual):.2f} deg)"
        + (f", snapped to {unit}" if unit else ""),
    )


# ---------------------------------------------------------------- the stream layout


@dataclass
class _Candidate:
    offset: int
    type: str
    size: int
    values: np.ndarray


def _overlap(a: _Candidate, b: _Candidate) -> bool:
    return a.offset < b.offset + b.size and b.offset < a.offset + a.size


def _candidates(payloads: np.ndarray, byte_order: str) -> list[_Candidate]:
    length = payloads.shape[1]
    found = []
    for offset in range(length):
        for kind, size in _TYPES:
            if offset + size > length:
                continue
            raw = np.ascontiguousarray(payloads[:, offset : offset + size])
            values = np.frombuffer(raw.tobytes(), dtype=np.dtype(byte_order + kind))
            if kind == "f":
                with np.errstate(invalid="ignore", over="ignore"):
                    values = values.astype(np.float64)
                if not np.all(np.isfinite(values)) or np.max(np.abs(values)) > 1e7:
                    continue
                nonzero = np.abs(values[values != 0])
                if nonzero.size and np.min(nonzero) < 1e-30:  # denormals: bytes of something else
                    continue
            else:
                values = values.astype(np.float64)
            found.append(_Candidate(offset, kind, size, values))
    return found


def _fit(reference: np.ndarray, values: np.ndarray, affine: bool = False) -> tuple[float, float, float]:
    """(scale, offset, relative residual) of reference ~ scale * values (+ offset)."""
    if affine:
        design = np.column_stack([values, np.ones_like(values)])
        (scale, offset), *_ = np.linalg.lstsq(design, reference, rcond=None)
    else:
        denominator = float(values @ values)
        if denominator == 0:
            return 0.0, 0.0, math.inf
        scale, offset = float(values @ reference) / denominator, 0.0
    residual = reference - scale * values - offset
    spread = reference - reference.mean() if affine else reference
    norm = float(np.sqrt(np.mean(spread**2)))
    return float(scale), float(offset), float(np.sqrt(np.mean(residual**2))) / max(norm, 1e-12)


@dataclass
class _Assignment:
    name: str
    candidate: _Candidate
    scale: float
    unit: str | None
    residual: float
    confidence: str
    evidence: str


#: A pause between two stream frames longer than this is not counted in the stream's rate, s.
STREAM_GAP = 0.1


class StreamInference:
    """Infers a stream layout from recorded payloads and what explains them (see the module docstring)."""

    def __init__(
        self, recording: ProbeRecording, stream: dict[str, Any], polled: _Polled, imu: dict[str, Item]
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
        best: tuple[float, str, list[_Assignment]] | None = None
        for byte_order in ("<", ">"):
            assigned = self._assign(_candidates(self.payloads, byte_order))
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

    def _assign(self, candidates: list[_Candidate]) -> list[_Assignment]:
        taken: set[int] = set()
        assigned: list[_Assignment] = []

        def free(c: _Candidate) -> bool:
            return not any(i in taken for i in range(c.offset, c.offset + c.size))

        def claim(a: _Assignment) -> None:
            assigned.append(a)
            taken.update(range(a.candidate.offset, a.candidate.offset + a.candidate.size))

        by_name: dict[str, _Assignment] = {}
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
        return [self._widened(a, candidates, taken) for a in assigned]

    def _widened(self, a: _Assignment, candidates: list[_Candidate], taken: set[int]) -> _Assignment:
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
                    a = _Assignment(
                        a.name, wide, a.scale, a.unit, a.residual, a.confidence,
                        a.evidence + f"; widened from {c.type} to {wide.type}: the bytes beside it are its sign "
                        "extension in every frame (the narrower type decodes the same over this probe)",
                    )  # fmt: skip
                    break
            else:
                return a
        return a

    def _best_register_fit(
        self, name: str, candidates: list[_Candidate], leader: _Assignment | None = None
    ) -> _Assignment | None:
        """The candidate that a polled register explains best, at a round unit if one fits.

        Each candidate is tried at every round unit of the field (both signs) with the scale held
        fixed, which is immune to the noise that biases a fitted scale; the stream and the polls
        sample the IMU at different instants, so both are smoothed over 0.18 s first.
        """
        reference = self.references[name]
        if np.ptp(reference) < 1e-9:
            return self._constant_fit(name, reference[0], candidates)
        smoothed = _smooth(reference)
        norm = float(smoothed @ smoothed)
        null = _trimmed(smoothed - smoothed.mean()) / norm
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
            values = _smooth(self._at_polls(c.values))
            for unit, u in units.items():
                for signed in (u, -u):
                    error = _trimmed(smoothed - signed * values) / norm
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
        runner_up = next((e for e in scored[1:] if not _overlap(e[3], c)), None)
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
        return _Assignment(
            name,
            c,
            scale,
            unit,
            residual,
            confidence,
            f"at {unit or 'unit scale'} it explains {100 * explained:.1f} % of the polled register's variation "
            f"(the next best candidate leaves {margin:.1f}x the error)",
        )

    def _constant_fit(self, name: str, value: float, candidates: list[_Candidate]) -> _Assignment | None:
        """A register that did not change (battery, status): a constant field equal to it at a round unit."""
        for c in sorted(candidates, key=lambda c: (c.size, c.offset)):
            if np.ptp(c.values) != 0 or c.values[0] == 0:
                continue
            scale, unit = snap(value / c.values[0], FIELD_UNITS[name], 1e-6)
            if unit is not None:
                return _Assignment(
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

    def _legs(self, candidates: list[_Candidate]) -> list[_Assignment]:
        # The nominal leg servo angle: extension over the lever arm, the extension from the height
        # set-point, the left-right difference from the measured roll (left leg longer: left up).
        commands = [(time, byte) for time, reg, byte in self.recording.commands if reg == "height"]
        t = self.t
        fraction = np.full(t.shape, 0.5)
        for when, byte in commands:
            value = HEIGHT_CODEC.from_byte(byte)
            fraction[t >= when] = (value - HEIGHT_CODEC.lo) / (HEIGHT_CODEC.hi - HEIGHT_CODEC.lo)
        roll = np.interp(t, self.polled.t, self.polled.angles["roll"])
        half = 0.5 * TRACK_WIDTH * np.tan(roll)
        references = {
            "left_leg": (LEG_TRAVEL * fraction + half) / LEG_LEVER_ARM,
            "right_leg": (LEG_TRAVEL * fraction - half) / LEG_LEVER_ARM,
        }
        steady = self._steady(t, "height")
        fits = {}
        for c in candidates:
            if np.ptp(c.values[steady]) == 0:
                continue
            for name, reference in references.items():
                scale, _, residual = _fit(reference[steady], c.values[steady], affine=True)
                if scale > 0:
                    fits[(name, c.offset, c.type)] = (residual, scale, c)
        closest: dict[tuple[int, str], tuple[float, float, _Candidate]] = {}
        for (_, offset, kind), value in fits.items():
            if (offset, kind) not in closest or value[0] < closest[(offset, kind)][0]:
                closest[(offset, kind)] = value
        shortlist = sorted(closest.values(), key=lambda v: v[0])[:16]
        best = None
        for i, (_, _, a) in enumerate(shortlist):
            for _, _, b in shortlist[i + 1 :]:
                if a.type != b.type or abs(a.offset - b.offset) < a.size:
                    continue
                for left, right in ((a, b), (b, a)):
                    fl = fits.get(("left_leg", left.offset, left.type))
                    fr = fits.get(("right_leg", right.offset, right.type))
                    if not (fl and fr):
                        continue
                    # The two legs share a unit: a pair whose scales differ is not a pair of legs.
                    score = fl[0] + fr[0] + abs(math.log(fl[1] / fr[1]))
                    if best is None or score < best[0]:
                        best = (score, (left, fl), (right, fr))
        if best is None or best[0] > 0.7:
            return []
        chosen = []
        for name, (c, (residual, scale, _)) in zip(references, best[1:]):
            snapped, unit = snap(scale, FIELD_UNITS[name], MODEL_TOLERANCE)
            chosen.append(
                _Assignment(
                    name,
                    c,
                    snapped,
                    unit,
                    residual,
                    "medium" if unit else "low",
                    f"follows the nominal leg geometry over the height and roll motions (relative residual "
                    f"{residual:.3f}, scale {scale:.4g} rad per wire unit"
                    + (f", snapped to {unit}" if unit else ", no round unit within 20 %")
                    + "); left is the leg that extends when the body rolls left side up",
                )
            )
        return chosen

    def _wheels(self, candidates: list[_Candidate]) -> list[_Assignment]:
        # Right minus left wheel speed is yaw rate x track / radius (turn kinematics).
        yaw_rate = np.interp(self.t, self.polled.t, self.gyro[:, 2])
        difference = yaw_rate * TRACK_WIDTH / WHEEL_RADIUS
        moving = [c for c in candidates if np.ptp(c.values) > 0]
        # Shortlist: the candidates that follow the turn (one wheel speeds up, the other slows).
        turn = _mask(self.t, _phase(self.recording, "turn"))

        def follows_turn(c: _Candidate) -> float:
            values = c.values[turn]
            if np.ptp(values) == 0:
                return 0.0
            return abs(float(np.corrcoef(values, difference[turn])[0, 1]))

        shortlist = sorted(moving, key=follows_turn, reverse=True)[:16]
        best = None
        for i, a in enumerate(shortlist):
            for b in shortlist[i + 1 :]:
                if a.type != b.type or abs(a.offset - b.offset) < a.size:
                    continue
                scale, _, residual = _fit(difference, b.values - a.values)
                if scale < 0:
                    a, b, scale = b, a, -scale  # the right wheel is the one that speeds up
                if best is None or residual < best[0]:
                    best = (residual, a, b, scale)
        if best is None or best[0] > 0.35:
            return []
        residual, left, right, scale = best
        snapped, unit = snap(scale, FIELD_UNITS["left_wheel_speed"], MODEL_TOLERANCE)
        text = (
            f"right minus left follows yaw rate x track / radius over the turn (relative residual {residual:.3f}, "
            f"scale {scale:.4g} rad/s per wire unit" + (f", snapped to {unit}" if unit else "") + ")"
        )
        confidence = "medium" if unit else "low"
        return [
            _Assignment(
                "left_wheel_speed", left, snapped, unit, residual, confidence, text + "; slows in a left turn"
            ),
            _Assignment(
                "right_wheel_speed",
                right,
                snapped,
                unit,
                residual,
                confidence,
                text + "; speeds up in a left turn",
            ),
        ]

    def _odometer(self, candidates: list[_Candidate], wheels: list[_Assignment]) -> _Assignment | None:
        # Distance rolled: the wheels' mean speed plus the body's pitch rate, integrated, times the radius.
        left, right = wheels
        speed = wheel_travel(
            left.candidate.values * left.scale,
            right.candidate.values * right.scale,
            np.interp(self.t, self.polled.t, self.gyro[:, 1]),
        )
        distance = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(self.t))])
        scored = []
        for c in candidates:
            if np.ptp(c.values) == 0:
                continue
            scale, offset, residual = _fit(distance, c.values, affine=True)
            if scale > 0:
                scored.append((residual, c, scale))
        if not scored:
            return None
        residual, c, scale = min(scored, key=lambda s: (round(s[0], 3), s[1].size if s[1].type != "f" else 0))
        if residual > 0.35:
            return None
        snapped, unit = snap(scale, FIELD_UNITS["odometer"], MODEL_TOLERANCE)
        return _Assignment(
            "odometer",
            c,
            snapped,
            unit,
            residual,
            "medium" if unit else "low",
            f"follows the integral of the wheels' speed (relative residual {residual:.3f}, scale {scale:.4g} m per "
            f"wire unit" + (f", snapped to {unit}" if unit else "") + ")",
        )


# ---------------------------------------------------------------- putting it together


def infer_profile(
    recording: ProbeRecording, stream: dict[str, Any] | None, base: RobotProfile, name: str = ""
) -> tuple[RobotProfile, dict[str, Any]]:
    """The profile that explains ``recording``, and the evidence per item."""
    polled = _Polled(recording)
    imu = infer_imu(polled, recording)
    signs = infer_signs(polled, recording, imu)
    int16 = infer_int16_scale(polled)
    items: dict[str, Item] = {**{k: v for k, v in imu.items() if not k.startswith("_")}, **signs}
    items["attitude_int16_scale"] = int16
    if recording.span_reads is not None:
        items["read_replies"] = Item(
            "spanning" if recording.span_reads else "fixed",
            "high",
            "a read of adjacent registers was answered with "
            + ("all of them" if recording.span_reads else "the first register's bytes only"),
        )
    tested = recording.write_types
    if tested.get("value"):
        items["write_types"] = Item(tested["value"], "high", tested["evidence"])
    elif tested:
        items["write_types"] = Item(None, "unsettled", f"{tested['evidence']}: the starting profile's kept")
    evidence: dict[str, Any] = {k: v.as_dict() for k, v in items.items()}
    layout = None
    if stream is None:
        evidence["stream"] = {
            "value": None,
            "confidence": "high",
            "evidence": "no frames arrived after 0x08 = 1",
        }
    else:
        layout, stream_evidence = StreamInference(recording, stream, polled, imu).infer()
        stream_evidence["confidence"] = (
            "high"
            if layout is not None
            and not stream_evidence["unexplained_bytes"]
            and all(f["confidence"] in ("high", "medium") for f in stream_evidence["fields"].values())
            else "low"
        )
        evidence["stream"] = stream_evidence
    data = base.to_dict()
    data.pop("evidence", None)
    for key, item in items.items():
        if item.confidence != "unsettled" and item.value is not None:
            data[key] = item.value
    data["stream"] = layout.to_dict() if layout is not None else None
    data["name"] = name or f"probed robot (firmware {recording.firmware})"
    data["evidence"] = evidence
    return RobotProfile.from_dict(data, source="the inferred profile"), evidence

"""What the probe's inferences share: the units a scale snaps to, an inferred item with its
confidence and evidence, the polled registers of a recording, and small signal helpers."""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from xgo_gym.errors import ProbeError
from xgo_gym.probe.motions import POLLED, ProbeRecording
from xgo_gym.protocol.registers import (
    DEG,
)

#: Standard gravity, m/s^2.
GRAVITY = 9.80665


#: Relative tolerances within which a fitted scale snaps to a round unit.
REGISTER_TOLERANCE = 0.02


MODEL_TOLERANCE = 0.2


ANGLE_UNITS = {"rad": 1.0, "0.01 rad": 0.01, "deg": DEG, "0.1 deg": 0.1 * DEG, "0.01 deg": 0.01 * DEG, "mrad": 1e-3,
                "0.1 mrad": 1e-4, "int16 half-turn": math.pi / 32768}  # fmt: skip


RATE_UNITS = {"rad/s": 1.0, "deg/s": DEG, "0.1 deg/s": 0.1 * DEG, "0.01 deg/s": 0.01 * DEG,
               "0.01 rad/s": 0.01, "0.001 rad/s": 1e-3, "rpm": 2 * math.pi / 60,
               "LSB (250 dps)": DEG / 131.0, "LSB (500 dps)": DEG / 65.5, "LSB (2000 dps)": DEG / 16.4}  # fmt: skip


ACCEL_UNITS = {"m/s^2": 1.0, "g": GRAVITY, "mg": GRAVITY / 1000, "0.01 m/s^2": 0.01,
                "LSB (2 g)": GRAVITY / 16384, "LSB (4 g)": GRAVITY / 8192, "LSB (8 g)": GRAVITY / 4096}  # fmt: skip


LENGTH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 1e-3, "0.1 mm": 1e-4}


FIELD_UNITS: dict[str, dict[str, float]] = {
    "battery": {"%": 1.0, "0.1 %": 0.1},
    "status": {"": 1.0},
    **{name: ANGLE_UNITS for name in ("roll", "pitch", "yaw", "left_leg", "right_leg")},
    **{name: RATE_UNITS for name in ("gyro_x", "gyro_y", "gyro_z", "left_wheel_speed", "right_wheel_speed")},
    **{name: ACCEL_UNITS for name in ("accel_x", "accel_y", "accel_z")},
    "odometer": LENGTH_UNITS,
    # The stock odometry's own units (protocol.feedback.ODOMETRY_FIELDS), as 0x0B reads them.
    **{name: {"stock odometry units": 1.0} for name in ("odom_x", "odom_y")},
}


#: How many times the error of the best candidate elsewhere in the frame must exceed the chosen
#: one's for a partly explained field to rate medium rather than low.
MARGIN_FOR_A_NOISY_FIELD = 3.0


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


class PolledRegisters:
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


def phase_span(recording: ProbeRecording, name: str) -> tuple[float, float]:
    for phase, start, end in recording.phases:
        if phase == name:
            return start, end
    raise ProbeError(f"the recording has no {name!r} phase (interrupted?)")


def within(t: np.ndarray, span: tuple[float, float]) -> np.ndarray:
    return (t >= span[0]) & (t < span[1])


def smooth(values: np.ndarray, width: int = 9) -> np.ndarray:
    """A centred running median (spikes out: a fast servo motion shakes the IMU for a few samples,
    which the stream and the polls catch at different instants), then a running mean (noise out)."""
    padded = np.pad(values, width // 2, mode="edge")
    median = np.median(np.lib.stride_tricks.sliding_window_view(padded, width), axis=1)
    kernel = np.ones(width)
    return np.convolve(median, kernel, mode="same") / np.convolve(np.ones_like(median), kernel, mode="same")


def trimmed_rms(residual: np.ndarray, keep: float = 0.95) -> float:
    """Sum of squares of the smallest ``keep`` of the residuals: the stream and the polls catch the
    brief spikes of a fast leg motion at different instants, and those must not decide a fit."""
    squares = residual * residual
    count = max(1, int(keep * squares.size))
    return float(np.sum(np.partition(squares, count - 1)[:count]))


def time_integral(t: np.ndarray, y: np.ndarray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t))) if len(t) > 1 else 0.0

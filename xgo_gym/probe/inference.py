"""What the probe infers from its recording: the IMU's order and units, the set-point signs, the
int16 attitude scale, and the profile that puts them together with the stream layout
(:mod:`.stream_inference`); the package docstring says how."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from xgo_gym.probe.evidence import (
    ACCEL_UNITS,
    ANGLE_UNITS,
    GRAVITY,
    RATE_UNITS,
    REGISTER_TOLERANCE,
    Item,
    PolledRegisters,
    phase_span,
    snap,
    time_integral,
    within,
)
from xgo_gym.probe.motions import SETTLE, SPEED_LSB, YAW_RATE_LSB, ProbeRecording
from xgo_gym.probe.stream_inference import StreamInference
from xgo_gym.protocol.codecs import NEUTRAL_BYTE
from xgo_gym.protocol.profile import RobotProfile
from xgo_gym.protocol.registers import (
    DEG,
)


def infer_imu(polled: PolledRegisters, recording: ProbeRecording) -> dict[str, Item]:
    """Order and units of 0x65, from gravity at rest and the turn."""
    still = within(polled.t, phase_span(recording, "still"))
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
    accel_scale, unit = snap(GRAVITY / gravity_wire, ACCEL_UNITS, REGISTER_TOLERANCE)
    items["imu_accel_scale"] = Item(
        accel_scale,
        "high" if unit else "medium",
        f"gravity reads {gravity_wire:.4g} wire units at rest -> {GRAVITY / gravity_wire:.5g} m/s^2 per unit"
        + (f", snapped to {unit}" if unit else ", no round unit within 2 %"),
    )
    if holds_attitude:
        items["imu_gyro_scale"] = Item(None, "unsettled", "0x65 holds no gyroscope: no scale to infer")
        return items
    turn = phase_span(recording, "turn")
    window = (turn[0], turn[1] + SETTLE)
    inside = within(polled.t, window)
    yaw = np.unwrap(polled.angles["yaw"][inside])
    t = polled.t[inside]
    axis = int(np.argmax(np.abs([time_integral(t, gyro_wire[inside, k]) for k in range(3)])))
    integral = time_integral(t, gyro_wire[inside, axis])
    change = float(yaw[-1] - yaw[0]) if len(yaw) > 1 else 0.0
    if axis != 2 or abs(change) < 10 * DEG or integral == 0:
        items["imu_gyro_scale"] = Item(
            None,
            "unsettled",
            f"the turn moved yaw by {math.degrees(change):.1f} deg; gyro axis {axis} turned most",
        )
        return items
    raw_scale = abs(change / integral)
    gyro_scale, unit = snap(raw_scale, RATE_UNITS, 0.05)
    items["imu_gyro_scale"] = Item(
        gyro_scale,
        "high" if unit else "medium",
        f"over the turn the yaw register changed {math.degrees(change):.1f} deg while the gyro z integrated "
        f"to {integral:.4g} wire units -> {raw_scale:.5g} rad/s per unit"
        + (f", snapped to {unit}" if unit else ""),
    )
    items["_gyro_sign"] = Item(1 if change * integral > 0 else -1, "high", "gyro z against the yaw register")
    return items


def infer_signs(polled: PolledRegisters, recording: ProbeRecording, imu: dict[str, Item]) -> dict[str, Item]:
    """Set-point signs: forward = toward the IMU's +x, left = +z about the IMU's up axis."""
    accel_wire, gyro_wire = polled.triples(imu["imu_order"].value)
    still = within(polled.t, phase_span(recording, "still"))
    up = 1.0 if accel_wire[still, 2].mean() > 0 else -1.0
    items: dict[str, Item] = {}
    turn = phase_span(recording, "turn")
    inside = within(polled.t, turn)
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
        start, _ = phase_span(recording, name)
        early = within(polled.t, (start, start + 0.4))
        lean = time_integral(polled.t[early], gyro_wire[early, 1]) * expected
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


def infer_int16_scale(polled: PolledRegisters) -> Item:
    """Scale of 0x66-0x68 against the float attitude registers."""
    floats = np.concatenate([polled.angles[n] for n in ("roll", "pitch", "yaw")])
    counts = np.concatenate([polled.angles[n + "_int16"] for n in ("roll", "pitch", "yaw")])
    if np.ptp(floats) < 5 * DEG or not np.any(counts):
        return Item(None, "unsettled", "the attitude did not move enough to compare 0x66-0x68 with 0x62-0x64")
    slope = float(counts @ floats / (counts @ counts))
    residual = float(np.sqrt(np.mean((floats - slope * counts) ** 2)))
    value, unit = snap(slope, ANGLE_UNITS, REGISTER_TOLERANCE)
    return Item(
        value,
        "high" if unit and residual < 0.5 * DEG else "medium",
        f"int16 counts against the float registers over {math.degrees(np.ptp(floats)):.0f} deg of attitude: "
        f"{slope:.5g} rad per count (residual {math.degrees(residual):.2f} deg)"
        + (f", snapped to {unit}" if unit else ""),
    )


def infer_profile(
    recording: ProbeRecording, stream: dict[str, Any] | None, base: RobotProfile, name: str = ""
) -> tuple[RobotProfile, dict[str, Any]]:
    """The profile that explains ``recording``, and the evidence per item."""
    polled = PolledRegisters(recording)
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

"""The virtual Rider's fidelity figures, measured through the real client path in simulated time.

Each function runs one scenario on a fresh board with the project's own client over a
:class:`~xgo_gym.link.sim_link.SimLink` (every command encoded, parsed and decoded as for a real
robot) and returns its figures. ``train/fidelity.py`` prints them all (docs/virtual-rider.md quotes that
output); ``tests/test_virtual_rider.py`` holds each to a bound of at most twice what is measured.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from xgo_gym.calibration.frequency_response import (
    FRF_MAGNITUDE_TOLERANCE,
    FRF_PHASE_TOLERANCE_DEG,
    FRF_PROBE_UNITS,
    OUTPUTS,
    frequency_response,
    measured_frequency_response,
    measured_phasor,
    response_ratios,
)
from xgo_gym.link.sim_link import SimLink
from xgo_gym.protocol.profile import RICH_PROFILE
from xgo_gym.protocol.registers import DEG, MAX_SPEED, MAX_YAW_RATE
from xgo_gym.rider import FEEDBACK_PERIOD, Rider
from xgo_gym.sim import DEFAULT_FIRMWARE
from xgo_gym.sim.virtual_rider import Mode, VirtualRider

#: The seed of every scenario's sensor noise.
SEED = 3


def _board(
    slope_deg: float = 0.0, payload: float = 0.0, firmware: str = DEFAULT_FIRMWARE
) -> tuple[VirtualRider, Rider]:
    """A fresh board on ``firmware`` on the flat scene (tilted by ``slope_deg``, carrying
    ``payload`` kg) and a client without the default safety caps, its stream on."""
    # The rich stream: the figures need the status, wheel speeds and gyroscope on every packet.
    board = VirtualRider("flat", seed=SEED, profile=RICH_PROFILE, firmware=firmware)
    if slope_deg or payload:
        board.physics.set_slope(math.radians(slope_deg), heading=0.0)
        board.physics.set_mass(scale=1.0, payload=payload, com_offset_x=0.0)
        board.reset()
    rider = Rider(SimLink(board), profile=RICH_PROFILE, speed_limit=MAX_SPEED, yaw_rate_limit=MAX_YAW_RATE)
    rider.set_feedback(True)
    return board, rider


def _packets(rider: Rider, seconds: float) -> list:
    packets = []
    for _ in range(round(seconds / FEEDBACK_PERIOD)):
        packet = rider.next_feedback()
        if packet is None:
            raise RuntimeError("the virtual board stopped streaming")
        packets.append(packet)
    return packets


def standing(seconds: float = 10.0, firmware: str = DEFAULT_FIRMWARE) -> dict[str, float]:
    """Standing still: pitch RMS (deg) and drift from the start (m)."""
    board, rider = _board(firmware=firmware)
    pitch = np.array([p.pitch for p in _packets(rider, seconds)])
    return {
        "pitch_rms_deg": math.degrees(math.sqrt(float(np.mean(pitch**2)))),
        "drift_m": math.hypot(*board.physics.position()[:2]),
    }


def speed_step(target: float = 0.5, firmware: str = DEFAULT_FIRMWARE) -> dict[str, float]:
    """A speed step from rest: time to 90 % of ``target`` (s), steady error over the last second."""
    board, rider = _board(firmware=firmware)
    _packets(rider, 1.0)
    rider.set_speed(target)
    speeds = []
    for _ in range(round(4.0 / FEEDBACK_PERIOD)):
        _packets(rider, FEEDBACK_PERIOD)
        speeds.append(board.physics.forward_velocity())
    reached = next(i for i, v in enumerate(speeds) if v >= 0.9 * target) * FEEDBACK_PERIOD
    return {"rise_90_s": reached, "steady_error_m_s": abs(float(np.mean(speeds[-50:])) - target)}


def yaw_tracking(rate: float = 90 * DEG, firmware: str = DEFAULT_FIRMWARE) -> dict[str, float]:
    """A yaw-rate set-point held 4 s: relative error of the true yaw rate over the last 2 s."""
    board, rider = _board(firmware=firmware)
    rider.set_yaw_rate(rate)
    _packets(rider, 2.0)
    gyro = np.mean([p.gyro_z for p in _packets(rider, 2.0)])
    return {
        "gyro_relative_error": abs(float(gyro) / rate - 1.0),
        "true_relative_error": abs(board.physics.yaw_rate() / rate - 1.0),
    }


def height_span(firmware: str = DEFAULT_FIRMWARE) -> dict[str, float]:
    """Lowest -> highest -> lowest: the body's travel (m), the return error (m), any fall."""
    board, rider = _board(firmware=firmware)
    heights = []
    fell = False
    for target in (0.060, 0.120, 0.060):
        rider.set_height(target)
        fell |= any(p.status != 1 for p in _packets(rider, 1.5))
        heights.append(board.physics.position()[2])
    return {
        "span_m": heights[1] - heights[0],
        "return_error_m": abs(heights[2] - heights[0]),
        "fell": float(fell),
    }


def push(impulse: float = 0.2, firmware: str = DEFAULT_FIRMWARE) -> dict[str, float]:
    """A horizontal push while standing: peak pitch (deg), pitch 3 s later (deg), any fall."""
    board, rider = _board(firmware=firmware)
    _packets(rider, 0.5)
    board.physics.push(impulse)
    packets = _packets(rider, 3.0)
    return {
        "peak_pitch_deg": math.degrees(max(abs(p.pitch) for p in packets)),
        "final_pitch_deg": math.degrees(abs(packets[-1].pitch)),
        "fell": float(any(p.status != 1 for p in packets)),
    }


def command_at_the_limits(
    speed: float,
    yaw_rate: float,
    height: float = 0.090,
    slope_deg: float = 0.0,
    payload: float = 0.0,
    firmware: str = DEFAULT_FIRMWARE,
) -> dict[str, float]:
    """A set-point held 4 s, then neutral 2 s: whether the robot fell, and the speed and yaw rate
    it reached over the last 2 s of the command against the saturated set-points it tracks (the
    LQR's; the stock firmware tracks its own ranges, and a stock robot lying on its face can
    still report balancing: its fall is the body's tilt beyond 45 deg)."""
    board, rider = _board(slope_deg, payload, firmware)
    rider.set_height(height)
    _packets(rider, 1.0)
    rider.set_speed(speed)
    rider.set_yaw_rate(yaw_rate)
    speeds, rates, fell = [], [], False
    for _ in range(round(4.0 / FEEDBACK_PERIOD)):
        fell |= _packets(rider, FEEDBACK_PERIOD)[0].status != 1 or _tilted(board, firmware)
        speeds.append(board.physics.forward_velocity())
        rates.append(board.physics.yaw_rate())
    rider.stop()
    for packet in _packets(rider, 2.0):
        fell |= packet.status != 1 or _tilted(board, firmware)
    tracked = board.tracked_setpoints(speed, yaw_rate)
    return {
        "fell": float(fell),
        "speed": float(np.mean(speeds[-100:])),
        "yaw_rate": float(np.mean(rates[-100:])),
        "tracked_speed": tracked[0],
        "tracked_yaw_rate": tracked[1],
    }


def _tilted(board: VirtualRider, firmware: str) -> bool:
    """Whether a stock board's body is tilted beyond 45 deg (its status does not say it)."""
    return firmware == "stock" and float(board.physics.orientation()[2, 2]) < math.cos(math.radians(45.0))


#: How long a fallen robot's wheels must stay slow to count as at rest, s (a tumbling robot's
#: wheels pass through standstill on the way).
REST_HOLD = 0.2


def wheels_after_a_fall(impulse: float = 2.0, firmware: str = DEFAULT_FIRMWARE) -> dict[str, float]:
    """Knocked over: seconds from the fall until both wheels turn slower than 0.5 rad/s for
    :data:`REST_HOLD` s on end, and how far the odometer moves in the 2 s after that (m)."""
    board, rider = _board(firmware=firmware)
    _packets(rider, 0.5)
    board.physics.push(impulse)
    fallen_at = rest_at = slow_since = None
    for _ in range(round(5.0 / FEEDBACK_PERIOD)):
        packet = _packets(rider, FEEDBACK_PERIOD)[0]
        if fallen_at is None and board.mode is Mode.FALLEN:
            fallen_at = board.time
        slow = max(abs(packet.left_wheel_speed), abs(packet.right_wheel_speed)) < 0.5
        slow_since = (slow_since or board.time) if slow and fallen_at is not None else None
        if slow_since is not None and board.time - slow_since >= REST_HOLD - 1e-9:
            rest_at = slow_since
            break
    if rest_at is None:
        return {"fell": float(fallen_at is not None), "rest_after_s": math.inf, "odometer_creep_m": math.inf}
    odometer = rider.latest_feedback.odometer
    later = _packets(rider, 2.0)[-1]
    return {
        "fell": 1.0,
        "rest_after_s": rest_at - fallen_at,
        "odometer_creep_m": abs(later.odometer - odometer),
        "gravity_error_m_s2": gravity_error(later),
    }


def gravity_error(packet) -> float:
    """How far the accelerometer of a robot at rest is from gravity as its reported roll and pitch
    put it (m/s^2): the attitude of a robot on its back or side must agree with its IMU."""
    roll, pitch = packet.roll, packet.pitch
    expected = 9.81 * np.array(
        [-math.sin(pitch), math.sin(roll) * math.cos(pitch), math.cos(roll) * math.cos(pitch)]
    )
    return float(np.linalg.norm(np.array([packet.accel_x, packet.accel_y, packet.accel_z]) - expected))


#: The corners and axes of the protocol's set-point range (m/s, rad/s).
LIMIT_COMMANDS = tuple(
    (v, w)
    for v, w in (
        (MAX_SPEED, MAX_YAW_RATE), (MAX_SPEED, -MAX_YAW_RATE), (-MAX_SPEED, MAX_YAW_RATE),
        (-MAX_SPEED, -MAX_YAW_RATE), (MAX_SPEED, 0.0), (-MAX_SPEED, 0.0), (0.0, MAX_YAW_RATE),
    )
)  # fmt: skip
#: The body heights (m, nominal scale) the limits are tried at.
LIMIT_HEIGHTS = (0.060, 0.090, 0.120)


# ---------------------------------------------------------------- against the real robot's response


def frequency_response_table(
    amplitude: float = FRF_PROBE_UNITS,
    seed: int = SEED,
    parameters: Mapping[str, float] | None = None,
    measured: Mapping | None = None,
    firmware: str = DEFAULT_FIRMWARE,
) -> list[dict]:
    """At each measured frequency (``measured``: the real robot's by default), the measured and
    the simulated responses of the robot ``parameters`` describe (nominal by default), the
    magnitude ratio (simulated / measured) and the phase difference (simulated - measured,
    degrees, wrapped to +-180) of the pitch rate and of the wheel speed, and whether both meet
    the targets."""
    measured = measured_frequency_response() if measured is None else measured
    rows = []
    for i, hz in enumerate(measured["freqs_hz"]):
        simulated = frequency_response(hz, amplitude, seed=seed, parameters=parameters, firmware=firmware)
        row = {"hz": hz, "upright": simulated["upright"]}
        for output, ratio in zip(OUTPUTS, response_ratios(simulated, measured, i)):
            row[output] = {
                "measured": measured_phasor(measured, output, i),
                "simulated": simulated[output],
                "magnitude_ratio": float(abs(ratio)),
                "phase_difference_deg": float(np.degrees(np.angle(ratio))),
            }
        row["met"] = all(
            abs(row[o]["magnitude_ratio"] - 1.0) <= FRF_MAGNITUDE_TOLERANCE
            and abs(row[o]["phase_difference_deg"]) <= FRF_PHASE_TOLERANCE_DEG
            for o in OUTPUTS
        )
        rows.append(row)
    return rows

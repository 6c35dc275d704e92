"""The emulated firmware's tick for many boards, compiled: what a :class:`~xgo_gym.sim.board_batch.BoardBatch`
runs between two physics calls.

One call of :func:`firmware_tick` does, for every board in turn, what the start of
:meth:`VirtualRider.tick <xgo_gym.sim.virtual_rider.VirtualRider.tick>` does: apply the writes whose
latency has passed, take the tick's noise, run the slow loop on the period's first tick, run the
balance loop (or the fallen motors' drag), and on the period's last tick compute the feedback
values. The code is the scalar firmware's, statement for statement, on one board's row of the
batch's arrays (numba compiles it; ``cache=True`` keeps the machine code beside this file, so only
the first process ever compiles it). Numpy over the same arrays needs about a hundred calls per
tick: a first version of the batch written so stepped 16 envs at 179.6 us per env-step, against
119.1 with this kernel (ad hoc, 2026-12-14, one physics thread, same machine and script).

Floating point is the scalar firmware's: the same operations in the same order, IEEE double, no
fast-math, ``math`` functions from the C library; a batch is bitwise the boards it stands for
(``tests/test_batched.py``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from xgo_gym.geometry import LEG_LEVER_ARM, LEG_TRAVEL, TRACK_WIDTH, WHEEL_RADIUS
from xgo_gym.protocol.registers import RiderStatus
from xgo_gym.sim.actuators import (
    BATTERY_CAPACITY,
    IDLE_CURRENT,
    LEG_SPEED,
    MOTOR_TORQUE_CONSTANT,
    hub_command,
)
from xgo_gym.sim.controller import saturate_setpoints, wrap_angle
from xgo_gym.sim.virtual_rider import FALL_ANGLE

#: The firmware's float state of one board, one column each of ``BoardBatch.firmware``.
COLUMNS = (
    "speed_setpoint", "yaw_rate_setpoint", "height_setpoint", "roll_setpoint", "speed_command",
    "yaw_rate_command", "torque", "position_ref", "speed_ref", "heading_ref", "yaw_rate_ref",
    "yaw_integral", "gain_scale", "dead_zone", "leg_difference", "charge", "yaw_offset",
    "odometer_offset", "latency", "max_acceleration", "max_yaw_acceleration", "max_position_error",
    "heading_kp", "heading_kd", "yaw_rate_ki", "roll_kp", "max_rim_speed", "leg_fraction",
    "pitch_trim", "drag_feedforward", "turn_feedforward",
)  # fmt: skip
_C = {name: i for i, name in enumerate(COLUMNS)}
SPEED_SETPOINT, YAW_RATE_SETPOINT, HEIGHT_SETPOINT, ROLL_SETPOINT = (_C[n] for n in COLUMNS[:4])
SPEED_COMMAND, YAW_RATE_COMMAND, TORQUE = _C["speed_command"], _C["yaw_rate_command"], _C["torque"]
POSITION_REF, SPEED_REF, HEADING_REF = _C["position_ref"], _C["speed_ref"], _C["heading_ref"]
YAW_RATE_REF, YAW_INTEGRAL, GAIN_SCALE = _C["yaw_rate_ref"], _C["yaw_integral"], _C["gain_scale"]
DEAD_ZONE, LEG_DIFFERENCE, CHARGE = _C["dead_zone"], _C["leg_difference"], _C["charge"]
YAW_OFFSET, ODOMETER_OFFSET, LATENCY = _C["yaw_offset"], _C["odometer_offset"], _C["latency"]
MAX_ACCELERATION, MAX_YAW_ACCELERATION = _C["max_acceleration"], _C["max_yaw_acceleration"]
MAX_POSITION_ERROR, HEADING_KP, HEADING_KD = _C["max_position_error"], _C["heading_kp"], _C["heading_kd"]
PITCH_TRIM, DRAG_FEEDFORWARD, TURN_FEEDFORWARD = (
    _C["pitch_trim"],
    _C["drag_feedforward"],
    _C["turn_feedforward"],
)
YAW_RATE_KI, ROLL_KP, MAX_RIM_SPEED, LEG_FRACTION = (
    _C["yaw_rate_ki"], _C["roll_kp"], _C["max_rim_speed"], _C["leg_fraction"]
)  # fmt: skip
#: The set-point columns a write of speed, yaw rate and height sets, in that order.
_WRITTEN = np.array([SPEED_SETPOINT, YAW_RATE_SETPOINT, HEIGHT_SETPOINT])
_HALF_TRACK = 0.5 * TRACK_WIDTH
_BALANCING, _FALLEN = float(RiderStatus.BALANCING), float(RiderStatus.FALLEN)


# The scalar firmware's own helpers, compiled as they are.
_wrap = njit(cache=True, inline="always")(wrap_angle)
_saturate_setpoints = njit(cache=True, inline="always")(saturate_setpoints)
_hub_command = njit(cache=True, inline="always")(hub_command)


@njit(cache=True, inline="always")
def _saturate(f, i, speed, yaw_rate):
    """``VirtualRider.tracked_setpoints`` of board ``i``."""
    return _saturate_setpoints(speed, yaw_rate, f[i, MAX_RIM_SPEED], _HALF_TRACK)


@njit(cache=True, inline="always")
def _command_legs(
    i, left, right, period, f, ctrl, left_leg, right_leg, queue, size, index, early, late, position
):
    """``LegServoBus.command`` of board ``i``, then the servos' targets."""
    k = index[i]
    n = size[i]
    late_left, late_right = queue[i, k, 0], queue[i, k, 1]
    early_left, early_right = queue[i, (k + 1) % n, 0], queue[i, (k + 1) % n, 1]
    queue[i, k, 0] = min(LEG_TRAVEL, max(0.0, left))
    queue[i, k, 1] = min(LEG_TRAVEL, max(0.0, right))
    index[i] = (k + 1) % n
    step = LEG_SPEED * period
    fraction = f[i, LEG_FRACTION]
    for side in range(2):
        early_target = early_left if side == 0 else early_right
        late_target = late_left if side == 0 else late_right
        early[i, side] += max(-step, min(step, early_target - early[i, side]))
        if fraction:
            late[i, side] += max(-step, min(step, late_target - late[i, side]))
            position[i, side] = early[i, side] + fraction * (late[i, side] - early[i, side])
        else:
            position[i, side] = early[i, side]
    ctrl[i, left_leg] = position[i, 0]
    ctrl[i, right_leg] = position[i, 1]


@njit(cache=True)
def receive_setpoints(
    frames, write_types, addresses, time, f, pending_due, pending_bytes, pending_valid, pending_head,
    pending_count, frames_received,
):  # fmt: skip
    """Each board's three set-point write frames ``(n, 3, 9)``, checked as the board's parser
    checks a frame (header, LEN, a write TYPE the board obeys, the register, checksum, tail), queued
    to take effect after the board's latency (invalid ones are kept as such, and ignored). The
    rings of pending writes must have a free slot."""
    slots = pending_due.shape[1]
    for i in range(frames.shape[0]):
        slot = (pending_head[i] + pending_count[i]) % slots
        pending_due[i, slot] = time[i] + f[i, LATENCY]
        for k in range(3):
            frame = frames[i, k]
            total = 0
            for j in range(2, frame.shape[0] - 3):
                total += frame[j]
            kind_ok = False
            for write_type in write_types:
                kind_ok = kind_ok or frame[3] == write_type
            valid = (
                kind_ok and frame[0] == 0x55 and frame[1] == 0x00 and frame[2] == frame.shape[0]
                and frame[4] == addresses[k] and frame[frame.shape[0] - 3] == 255 - (total & 0xFF)
                and frame[frame.shape[0] - 2] == 0x00 and frame[frame.shape[0] - 1] == 0xAA
            )  # fmt: skip
            pending_bytes[i, slot, k] = frame[5]
            pending_valid[i, slot, k] = valid
            frames_received[i] += valid
        pending_count[i] += 1


@njit(cache=True)
def firmware_tick(
    after_physics, firmware, slow, feedback, dt, period, time, ticks, physics_time, physics_sensors,
    sample, diverged, f, gains, gains_low, gains_slope, balancing, heading_hold, roll_balance,
    sensors, noise_blocks, noise_index, noisy, noise, ctrl, actuators, leg_queue, leg_queue_size,
    leg_queue_index, leg_early, leg_late, leg_position, pending_due, pending_bytes, pending_valid,
    pending_head, pending_count, tables, setpoint_bytes, writes_applied, values,
):  # fmt: skip
    """Every board's end of the last tick (``after_physics``: its time and next sensor sample from
    the physics, a divergence noted in ``diverged``), then its firmware up to the physics of this
    tick (``firmware``; see the module's docstring)."""
    left_motor, right_motor, left_leg, right_leg = actuators[0], actuators[1], actuators[2], actuators[3]
    slots = pending_due.shape[1]
    for i in range(f.shape[0]):
        if after_physics:
            if physics_time[i] <= time[i] and diverged[0] < 0:
                diverged[0] = i  # MuJoCo reset a simulation whose accelerations blew up
            time[i] = physics_time[i]
            sample[i, :] = sensors[i, :]
            sensors[i, :] = physics_sensors[i, :]
            ticks[i] += 1
        if not firmware:
            continue
        # Writes whose latency has passed (RegisterFile.apply_due_writes and the handlers).
        while pending_count[i] > 0:
            head = pending_head[i]
            if pending_due[i, head] > time[i] + 1e-9:
                break
            tracked = False
            for k in range(3):
                if pending_valid[i, head, k]:
                    byte = pending_bytes[i, head, k]
                    value = tables[k, byte]
                    if value == value:
                        f[i, _WRITTEN[k]] = value
                        setpoint_bytes[i, k] = byte
                        writes_applied[i] += 1
                        tracked = tracked or k < 2
            if tracked and balancing[i]:
                f[i, SPEED_COMMAND], f[i, YAW_RATE_COMMAND] = _saturate(
                    f, i, f[i, SPEED_SETPOINT], f[i, YAW_RATE_SETPOINT]
                )
            pending_head[i] = (head + 1) % slots
            pending_count[i] -= 1
        if noisy[i]:
            noise[i, :] = noise_blocks[i, noise_index[i]]
            noise_index[i] += 1
        gy, gz = sensors[i, 1], sensors[i, 2]
        qw, qx, qy, qz = sensors[i, 6], sensors[i, 7], sensors[i, 8], sensors[i, 9]
        wl, wr, vl, vr = sensors[i, 10], sensors[i, 11], sensors[i, 12], sensors[i, 13]
        n = noise[i]
        sin_pitch = 2.0 * (qw * qy - qz * qx)
        pitch = math.asin(1.0 if sin_pitch > 1.0 else -1.0 if sin_pitch < -1.0 else sin_pitch) + n[6]
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        roll = 0.0
        if slow or feedback:
            roll = math.atan2(2.0 * (qw * qx + qy * qz), 1.0 - 2.0 * (qx * qx + qy * qy))
        if slow:
            # VirtualRider._slow_loop, for balancing and fallen boards.
            current = IDLE_CURRENT + abs(f[i, TORQUE]) / MOTOR_TORQUE_CONSTANT
            f[i, CHARGE] = max(0.0, f[i, CHARGE] - current * period / BATTERY_CAPACITY)
            if balancing[i] and (abs(pitch) > FALL_ANGLE or abs(roll) > FALL_ANGLE):
                balancing[i] = False
            if not balancing[i]:
                f[i, TORQUE] = 0.0
                _command_legs(
                    i, 0.0, 0.0, period, f, ctrl, left_leg, right_leg, leg_queue, leg_queue_size,
                    leg_queue_index, leg_early, leg_late, leg_position,
                )  # fmt: skip
            else:
                f[i, SPEED_COMMAND], f[i, YAW_RATE_COMMAND] = _saturate(
                    f, i, f[i, SPEED_SETPOINT], f[i, YAW_RATE_SETPOINT]
                )
                extension = 0.5 * (sensors[i, 14] + sensors[i, 15])
                scale = f[i, GAIN_SCALE]
                for j in range(4):
                    gains[i, j] = scale * (gains_low[i, j] + gains_slope[i, j] * extension)
                target = LEG_TRAVEL * min(1.0, max(0.0, f[i, HEIGHT_SETPOINT]))
                if roll_balance[i]:
                    f[i, LEG_DIFFERENCE] += (
                        f[i, ROLL_KP] * (f[i, ROLL_SETPOINT] - roll) * TRACK_WIDTH * period
                    )
                else:
                    f[i, LEG_DIFFERENCE] = TRACK_WIDTH * math.tan(f[i, ROLL_SETPOINT])
                f[i, LEG_DIFFERENCE] = max(-LEG_TRAVEL, min(LEG_TRAVEL, f[i, LEG_DIFFERENCE]))
                half = 0.5 * f[i, LEG_DIFFERENCE]
                _command_legs(
                    i, target + half, target - half, period, f, ctrl, left_leg, right_leg, leg_queue,
                    leg_queue_size, leg_queue_index, leg_early, leg_late, leg_position,
                )  # fmt: skip
        if balancing[i]:
            # VirtualRider._balance and BalanceController.step.
            pitch_rate = gy + n[1]
            position = WHEEL_RADIUS * (0.5 * (wl + wr) + pitch)
            speed = WHEEL_RADIUS * (0.5 * (vl + vr) + pitch_rate)
            yaw_rate = gz + n[2]
            dv = f[i, SPEED_COMMAND] - f[i, SPEED_REF]
            if dv:
                max_dv = f[i, MAX_ACCELERATION] * dt
                f[i, SPEED_REF] += max_dv if dv > max_dv else -max_dv if dv < -max_dv else dv
            dw = f[i, YAW_RATE_COMMAND] - f[i, YAW_RATE_REF]
            if dw:
                max_dw = f[i, MAX_YAW_ACCELERATION] * dt
                f[i, YAW_RATE_REF] += max_dw if dw > max_dw else -max_dw if dw < -max_dw else dw
            f[i, POSITION_REF] += f[i, SPEED_REF] * dt
            error = position - f[i, POSITION_REF]
            limit = f[i, MAX_POSITION_ERROR]
            if error > limit:
                f[i, POSITION_REF] = position - limit
                error = limit
            elif error < -limit:
                f[i, POSITION_REF] = position + limit
                error = -limit
            torque = f[i, DRAG_FEEDFORWARD] * f[i, SPEED_REF] - (
                gains[i, 0] * error
                + gains[i, 1] * (pitch - f[i, PITCH_TRIM])
                + gains[i, 2] * (speed - f[i, SPEED_REF])
                + gains[i, 3] * pitch_rate
            )
            rate_error = f[i, YAW_RATE_REF] - yaw_rate
            if heading_hold[i]:
                f[i, HEADING_REF] = _wrap(f[i, HEADING_REF] + f[i, YAW_RATE_REF] * dt)
                difference = f[i, HEADING_KP] * _wrap(f[i, HEADING_REF] - yaw) + f[i, HEADING_KD] * rate_error
            else:
                f[i, HEADING_REF] = yaw
                f[i, YAW_INTEGRAL] += f[i, YAW_RATE_KI] * rate_error * dt
                f[i, YAW_INTEGRAL] = max(-0.05, min(0.05, f[i, YAW_INTEGRAL]))
                difference = f[i, HEADING_KD] * rate_error + f[i, YAW_INTEGRAL]
            difference += f[i, TURN_FEEDFORWARD] * f[i, YAW_RATE_REF]
            f[i, TORQUE] = torque
            common = 0.5 * torque
            half = 0.5 * difference
            ctrl[i, left_motor] = _hub_command(common - half, f[i, DEAD_ZONE])
            ctrl[i, right_motor] = _hub_command(common + half, f[i, DEAD_ZONE])
        else:  # fallen: motors off (the hubs' own drag brakes the wheels)
            ctrl[i, left_motor] = 0.0
            ctrl[i, right_motor] = 0.0
        if feedback:
            # VirtualRider.feedback_values, in FEEDBACK_FIELDS order.
            values[i, 0] = max(0.0, min(100.0, np.rint(f[i, CHARGE] * 100.0)))
            values[i, 1] = _BALANCING if balancing[i] else _FALLEN
            values[i, 2] = sensors[i, 14] / LEG_LEVER_ARM
            values[i, 3] = sensors[i, 15] / LEG_LEVER_ARM
            values[i, 4] = vl
            values[i, 5] = vr
            values[i, 6] = roll
            values[i, 7] = pitch
            values[i, 8] = _wrap(yaw - f[i, YAW_OFFSET])
            for j in range(3):
                values[i, 9 + j] = sensors[i, 3 + j] + n[3 + j]
                values[i, 12 + j] = sensors[i, j] + n[j]
            values[i, 15] = WHEEL_RADIUS * (0.5 * (wl + wr) + pitch) - f[i, ODOMETER_OFFSET]

"""The emulated firmware, written once: a board's whole state as one record, and the compiled tick
that runs it over N >= 1 boards.

A board's state is one row of a structured array of :data:`BOARD_STATE` (set-points, the balance
controller's references and gains, the leg servo bus, the battery, the odometry, the IMU noise
still to come, the set-point writes waiting out the latency, the last feedback values): a board is
snapshot by copying its row and restored by writing it back, and a batch of boards takes one in
by copying that row into its own array. :class:`~xgo_gym.sim.virtual_rider.VirtualRider` holds an
array of one row; :class:`~xgo_gym.sim.board_batch.BoardBatch` one of N rows. Both tick it with
:func:`firmware_tick`, the one implementation of the firmware's loops:

* the set-point writes whose latency has passed (a batch's: a single board's register file applies
  its own writes, of any register, through its handlers);
* the tick's sensor sample and its noise;
* on the feedback period's first tick, the slow loop (:data:`TICKS_PER_FEEDBACK` ticks, 20 ms):
  battery, the upright start, fall detection, the set-points the balance loop tracks, gain
  scheduling on the leg extension, the legs (height and roll) through the servo bus;
* every tick, the balance loop (the LQR of :mod:`.controller`, with heading hold or a yaw-rate PI),
  or the fallen motors' zero command;
* every tick, the stock odometry (0x0B);
* on request, the feedback values of the tick (in :data:`~xgo_gym.protocol.feedback.FEEDBACK_FIELDS`
  order).

What runs around it stays with the single board, in Python: the register handlers, motion
sequences and periodic posture (they reach the tick as the slow loop's target overrides,
``override``), the stand-up's righting wrench, and the physics call.

Floating point is plain IEEE double, no fast-math, ``math`` functions from the C library (numpy's
SIMD ``arcsin``, ``arctan2`` and ``tan`` differ from them in the last bit): a batch is bitwise the
boards it stands for, and a board is bitwise what it was before this module existed.
"""

from __future__ import annotations

import math
from enum import Enum

import numpy as np
from numba import njit

from xgo_gym.errors import XgoError
from xgo_gym.geometry import (
    LEG_LEVER_ARM,
    LEG_TRAVEL,
    STOCK_WHEEL_RADIUS,
    TRACK_WIDTH,
    wheel_travel,
)
from xgo_gym.protocol.feedback import FEEDBACK_FIELDS, STOCK_SPEED_REGISTER_RATIO
from xgo_gym.protocol.registers import DEG, RiderMode
from xgo_gym.sim.actuators import (
    BATTERY_CAPACITY,
    HUB_TORQUE_PER_UNIT,
    IDLE_CURRENT,
    LEG_SPEED,
    MOTOR_TORQUE_CONSTANT,
    battery_percent,
    hub_command,
)
from xgo_gym.sim.controller import saturate_setpoints, wrap_angle
from xgo_gym.sim.physics import SENSOR_ORDER, quat_to_euler

#: Ticks per feedback period: 250 Hz control, a 50 Hz slow loop (and stream).
TICKS_PER_FEEDBACK = 5
#: Tilt at which the firmware declares a fall, rad.
FALL_ANGLE = 45.0 * DEG
#: Encoder ticks per wheel turn (the stock firmware's servos).
ENCODER_TICKS_PER_TURN = 1024
#: The stock wheel-speed register's low-pass: new = 0.75 old + 0.25 raw, each tick.
WHEEL_SPEED_REGISTER_SMOOTHING = 0.75


class Mode(Enum):
    """What the emulated firmware is doing with the motors (``BOARD_STATE["mode"]`` is the index of
    the member in this order)."""

    BALANCING = "balancing"
    FALLEN = "fallen"
    STANDING_UP = "standing up"
    WAITING_UPRIGHT = "waiting for an upright start"
    """After power-on, until the IMU is calibrated: held upright (the controller keeps it there,
    as the hand that holds a real one would), set-points ignored, mode 253 reported."""


MODES = tuple(Mode)
_BALANCING, _FALLEN, _STANDING_UP, _WAITING_UPRIGHT = range(len(MODES))

#: The most leg servo commands in flight (a servo delay of up to 62 bus periods, 1.24 s).
LEG_QUEUE_SLOTS = 64
#: The most set-point write triples a batched board holds back for its latency (0.5 s, the
#: largest the calibration fits, is 25 steps of 20 ms).
PENDING_SLOTS = 64
#: IMU noise rows a board keeps: two blocks of the noise stream.
NOISE_ROWS = 1024
SENSOR_SIZE = sum(size for _, size in SENSOR_ORDER)

#: One board's whole firmware state.
BOARD_STATE = np.dtype(
    [
        # The host's set-points (register values in SI units) and what the balance loop tracks.
        ("speed_setpoint", "f8"),
        ("yaw_rate_setpoint", "f8"),
        ("height_setpoint", "f8"),
        ("roll_setpoint", "f8"),
        ("override", "f8", (4,)),  # a motion's speed, yaw rate, height, roll (NaN: the set-point)
        ("speed_command", "f8"),
        ("yaw_rate_command", "f8"),
        # The balance controller: references, gains (scheduled on the legs' extension), constants.
        ("position_ref", "f8"),
        ("speed_ref", "f8"),
        ("heading_ref", "f8"),
        ("yaw_rate_ref", "f8"),
        ("yaw_integral", "f8"),
        ("gains", "f8", (4,)),
        ("gains_low", "f8", (4,)),
        ("gains_slope", "f8", (4,)),
        ("gain_scale", "f8"),
        ("max_acceleration", "f8"),
        ("max_yaw_acceleration", "f8"),
        ("max_position_error", "f8"),
        ("heading_kp", "f8"),
        ("heading_kd", "f8"),
        ("yaw_rate_ki", "f8"),
        ("roll_kp", "f8"),
        ("max_rim_speed", "f8"),
        ("pitch_trim", "f8"),
        ("drag_feedforward", "f8"),
        ("turn_feedforward", "f8"),
        ("torque", "f8"),
        ("dead_zone", "f8"),
        ("excitation", "f8"),
        # Modes and switches.
        ("mode", "i8"),
        ("heading_hold", "?"),
        ("roll_balance", "?"),
        ("feedback_enabled", "?"),
        ("time", "f8"),
        ("ticks", "i8"),
        ("next_frame_tick", "f8"),  # the stream's timer: the tick count at which a frame is due
        ("upright_at", "f8"),
        # The leg servo bus: a ring of commands, then the servos' slew (see _command_legs).
        ("leg_difference", "f8"),
        ("leg_queue", "f8", (LEG_QUEUE_SLOTS, 2)),
        ("leg_queue_size", "i8"),
        ("leg_queue_index", "i8"),
        ("leg_fraction", "f8"),
        ("leg_early", "f8", (2,)),
        ("leg_late", "f8", (2,)),
        ("leg_position", "f8", (2,)),
        # Battery, odometry and set-origin offsets.
        ("charge", "f8"),
        ("yaw_offset", "f8"),
        ("odometer_offset", "f8"),
        ("speed_register", "f8"),
        ("odometry", "f8", (4,)),
        # The tick's sensor sample, its IMU noise and the rows still to come.
        ("sample", "f8", (SENSOR_SIZE,)),
        ("noise", "f8", (7,)),
        ("noisy", "?"),
        ("noise_rows", "f8", (NOISE_ROWS, 7)),
        ("noise_index", "i8"),
        ("noise_end", "i8"),
        ("values", "f8", (len(FEEDBACK_FIELDS),)),
        # Set-point writes (speed, yaw rate, height) waiting out the latency: a batch's ring.
        ("latency", "f8"),
        ("pending_due", "f8", (PENDING_SLOTS,)),
        ("pending_bytes", "u1", (PENDING_SLOTS, 3)),
        ("pending_valid", "u1", (PENDING_SLOTS, 3)),
        ("pending_head", "i8"),
        ("pending_count", "i8"),
        ("setpoint_bytes", "u1", (3,)),
        # What the board's counters gain when a batch gives the board back.
        ("frames_received", "i8"),
        ("writes_applied", "i8"),
        ("feedback_sent", "i8"),
    ]
)


class BoardStateError(XgoError):
    """A board's state does not fit its record (a servo delay or a backlog of writes too long)."""


def new_boards(n: int) -> np.ndarray:
    """The state of ``n`` boards, zeroed (no overrides)."""
    boards = np.zeros(n, dtype=BOARD_STATE)
    boards["override"] = np.nan
    return boards


def reset_legs(board: np.void, delay_periods: float, extension: float) -> None:
    """Both legs of ``board`` (a row) at ``extension``, nothing in flight, with a servo delay of
    ``delay_periods`` bus periods (see :func:`_command_legs`)."""
    whole = int(math.floor(delay_periods))
    if whole + 2 > LEG_QUEUE_SLOTS:
        raise BoardStateError(
            f"a servo delay of {delay_periods:g} periods is beyond the {LEG_QUEUE_SLOTS - 2} the board keeps"
        )
    board["leg_fraction"] = delay_periods - whole
    board["leg_queue"][: whole + 2] = extension
    board["leg_queue_size"] = whole + 2
    board["leg_queue_index"] = 0
    board["leg_early"] = board["leg_late"] = board["leg_position"] = extension


def reset_controller(board: np.void, position: float, heading: float) -> None:
    """Hold the current position and heading; forget ramps and integrators."""
    board["position_ref"] = position
    board["speed_ref"] = 0.0
    board["heading_ref"] = heading
    board["yaw_rate_ref"] = 0.0
    board["yaw_integral"] = 0.0


def refill_noise(board: np.void, block: np.ndarray) -> None:
    """Append ``block`` (rows of the board's noise stream) after the rows ``board`` has left."""
    index, end = int(board["noise_index"]), int(board["noise_end"])
    rows = board["noise_rows"]
    left = end - index
    if left + len(block) > NOISE_ROWS:
        raise BoardStateError(f"a board keeps {NOISE_ROWS} noise rows, not {left + len(block)}")
    rows[:left] = rows[index:end].copy()
    rows[left : left + len(block)] = block
    board["noise_index"] = 0
    board["noise_end"] = left + len(block)


# The scalar helpers, compiled as they are: one definition each.
_wrap = njit(cache=True, inline="always")(wrap_angle)
_saturate_setpoints = njit(cache=True, inline="always")(saturate_setpoints)
_hub_command = njit(cache=True, inline="always")(hub_command)
_battery_percent = njit(cache=True, inline="always")(battery_percent)
_quat_to_euler = njit(cache=True, inline="always")(quat_to_euler)
_wheel_travel = njit(cache=True, inline="always")(wheel_travel)
_HALF_TRACK = 0.5 * TRACK_WIDTH
_STATUS = (
    float(RiderMode.BALANCING),
    float(RiderMode.FALLEN),
    float(RiderMode.FALLEN),
    float(RiderMode.WAITING_UPRIGHT),
)
_STATUS_BALANCING, _STATUS_FALLEN, _STATUS_WAITING = _STATUS[0], _STATUS[1], _STATUS[3]


@njit(cache=True, inline="always")
def _command_legs(r, left, right, period, ctrl, left_leg, right_leg):
    """Queue a leg command (clipped to the travel): each waits the servo delay's whole bus periods,
    then the servo slews towards it at :data:`LEG_SPEED`. A fractional delay mixes the motions of
    the two whole-period delays around it linearly, so that the delay is a continuous parameter
    (the calibration fits it); a whole number of periods is exactly that delay."""
    queue = r.leg_queue
    k = r.leg_queue_index
    n = r.leg_queue_size
    # queue[k] is the oldest command (whole + 1 periods ago), the next one is whole ago.
    late_left, late_right = queue[k, 0], queue[k, 1]
    early_left, early_right = queue[(k + 1) % n, 0], queue[(k + 1) % n, 1]
    queue[k, 0] = min(LEG_TRAVEL, max(0.0, left))
    queue[k, 1] = min(LEG_TRAVEL, max(0.0, right))
    r.leg_queue_index = (k + 1) % n
    step = LEG_SPEED * period
    fraction = r.leg_fraction
    early, late, position = r.leg_early, r.leg_late, r.leg_position
    for side in range(2):
        early_target = early_left if side == 0 else early_right
        late_target = late_left if side == 0 else late_right
        early[side] += max(-step, min(step, early_target - early[side]))
        if fraction:
            late[side] += max(-step, min(step, late_target - late[side]))
            position[side] = early[side] + fraction * (late[side] - early[side])
        else:
            position[side] = early[side]
    ctrl[left_leg] = position[0]
    ctrl[right_leg] = position[1]


@njit(cache=True, inline="always")
def _track(r):
    """The speed and yaw rate the balance loop tracks for the set-points (or a motion's)."""
    speed = r.speed_setpoint if r.override[0] != r.override[0] else r.override[0]
    yaw_rate = r.yaw_rate_setpoint if r.override[1] != r.override[1] else r.override[1]
    r.speed_command, r.yaw_rate_command = _saturate_setpoints(speed, yaw_rate, r.max_rim_speed, _HALF_TRACK)


@njit(cache=True, inline="always")
def _apply_due_writes(r, tables):
    """The set-point triples whose latency has passed, through the board's set-point tables
    (``tables[k, byte]``: NaN where the register refuses the byte)."""
    while r.pending_count > 0:
        head = r.pending_head
        if r.pending_due[head] > r.time + 1e-9:
            break
        tracked = False
        for k in range(3):
            if r.pending_valid[head, k]:
                byte = r.pending_bytes[head, k]
                value = tables[k, byte]
                if value == value:
                    if k == 0:
                        r.speed_setpoint = value
                    elif k == 1:
                        r.yaw_rate_setpoint = value
                    else:
                        r.height_setpoint = value
                    r.setpoint_bytes[k] = byte
                    r.writes_applied += 1
                    tracked = tracked or k < 2
        if tracked and r.mode == _BALANCING:
            _track(r)
        r.pending_head = (head + 1) % PENDING_SLOTS
        r.pending_count -= 1


@njit(cache=True, inline="always")
def _slow_loop(r, pitch, roll, period, ctrl, left_leg, right_leg):
    current = IDLE_CURRENT + abs(r.torque) / MOTOR_TORQUE_CONSTANT
    r.charge = max(0.0, r.charge - current * period / BATTERY_CAPACITY)
    if r.mode == _WAITING_UPRIGHT:
        if r.time < r.upright_at - 1e-9:
            return
        r.mode = _BALANCING
    if r.mode == _BALANCING and (abs(pitch) > FALL_ANGLE or abs(roll) > FALL_ANGLE):
        r.mode = _FALLEN
    if r.mode == _FALLEN:
        # Motors off (the hubs' drag brakes the wheels), legs retracted: what the real robot does
        # when it falls or is lifted.
        r.torque = 0.0
        _command_legs(r, 0.0, 0.0, period, ctrl, left_leg, right_leg)
        return
    if r.mode == _STANDING_UP:
        _command_legs(r, 0.5 * LEG_TRAVEL, 0.5 * LEG_TRAVEL, period, ctrl, left_leg, right_leg)
        return
    _track(r)
    # Gains scheduled on the current leg extension (linear between the two designs).
    extension = 0.5 * (r.sample[14] + r.sample[15])
    scale = r.gain_scale
    for j in range(4):
        r.gains[j] = scale * (r.gains_low[j] + r.gains_slope[j] * extension)
    # Legs: height from the set-point, roll from the difference between the legs.
    height = r.height_setpoint if r.override[2] != r.override[2] else r.override[2]
    roll_target = r.roll_setpoint if r.override[3] != r.override[3] else r.override[3]
    target = LEG_TRAVEL * min(1.0, max(0.0, height))
    if r.roll_balance:
        r.leg_difference += r.roll_kp * (roll_target - roll) * TRACK_WIDTH * period
    else:
        r.leg_difference = TRACK_WIDTH * math.tan(roll_target)
    r.leg_difference = max(-LEG_TRAVEL, min(LEG_TRAVEL, r.leg_difference))
    half = 0.5 * r.leg_difference
    _command_legs(r, target + half, target - half, period, ctrl, left_leg, right_leg)


@njit(cache=True, inline="always")
def _balance(r, pitch, yaw, dt, ctrl, left_motor, right_motor):
    """The LQR on ``[x - x_ref, pitch - trim, v - v_ref, pitch rate]`` and the yaw loop
    (:mod:`.controller` says how they are designed)."""
    s, n = r.sample, r.noise
    pitch_rate = s[1] + n[1]
    position = _wheel_travel(s[10], s[11], pitch)
    speed = _wheel_travel(s[12], s[13], pitch_rate)
    yaw_rate = s[2] + n[2]
    # Ramp the set-points: the firmware accelerates smoothly rather than jerking the body.
    dv = r.speed_command - r.speed_ref
    if dv:
        max_dv = r.max_acceleration * dt
        r.speed_ref += max_dv if dv > max_dv else -max_dv if dv < -max_dv else dv
    dw = r.yaw_rate_command - r.yaw_rate_ref
    if dw:
        max_dw = r.max_yaw_acceleration * dt
        r.yaw_rate_ref += max_dw if dw > max_dw else -max_dw if dw < -max_dw else dw
    r.position_ref += r.speed_ref * dt
    error = position - r.position_ref
    limit = r.max_position_error
    if error > limit:
        r.position_ref = position - limit
        error = limit
    elif error < -limit:
        r.position_ref = position + limit
        error = -limit
    k = r.gains
    torque = r.drag_feedforward * r.speed_ref - (
        k[0] * error + k[1] * (pitch - r.pitch_trim) + k[2] * (speed - r.speed_ref) + k[3] * pitch_rate
    )
    rate_error = r.yaw_rate_ref - yaw_rate
    if r.heading_hold:
        r.heading_ref = _wrap(r.heading_ref + r.yaw_rate_ref * dt)
        difference = r.heading_kp * _wrap(r.heading_ref - yaw) + r.heading_kd * rate_error
    else:
        r.heading_ref = yaw
        r.yaw_integral += r.yaw_rate_ki * rate_error * dt
        r.yaw_integral = max(-0.05, min(0.05, r.yaw_integral))
        difference = r.heading_kd * rate_error + r.yaw_integral
    difference += r.turn_feedforward * r.yaw_rate_ref
    r.torque = torque
    common = 0.5 * torque
    if r.excitation:
        common += r.excitation * HUB_TORQUE_PER_UNIT
    half = 0.5 * difference
    ctrl[left_motor] = _hub_command(common - half, r.dead_zone)
    ctrl[right_motor] = _hub_command(common + half, r.dead_zone)


@njit(cache=True, inline="always")
def _update_odometry(r, yaw, dt):
    # The stock arithmetic, quirks kept (protocol.feedback.ODOMETRY_FIELDS): wheel 11 is the left
    # wheel, wheel 21 the right one, mounted mirrored, so that its raw encoder counts down as the
    # robot drives forward (the firmware flips only its speed's sign).
    s = r.sample
    rim_speed_mm = s[12] * STOCK_WHEEL_RADIUS * 1000.0  # the register's units
    smoothing = WHEEL_SPEED_REGISTER_SMOOTHING
    r.speed_register = smoothing * r.speed_register + (1.0 - smoothing) * (
        STOCK_SPEED_REGISTER_RATIO * rim_speed_mm
    )
    encoder21 = -np.rint(s[11] * (ENCODER_TICKS_PER_TURN / (2.0 * math.pi)))
    increment = dt * 1000.0 * 0.5 * (encoder21 + r.speed_register)
    yaw_deg = _wrap(yaw - r.yaw_offset) / DEG
    odometry = r.odometry
    odometry[0] += increment * math.cos(yaw_deg) / 1000.0  # degrees handed to cos, as stock does
    odometry[1] += increment * math.sin(yaw_deg) / 1000.0
    odometry[2] = yaw_deg * DEG
    odometry[3] += increment / 1000.0


@njit(cache=True, inline="always")
def _feedback_values(r, roll, pitch, yaw):
    """What the board reports, in FEEDBACK_FIELDS order, into ``r.values``."""
    s, n, values = r.sample, r.noise, r.values
    values[0] = _battery_percent(r.charge)
    mode = r.mode
    values[1] = (
        _STATUS_BALANCING
        if mode == _BALANCING
        else _STATUS_WAITING
        if mode == _WAITING_UPRIGHT
        else _STATUS_FALLEN
    )
    values[2] = s[14] / LEG_LEVER_ARM
    values[3] = s[15] / LEG_LEVER_ARM
    values[4] = s[12]
    values[5] = s[13]
    values[6] = roll
    values[7] = pitch
    values[8] = _wrap(yaw - r.yaw_offset)
    for j in range(3):
        values[9 + j] = s[3 + j] + n[3 + j]
        values[12 + j] = s[j] + n[j]
    values[15] = _wheel_travel(s[10], s[11], pitch) - r.odometer_offset
    for j in range(4):
        values[16 + j] = r.odometry[j]


@njit(cache=True, inline="always")
def _attitude(r):
    s = r.sample
    roll, pitch, yaw = _quat_to_euler(s[6], s[7], s[8], s[9])
    return roll, pitch + r.noise[6], yaw


@njit(cache=True)
def firmware_tick(boards, sensordata, ctrl, actuators, tables, dt, slow, feedback):
    """One tick of every board's firmware, up to the physics of the tick.

    Args:
        boards: the boards' states (:data:`BOARD_STATE`), ``(n,)``.
        sensordata: each board's sensor readings now, ``(n, SENSOR_SIZE)``: the tick's sample.
        ctrl: each board's actuator controls, ``(n, nu)``, written.
        actuators: the indices of the left and right hub motors and legs in ``ctrl``.
        tables: the set-point tables of the pending writes (``(3, 256)``: speed, yaw rate, height).
        dt: the tick's period, s.
        slow: the feedback period's first tick (the slow loop runs).
        feedback: compute the tick's feedback values (into ``boards["values"]``).
    """
    left_motor, right_motor, left_leg, right_leg = actuators[0], actuators[1], actuators[2], actuators[3]
    period = dt * TICKS_PER_FEEDBACK
    for i in range(boards.shape[0]):
        r = boards[i]
        c = ctrl[i]
        if r.pending_count:
            _apply_due_writes(r, tables)
        r.sample[:] = sensordata[i]
        if r.noisy:
            r.noise[:] = r.noise_rows[r.noise_index]
            r.noise_index += 1
        roll, pitch, yaw = _attitude(r)
        if slow:
            _slow_loop(r, pitch, roll, period, c, left_leg, right_leg)
        mode = r.mode
        if mode == _BALANCING or mode == _WAITING_UPRIGHT:
            _balance(r, pitch, yaw, dt, c, left_motor, right_motor)
        elif mode == _FALLEN:  # motors off (the hubs' own drag brakes the wheels)
            c[left_motor] = 0.0
            c[right_motor] = 0.0
        _update_odometry(r, yaw, dt)
        if feedback:
            _feedback_values(r, roll, pitch, yaw)


@njit(cache=True)
def feedback_values(boards, i):
    """Board ``i``'s feedback values of its last sample (into ``boards[i]["values"]``)."""
    r = boards[i]
    roll, pitch, yaw = _attitude(r)
    _feedback_values(r, roll, pitch, yaw)


@njit(cache=True)
def receive_setpoints(frames, write_types, addresses, boards):
    """Each board's three set-point write frames ``(n, 3, 9)``, checked as the board's parser
    checks a frame (header, LEN, a write TYPE the board obeys, the register, checksum, tail), queued
    to take effect after the board's latency (invalid ones are kept as such, and ignored).
    Returns False, queueing nothing, if a board's ring of pending writes is full."""
    for i in range(frames.shape[0]):
        if boards[i].pending_count >= PENDING_SLOTS:
            return False
    for i in range(frames.shape[0]):
        r = boards[i]
        slot = (r.pending_head + r.pending_count) % PENDING_SLOTS
        r.pending_due[slot] = r.time + r.latency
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
            r.pending_bytes[slot, k] = frame[5]
            r.pending_valid[slot, k] = valid
            r.frames_received += valid
        r.pending_count += 1
    return True

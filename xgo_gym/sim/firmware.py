"""The emulated firmware, written once: a board's whole state as one record, and the compiled tick
that runs it over N >= 1 boards.

Over 500 lines: both firmwares' loops (the emulation's LQR and the stock R-1.1.6, each cited to
its source in ``models/README.md``) with the one record they read and write; keeping the tick's
numba functions beside the record's fields is what keeps them one implementation. They are compiled
function by function and left to LLVM to inline: numba's own inlining (``inline="always"``) gave the
same results bitwise after two minutes of compiling on a new machine, and a tick about 12 % faster
(0.1 % of an env step; 2026-12-25).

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
  or the fallen motors' zero command; or, for a board on the stock firmware (``stock``), the stock
  loop instead (:func:`_stock_tick`: its IMU fusion, command filters, cascade, position hold,
  heading term and guards), at its own tick of 2, 3 or 4 physics steps, as the period's plan says
  (:func:`draw_plans`: a period's ticks fill it exactly);
* every tick, the stock odometry (0x0B);
* on request, the feedback values of the tick (in :data:`~xgo_gym.protocol.feedback.FEEDBACK_FIELDS`
  order).

A batch calls :func:`firmware_steps` at every physics step, which ticks each of its running boards
whose last tick's steps are done (their ticks differ in length, and boards stand at different
times), and :func:`end_ticks` after it, which keeps each board's stream clock at the ends of its
ticks: the same per-board tick (:func:`_board_tick`) a single board runs.

What runs around it stays with the single board, in Python: the register handlers, motion
sequences and periodic posture (they reach the tick as the slow loop's target overrides,
``override``), the stand-up's righting wrench, and the physics call.

Floating point is plain IEEE double, no fast-math, ``math`` functions from the C library (numpy's
SIMD ``arcsin``, ``arctan2`` and ``tan`` differ from them in the last bit): a batch is bitwise the
boards it stands for, and a board is bitwise what it was before this module existed.
"""

from __future__ import annotations

import itertools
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
from xgo_gym.protocol.codecs import NEUTRAL_BYTE
from xgo_gym.protocol.feedback import FEEDBACK_FIELDS, STOCK_SPEED_REGISTER_RATIO
from xgo_gym.protocol.registers import DEG, RiderMode
from xgo_gym.sim.actuators import (
    BATTERY_CAPACITY,
    HUB_COMMAND_LIMIT,
    HUB_TORQUE_PER_UNIT,
    IDLE_CURRENT,
    LEG_SPEED,
    MOTOR_TORQUE_CONSTANT,
    battery_percent,
    hub_command,
)
from xgo_gym.sim.controller import saturate_setpoints, wrap_angle
from xgo_gym.sim.physics import SENSOR_ORDER, SUBSTEPS, quat_to_euler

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
#: The most set-point writes a batched board holds back for its latency (0.5 s, the largest the
#: calibration fits, is 25 steps of 20 ms, three writes each).
PENDING_SLOTS = 128
#: IMU noise rows a board keeps: two blocks of the noise stream.
NOISE_ROWS = 1024
#: Physics steps in a feedback period (20 ms of 2 ms steps), and the most ticks in one.
PERIOD_STEPS = TICKS_PER_FEEDBACK * SUBSTEPS
PLAN_TICKS = TICKS_PER_FEEDBACK
#: Periods' tick plans a board keeps (drawn :data:`PLAN_ROWS` at a time, :func:`draw_plans`).
PLAN_ROWS = 64
#: Each number of stock ticks in a period and the ways its ticks of 2-4 physics steps (4, 6 or 8
#: ms) fill the period's 10: every period ends on a tick, on every board.
PLAN_COMPOSITIONS = {
    n: [c for c in itertools.product((2, 3, 4), repeat=n) if sum(c) == PERIOD_STEPS] for n in (3, 4, 5)
}
# The same as arrays: [n - 3, k] is the k-th composition of n ticks, 0-padded.
_PLAN_COUNTS = np.array([len(PLAN_COMPOSITIONS[n]) for n in (3, 4, 5)])
_PLAN_TABLE = np.zeros((3, _PLAN_COUNTS.max(), PLAN_TICKS), dtype=np.uint8)
for _n in (3, 4, 5):
    for _k, _composition in enumerate(PLAN_COMPOSITIONS[_n]):
        _PLAN_TABLE[_n - 3, _k, :_n] = _composition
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
        ("leg_backlash", "f8"),  # m: the linkage's play, half its band
        ("leg_linkage", "f8", (2,)),  # where the linkage holds each leg's servo target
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
        # The stock firmware, when ``stock`` is set: its units are the firmware's own
        # (degrees, wheel-speed register mm/s, wheel command units, milliseconds).
        ("stock", "?"),
        ("tick_dt", "f8"),  # this tick's period, s (the stock tick varies)
        ("clock_ms", "f8"),
        ("imu", "f8", (7,)),  # fused pitch, roll, yaw (deg); filtered gyro pitch, roll; accel pitch, roll
        ("tilt_count", "i8"),
        ("runaway_count", "i8"),
        ("wheel_speeds", "f8", (2,)),  # the wheel-speed registers of wheels 11 and 21 (21's sign flipped)
        ("pids", "f8", (4, 2)),  # speed, pitch, heading, roll PIDs: previous error, integral
        ("roll_byte", "u1"),
        ("commands", "f8", (5,)),  # forward, turn (decoded), filtered forward, turn, height
        ("roll_command", "f8"),
        ("roll_target", "f8"),
        ("wave_phase", "f8", (2,)),  # roll and height waves' phases (0: off)
        ("wave_periods", "f8", (2,)),  # and their periods, phase units (10 a call)
        ("hold", "f8", (5,)),  # position hold: mode, began (ms), position, correction, disabled (ms)
        ("next_forward", "f8"),
        ("heading_target", "f8"),
        ("last_motion_ms", "f8"),
        ("startup_count", "i8"),
        ("calibrated_count", "i8"),
        ("stored_trim", "f8"),
        ("limits", "f8", (3,)),  # max forward, max turn (0xA0, 0xA1), heading-term limit
        # +1, or -1 where the board's profile reverses the stock robot's forward or turn byte.
        ("command_signs", "f8", (2,)),
        ("hold_protection", "?"),
        ("wheel_commands", "f8", (2,)),  # wheels 11 and 21, units
        ("leg_targets", "f8", (2,)),  # left and right extension the firmware commands, m of travel
        ("next_frame_time", "f8"),
        # The stock ticks of each 20 ms period (physics steps each, 0-padded): rows still to come,
        # the period's own, where the board is in it (a batch also: steps left of the tick).
        ("plans", "u1", (PLAN_ROWS, PLAN_TICKS)),
        ("plan_index", "i8"),
        ("plan_end", "i8"),
        ("plan", "u1", (PLAN_TICKS,)),
        ("period_tick", "i8"),
        ("tick_steps", "i8"),
        ("steps_left", "i8"),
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
    board["leg_early"] = board["leg_late"] = board["leg_position"] = board["leg_linkage"] = extension


def reset_controller(board: np.void, position: float, heading: float) -> None:
    """Hold the current position and heading; forget ramps and integrators."""
    board["position_ref"] = position
    board["speed_ref"] = 0.0
    board["heading_ref"] = heading
    board["yaw_rate_ref"] = 0.0
    board["yaw_integral"] = 0.0


def draw_plans(rng: np.random.Generator, tick_period: float, step: float) -> np.ndarray:
    """:data:`PLAN_ROWS` periods' stock ticks (physics steps of ``step`` s each, 0-padded): 3, 4 or
    5 ticks a period, so many that a tick lasts ``tick_period`` on average (4 to 6.67 ms), each
    period's ticks one of its compositions (:data:`PLAN_COMPOSITIONS`), uniformly. From two
    uniforms a period: the same seed gives nearly the same plans at a nearby period."""
    ticks = PERIOD_STEPS * step / tick_period
    fewer = min(4, int(math.floor(ticks)))
    uniforms = rng.random((PLAN_ROWS, 2))
    kind = fewer - 3 + (uniforms[:, 0] < ticks - fewer)
    counts = _PLAN_COUNTS[kind]
    return _PLAN_TABLE[kind, np.minimum(counts - 1, (uniforms[:, 1] * counts).astype(np.int64))]


def refill_plans(board: np.void, plans: np.ndarray) -> None:
    """Give ``board`` (a row) new tick plans, once it has used its own."""
    board["plans"] = plans
    board["plan_index"] = 0
    board["plan_end"] = len(plans)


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
_wrap = njit(cache=True)(wrap_angle)
_saturate_setpoints = njit(cache=True)(saturate_setpoints)
_hub_command = njit(cache=True)(hub_command)
_battery_percent = njit(cache=True)(battery_percent)
_quat_to_euler = njit(cache=True)(quat_to_euler)
_wheel_travel = njit(cache=True)(wheel_travel)
_HALF_TRACK = 0.5 * TRACK_WIDTH
_STATUS = (
    float(RiderMode.BALANCING),
    float(RiderMode.FALLEN),
    float(RiderMode.FALLEN),
    float(RiderMode.WAITING_UPRIGHT),
)
_STATUS_BALANCING, _STATUS_FALLEN, _STATUS_WAITING = _STATUS[0], _STATUS[1], _STATUS[3]


@njit(cache=True)
def _command_legs(r, left, right, period, ctrl, left_leg, right_leg):
    """Queue a leg command (clipped to the travel): each waits the servo delay's whole bus periods,
    then the servo slews towards it at :data:`LEG_SPEED`. A fractional delay mixes the motions of
    the two whole-period delays around it linearly, so that the delay is a continuous parameter
    (the calibration fits it); a whole number of periods is exactly that delay. The linkage's
    backlash then passes the motion on only once it leaves a band of +-``leg_backlash`` about
    where the linkage rests (a play operator; with none, the servo's own position)."""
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
    play, linkage = r.leg_backlash, r.leg_linkage
    for side in range(2):
        early_target = early_left if side == 0 else early_right
        late_target = late_left if side == 0 else late_right
        early[side] += max(-step, min(step, early_target - early[side]))
        if fraction:
            late[side] += max(-step, min(step, late_target - late[side]))
            position[side] = early[side] + fraction * (late[side] - early[side])
        else:
            position[side] = early[side]
        if position[side] > linkage[side] + play:
            linkage[side] = position[side] - play
        elif position[side] < linkage[side] - play:
            linkage[side] = position[side] + play
    ctrl[left_leg] = linkage[0]
    ctrl[right_leg] = linkage[1]


@njit(cache=True)
def _track(r):
    """The speed and yaw rate the balance loop tracks for the set-points (or a motion's)."""
    speed = r.speed_setpoint if r.override[0] != r.override[0] else r.override[0]
    yaw_rate = r.yaw_rate_setpoint if r.override[1] != r.override[1] else r.override[1]
    r.speed_command, r.yaw_rate_command = _saturate_setpoints(speed, yaw_rate, r.max_rim_speed, _HALF_TRACK)


@njit(cache=True)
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


@njit(cache=True)
def _waiting_upright(r, period):
    """The slow loop's start on either firmware: the battery drains by the period; a board waiting
    for its upright start (mode 253) balances once its time comes. Whether it still waits."""
    current = IDLE_CURRENT + abs(r.torque) / MOTOR_TORQUE_CONSTANT
    r.charge = max(0.0, r.charge - current * period / BATTERY_CAPACITY)
    if r.mode == _WAITING_UPRIGHT:
        if r.time < r.upright_at - 1e-9:
            return True
        r.mode = _BALANCING
        r.calibrated_count = 1  # the IMU's calibration is done (the stock firmware's transient)
    return False


@njit(cache=True)
def _slow_loop(r, pitch, roll, period, ctrl, left_leg, right_leg):
    if _waiting_upright(r, period):
        return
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


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
def _attitude(r):
    s = r.sample
    roll, pitch, yaw = _quat_to_euler(s[6], s[7], s[8], s[9])
    return roll, pitch + r.noise[6], yaw


# ---------------------------------------------------------------------------- the stock firmware
# as its manufacturer reconstructed it (models/README.md cites each number). Its loop gains
# apply per call, with no dt: they are the firmware's numbers at its own tick (at least 4 ms, 5.9
# ms on average, measured: the parameter ``tick_period``, :mod:`.parameters`).
#: The firmware's conversions assume a 55 mm wheel.
_STOCK_WHEEL_MM = 55.0
#: Servo zero of the left leg (ticks): the position hold's quirk adds this leg's position.
_LEG_ZERO_TICKS = 512.0
#: Speed PI (output: the pitch set-point, deg), pitch P, heading and roll PIDs: kp, ki, kd,
#: output limit, integral limit, deadband, p / i / d term limits.
_SPEED_PID = (0.11, 0.000733333349, 0.0, 100.0, 100.0, 0.0, 100.0, 100.0, 100.0)
_SPEED_PID_HOLDING = (0.14, 0.000736842107)
_PITCH_PID = (37.5, 0.0, 0.0, 1023.0, 1023.0, 0.2, 1023.0, 1023.0, 20000.0)
_HEADING_PID = (3.0, 0.0, 0.5, 1023.0, 3000.0, 2.0)
_ROLL_PID = (0.02, 0.0, 0.006, 1.0, 3000.0, 0.1, 0.8, 0.8, 0.4)


@njit(cache=True)
def _clamp(value, limit):
    return -limit if value <= -limit else limit if value >= limit else value


@njit(cache=True)
def _pid(state, error, kp, ki, kd, output_limit, integral_limit, deadband, p_limit, i_limit, d_limit):
    """The stock PID update on ``state`` (previous error, integral): per call, no dt; the integral
    is zeroed on a sign change of the error, and decays x0.95 inside the deadband."""
    previous = state[0]
    integral = state[1]
    if error * previous < 0.0:
        integral = 0.0
    integral = _clamp(error + integral, integral_limit)
    i_term = _clamp(integral * ki, i_limit)
    d_term = _clamp((error - previous) * kd, d_limit)
    p_term = _clamp(error * kp, p_limit)
    if -deadband < error < deadband:
        integral *= 0.95
    state[0] = error
    state[1] = integral
    return _clamp(i_term + p_term + d_term, output_limit)


@njit(cache=True)
def _trunc(value):
    """The firmware's float to int16 truncation (towards zero)."""
    return float(int(value))


@njit(cache=True)
def _decode(byte, full_range):
    """A command byte mapped linearly onto +-range, values within 5 % of the range zeroed."""
    value = -full_range + byte * (2.0 * full_range) / 255.0
    return 0.0 if -0.05 * full_range < value < 0.05 * full_range else value


@njit(cache=True)
def _mirrored(byte, sign):
    """A set-point byte as the firmware of a robot with that sign reads it (-1: about neutral)."""
    return byte if sign > 0.0 else 2 * NEUTRAL_BYTE - byte


@njit(cache=True)
def _stock_imu(r, dt):
    """The stock IMU fusion (gyro low-pass, accelerometer angles, complementary filter, yaw
    integrated above 2 deg/s), on the body's gyro and accelerometer with their noise; the tilt
    check (stock: pitch beyond +28 / -34 deg AND roll beyond 60 deg, for 165 calls)."""
    s, n, imu = r.sample, r.noise, r.imu
    # Mounting: the firmware's accelerometer reads (a_y, -a_x, a_z), its gyro (-w_x, -w_y, w_z).
    acc0, acc1, acc2 = s[4] + n[4], -(s[3] + n[3]), s[5] + n[5]
    gyro_roll, gyro_pitch, gyro_yaw = -(s[0] + n[0]) / DEG, -(s[1] + n[1]) / DEG, (s[2] + n[2]) / DEG
    if abs(imu[3] - gyro_pitch) < 1400.0:
        imu[3] = gyro_pitch * 0.7 + imu[3] * 0.3
    if abs(imu[4] - gyro_roll) < 1800.0:
        imu[4] = gyro_roll * 0.93 + imu[4] * 0.07
    if acc2 != 0.0:
        imu[5] = imu[5] * 0.97 + math.atan(acc1 / acc2) * 57.2958 * 0.03
        imu[6] = imu[6] * 0.92 + math.atan(acc0 / acc2) * 57.2958 * 0.08
    pitch_weight = 1.0 / (abs(imu[3]) + 500.0)
    roll_weight = 1.0 / (abs(imu[4]) + 200.0)
    imu[0] = (imu[0] - imu[3] * dt) * (1.0 - pitch_weight) + imu[5] * pitch_weight
    imu[1] = (imu[1] - imu[4] * dt) * (1.0 - roll_weight) + imu[6] * roll_weight
    if abs(gyro_yaw) > 2.0:
        imu[2] += gyro_yaw * dt
    if r.mode == _BALANCING and (imu[0] > 28.0 or imu[0] < -34.0) and abs(imu[1]) > 60.0:
        r.tilt_count += 1
    else:
        r.tilt_count = 0
    if r.tilt_count > 165:
        r.mode = _FALLEN


@njit(cache=True)
def _stock_wheel_speeds(r):
    """The wheel-speed registers (mm/s in the firmware's 55 mm units, reading STOCK_SPEED_REGISTER_RATIO
    of the true speed), low-passed 0.75 / 0.25; wheel 21's sign flipped, so both read forward."""
    scale = STOCK_SPEED_REGISTER_RATIO * STOCK_WHEEL_RADIUS * 1000.0
    smoothing = WHEEL_SPEED_REGISTER_SMOOTHING
    speeds = r.wheel_speeds
    speeds[0] = smoothing * speeds[0] + (1.0 - smoothing) * r.sample[12] * scale
    speeds[1] = smoothing * speeds[1] + (1.0 - smoothing) * r.sample[13] * scale


@njit(cache=True)
def _stock_bias(r, pitch, roll, height):
    """The pitch the balance loop adds to the measured one: 2 (1 - h / 36) - |roll| / 14 + the
    stored trim, plus the transients after a start (+-8 deg, 28 calls) and after the IMU's
    calibration (+-4 deg, 24 calls)."""
    transient = 0.0
    if 1 <= r.startup_count < 30:
        transient = 0.0 if abs(pitch) < 10.0 else (-8.0 if pitch < 0.0 else 8.0)
        r.startup_count += 1
    else:
        r.startup_count = 0
    if 1 <= r.calibrated_count < 25:
        transient = -4.0 if pitch < 0.0 else 4.0
        r.calibrated_count += 1
    h = 1.0 - height / 36.0
    return 2.0 * h - abs(roll) / 14.0 + transient + r.stored_trim


@njit(cache=True)
def _stock_commands(r):
    """The command bytes decoded and filtered (forward: low-pass 0.95 / 0.05 and at most 5 units
    a call; turn 0.95 / 0.05; height 0.97 / 0.03), the roll and height waves."""
    c, o = r.commands, r.override
    # A profile that reverses a sign: that robot's firmware reads the byte mirrored about neutral.
    forward_byte = _mirrored(r.setpoint_bytes[0], r.command_signs[0]) if o[0] != o[0] else o[0]
    turn_byte = _mirrored(r.setpoint_bytes[1], r.command_signs[1]) if o[1] != o[1] else o[1]
    height_byte = r.setpoint_bytes[2] if o[2] != o[2] else o[2]
    roll_byte = r.roll_byte if o[3] != o[3] else o[3]
    if r.mode == _WAITING_UPRIGHT:  # set-points wait for the start too
        forward_byte = turn_byte = NEUTRAL_BYTE
    c[0] = _decode(forward_byte, r.limits[0])
    c[1] = _decode(turn_byte, r.limits[1])
    phase = r.wave_phase
    if phase[0] != 0.0:
        period = r.wave_periods[0]
        r.roll_command = math.sin(2.0 * phase[0] / period * math.pi) * 15.0
        phase[0] = 10.0 if phase[0] + 10.0 > period else phase[0] + 10.0
    else:
        r.roll_command = -20.0 + roll_byte * 40.0 / 255.0
    if phase[1] != 0.0:
        period = r.wave_periods[1]
        height = math.sin(2.0 * phase[1] / period * math.pi) * 13.0 + 18.0
        phase[1] = 10.0 if phase[1] + 10.0 > period else phase[1] + 10.0
    else:
        height = height_byte * 36.0 / 255.0
    forward = c[2] * 0.95 + c[0] * 0.05
    c[2] = forward if abs(forward - c[2]) < 5.0 else c[2] + (-5.0 if forward < c[2] else 5.0)
    c[3] = c[3] * 0.95 + c[1] * 0.05
    c[4] = c[4] * 0.97 + height * 0.03


@njit(cache=True)
def _stock_position_hold(r, position, pitch):
    """Position hold: after 500 ms standing still (no forward command, the turn byte within 15 of
    neutral), the speed target gets 1350 x the drift (m); it ends beyond 0.2 m or 20 deg."""
    hold, now = r.hold, r.clock_ms
    if now - hold[4] < 750.0:
        hold[3] = 0.0
    if r.mode != _BALANCING:
        hold[3] = 0.0
        return
    turn_byte = r.setpoint_bytes[1]
    if abs(r.commands[0]) < 1.0 and now > 2000.0 and 113 <= turn_byte <= 143:
        if hold[0] == 0.0:
            hold[0] = 1.0
            hold[1] = now
    else:
        hold[0] = 0.0
    if now - hold[1] > 500.0 and hold[0] == 1.0:
        hold[0] = 2.0
    if hold[0] == 2.0:
        hold[3] = (hold[2] - position) * 1350.0
    else:
        hold[2] = position
        hold[3] = 0.0
    if r.hold_protection and (abs(hold[2] - position) > 0.2 or abs(pitch) > 20.0) and hold[0] == 2.0:
        hold[0] = 0.0


@njit(cache=True)
def _stock_heading(r, yaw, w):
    """The heading term added to both wheels (no gyro-rate loop): a PID on the heading target,
    which advances 0.005 x the filtered turn a call, minus half the turn request, within what
    the wheels have left before their limit."""
    c, now = r.commands, r.clock_ms
    forward, turn = c[0], c[1]
    if abs(forward) >= 10.0 or abs(turn) >= 1.0:
        r.last_motion_ms = now
    else:
        elapsed = now - r.last_motion_ms
        if 200.0 < elapsed < 600.0 or r.mode != _BALANCING:
            r.heading_target = yaw
    if not (abs(forward) > 10.0 or abs(turn) > 1.0 or (r.heading_hold and r.mode == _BALANCING)):
        return 0.0
    r.heading_target += c[3] * 0.005
    kp, ki, kd, output_limit, integral_limit, deadband = _HEADING_PID
    limit = r.limits[2]
    output = _pid(
        r.pids[2],
        r.heading_target - yaw,
        kp,
        ki,
        kd,
        output_limit,
        integral_limit,
        deadband,
        limit,
        limit,
        limit,
    )
    demand = -output - turn * 0.5
    offset = 1023.0 if demand < 0.0 else -1023.0
    magnitude = min(min(abs(w[0] + offset), abs(w[1] + offset)), abs(demand))
    correction = _trunc(-magnitude if demand < 0.0 else magnitude)
    w[0] += correction
    w[1] += correction
    if r.roll_balance:  # leveling: one wheel more, by the roll target's share
        extra = _trunc(abs(r.roll_target / 20.0) * correction)
        if r.roll_target > 0.0:
            w[0] += extra
        else:
            w[1] += extra


@njit(cache=True)
def _stock_reset(r, yaw):
    """What the stock loop forgets whenever it is not balancing (MotionController::reset)."""
    r.pids[:, :] = 0.0
    r.commands[:] = 0.0
    r.roll_target = 0.0
    r.wave_phase[:] = 0.0
    r.hold[:] = 0.0
    r.hold[4] = r.clock_ms
    r.next_forward = 0.0
    r.heading_target = yaw
    r.last_motion_ms = r.clock_ms
    r.startup_count = 0
    r.wheel_commands[:] = 0.0


@njit(cache=True)
def _extension_ticks(extension_mm):
    return (1.1408376963350786 - math.acos(extension_mm * 0.5 / 48.0)) / (2.0 * math.pi) * 1024.0


@njit(cache=True)
def _stock_tick(r, ctrl, left_motor, right_motor):
    """One call of the stock loop: IMU, wheel speeds, the balance cascade (speed PI to a pitch
    set-point, pitch P, pitch-rate damping that grows with height), the wheel-speed correction,
    the command filters, position hold, legs, the heading term, friction compensation, limits."""
    dt = r.tick_dt
    r.clock_ms += dt * 1000.0
    _stock_imu(r, dt)
    _stock_wheel_speeds(r)
    imu, c, speeds, w = r.imu, r.commands, r.wheel_speeds, r.wheel_commands
    pitch, roll = imu[0], imu[1]
    pitch_rate = imu[3] / 57.3
    height = c[4]
    # The position the hold keeps, quirk kept: wheel 11's encoder plus leg 12's servo position.
    encoder11 = np.rint(r.sample[10] * (ENCODER_TICKS_PER_TURN / (2.0 * math.pi)))
    leg12 = _LEG_ZERO_TICKS - _extension_ticks(r.sample[14] * 1000.0 + 45.0)
    position = 0.5 * (encoder11 + leg12) / 1024.0 * 3.1415 * _STOCK_WHEEL_MM / 1000.0
    if r.mode != _BALANCING and r.mode != _WAITING_UPRIGHT:  # (waiting: held upright, as by a hand)
        _stock_reset(r, imu[2])
        return
    bias = _stock_bias(r, pitch, roll, height)
    # The cascade.
    holding = r.hold[0] == 2.0
    kp, ki, kd, out_limit, int_limit, deadband, p_limit, i_limit, d_limit = _SPEED_PID
    if holding:
        kp, ki = _SPEED_PID_HOLDING
    pitch_target = _pid(
        r.pids[0], r.next_forward - 0.5 * (speeds[0] + speeds[1]), kp, ki, kd, out_limit, int_limit,
        deadband, p_limit, i_limit, d_limit,
    )  # fmt: skip
    kp, ki, kd, out_limit, int_limit, deadband, p_limit, i_limit, d_limit = _PITCH_PID
    scale = r.gain_scale
    pitch_output = _pid(
        r.pids[1], pitch_target - (pitch + bias), kp * scale, ki, kd, out_limit, int_limit, deadband,
        p_limit, i_limit, d_limit,
    )  # fmt: skip
    rate_gain = (height / 36.0 + 0.45) * 100.0 * scale
    output = pitch_rate * rate_gain + pitch_output
    w[1] = _trunc(output)
    w[0] = -w[1]
    # The wheel-speed correction, on the previous call's filtered commands.
    forward, turn = c[2], c[3]
    if abs(forward) >= 10.0:
        turn_speed = turn / 180.0 * math.pi * 0.04 / 0.003583
        error11 = forward - turn_speed - speeds[0]
        error21 = -(forward + turn_speed - speeds[1])
        w[0] += max(-120.0, min(120.0, _trunc(2.0 * error11)))
        w[1] += max(-120.0, min(120.0, _trunc(2.0 * error21)))
    _stock_commands(r)
    _stock_position_hold(r, position, pitch)
    r.next_forward = c[2] + r.hold[3]
    # Legs: the roll target (leveling accumulates a roll PID; else it follows the command), then
    # each leg's extension, height +- 43 sin(roll).
    if r.roll_balance:
        kp, ki, kd, out_limit, int_limit, deadband, p_limit, i_limit, d_limit = _ROLL_PID
        r.roll_target += _pid(
            r.pids[3], -roll, kp, ki, kd, out_limit, int_limit, deadband, p_limit, i_limit, d_limit
        )
    else:
        r.roll_target = r.roll_target * 0.95 + r.roll_command * 0.05
    r.roll_target = max(-20.0, min(20.0, r.roll_target))
    difference = math.sin(r.roll_target / 57.3) * 43.0
    r.leg_targets[0] = max(0.0, min(36.0, height + difference)) / 1000.0
    r.leg_targets[1] = max(0.0, min(36.0, height - difference)) / 1000.0
    _stock_heading(r, imu[2], w)
    for k in range(2):
        if w[k] > 10.0:
            w[k] += 15.0
        elif w[k] < -10.0:
            w[k] -= 15.0
        w[k] = max(-HUB_COMMAND_LIMIT, min(HUB_COMMAND_LIMIT, w[k]))
    # Runaway: a wheel spinning fast at a large command with no forward command, for 350 calls.
    if abs(speeds[0]) > 300.0 and abs(w[0]) >= 701.0 and abs(c[0]) < 20.0:
        r.runaway_count += 1
    else:
        r.runaway_count = 0
    if r.runaway_count > 350:
        r.mode = _FALLEN
    left, right = w[0] + r.excitation, -w[1] + r.excitation  # wheel 21 is mounted mirrored
    dead_zone = r.dead_zone
    ctrl[left_motor] = left if abs(left) >= dead_zone else 0.0
    ctrl[right_motor] = right if abs(right) >= dead_zone else 0.0
    r.torque = (ctrl[left_motor] + ctrl[right_motor]) * HUB_TORQUE_PER_UNIT


@njit(cache=True)
def _stock_slow_loop(r, period, ctrl, left_leg, right_leg):
    """The emulation's 20 ms servo bus and battery for the stock loop: legs to its targets."""
    if _waiting_upright(r, period):
        return
    if r.mode == _FALLEN:
        _command_legs(r, 0.0, 0.0, period, ctrl, left_leg, right_leg)
    elif r.mode == _STANDING_UP:
        _command_legs(r, 0.5 * LEG_TRAVEL, 0.5 * LEG_TRAVEL, period, ctrl, left_leg, right_leg)
    else:
        _command_legs(r, r.leg_targets[0], r.leg_targets[1], period, ctrl, left_leg, right_leg)


@njit(cache=True)
def _reported_attitude(r):
    """Roll, pitch, yaw (rad) as the board reports them: the stock firmware's fused estimates,
    or the emulation's IMU attitude."""
    if r.stock:
        return r.imu[1] * DEG, r.imu[0] * DEG, r.imu[2] * DEG
    return _attitude(r)


@njit(cache=True)
def _board_tick(r, sample, c, actuators, tables, dt, slow, feedback):
    """One tick of board ``r``'s firmware (see :func:`firmware_tick`): a stock board takes the
    tick's length and whether it starts the period from its plan; the others from the caller."""
    left_motor, right_motor, left_leg, right_leg = actuators[0], actuators[1], actuators[2], actuators[3]
    period = dt * TICKS_PER_FEEDBACK
    if r.pending_count:
        _apply_due_writes(r, tables)
    r.sample[:] = sample
    if r.noisy:
        r.noise[:] = r.noise_rows[r.noise_index]
        r.noise_index += 1
    if r.stock:
        slow = r.period_tick == 0
        if slow:
            r.plan[:] = r.plans[r.plan_index]
            r.plan_index += 1
        r.tick_steps = r.plan[r.period_tick]
        r.tick_dt = r.tick_steps * (dt / SUBSTEPS)
        r.period_tick += 1
        last = r.period_tick == PLAN_TICKS or r.plan[r.period_tick] == 0
        if last:
            r.period_tick = 0
        feedback = feedback and last
        if slow:
            _stock_slow_loop(r, period, c, left_leg, right_leg)
        _stock_tick(r, c, left_motor, right_motor)
        roll, pitch, yaw = _reported_attitude(r)
        tick = r.tick_dt
    else:
        roll, pitch, yaw = _attitude(r)
        if slow:
            _slow_loop(r, pitch, roll, period, c, left_leg, right_leg)
        if r.mode == _BALANCING or r.mode == _WAITING_UPRIGHT:
            _balance(r, pitch, yaw, dt, c, left_motor, right_motor)
        tick = dt
    if r.mode == _FALLEN:  # motors off (the hubs' own drag brakes the wheels)
        c[left_motor] = 0.0
        c[right_motor] = 0.0
    _update_odometry(r, yaw, tick)
    if feedback:
        _feedback_values(r, roll, pitch, yaw)


@njit(cache=True)
def firmware_tick(boards, sensordata, ctrl, actuators, tables, dt, slow, feedback):
    """One tick of every board's firmware, up to the physics of the tick.

    Args:
        boards: the boards' states (:data:`BOARD_STATE`), ``(n,)``.
        sensordata: each board's sensor readings now, ``(n, SENSOR_SIZE)``: the tick's sample.
        ctrl: each board's actuator controls, ``(n, nu)``, written.
        actuators: the indices of the left and right hub motors and legs in ``ctrl``.
        tables: the set-point tables of the pending writes (``(3, 256)``: speed, yaw rate, height).
        dt: the LQR's tick, s (a stock board's tick is its plan's: ``tick_steps`` physics steps).
        slow: the feedback period's first tick (the slow loop runs; a stock board knows its own).
        feedback: compute the tick's feedback values (into ``boards["values"]``; a stock board at
            the last tick of its period only).
    """
    for i in range(boards.shape[0]):
        _board_tick(boards[i], sensordata[i], ctrl[i], actuators, tables, dt, slow, feedback)


@njit(cache=True)
def firmware_steps(boards, sensordata, ctrl, actuators, tables, dt, running, physics_state, tick_start):
    """The firmware of every ``running`` board whose tick starts at this physics step, as
    :meth:`VirtualRider.tick <xgo_gym.sim.virtual_rider.VirtualRider.tick>` runs it (a batch of
    boards whose ticks differ in length, or that stand at different times, steps one physics step
    at a time); a board that starts one copies its physics state, controls included, to
    ``tick_start``. Returns -1, or, changing nothing, the first board that needs what only its own
    generators give before its tick can start (:func:`refill_plans`, :func:`refill_noise`)."""
    for i in range(boards.shape[0]):
        r = boards[i]
        # A period's first tick: what its ticks draw on must be there (VirtualRider._before_period).
        if (
            running[i]
            and r.steps_left == 0
            and (r.period_tick == 0 if r.stock else r.ticks % TICKS_PER_FEEDBACK == 0)
        ):
            if r.noisy and r.noise_end - r.noise_index < TICKS_PER_FEEDBACK:
                return i
            if r.stock and r.plan_index >= r.plan_end:
                return i
    for i in range(boards.shape[0]):
        if not running[i]:
            continue
        r = boards[i]
        if r.steps_left == 0:
            # A stock board knows its period's first tick; the LQR's is every fifth.
            slow = r.stock or r.ticks % TICKS_PER_FEEDBACK == 0
            _board_tick(r, sensordata[i], ctrl[i], actuators, tables, dt, slow, False)
            r.steps_left = r.tick_steps if r.stock else SUBSTEPS
            r.ticks += 1
            tick_start[i, :] = physics_state[i, :]
        r.steps_left -= 1
    return -1


@njit(cache=True)
def end_ticks(boards, running, times, sensors, sensordata, deadlines, frame_interval, ticks_per_frame, sent):
    """After a physics step: each ``running`` board's new time and sensor readings (the next
    tick's sample), and, for those whose tick it ended, the stream's clock as
    :meth:`VirtualRider.tick <xgo_gym.sim.virtual_rider.VirtualRider.tick>` keeps it (a stock
    board's in time, the LQR's in ticks). A board that sends a frame (its values in
    ``boards["values"]``, ``sent[i]``) or whose time has reached its deadline stops running.
    Returns the boards still running, or, changing nothing, -1 - i if board i's physics did not
    advance (MuJoCo reset a simulation whose accelerations blew up)."""
    for i in range(boards.shape[0]):
        if running[i] and times[i] <= boards[i].time:
            return -1 - i
    left = 0
    for i in range(boards.shape[0]):
        if not running[i]:
            continue
        r = boards[i]
        r.time = times[i]
        sensors[i, :] = sensordata[i, :]
        if r.steps_left:
            left += 1
            continue
        if r.stock:
            due = r.time >= r.next_frame_time - 1e-9
            if due:
                r.next_frame_time += frame_interval
        else:
            due = r.ticks >= r.next_frame_tick - 1e-9
            if due:
                r.next_frame_tick += ticks_per_frame
        if due and r.feedback_enabled:
            roll, pitch, yaw = _reported_attitude(r)
            _feedback_values(r, roll, pitch, yaw)
            r.feedback_sent += 1
            sent[i] = True
            running[i] = False
        elif r.time >= deadlines[i]:
            running[i] = False
        else:
            left += 1
    return left


@njit(cache=True)
def feedback_values(boards, i):
    """Board ``i``'s feedback values of its last sample (into ``boards[i]["values"]``)."""
    r = boards[i]
    roll, pitch, yaw = _reported_attitude(r)
    _feedback_values(r, roll, pitch, yaw)


@njit(cache=True)
def reported_attitude(boards, i):
    """Board ``i``'s roll, pitch and yaw as it reports them, rad (its yaw before the heading's zero)."""
    return _reported_attitude(boards[i])


@njit(cache=True)
def receive_setpoints(frames, rows, write_types, addresses, boards):
    """Set-point write frames ``frames[k]`` (``(9,)``: speed, yaw rate or height) for boards
    ``rows[k]``, each checked as the board's parser checks a frame (header, LEN, a write TYPE the
    board obeys, one of the set-point registers, checksum, tail) and queued, a slot of the board's
    ring each, to take effect after the board's latency (an invalid one is kept as such, and
    ignored). Returns False, queueing nothing, if a board's ring of pending writes would overflow."""
    for k in range(rows.shape[0]):
        needed = 0
        for m in range(rows.shape[0]):
            needed += rows[m] == rows[k]
        if boards[rows[k]].pending_count + needed > PENDING_SLOTS:
            return False
    size = frames.shape[1]
    for m in range(rows.shape[0]):
        r = boards[rows[m]]
        frame = frames[m]
        slot = (r.pending_head + r.pending_count) % PENDING_SLOTS
        r.pending_due[slot] = r.time + r.latency
        total = 0
        for j in range(2, size - 3):
            total += frame[j]
        kind_ok = False
        for write_type in write_types:
            kind_ok = kind_ok or frame[3] == write_type
        valid = (
            kind_ok and frame[0] == 0x55 and frame[1] == 0x00 and frame[2] == size
            and frame[size - 3] == 255 - (total & 0xFF) and frame[size - 2] == 0x00 and frame[size - 1] == 0xAA
        )  # fmt: skip
        for k in range(3):
            r.pending_bytes[slot, k] = frame[5]
            r.pending_valid[slot, k] = valid and frame[4] == addresses[k]
        r.frames_received += valid
        r.pending_count += 1
    return True

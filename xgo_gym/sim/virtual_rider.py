"""The virtual Rider: an emulation of the XGO Rider's driver board over a MuJoCo model.

Over 500 lines: this docstring, the board's reference register by register, and one handler per
writable register; the loops themselves are :mod:`.firmware`'s.

The firmware's loops are :mod:`.firmware`'s, run on this board's state (one record of
:data:`~xgo_gym.sim.firmware.BOARD_STATE`, :attr:`VirtualRider.state`): what stays here is what a
board does around them -- its register handlers, reads and the stream, motion sequences, the
stand-up, and the physics.

It takes the bytes a host would send to the real robot's ESP32 board and produces the bytes the
board would send back, while the model moves. Its register file (:mod:`.register_file`) uses the
same table the client encodes with (:mod:`xgo_gym.protocol.registers`) and the same parser.

What the emulated firmware does, register by register:

* 0x30 / 0x32 speed and yaw-rate set-points, tracked by the balance controller; 0x35 height and
  0x36 roll through the legs; ±1 LSB around 0x80 counts as zero, so 0x7F stops the robot too.
* 0x0A heading hold (on at power-up), 0x61 roll balance, 0x39 periodic roll, 0x82 periodic height.
* 0x3E actions 1-6 as timed motion sequences (:mod:`.motions`); 255 restores the default posture
  and stands a fallen robot up. 0x03 performance modes 1 and 2 cycle through the actions.
* 0x0B odometry as the stock firmware R-1.1.6 computes it, quirks kept (see
  :data:`~xgo_gym.protocol.feedback.ODOMETRY_FIELDS`), each tick; 0xA0 / 0xA1 scale the forward
  and turn set-points' range by byte / 255 (the stock limits).
* 0x02 the mode (:class:`~xgo_gym.protocol.registers.RiderMode`): 1 balancing, 0 fallen (and while
  standing up), 253 while waiting for an upright start (:meth:`VirtualRider.wait_upright`).
* 0x06 zeroes heading and odometer; 0x01 battery, draining with time and
  motor effort; 0x07 firmware string; 0x69-0x6C LEDs (shown on the model); 0x13 Bluetooth name.
* 0x04 calibration and 0x05 firmware update are acknowledged as documented (0x05 answers a frame
  whose payload is 0x55) and otherwise change nothing: the emulation has no servos to zero and no
  flash to write.
* Reads of 0x62-0x68 come from the simulated IMU, the attitude as the stream reports it (on the
  stock firmware its fused estimate; 0x65's second triple is the attitude, in degrees, for a
  profile whose ``imu_order`` is ``"accel_attitude"``, as on a stock robot); 0x08 = 1
  streams feedback in the robot profile's stream layout at its ``rate_hz`` (47 frames per second
  of simulated time for the stock robot; a frame goes out at the first tick at or after its time,
  so at most one per 4 ms tick: 20 or 24 ms apart in turn at 47), nothing for a profile without a
  stream. Reads are answered as the profile's ``read_replies`` says (a stock robot: each address
  its own register, nothing for an address it cannot read).
* The robot profile (:class:`~xgo_gym.protocol.profile.RobotProfile`) decides the wire only:
  the stream layout, the set-point signs, the IMU's units and order, the int16 attitude scale.
  The physics is the same for every profile.
* Frames, register memory, reads and writes are the :class:`~.register_file.RegisterFile`'s (its
  docstring says how reads span registers and how writes are delayed by :attr:`VirtualRider.latency`);
  a new speed or yaw-rate set-point is tracked from the tick its write takes effect, not from the
  next 20 ms period, so that a latency shows to within one tick.

Stand-up: the real robot springs up with a leg kick that the simplified legs cannot perform. The
emulation replaces it with an external righting wrench on the chassis for up to 3 s, after which
the balance controller takes over. This is the one place where the emulation is not physical.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from xgo_gym.errors import ProtocolError, SimulationError, XgoError
from xgo_gym.geometry import LEG_TRAVEL, TRACK_WIDTH, WHEEL_RADIUS
from xgo_gym.protocol.codecs import NEUTRAL_BYTE
from xgo_gym.protocol.feedback import Feedback
from xgo_gym.protocol.frames import FrameType
from xgo_gym.protocol.profile import DEFAULT_PROFILE, RobotProfile, resolve_profile
from xgo_gym.protocol.registers import (
    BY_NAME,
    DEFAULT_POSTURE,
    DEG,
    FIRMWARE_UPDATE_ACK,
    HEIGHT_RANGE,
    LED_ADDRESSES,
    Access,
    RiderMode,
)
from xgo_gym.sim import DEFAULT_FIRMWARE, FIRMWARE_VERSIONS, FIRMWARES
from xgo_gym.sim.actuators import MOTOR_NO_LOAD_SPEED, battery_percent
from xgo_gym.sim.controller import ControllerGains, lqr_gains, saturate_setpoints, wrap_angle
from xgo_gym.sim.firmware import (
    FALL_ANGLE,
    MODES,
    PERIOD_STEPS,
    TICKS_PER_FEEDBACK,
    Mode,
    draw_plans,
    feedback_values,
    firmware_tick,
    new_boards,
    refill_noise,
    refill_plans,
    reported_attitude,
    reset_controller,
    reset_legs,
)
from xgo_gym.sim.motions import (
    ACTION_MOTIONS,
    PERFORMANCE_CYCLES,
    Overrides,
    periodic_posture,
)
from xgo_gym.sim.parameters import NOMINAL
from xgo_gym.sim.physics import SUBSTEPS, RiderPhysics
from xgo_gym.sim.register_file import BoardCounters, RegisterFile
from xgo_gym.sim.sensors import DEFAULT_SENSOR_NOISE, Measurement, NoiseStream, SensorNoise, measure

__all__ = [
    "DEFAULT_SENSOR_NOISE",
    "FALL_ANGLE",
    "FIRMWARE_VERSION",
    "TICKS_PER_FEEDBACK",
    "Mode",
    "STATE_REGISTERS",
    "SensorNoise",
    "VirtualRider",
]

#: Firmware string of the emulation's LQR firmware (10 bytes on the wire, 'R' for Rider); a board on
#: the stock firmware answers the stock robot's ``FIRMWARE_VERSIONS["stock"]``.
FIRMWARE_VERSION = FIRMWARE_VERSIONS["lqr"]
STAND_UP_TIMEOUT = 3.0
#: Time given to a freshly placed robot to settle onto its wheels, s.
SETTLE_TIME = 0.1
#: A single board applies its writes through its register file: its tick has no set-point tables.
_NO_TABLES = np.full((3, 256), np.nan)
_STANDING_UP = MODES.index(Mode.STANDING_UP)
#: The stock firmware's ranges: forward (wheel-speed register units) and turn (deg/s) at 0xA0 /
#: 0xA1 = 255, the heading term's limit at 0xA1 = 255.
STOCK_MAX_FORWARD, STOCK_MAX_TURN, STOCK_HEADING_TERM_LIMIT = 210.0, 300.0, 300.0


def divergence(which: str, time: float) -> SimulationError:
    """The error of a simulation (``which``: whose, or ``""``) that MuJoCo reset at ``time`` because
    its accelerations blew up: a link waiting on simulated time would otherwise wait forever."""
    whose = f" {which}" if which else ""
    return SimulationError(
        f"the simulation{whose} diverged at t = {time:.3f} s and MuJoCo reset it: the robot's "
        "physics is not physical (check randomized masses, payload, gains)"
    )


@dataclass
class _ActiveMotion:
    actions: tuple[int, ...]
    index: int = 0
    started: float = 0.0
    repeat: bool = False


def _deadband(byte: int) -> int:
    """Set-point offset from neutral in LSB, with ±1 LSB around 0x80 treated as zero."""
    offset = byte - NEUTRAL_BYTE
    return 0 if -1 <= offset <= 1 else offset


#: The registers whose reads the firmware's state answers by itself, the physics unread
#: (:meth:`VirtualRider.answer_reads`).
STATE_REGISTERS = frozenset(
    {"status", "odometry", "firmware", "battery"}
    | {f"{angle}_angle{suffix}" for angle in ("roll", "pitch", "yaw") for suffix in ("", "_int16")}
)


class VirtualRider:
    """The driver board of an XGO Rider, emulated over a MuJoCo model.

    Args:
        scene: ``"flat"``, ``"slope"`` or ``"rough"``.
        seed: seeds the rough ground and the sensor noise.
        gains: the balance controller's gains.
        servo_delay: leg servo command-to-motion delay, s (measured 40-100 ms on XGO servos).
        sensor_noise: IMU noise; ``None`` for none.
        motor_strength: scales the hub motors' torque per unit of command.
        battery: initial state of charge, 0..1.
        profile: the robot profile whose wire format the board speaks (default: the shipped one).
        firmware: ``"stock"`` (:data:`~xgo_gym.sim.DEFAULT_FIRMWARE`), the stock firmware
            R-1.1.6's cascade, command filters and IMU fusion at its own jittered tick
            (``tick_period`` on average), or ``"lqr"``, the emulation's own balance controller at
            a regular 4 ms tick.
        tick_period: the stock firmware's mean tick, s (4-6.6 ms); ignored by ``"lqr"``.
    """

    def __init__(
        self,
        scene: str = "flat",
        seed: int | None = 0,
        *,
        gains: ControllerGains | None = None,
        servo_delay: float = NOMINAL["servo_delay"],
        sensor_noise: SensorNoise | None = DEFAULT_SENSOR_NOISE,
        motor_strength: float = 1.0,
        battery: float = 0.95,
        profile: RobotProfile | str | dict | None = None,
        firmware: str = DEFAULT_FIRMWARE,
        tick_period: float = NOMINAL["tick_period"],
    ) -> None:
        if firmware not in FIRMWARES:
            raise XgoError(f"firmware must be one of {FIRMWARES}, got {firmware!r}")
        self.physics = RiderPhysics(scene, seed)
        self._model, self._data = self.physics.model, self.physics.data
        self.gains = gains or ControllerGains()
        self._write_handlers = {
            reg.name: getattr(self, "_on_led" if reg.address in LED_ADDRESSES else f"_on_{reg.name}")
            for reg in BY_NAME.values()
            if reg.access is Access.WRITE
            and (reg.address in LED_ADDRESSES or hasattr(self, f"_on_{reg.name}"))
        }
        self.profile = resolve_profile(profile)
        self.registers = self.profile.registers
        self.layout = self.profile.stream
        # Ticks from one stream frame to the next (5.0 at 50 Hz; fractional for other rates), and
        # the time between them (a stock firmware's ticks vary: its stream keeps time, not ticks).
        self._frame_interval = math.inf if self.layout is None else 1.0 / self.layout.rate_hz
        self._ticks_per_frame = (
            math.inf if self.layout is None else 1.0 / (self.layout.rate_hz * self.physics.tick_time)
        )
        self._speed_step = self.registers["speed"].codec.step
        self._yaw_rate_step = self.registers["yaw_rate"].codec.step
        self.counters = BoardCounters()
        self.wire = RegisterFile(self.profile, self._write_handlers, self._read_sensor, self.counters)
        """Frames in, register memory, replies out."""
        self.parser, self.memory, self.output = self.wire.parser, self.wire.memory, self.wire.output
        self.tick_time = self.physics.tick_time
        self.state = new_boards(1)
        """The firmware's state of this board (one row of :data:`~xgo_gym.sim.firmware.BOARD_STATE`):
        :meth:`snapshot` and :meth:`restore` copy it, a batch of boards takes it in."""
        self._bind_arrays()
        self.firmware_kind = firmware
        self._row["stock"] = firmware == "stock"
        self._step = self.tick_time / SUBSTEPS
        self.tick_period = tick_period
        self._actuators = np.array(
            [*self.physics.wheel_actuators, *self.physics.leg_actuators], dtype=np.int64
        )
        self._delay_periods = 0.0
        self._overriding = False
        self.charge = battery
        self.motor_strength = motor_strength
        self.dead_zone = 0.0
        self.excitation = 0.0
        self.servo_delay = servo_delay
        self.gain_scale = 1.0
        self.seed_noise(seed, sensor_noise)
        self.design_controller()
        self.reset(battery=battery)

    # ------------------------------------------------------------------ set-up

    def __setstate__(self, state: dict) -> None:
        # A copy (deepcopy, pickle) has MjData and a state array of its own: the cached views must
        # point into them, not into detached arrays.
        self.__dict__.update(state)
        self._bind_arrays()

    def _bind_arrays(self) -> None:
        data = self.physics.data
        self._data = data
        self._row = self.state[0]
        self._sensordata = data.sensordata.reshape(1, -1)
        self._ctrl = data.ctrl.reshape(1, -1)

    def snapshot(self) -> np.void:
        """A copy of the firmware's state (:attr:`state`'s row); :meth:`restore` puts it back."""
        return self.state[0].copy()

    def restore(self, snapshot: np.void) -> None:
        """Put back a firmware state (from :meth:`snapshot`, or a batch's row of this board)."""
        self.state[0] = snapshot
        self.time = float(self._row["time"])
        self._ticks = int(self._row["ticks"])
        self._next_frame_tick = float(self._row["next_frame_tick"])
        self._next_frame_time = float(self._row["next_frame_time"])

    @property
    def ticks_per_frame(self) -> float:
        """Ticks from one stream frame to the next (5.0 at 50 Hz; fractional for other rates)."""
        return self._ticks_per_frame

    @property
    def frame_interval(self) -> float:
        """The stream's time from one frame to the next, s."""
        return self._frame_interval

    def next_plans(self) -> np.ndarray:
        """The stock firmware's next periods' tick plans, from this board's generator (what a
        batch gives the board's row when its plans run out)."""
        return draw_plans(self._tick_rng, self._tick_period, self._step)

    def _field(name: str, doc: str, kind: type = float):  # noqa: N805 - a property factory
        def get(self):
            return kind(self._row[name])

        def set_(self, value) -> None:
            self._row[name] = value

        return property(get, set_, doc=doc)

    speed_setpoint = _field("speed_setpoint", "The forward speed set-point (0x30), m/s.")
    yaw_rate_setpoint = _field("yaw_rate_setpoint", "The yaw-rate set-point (0x32), rad/s.")
    height_setpoint = _field("height_setpoint", "The height set-point (0x35), 0..1 of the leg travel.")
    roll_setpoint = _field("roll_setpoint", "The roll set-point (0x36), rad.")
    heading_hold = _field("heading_hold", "Heading hold (0x0A).", bool)
    roll_balance = _field("roll_balance", "Roll balance (0x61): the legs level the body.", bool)
    feedback_enabled = _field("feedback_enabled", "The stream (0x08) is on.", bool)
    leg_difference = _field("leg_difference", "Left minus right leg extension the firmware commands, m.")
    gain_scale = _field("gain_scale", "Scales the balance controller's gains (a differently tuned firmware).")
    dead_zone = _field(
        "dead_zone", "The hub servos' dead zone, units: a smaller wheel command moves nothing."
    )
    leg_backlash = _field(
        "leg_backlash", "The leg linkages' play, m: a leg target moves within +-this before the leg follows."
    )
    excitation = _field(
        "excitation",
        "A common wheel command (units) added to the firmware's, before the servos: what a "
        "frequency-response probe injects (:func:`xgo_gym.calibration.frequency_response.frequency_response`).",
    )
    charge = _field("charge", "The battery's state of charge, 0..1.")
    _speed_command = _field("speed_command", "The forward speed the balance loop tracks, m/s.")
    _yaw_rate_command = _field("yaw_rate_command", "The yaw rate the balance loop tracks, rad/s.")
    del _field

    @property
    def mode(self) -> Mode:
        """What the firmware is doing with the motors."""
        return MODES[self._row["mode"]]

    @mode.setter
    def mode(self, mode: Mode) -> None:
        self._row["mode"] = MODES.index(mode)

    @property
    def odometry(self) -> list[float]:
        """0x0B: the stock odometry's x, y, heading (rad) and distance."""
        return self._row["odometry"].tolist()

    @property
    def sample(self) -> list[float]:
        """The last tick's sensor sample (:data:`~xgo_gym.sim.physics.SENSOR_ORDER`)."""
        return self._row["sample"].tolist()

    @property
    def tick_period(self) -> float:
        """The firmware's mean tick, s: 4 ms for ``"lqr"``; the stock firmware's ticks take 2, 3 or
        4 physics steps (4, 6 or 8 ms), 3 to 5 of them filling each 20 ms period, drawn to average
        this (:func:`~xgo_gym.sim.firmware.draw_plans`): 4 to 6.67 ms."""
        return self._tick_period

    @tick_period.setter
    def tick_period(self, seconds: float) -> None:
        low, high = PERIOD_STEPS * self._step / 5, PERIOD_STEPS * self._step / 3
        if not low - 1e-12 <= seconds <= high + 1e-12:
            raise XgoError(f"the tick period must be within [{low:g}, {high:.4g}] s, got {seconds!r}")
        self._tick_period = float(seconds) if self.firmware_kind == "stock" else self.tick_time
        self._row["plan_index"] = self._row["plan_end"] = 0  # plans of the new period from the next one

    @property
    def latency(self) -> float:
        """Host-to-board latency, s: a write takes effect this long after it arrives."""
        return self.wire.latency

    @latency.setter
    def latency(self, seconds: float) -> None:
        self.wire.latency = float(seconds)
        self._row["latency"] = self.wire.latency

    @property
    def motor_strength(self) -> float:
        """Scales the hub motors' torque per unit of command (a weaker or stronger robot)."""
        return self._motor_strength

    @motor_strength.setter
    def motor_strength(self, scale: float) -> None:
        self._motor_strength = float(scale)
        self.physics.set_motor_strength(self._motor_strength)

    @property
    def sensor_noise(self) -> SensorNoise | None:
        """The IMU's noise level (``None``: none); see :meth:`seed_noise`."""
        return self.noise.level

    @property
    def servo_delay(self) -> float:
        """Leg servo command-to-motion delay, s. The servo bus runs at the slow-loop rate (20 ms);
        a delay between two of its periods mixes them (see :func:`~xgo_gym.sim.firmware.reset_legs`)."""
        return self._delay_periods * self.tick_time * TICKS_PER_FEEDBACK

    @servo_delay.setter
    def servo_delay(self, seconds: float) -> None:
        # Rounded so that a whole number of periods (60 ms) is exactly that many.
        periods = max(0.0, round(seconds / (self.tick_time * TICKS_PER_FEEDBACK), 6))
        reset_legs(self._row, periods, float(self._row["leg_position"][0]))
        self._delay_periods = periods

    def design_controller(self) -> None:
        """(Re)compute the LQR gains at both ends of the leg travel, and the pitch trim at the
        middle of it, from the current model; take the other gains from :attr:`gains`."""
        physics, row, gains = self.physics, self._row, self.gains
        low, high = [], []
        for extension, out in ((0.0, low), (LEG_TRAVEL, high)):
            physics.stand(extension)
            out.extend(lqr_gains(physics.pendulum_parameters(), gains, self.tick_time))
        row["gains_low"] = low
        row["gains_slope"] = [(h - lo) / LEG_TRAVEL for h, lo in zip(high, low)]
        physics.stand(LEG_TRAVEL / 2)
        row["pitch_trim"] = physics.balance_pitch()
        # The stock firmware's stored trim: the bias (2 (1 - h / 36) at mid height) plus the
        # pitch the robot balances at make zero, as the trim calibration (0x09) leaves it.
        row["stored_trim"] = -row["pitch_trim"] / DEG - 1.0
        drag = physics.wheel_damping() / WHEEL_RADIUS
        row["drag_feedforward"] = drag
        row["turn_feedforward"] = drag * 0.5 * TRACK_WIDTH
        for name in (
            "max_acceleration max_yaw_acceleration max_position_error heading_kp heading_kd yaw_rate_ki roll_kp"
        ).split():
            row[name] = getattr(gains, name)
        row["max_rim_speed"] = gains.max_wheel_speed_fraction * MOTOR_NO_LOAD_SPEED * WHEEL_RADIUS

    @property
    def gain_schedule(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """The LQR gains at no leg extension, and their change per metre of it."""
        return tuple(self._row["gains_low"].tolist()), tuple(self._row["gains_slope"].tolist())

    @property
    def balance_gains(self) -> tuple[float, ...]:
        """The four LQR gains the balance loop applies now (scheduled on the legs' extension)."""
        return tuple(self._row["gains"].tolist())

    def reset(
        self,
        *,
        x: float = 0.0,
        y: float = 0.0,
        yaw: float = 0.0,
        velocity: float = 0.0,
        pitch_rate: float = 0.0,
        battery: float | None = None,
    ) -> None:
        """Power-on state: registers at their initial values, robot standing and balancing.

        The robot is placed at (x, y) facing ``yaw`` and left to settle onto its wheels for
        :data:`SETTLE_TIME` (the clock then restarts at 0); ``velocity`` (m/s, forward) and
        ``pitch_rate`` (rad/s) are given to it after that, as a perturbed initial state.
        """
        self.physics.stand(LEG_TRAVEL / 2, x=x, y=y, yaw=yaw)
        self._set_time(self._data.time)
        self.wire.reset()
        row = self._row
        row["latency"] = self.wire.latency
        self.firmware = FIRMWARE_VERSIONS[self.firmware_kind]
        self.bluetooth_name = "XGORider"
        self.calibrating = False
        self.firmware_update_requested = False
        self.speed_setpoint = 0.0
        self.yaw_rate_setpoint = 0.0
        self.height_setpoint = 0.5
        self.roll_setpoint = 0.0
        row["override"] = np.nan
        self._overriding = False
        self.heading_hold = True
        self.roll_balance = False
        self.feedback_enabled = False
        self.periodic_roll_level = 0
        self.periodic_height_level = 0
        self.motion: _ActiveMotion | None = None
        self.mode = Mode.BALANCING
        row["upright_at"] = 0.0
        self.forward_limit = self.turn_limit = 1.0
        """The 0xA0 / 0xA1 limits: the fraction of the set-point range the firmware obeys."""
        row["odometry"] = 0.0
        row["speed_register"] = 0.0
        if battery is not None:
            self.charge = float(battery)
        self.leg_difference = 0.0
        reset_legs(row, self._delay_periods, LEG_TRAVEL / 2)
        self._periodic_started = 0.0
        self._stand_up_started = 0.0
        self._set_ticks(0)
        self._set_next_frame_tick(self._ticks_per_frame)
        row["yaw_offset"] = row["odometer_offset"] = 0.0
        row["pending_count"] = 0
        self.physics.set_external_wrench((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        self._sample()
        now = self._measure()
        reset_controller(row, now.position, now.raw_yaw)
        row["torque"] = 0.0
        self._speed_command = self._yaw_rate_command = 0.0
        self._reset_stock(now)
        self._restart_timers()
        # Soft contacts carry the weight only once pressed in: let the robot settle first.
        self.run(SETTLE_TIME)
        self.physics.kick(velocity, pitch_rate)
        self.physics.restart_clock()
        self._set_time(0.0)
        self._set_ticks(0)
        self._set_next_frame_tick(self._ticks_per_frame)
        self._restart_timers()
        row["clock_ms"] = 0.0  # the stock firmware's uptime
        self._sample()
        row["odometry"] = 0.0  # powered on here: the settling was not driving
        row["speed_register"] = 0.0
        self.output.clear()

    def _reset_stock(self, now: Measurement) -> None:
        """The stock firmware's state of a robot powered on standing and balancing: its IMU
        estimate converged on the attitude, its command filters settled on the set-points."""
        row = self._row
        row["setpoint_bytes"] = [
            self.memory[BY_NAME[name].address][0] for name in ("speed", "yaw_rate", "height")
        ]
        row["roll_byte"] = self.memory[BY_NAME["roll"].address][0]
        # A robot whose profile reverses a set-point's sign runs a firmware that reads the byte so.
        row["command_signs"] = [
            math.copysign(1.0, self.registers[name].codec.step * DEFAULT_PROFILE.registers[name].codec.step)
            for name in ("speed", "yaw_rate")
        ]
        self._set_stock_limits()
        row["imu"] = (
            now.pitch / DEG,
            now.roll / DEG,
            now.raw_yaw / DEG,
            0.0,
            0.0,
            now.pitch / DEG,
            now.roll / DEG,
        )
        row["tilt_count"] = row["runaway_count"] = 0
        row["wheel_speeds"] = row["pids"] = 0.0
        height = row["setpoint_bytes"][2] * 36.0 / 255.0
        row["commands"] = (0.0, 0.0, 0.0, 0.0, height)
        row["roll_command"] = row["roll_target"] = 0.0
        row["wave_phase"] = 0.0
        row["hold"] = 0.0
        row["next_forward"] = 0.0
        row["heading_target"] = now.raw_yaw / DEG
        row["last_motion_ms"] = row["clock_ms"] = 0.0
        row["startup_count"] = row["calibrated_count"] = 0
        row["hold_protection"] = True
        row["wheel_commands"] = 0.0
        row["leg_targets"] = height / 1000.0
        row["tick_dt"] = self._tick_period

    def _restart_timers(self) -> None:
        self._next_frame_time = self.time + self._frame_interval
        self._row["next_frame_time"] = self._next_frame_time
        self._row["period_tick"] = self._row["steps_left"] = 0

    def _before_period(self) -> None:
        """What a feedback period's ticks draw on, in place before its first: a noise row for each
        tick, and the stock firmware's plan of them (the board's generators hand them out)."""
        row = self._row
        if row["noisy"] and row["noise_end"] - row["noise_index"] < TICKS_PER_FEEDBACK:
            refill_noise(row, self.noise.draw_block())
        if row["stock"] and row["plan_index"] >= row["plan_end"]:
            refill_plans(row, self.next_plans())

    def _set_time(self, time: float) -> None:
        self.time = time
        """Simulated time, s (kept as a plain attribute too: the link reads it every tick)."""
        self._row["time"] = time

    def _set_next_frame_tick(self, tick: float) -> None:
        self._next_frame_tick = tick
        self._row["next_frame_tick"] = tick

    def _set_ticks(self, ticks: int) -> None:
        self._ticks = ticks
        self._row["ticks"] = ticks

    # ------------------------------------------------------------------ bytes in, bytes out

    def receive(self, data: bytes) -> None:
        """Bytes from the host: the register file acts on every complete frame."""
        self.wire.receive(data, self.time)

    def take_output(self) -> bytes:
        """The bytes the board has sent since the last call."""
        return self.wire.take_output()

    def answer_reads(self, data: bytes, state: np.ndarray) -> bytes:
        """The replies to ``data``, read requests of :data:`STATE_REGISTERS` only, as this board
        answers them when its firmware's state is ``state`` (a one-row view of a batch's states:
        a batch of boards has its boards answer the reads it does not emulate)."""
        saved, saved_time = self.state, self.time
        self.state, self._row, self.time = state, state[0], float(state[0]["time"])
        try:
            self.wire.receive(data, self.time)
        finally:
            self.state, self._row, self.time = saved, saved[0], saved_time
        return self.wire.take_output()

    def _read_sensor(self, name: str) -> bytes:
        # Encoded with the profile's codec: the board and the client share the table.
        codec = self.registers[name].codec
        if name == "battery":
            return codec.encode(self.battery_percent)
        if name == "status":
            return codec.encode(int(self.status))
        if name == "firmware":
            return codec.encode(self.firmware)
        if name == "imu":
            now = self._measure()
            if self.profile.imu_order == "accel_attitude":
                return codec.encode(now.imu[:3] + self._attitude())
            return codec.encode(now.imu)
        if name == "odometry":
            return codec.encode(tuple(self.odometry))
        roll, pitch, yaw = self._attitude()
        return codec.encode({"roll": roll, "pitch": pitch, "yaw": yaw}[name.partition("_angle")[0]])

    # What the firmware does when a register is written (one handler per register; the table is
    # built in __init__ from the names: _on_<register name>, _on_led for the four LEDs).

    def _on_speed(self, addr: int, raw: bytes, value) -> None:
        self.speed_setpoint = _deadband(raw[0]) * self._speed_step * self.forward_limit
        self._row["setpoint_bytes"][0] = raw[0]
        self._track_new_setpoints()

    def _on_yaw_rate(self, addr: int, raw: bytes, value) -> None:
        self.yaw_rate_setpoint = _deadband(raw[0]) * self._yaw_rate_step * self.turn_limit
        self._row["setpoint_bytes"][1] = raw[0]
        self._track_new_setpoints()

    def _on_max_forward(self, addr: int, raw: bytes, value) -> None:
        self.forward_limit = value / 255.0
        self._set_stock_limits()
        self._on_speed(0x30, self.memory.get(0x30, b"\x80"), None)

    def _on_max_turn(self, addr: int, raw: bytes, value) -> None:
        self.turn_limit = value / 255.0
        self._set_stock_limits()
        self._on_yaw_rate(0x32, self.memory.get(0x32, b"\x80"), None)

    def _set_stock_limits(self) -> None:
        self._row["limits"] = (
            STOCK_MAX_FORWARD * self.forward_limit,
            STOCK_MAX_TURN * self.turn_limit,
            (0.25 + 0.75 * self.turn_limit) * STOCK_HEADING_TERM_LIMIT,
        )

    def setpoint_tables(self) -> dict[str, np.ndarray]:
        """What a write of each byte 0..255 sets ``speed_setpoint``, ``yaw_rate_setpoint`` and
        ``height_setpoint`` to (NaN where the register refuses the byte), through the register
        file's decoding and the write handlers: a batch of boards looks set-points up here."""
        tables = {}
        for name in ("speed", "yaw_rate", "height"):
            register, handler = self.registers[name], self._write_handlers[name]
            saved = (self.speed_setpoint, self.yaw_rate_setpoint, self.height_setpoint, self.mode)
            saved_bytes = self._row["setpoint_bytes"].copy()
            self.mode = Mode.FALLEN  # no tracking while the table is built
            table = np.full(256, np.nan)
            for byte in range(256):
                raw = bytes((byte,))
                try:
                    handler(register.address, raw, register.decode(raw))
                except ProtocolError:
                    continue
                table[byte] = getattr(self, f"{name}_setpoint")
            self.speed_setpoint, self.yaw_rate_setpoint, self.height_setpoint, self.mode = saved
            self._row["setpoint_bytes"] = saved_bytes
            tables[name] = table
        return tables

    def _track_new_setpoints(self) -> None:
        # Tracked from the next tick on (the slow loop would take them up to 20 ms later); while a
        # motion sequence runs, it decides, in the slow loop.
        if self.mode is Mode.BALANCING and self.motion is None:
            self._speed_command, self._yaw_rate_command = self.tracked_setpoints(
                self.speed_setpoint, self.yaw_rate_setpoint
            )

    def _on_height(self, addr: int, raw: bytes, value) -> None:
        lo, hi = HEIGHT_RANGE
        self.height_setpoint = (value - lo) / (hi - lo)
        self._row["setpoint_bytes"][2] = raw[0]

    def _on_roll(self, addr: int, raw: bytes, value) -> None:
        self.roll_setpoint = _deadband(raw[0]) * BY_NAME["roll"].codec.step
        self._row["roll_byte"] = raw[0]

    def _on_heading_hold(self, addr: int, raw: bytes, value) -> None:
        self.heading_hold = value

    def _on_roll_balance(self, addr: int, raw: bytes, value) -> None:
        self.roll_balance = value

    def _on_feedback(self, addr: int, raw: bytes, value) -> None:
        self.feedback_enabled = value and self.layout is not None

    def _on_periodic_roll(self, addr: int, raw: bytes, value) -> None:
        self.periodic_roll_level = value
        self._periodic_started = self.time
        self._row["wave_phase"][0] = 10.0 if value else 0.0  # the stock waves' phase, running or not
        self._row["wave_periods"][0] = 2000.0 + value * 2000.0 / 255.0

    def _on_periodic_height(self, addr: int, raw: bytes, value) -> None:
        self.periodic_height_level = value
        self._periodic_started = self.time
        self._row["wave_phase"][1] = 10.0 if value else 0.0
        self._row["wave_periods"][1] = 2000.0 + value * 2000.0 / 255.0

    def _on_set_origin(self, addr: int, raw: bytes, value) -> None:
        now = self._measure()
        self._row["yaw_offset"] = now.raw_yaw
        self._row["odometer_offset"] = now.position

    def _on_action(self, addr: int, raw: bytes, value) -> None:
        self._start_action(value)

    def _on_performance_mode(self, addr: int, raw: bytes, value) -> None:
        self.motion = (
            _ActiveMotion(PERFORMANCE_CYCLES[value], started=self.time, repeat=True) if value else None
        )

    def _on_led(self, addr: int, raw: bytes, value) -> None:
        self.physics.set_led_color(LED_ADDRESSES.index(addr), value)

    def _on_bluetooth_name(self, addr: int, raw: bytes, value) -> None:
        self.bluetooth_name = value

    def _on_calibration(self, addr: int, raw: bytes, value) -> None:
        self.calibrating = value

    def _on_firmware_update(self, addr: int, raw: bytes, value) -> None:
        self.firmware_update_requested = True
        self.wire.send(FrameType.READ_REPLY, addr, bytes((FIRMWARE_UPDATE_ACK,)))

    def _start_action(self, action_id: int) -> None:
        if action_id == DEFAULT_POSTURE:
            self.motion = None
            self.height_setpoint = 0.5
            self.roll_setpoint = 0.0
            self.periodic_roll_level = self.periodic_height_level = 0
            for name in ("height", "roll", "periodic_roll", "periodic_height"):
                self.memory[BY_NAME[name].address] = BY_NAME[name].initial
            if self.mode is Mode.FALLEN:
                self.mode = Mode.STANDING_UP
                self._stand_up_started = self.time
        else:
            self.motion = _ActiveMotion((action_id,), started=self.time)

    # ------------------------------------------------------------------ the firmware loop

    @property
    def status(self) -> int:
        """Register 0x02: 1 while balancing, 253 while waiting for an upright start, 0 when fallen
        (and while standing up)."""
        if self.mode is Mode.BALANCING:
            return RiderMode.BALANCING
        return RiderMode.WAITING_UPRIGHT if self.mode is Mode.WAITING_UPRIGHT else RiderMode.FALLEN

    def wait_upright(self, seconds: float) -> None:
        """Power-on as the stock firmware does it: mode 253 for ``seconds`` (its IMU calibration),
        set-points ignored, then balancing."""
        self.mode = Mode.WAITING_UPRIGHT
        self._row["upright_at"] = self.time + float(seconds)
        self._speed_command = self._yaw_rate_command = 0.0

    @property
    def battery_percent(self) -> int:
        """Register 0x01, 0-100."""
        return int(battery_percent(self.charge))

    def seed_noise(self, seed: int | None, noise: SensorNoise | None = DEFAULT_SENSOR_NOISE) -> None:
        """Restart the sensor noise from ``seed``, at the given level (``None``: no noise), and the
        stock firmware's tick lengths from the same seed."""
        self.noise = NoiseStream(seed, noise)
        self._tick_rng = np.random.default_rng(None if seed is None else seed + 7919)
        row = self._row
        row["plan_index"] = row["plan_end"] = 0
        row["noisy"] = noise is not None
        row["noise"] = 0.0
        row["noise_index"] = row["noise_end"] = 0

    def _sample(self) -> None:
        """Take a sensor sample (and its noise) outside a tick, as a tick's start does."""
        row = self._row
        row["sample"] = self._data.sensordata
        if row["noisy"]:
            if row["noise_index"] >= row["noise_end"]:
                refill_noise(row, self.noise.draw_block())
            row["noise"] = row["noise_rows"][row["noise_index"]]
            row["noise_index"] += 1

    def _measure(self) -> Measurement:
        """Everything the board knows from the last tick's sample."""
        row = self._row
        return measure(row["sample"].tolist(), row["noise"].tolist())

    def _attitude(self) -> tuple[float, float, float]:
        """Roll, pitch, yaw as the attitude registers report them: the stream's (on the stock
        firmware its fused estimates), yaw from the heading's zero."""
        roll, pitch, yaw = reported_attitude(self.state, 0)
        return roll, pitch, wrap_angle(yaw - float(self._row["yaw_offset"]))

    def _motion_overrides(self) -> Overrides | None:
        motion = self.motion
        if motion is None:
            return None
        elapsed = self.time - motion.started
        action = motion.actions[motion.index]
        duration, shape = ACTION_MOTIONS[action]
        if elapsed >= duration:
            motion.index += 1
            motion.started = self.time
            if motion.index >= len(motion.actions):
                if not motion.repeat:
                    self.motion = None
                    self.memory[BY_NAME["action"].address] = b"\x00"
                    return None
                motion.index = 0
            action = motion.actions[motion.index]
            duration, shape = ACTION_MOTIONS[action]
            elapsed = 0.0
        return shape(elapsed)

    def tick(self) -> None:
        """One 4 ms period of the firmware loop (:func:`~xgo_gym.sim.firmware.firmware_tick`), then
        the physics for that period.

        The balance loop runs every tick (250 Hz). Everything slower on a real board (the servo
        bus, fall detection, motion sequencing, battery and gain scheduling) runs every
        :data:`TICKS_PER_FEEDBACK` ticks (50 Hz), in step with the feedback stream.
        """
        if self.wire.writes_pending:
            self.wire.apply_due_writes(self.time)
        if self.firmware_kind == "stock":
            self._stock_tick()
            return
        slow = self._ticks % TICKS_PER_FEEDBACK == 0
        if slow:
            if (
                self._overriding
                or self.motion is not None
                or self.periodic_roll_level
                or self.periodic_height_level
            ):
                self._override_targets()
            self._before_period()
        firmware_tick(
            self.state, self._sensordata, self._ctrl, self._actuators, _NO_TABLES, self.tick_time, slow, False
        )
        self._step_physics(SUBSTEPS)
        if self._ticks >= self._next_frame_tick - 1e-9:
            # The stream keeps its time whether it is on or not, as a board's timer would.
            self._set_next_frame_tick(self._next_frame_tick + self._ticks_per_frame)
            if self.feedback_enabled:
                self._send_feedback()

    def run_until(self, deadline: float) -> None:
        """Tick until the board has sent something or its time has reached ``deadline``: what a
        link waiting for the board's next bytes does (a batch of boards runs its rows so too)."""
        output = self.wire.output
        while not output and self.time < deadline:
            self.tick()

    def _step_physics(self, steps: int) -> None:
        """The stand-up's wrench if it is standing up, then ``steps`` physics steps: the tick's."""
        row = self._row
        if row["mode"] == _STANDING_UP:
            self._stand_up()
        mujoco.mj_step(self._model, self._data, steps)
        if self._data.time <= self.time:
            # MuJoCo resets the state (and its clock) when the accelerations blow up; a link
            # waiting on simulated time would then wait forever.
            raise divergence("", self.time)
        self.time = time = self._data.time
        row["time"] = time
        self._ticks += 1
        row["ticks"] = self._ticks

    def _stock_tick(self) -> None:
        """One tick of the stock firmware: 2, 3 or 4 physics steps, as its period's plan says (see
        :attr:`tick_period`), the servo bus and battery on the period's first, a stream frame at
        the end of the tick when the stream's clock says so."""
        row = self._row
        if row["period_tick"] == 0:
            if self._overriding or self.motion is not None:
                self._override_targets()
            self._before_period()
        firmware_tick(
            self.state, self._sensordata, self._ctrl, self._actuators, _NO_TABLES, self.tick_time, True, False
        )
        self._step_physics(int(row["tick_steps"]))
        if self.time >= self._next_frame_time - 1e-9:
            # The stream's own clock, as a board's timer keeps it, at the profile's rate (the
            # stock firmware's: a frame once more than 20 ms have passed, checked every pass of
            # its main loop, about 47 a second); the frame leaves at the end of the tick.
            self._next_frame_time += self._frame_interval
            row["next_frame_time"] = self._next_frame_time
            if self.feedback_enabled:
                self._send_feedback()

    def tracked_setpoints(self, speed: float, yaw_rate: float) -> tuple[float, float]:
        """What the firmware tracks for a speed and yaw-rate command: both scaled down together
        until the faster wheel is within ``gains.max_wheel_speed_fraction`` of the motors' no-load
        rim speed (see :class:`~xgo_gym.sim.controller.ControllerGains`)."""
        return saturate_setpoints(speed, yaw_rate, float(self._row["max_rim_speed"]), 0.5 * TRACK_WIDTH)

    def _override_targets(self) -> None:
        """The slow loop's targets from a motion sequence or a periodic posture, when the firmware
        is about to balance (:data:`~xgo_gym.sim.firmware.BOARD_STATE`'s ``override``)."""
        mode = self.mode
        upright = mode is Mode.BALANCING or (
            mode is Mode.WAITING_UPRIGHT and self.time >= float(self._row["upright_at"]) - 1e-9
        )
        overrides = self._motion_overrides() if upright else None
        stock = self.firmware_kind == "stock"
        periodic = upright and not stock and (self.periodic_roll_level or self.periodic_height_level)
        if overrides is None and not periodic:
            self._row["override"] = np.nan
            self._overriding = False
            return
        speed, yaw_rate = self.speed_setpoint, self.yaw_rate_setpoint
        height, roll = self.height_setpoint, self.roll_setpoint
        if overrides is not None:
            speed = speed if overrides.speed is None else overrides.speed
            yaw_rate = yaw_rate if overrides.yaw_rate is None else overrides.yaw_rate
            height = height if overrides.height is None else overrides.height
            roll = roll if overrides.roll is None else overrides.roll
        if periodic:
            roll, height = periodic_posture(
                self.periodic_roll_level,
                self.periodic_height_level,
                self.time - self._periodic_started,
                roll,
                height,
            )
        self._row["override"] = (
            self._stock_bytes(speed, yaw_rate, height, roll) if stock else (speed, yaw_rate, height, roll)
        )
        self._overriding = True

    def _stock_bytes(self, speed: float, yaw_rate: float, height: float, roll: float) -> tuple[float, ...]:
        """The command bytes the stock firmware decodes for these set-points (a motion's)."""

        def byte(value: float) -> float:
            return float(min(255, max(0, round(value))))

        return (
            byte(NEUTRAL_BYTE + speed / (self._speed_step * self.forward_limit or 1.0)),
            byte(NEUTRAL_BYTE + yaw_rate / (self._yaw_rate_step * self.turn_limit or 1.0)),
            byte(height * 255.0),
            byte(NEUTRAL_BYTE + roll / BY_NAME["roll"].codec.step),
        )

    def _stand_up(self) -> None:
        physics = self.physics
        physics.set_wheel_commands(0.0, 0.0)
        orientation = physics.orientation()
        body_z = orientation[:, 2]
        # Torque about the axis that turns the body's z axis back to vertical, proportional to
        # the angle left to turn, damped. Upside down, that axis is the body's pitch axis.
        axis = np.cross(body_z, (0.0, 0.0, 1.0))
        norm = float(np.linalg.norm(axis))
        axis = axis / norm if norm > 1e-6 else orientation[:, 1]
        angle = math.acos(max(-1.0, min(1.0, float(body_z[2]))))
        angular_velocity = physics.angular_velocity()
        torque = 0.5 * angle * axis - 0.05 * angular_velocity
        lift = 0.5 * physics.mass() * 9.81 if body_z[2] < 0.9 else 0.0
        physics.set_external_wrench((0.0, 0.0, lift), tuple(torque))
        upright = body_z[2] > math.cos(5.0 * DEG) and float(np.linalg.norm(angular_velocity)) < 1.0
        if upright:
            physics.set_external_wrench((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            self.mode = Mode.BALANCING
            now = self._measure()
            reset_controller(self._row, now.position, now.raw_yaw)
            self._row["startup_count"] = 1  # the stock firmware's start transient
        elif self.time - self._stand_up_started > STAND_UP_TIMEOUT:
            physics.set_external_wrench((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            self.mode = Mode.FALLEN

    # ------------------------------------------------------------------ feedback

    def feedback_values(self) -> tuple[float, ...]:
        """What the board would report now, in :data:`~xgo_gym.protocol.feedback.FEEDBACK_FIELDS` order."""
        feedback_values(self.state, 0)
        return tuple(self._row["values"].tolist())

    def feedback(self) -> Feedback:
        """What the board would report now."""
        return Feedback(*self.feedback_values())

    def _send_feedback(self) -> None:
        self.wire.output += self.layout.encode_frame(self.feedback_values())
        self.counters.feedback_sent += 1

    # ------------------------------------------------------------------ for tests and tasks

    def run(self, seconds: float) -> None:
        """Advance the emulation by ``seconds`` of simulated time (a stock board: until its time is
        there, its ticks differing in length)."""
        if self.firmware_kind == "stock":
            end = self.time + seconds - 1e-9
            while self.time < end:
                self.tick()
            return
        for _ in range(max(0, round(seconds / self.tick_time))):
            self.tick()

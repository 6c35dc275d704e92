"""The virtual Rider: an emulation of the XGO Rider's driver board over a MuJoCo model.

Over 500 lines: one board's whole firmware (register handlers, the control and feedback loops),
whose batch twin is :mod:`.firmware_kernel`; writing the firmware once, over the explicit state of
N boards, is what will split it.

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
* Reads of 0x62-0x68 come from the simulated IMU (0x65's second triple is the attitude, in
  degrees, for a profile whose ``imu_order`` is ``"accel_attitude"``, as on a stock robot); 0x08 = 1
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
from enum import Enum

import mujoco
import numpy as np

from xgo_gym.errors import ProtocolError, SimulationError
from xgo_gym.geometry import (
    LEG_LEVER_ARM,
    LEG_TRAVEL,
    STOCK_WHEEL_RADIUS,
    TRACK_WIDTH,
    WHEEL_RADIUS,
    wheel_travel,
)
from xgo_gym.protocol.codecs import NEUTRAL_BYTE
from xgo_gym.protocol.feedback import STOCK_SPEED_REGISTER_RATIO, Feedback
from xgo_gym.protocol.frames import FrameType
from xgo_gym.protocol.profile import RobotProfile, resolve_profile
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
from xgo_gym.sim.actuators import (
    HUB_TORQUE_PER_UNIT,
    MOTOR_NO_LOAD_SPEED,
    Battery,
    LegServoBus,
    hub_command,
)
from xgo_gym.sim.controller import (
    BalanceController,
    ControllerGains,
    lqr_gains,
    saturate_setpoints,
    wrap_angle,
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
    "FIRMWARE_VERSION",
    "TICKS_PER_FEEDBACK",
    "Mode",
    "SensorNoise",
    "VirtualRider",
]

#: Firmware string of the emulation (10 bytes on the wire, 'R' for Rider).
FIRMWARE_VERSION = "R-SIM-1.0"
#: Ticks per feedback packet: 250 Hz control, 50 Hz feedback.
TICKS_PER_FEEDBACK = 5
#: Tilt at which the firmware declares a fall, rad.
FALL_ANGLE = 45.0 * DEG
STAND_UP_TIMEOUT = 3.0
#: Time given to a freshly placed robot to settle onto its wheels, s.
SETTLE_TIME = 0.1


def divergence(which: str, time: float) -> SimulationError:
    """The error of a simulation (``which``: whose, or ``""``) that MuJoCo reset at ``time`` because
    its accelerations blew up: a link waiting on simulated time would otherwise wait forever."""
    whose = f" {which}" if which else ""
    return SimulationError(
        f"the simulation{whose} diverged at t = {time:.3f} s and MuJoCo reset it: the robot's "
        "physics is not physical (check randomized masses, payload, gains)"
    )


class Mode(Enum):
    """What the emulated firmware is doing with the motors."""

    BALANCING = "balancing"
    FALLEN = "fallen"
    STANDING_UP = "standing up"
    WAITING_UPRIGHT = "waiting for an upright start"
    """After power-on, until the IMU is calibrated: held upright (the controller keeps it there,
    as the hand that holds a real one would), set-points ignored, mode 253 reported."""


#: Encoder ticks per wheel turn (the stock firmware's servos).
ENCODER_TICKS_PER_TURN = 1024
#: The stock wheel-speed register's low-pass: new = 0.75 old + 0.25 raw, each tick.
WHEEL_SPEED_REGISTER_SMOOTHING = 0.75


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
    ) -> None:
        self.physics = RiderPhysics(scene, seed)
        self._model, self._data = self.physics.model, self.physics.data
        self._ctrl = self._data.ctrl
        self._left_motor, self._right_motor = self.physics.wheel_actuators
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
        # Ticks from one stream frame to the next (5.0 at 50 Hz; fractional for other rates).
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
        self.legs = LegServoBus(0.0)
        """The leg servos behind the servo bus (delay, then slew)."""
        self.battery = Battery(battery)
        self._odometry_ms = self.physics.tick_time * 1000.0
        self.motor_strength = motor_strength
        self.dead_zone = 0.0
        """The hub servos' dead zone, units: a smaller wheel command moves nothing."""
        self.excitation = 0.0
        """A common wheel command (units) added to the firmware's, before the servos: what a
        frequency-response probe injects (:func:`xgo_gym.calibration.frequency_response.frequency_response`)."""
        self.servo_delay = servo_delay
        self.gain_scale = 1.0
        """Scales the balance controller's gains (a differently tuned firmware)."""
        self.noise = NoiseStream(seed, sensor_noise)
        self.controller = BalanceController(self.gains, self.tick_time, (0.0,) * 4)
        self.design_controller()
        self.reset(battery=battery)

    # ------------------------------------------------------------------ set-up

    def __setstate__(self, state: dict) -> None:
        # A copy (deepcopy, pickle) has MjData of its own: the cached view of the controls must
        # point into it, not into a detached array.
        self.__dict__.update(state)
        self._ctrl = self._data.ctrl

    @property
    def latency(self) -> float:
        """Host-to-board latency, s: a write takes effect this long after it arrives."""
        return self.wire.latency

    @latency.setter
    def latency(self, seconds: float) -> None:
        self.wire.latency = float(seconds)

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
        a delay between two of its periods mixes them (see :class:`LegServoBus`)."""
        return self.legs.delay_periods * self.tick_time * TICKS_PER_FEEDBACK

    @servo_delay.setter
    def servo_delay(self, seconds: float) -> None:
        # Rounded so that a whole number of periods (60 ms) is exactly that many.
        self.legs.delay_periods = max(0.0, round(seconds / (self.tick_time * TICKS_PER_FEEDBACK), 6))
        self.legs.reset(self.legs.position[0])

    def design_controller(self) -> None:
        """(Re)compute the LQR gains at both ends of the leg travel, and the pitch trim at the
        middle of it, from the current model."""
        physics = self.physics
        low, high = [], []
        for extension, out in ((0.0, low), (LEG_TRAVEL, high)):
            physics.stand(extension)
            out.extend(lqr_gains(physics.pendulum_parameters(), self.gains, self.tick_time))
        self._k_low = tuple(low)
        self._k_slope = tuple((h - lo) / LEG_TRAVEL for h, lo in zip(high, low))
        physics.stand(LEG_TRAVEL / 2)
        controller = self.controller
        controller.pitch_trim = physics.balance_pitch()
        controller.drag_feedforward = physics.wheel_damping() / WHEEL_RADIUS
        controller.turn_feedforward = controller.drag_feedforward * 0.5 * TRACK_WIDTH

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
        self.time = self._data.time
        """Simulated time, s (kept as a plain attribute: the link reads it every tick)."""
        self.wire.reset()
        self.firmware = FIRMWARE_VERSION
        self.bluetooth_name = "XGORider"
        self.calibrating = False
        self.firmware_update_requested = False
        self.speed_setpoint = 0.0
        self.yaw_rate_setpoint = 0.0
        self.height_setpoint = 0.5
        self.roll_setpoint = 0.0
        self.heading_hold = True
        self.roll_balance = False
        self.feedback_enabled = False
        self.periodic_roll_level = 0
        self.periodic_height_level = 0
        self.motion: _ActiveMotion | None = None
        self.mode = Mode.BALANCING
        self._upright_at = 0.0
        self.forward_limit = self.turn_limit = 1.0
        """The 0xA0 / 0xA1 limits: the fraction of the set-point range the firmware obeys."""
        self.odometry = [0.0, 0.0, 0.0, 0.0]
        """0x0B: the stock odometry's x, y, heading (rad) and distance."""
        self._speed_register = 0.0
        if battery is not None:
            self.battery.charge = float(battery)
        self.leg_difference = 0.0
        self.legs.reset(LEG_TRAVEL / 2)
        self._periodic_started = 0.0
        self._stand_up_started = 0.0
        self._ticks = 0
        self._next_frame_tick = self._ticks_per_frame
        self._yaw_offset = 0.0
        self._odometer_offset = 0.0
        self.physics.set_external_wrench((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        self._sample()
        now = self._measure()
        self.controller.reset(now.position, now.raw_yaw)
        self._torque = 0.0
        self._speed_command = self._yaw_rate_command = 0.0
        # Soft contacts carry the weight only once pressed in: let the robot settle first.
        self.run(SETTLE_TIME)
        self.physics.kick(velocity, pitch_rate)
        self.physics.restart_clock()
        self.time = 0.0
        self._ticks = 0
        self._next_frame_tick = self._ticks_per_frame
        self._sample()
        self.odometry = [0.0, 0.0, 0.0, 0.0]  # powered on here: the settling was not driving
        self._speed_register = 0.0
        self.output.clear()

    # ------------------------------------------------------------------ bytes in, bytes out

    def receive(self, data: bytes) -> None:
        """Bytes from the host: the register file acts on every complete frame."""
        self.wire.receive(data, self.time)

    def take_output(self) -> bytes:
        """The bytes the board has sent since the last call."""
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
        self._track_new_setpoints()

    def _on_yaw_rate(self, addr: int, raw: bytes, value) -> None:
        self.yaw_rate_setpoint = _deadband(raw[0]) * self._yaw_rate_step * self.turn_limit
        self._track_new_setpoints()

    def _on_max_forward(self, addr: int, raw: bytes, value) -> None:
        self.forward_limit = value / 255.0
        self._on_speed(0x30, self.memory.get(0x30, b"\x80"), None)

    def _on_max_turn(self, addr: int, raw: bytes, value) -> None:
        self.turn_limit = value / 255.0
        self._on_yaw_rate(0x32, self.memory.get(0x32, b"\x80"), None)

    def setpoint_tables(self) -> dict[str, np.ndarray]:
        """What a write of each byte 0..255 sets ``speed_setpoint``, ``yaw_rate_setpoint`` and
        ``height_setpoint`` to (NaN where the register refuses the byte), through the register
        file's decoding and the write handlers: a batch of boards looks set-points up here."""
        tables = {}
        for name in ("speed", "yaw_rate", "height"):
            register, handler = self.registers[name], self._write_handlers[name]
            saved = (self.speed_setpoint, self.yaw_rate_setpoint, self.height_setpoint, self.mode)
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

    def _on_roll(self, addr: int, raw: bytes, value) -> None:
        self.roll_setpoint = _deadband(raw[0]) * BY_NAME["roll"].codec.step

    def _on_heading_hold(self, addr: int, raw: bytes, value) -> None:
        self.heading_hold = value

    def _on_roll_balance(self, addr: int, raw: bytes, value) -> None:
        self.roll_balance = value

    def _on_feedback(self, addr: int, raw: bytes, value) -> None:
        self.feedback_enabled = value and self.layout is not None

    def _on_periodic_roll(self, addr: int, raw: bytes, value) -> None:
        self.periodic_roll_level = value
        self._periodic_started = self.time

    def _on_periodic_height(self, addr: int, raw: bytes, value) -> None:
        self.periodic_height_level = value
        self._periodic_started = self.time

    def _on_set_origin(self, addr: int, raw: bytes, value) -> None:
        now = self._measure()
        self._yaw_offset = now.raw_yaw
        self._odometer_offset = now.position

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
        self._upright_at = self.time + float(seconds)
        self._speed_command = self._yaw_rate_command = 0.0

    @property
    def battery_percent(self) -> int:
        """Register 0x01, 0-100."""
        return self.battery.percent

    @property
    def charge(self) -> float:
        """The battery's state of charge, 0..1."""
        return self.battery.charge

    def seed_noise(self, seed: int | None, noise: SensorNoise | None = DEFAULT_SENSOR_NOISE) -> None:
        """Restart the sensor noise from ``seed``, at the given level (``None``: no noise)."""
        self.noise = NoiseStream(seed, noise)

    def _sample(self) -> None:
        """Take this tick's sensor sample (and its noise); derived values are computed on demand."""
        self._sensors = self._data.sensordata.tolist()
        self._noise = self.noise.next()

    def _measure(self) -> Measurement:
        """Everything the board knows from this tick's sample."""
        return measure(self._sensors, self._noise)

    def _attitude(self) -> tuple[float, float, float]:
        now = self._measure()
        return now.roll, now.pitch, wrap_angle(now.raw_yaw - self._yaw_offset)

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
        """One 4 ms period of the firmware loop, then the physics for that period.

        The balance loop runs every tick (250 Hz). Everything slower on a real board (the servo
        bus, fall detection, motion sequencing, battery and gain scheduling) runs every
        :data:`TICKS_PER_FEEDBACK` ticks (50 Hz), in step with the feedback stream.
        """
        if self.wire.writes_pending:
            self.wire.apply_due_writes(self.time)
        sensors = self._sensors = self._data.sensordata.tolist()
        noise = self._noise = self.noise.next()
        if self._ticks % TICKS_PER_FEEDBACK == 0:
            self._slow_loop()
        mode = self.mode
        if mode is Mode.BALANCING or mode is Mode.WAITING_UPRIGHT:
            self._balance(sensors, noise)
        elif mode is Mode.STANDING_UP:
            self._stand_up()
        else:  # fallen: motors off (the hubs' own drag brakes the wheels)
            ctrl = self._ctrl
            ctrl[self._left_motor] = 0.0
            ctrl[self._right_motor] = 0.0
        mujoco.mj_step(self._model, self._data, SUBSTEPS)
        if self._data.time <= self.time:
            # MuJoCo resets the state (and its clock) when the accelerations blow up; a link
            # waiting on simulated time would then wait forever.
            raise divergence("", self.time)
        self.time = self._data.time
        self._ticks += 1
        self._update_odometry(sensors)
        if self._ticks >= self._next_frame_tick - 1e-9:
            # The stream keeps its time whether it is on or not, as a board's timer would.
            self._next_frame_tick += self._ticks_per_frame
            if self.feedback_enabled:
                self._send_feedback()

    def _update_odometry(self, sensors: list[float]) -> None:
        # The stock arithmetic, quirks kept (protocol.feedback.ODOMETRY_FIELDS): wheel 11 is the
        # left wheel, wheel 21 the right one, mounted mirrored, so that its raw encoder counts
        # down as the robot drives forward (the firmware flips only its speed's sign).
        rim_speed_mm = sensors[12] * STOCK_WHEEL_RADIUS * 1000.0  # the register's units
        smoothing = WHEEL_SPEED_REGISTER_SMOOTHING
        self._speed_register = smoothing * self._speed_register + (1.0 - smoothing) * (
            STOCK_SPEED_REGISTER_RATIO * rim_speed_mm
        )
        encoder21 = -round(sensors[11] * (ENCODER_TICKS_PER_TURN / (2.0 * math.pi)))
        increment = self._odometry_ms * 0.5 * (encoder21 + self._speed_register)
        yaw_deg = wrap_angle(self._yaw_now(sensors) - self._yaw_offset) / DEG
        odometry = self.odometry
        odometry[0] += increment * math.cos(yaw_deg) / 1000.0  # degrees handed to cos, as stock does
        odometry[1] += increment * math.sin(yaw_deg) / 1000.0
        odometry[2] = yaw_deg * DEG
        odometry[3] += increment / 1000.0

    @staticmethod
    def _yaw_now(sensors: list[float]) -> float:
        qw, qx, qy, qz = sensors[6:10]
        return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))

    def tracked_setpoints(self, speed: float, yaw_rate: float) -> tuple[float, float]:
        """What the firmware tracks for a speed and yaw-rate command: both scaled down together
        until the faster wheel is within ``gains.max_wheel_speed_fraction`` of the motors' no-load
        rim speed (see :class:`~xgo_gym.sim.controller.ControllerGains`)."""
        max_rim_speed = self.gains.max_wheel_speed_fraction * MOTOR_NO_LOAD_SPEED * WHEEL_RADIUS
        return saturate_setpoints(speed, yaw_rate, max_rim_speed, 0.5 * TRACK_WIDTH)

    def _slow_loop(self) -> None:
        period = self.tick_time * TICKS_PER_FEEDBACK
        now = self._measure()
        self._drain_battery(period)
        if self.mode is Mode.WAITING_UPRIGHT:
            if self.time < self._upright_at - 1e-9:
                return
            self.mode = Mode.BALANCING
        if self.mode is Mode.BALANCING and (abs(now.pitch) > FALL_ANGLE or abs(now.roll) > FALL_ANGLE):
            self.mode = Mode.FALLEN
        if self.mode is Mode.FALLEN:
            # Motors off (the hubs' drag brakes the wheels), legs retracted: what the real
            # robot does when it falls or is lifted.
            self._torque = 0.0
            self._command_legs(0.0, 0.0, period)
            return
        if self.mode is Mode.STANDING_UP:
            self._command_legs(LEG_TRAVEL / 2, LEG_TRAVEL / 2, period)
            return

        speed, yaw_rate = self.speed_setpoint, self.yaw_rate_setpoint
        height, roll = self.height_setpoint, self.roll_setpoint
        overrides = self._motion_overrides()
        if overrides is not None:
            speed = speed if overrides.speed is None else overrides.speed
            yaw_rate = yaw_rate if overrides.yaw_rate is None else overrides.yaw_rate
            height = height if overrides.height is None else overrides.height
            roll = roll if overrides.roll is None else overrides.roll
        if self.periodic_roll_level or self.periodic_height_level:
            roll, height = periodic_posture(
                self.periodic_roll_level,
                self.periodic_height_level,
                self.time - self._periodic_started,
                roll,
                height,
            )
        self._speed_command, self._yaw_rate_command = self.tracked_setpoints(speed, yaw_rate)

        # Gains scheduled on the current leg extension (linear between the two designs).
        extension = 0.5 * (now.legs[0] + now.legs[1])
        kl, ks, scale = self._k_low, self._k_slope, self.gain_scale
        self.controller.k = (
            scale * (kl[0] + ks[0] * extension),
            scale * (kl[1] + ks[1] * extension),
            scale * (kl[2] + ks[2] * extension),
            scale * (kl[3] + ks[3] * extension),
        )

        # Legs: height from the set-point, roll from the difference between the legs.
        target = LEG_TRAVEL * min(1.0, max(0.0, height))
        if self.roll_balance:
            self.leg_difference += self.gains.roll_kp * (roll - now.roll) * TRACK_WIDTH * period
        else:
            self.leg_difference = TRACK_WIDTH * math.tan(roll)
        self.leg_difference = max(-LEG_TRAVEL, min(LEG_TRAVEL, self.leg_difference))
        half = 0.5 * self.leg_difference
        self._command_legs(target + half, target - half, period)

    def _balance(self, sensors: list[float], n: list[float]) -> None:
        # The hot path, 250 times per simulated second: plain floats, no allocation beyond them.
        gx, gy, gz, ax, ay, az, qw, qx, qy, qz, wl, wr, vl, vr, legl, legr = sensors
        sin_pitch = 2.0 * (qw * qy - qz * qx)
        pitch = math.asin(1.0 if sin_pitch > 1.0 else -1.0 if sin_pitch < -1.0 else sin_pitch) + n[6]
        yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
        gy += n[1]
        torque, difference = self.controller.step(
            wheel_travel(wl, wr, pitch),
            wheel_travel(vl, vr, gy),
            pitch,
            gy,
            yaw,
            gz + n[2],
            self._speed_command,
            self._yaw_rate_command,
            self.heading_hold,
        )
        self._torque = torque
        common = 0.5 * torque
        if self.excitation:
            common += self.excitation * HUB_TORQUE_PER_UNIT
        half = 0.5 * difference
        ctrl = self._ctrl
        ctrl[self._left_motor] = hub_command(common - half, self.dead_zone)
        ctrl[self._right_motor] = hub_command(common + half, self.dead_zone)

    def _command_legs(self, left: float, right: float, period: float) -> None:
        self.physics.set_leg_targets(*self.legs.command(left, right, period))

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
            self.controller.reset(now.position, now.raw_yaw)
        elif self.time - self._stand_up_started > STAND_UP_TIMEOUT:
            physics.set_external_wrench((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
            self.mode = Mode.FALLEN

    def _drain_battery(self, period: float) -> None:
        self.battery.drain(self._torque, period)

    # ------------------------------------------------------------------ feedback

    def feedback_values(self) -> tuple[float, ...]:
        """What the board would report now, in :data:`~xgo_gym.protocol.feedback.FEEDBACK_FIELDS` order."""
        now = self._measure()
        wl, wr, vl, vr = now.wheels
        return (
            self.battery_percent,
            self.status,
            now.legs[0] / LEG_LEVER_ARM,
            now.legs[1] / LEG_LEVER_ARM,
            vl,
            vr,
            now.roll,
            now.pitch,
            wrap_angle(now.raw_yaw - self._yaw_offset),
            *now.imu,
            now.position - self._odometer_offset,
            *self.odometry,
        )

    def feedback(self) -> Feedback:
        """What the board would report now."""
        return Feedback(*self.feedback_values())

    def _send_feedback(self) -> None:
        self.wire.output += self.layout.encode_frame(self.feedback_values())
        self.counters.feedback_sent += 1

    # ------------------------------------------------------------------ for tests and tasks

    def run(self, seconds: float) -> None:
        """Advance the emulation by ``seconds`` of simulated time."""
        for _ in range(max(0, round(seconds / self.tick_time))):
            self.tick()

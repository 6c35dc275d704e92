"""The MuJoCo side of the virtual Rider: state, sensors and actuators of the model, by name.

:class:`RiderPhysics` owns one ``MjModel`` / ``MjData`` pair and gives the firmware emulation what
the real driver board has: IMU readings, wheel encoders, leg servos and hub motors. Indices are
resolved once; nothing here allocates per step.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from xgo_gym.errors import XgoError
from xgo_gym.geometry import LEG_TRAVEL, WHEEL_RADIUS
from xgo_gym.sim.controller import PendulumParameters
from xgo_gym.sim.model import load_model

#: Physics steps per firmware tick: 2 ms steps, a 250 Hz control loop.
SUBSTEPS = 2
_GROUND_GROUPS = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)
#: The model's sensors, in order, with their sizes: the board reads them as one block.
SENSOR_ORDER = (
    ("gyro", 3),
    ("accelerometer", 3),
    ("orientation", 4),
    ("left_wheel_angle", 1),
    ("right_wheel_angle", 1),
    ("left_wheel_speed", 1),
    ("right_wheel_speed", 1),
    ("left_leg_extension", 1),
    ("right_leg_extension", 1),
)
#: Where each sensor's first value sits in the sensor block.
SENSOR_INDEX = {name: sum(size for _, size in SENSOR_ORDER[:i]) for i, (name, _) in enumerate(SENSOR_ORDER)}


def chassis_state(qpos: np.ndarray, qvel: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """:meth:`RiderPhysics.chassis_state` of a state's positions and velocities (``nq``, ``nv``)."""
    x, y, z, w, qx, qy, qz = qpos[0:7].tolist()
    vx, vy, _, _, _, yaw_rate = qvel[0:6].tolist()
    heading = math.atan2(2.0 * (w * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    return x, y, z, heading, vx * math.cos(heading) + vy * math.sin(heading), yaw_rate


def quat_to_euler(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """Roll, pitch, yaw (intrinsic z-y-x) of a unit quaternion."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sin_pitch = 2.0 * (w * y - z * x)
    pitch = math.asin(1.0 if sin_pitch > 1.0 else -1.0 if sin_pitch < -1.0 else sin_pitch)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


class RiderPhysics:
    """One simulated Rider in one scene.

    Args:
        scene: ``"flat"``, ``"slope"`` or ``"rough"``.
        seed: seed of the rough ground.
    """

    def __init__(self, scene: str = "flat", seed: int | None = 0) -> None:
        self.scene = scene
        self.model = load_model(scene, seed)
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.timestep = float(m.opt.timestep)
        self.tick_time = SUBSTEPS * self.timestep
        joint = lambda name: m.joint(name)  # noqa: E731 - local shorthand
        self._qpos_left_leg = int(joint("left_leg").qposadr[0])
        self._qpos_right_leg = int(joint("right_leg").qposadr[0])
        self._qpos_left_wheel = int(joint("left_wheel").qposadr[0])
        self._qpos_right_wheel = int(joint("right_wheel").qposadr[0])
        self._qvel_left_wheel = int(joint("left_wheel").dofadr[0])
        self._qvel_right_wheel = int(joint("right_wheel").dofadr[0])
        layout = [(m.sensor(i).name, int(m.sensor(i).dim[0])) for i in range(m.nsensor)]
        if layout != list(SENSOR_ORDER):
            raise XgoError(f"the model's sensors must be {SENSOR_ORDER}, got {layout}")
        self._ctrl_left_leg = int(m.actuator("left_leg").id)
        self._ctrl_right_leg = int(m.actuator("right_leg").id)
        self._ctrl_left_wheel = int(m.actuator("left_wheel").id)
        self._ctrl_right_wheel = int(m.actuator("right_wheel").id)
        self.wheel_actuators = (self._ctrl_left_wheel, self._ctrl_right_wheel)
        self._act_left_leg = int(m.actuator_actadr[self._ctrl_left_leg])
        self._act_right_leg = int(m.actuator_actadr[self._ctrl_right_leg])
        self._imu_sensors = [int(m.sensor(n).id) for n in ("gyro", "accelerometer", "orientation")]
        self._wheel_dofs = [self._qvel_left_wheel, self._qvel_right_wheel]
        self.nominal_wheel_gain = float(m.actuator_gainprm[self._ctrl_left_wheel, 0])
        self.leg_actuators = (self._ctrl_left_leg, self._ctrl_right_leg)
        self.chassis_id = int(m.body("chassis").id)
        self._body_ids = [int(m.body(n).id) for n in ("chassis", "left_leg", "right_leg")]
        self._wheel_ids = [int(m.body(n).id) for n in ("left_wheel", "right_wheel")]
        self.led_geom_ids = tuple(int(m.geom(f"led_{i}").id) for i in range(1, 5))
        self.nominal_body_mass = np.array(m.body_mass)
        self.nominal_body_inertia = np.array(m.body_inertia)
        ground = int(mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "ground"))
        self._ground_mocap = int(m.body_mocapid[ground]) if ground >= 0 else -1
        self._ground_quat = (1.0, 0.0, 0.0, 0.0)
        self.nominal_body_ipos = np.array(m.body_ipos)
        self.nominal_friction = np.array(m.geom_friction)
        self.nominal_sameframe = int(m.body_sameframe[self.chassis_id])
        self.stand(LEG_TRAVEL / 2)

    # ------------------------------------------------------------------ state

    def stand(self, leg_extension: float, x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> None:
        """Put the robot upright on the ground at (x, y) facing ``yaw``, legs at ``leg_extension``."""
        d = self.data
        mujoco.mj_resetData(self.model, d)
        if self._ground_mocap >= 0:
            d.mocap_quat[self._ground_mocap] = self._ground_quat
        d.qpos[0:7] = (x, y, 0.0, math.cos(yaw / 2.0), 0.0, 0.0, math.sin(yaw / 2.0))
        d.qpos[self._qpos_left_leg] = leg_extension
        d.qpos[self._qpos_right_leg] = leg_extension
        d.ctrl[self._ctrl_left_leg] = leg_extension
        d.ctrl[self._ctrl_right_leg] = leg_extension
        # The leg servos' lag state: they are where they are told to be.
        d.act[self._act_left_leg] = leg_extension
        d.act[self._act_right_leg] = leg_extension
        mujoco.mj_kinematics(self.model, d)
        # Lower the robot onto the ground below its wheels (the rough ground is not at z = 0).
        lowest = min(d.xpos[w][2] for w in self._wheel_ids) - WHEEL_RADIUS
        d.qpos[2] = self.ground_height(x, y) - lowest
        self._fill_histories()

    def restart_clock(self) -> None:
        """Set the simulated time back to 0, with the delayed sensors' and actuators' histories
        moved along (see :meth:`_fill_histories`)."""
        self.data.time = 0.0
        self._fill_histories()

    def _fill_histories(self) -> None:
        """Give each delayed sensor and actuator its present value over its whole past, as for a
        robot that has been at rest: a delayed reading then never reads the zeros of an empty
        buffer (an IMU whose attitude is all zeros)."""
        m, d = self.model, self.data
        delays = m.sensor_delay.copy()
        m.sensor_delay[:] = 0.0
        mujoco.mj_forward(m, d)  # the sensors' present values
        m.sensor_delay[:] = delays
        for sensor in np.flatnonzero(m.sensor_history[:, 0]).tolist():
            times = self._past_steps(int(m.sensor_history[sensor, 0]))
            start, dim = int(m.sensor_adr[sensor]), int(m.sensor_dim[sensor])
            values = np.ascontiguousarray(np.tile(d.sensordata[start : start + dim], (len(times), 1)))
            mujoco.mj_initSensorHistory(m, d, sensor, times, values, 0.0)
        for actuator in np.flatnonzero(m.actuator_history[:, 0]).tolist():
            times = self._past_steps(int(m.actuator_history[actuator, 0]))
            mujoco.mj_initCtrlHistory(m, d, actuator, times, np.full((len(times), 1), d.ctrl[actuator]))
        mujoco.mj_forward(m, d)

    def _past_steps(self, samples: int) -> np.ndarray:
        """The times of a history of ``samples`` physics steps up to now, oldest first, ``(n, 1)``."""
        return self.data.time - self.timestep * np.arange(samples - 1, -1, -1, dtype=np.float64)[:, None]

    def _history_span(self, samples: int) -> float:
        """The longest delay a history of ``samples`` physics steps holds, s."""
        return (samples - 1) * self.timestep

    def kick(self, velocity: float, pitch_rate: float) -> None:
        """Add a forward velocity (m/s, rolling) and a pitch rate (rad/s) to the robot."""
        d = self.data
        w, _, _, z = d.qpos[3:7]
        yaw = 2.0 * math.atan2(z, w)
        d.qvel[0] += velocity * math.cos(yaw)
        d.qvel[1] += velocity * math.sin(yaw)
        d.qvel[self._qvel_left_wheel] += velocity / WHEEL_RADIUS - pitch_rate
        d.qvel[self._qvel_right_wheel] += velocity / WHEEL_RADIUS - pitch_rate
        d.qvel[4] += pitch_rate
        mujoco.mj_forward(self.model, d)

    def advance(self, steps: int) -> None:
        """Step the physics ``steps`` physics steps, as it stands (no firmware: a replay's)."""
        mujoco.mj_step(self.model, self.data, steps)

    def lean(self, pitch: float) -> None:
        """Tilt the robot, as it stands, to ``pitch`` (rad, positive leaning forward) about its axle,
        facing +x; the delayed histories are filled at the new pose."""
        d = self.data
        mujoco.mj_kinematics(self.model, d)
        axle = np.mean([d.xpos[w] for w in self._wheel_ids], axis=0)
        offset = d.qpos[0:3] - axle
        c, s = math.cos(pitch), math.sin(pitch)
        # A rotation about +y by ``pitch``: positive tips the body's +x (forward) downwards.
        d.qpos[0:3] = axle + (c * offset[0] + s * offset[2], offset[1], -s * offset[0] + c * offset[2])
        d.qpos[3:7] = (math.cos(pitch / 2.0), 0.0, math.sin(pitch / 2.0), 0.0)
        mujoco.mj_kinematics(self.model, d)
        self._fill_histories()

    def hold_wheel_commands(self, left: float, right: float) -> None:
        """Hub motor commands (servo units) as if held for as long as the drive remembers: its lag
        settled, its dead time's history full of them."""
        self.set_wheel_commands(left, right)
        for actuator, command in zip(self.wheel_actuators, (left, right)):
            address = int(self.model.actuator_actadr[actuator])
            if address >= 0:
                self.data.act[address] = command
        self._fill_histories()

    def ground_height(self, x: float, y: float) -> float:
        """Height of the ground under (x, y), by a ray cast from above."""
        geom_id = np.zeros(1, dtype=np.int32)
        # Geom group 0 holds the ground and the chassis box; the chassis is excluded by body.
        distance = mujoco.mj_ray(
            self.model,
            self.data,
            np.array([x, y, 2.0]),
            np.array([0.0, 0.0, -1.0]),
            _GROUND_GROUPS,
            1,
            self.chassis_id,
            geom_id,
        )
        return 2.0 - distance if distance >= 0 else 0.0

    # ------------------------------------------------------------------ sensors

    # Named accessors of the chassis' state (dm_control style), for tasks, tests and tools.

    def position(self) -> tuple[float, float, float]:
        """The chassis' position in the world, m."""
        x, y, z = self.data.qpos[0:3]
        return float(x), float(y), float(z)

    def heading(self) -> float:
        """The chassis' yaw in the world, rad (counter-clockwise from +x)."""
        w, x, y, z = self.data.qpos[3:7]
        return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))

    def chassis_state(self) -> tuple[float, float, float, float, float, float]:
        """:meth:`position` (x, y, z), :meth:`heading`, :meth:`forward_velocity` and
        :meth:`yaw_rate` from one read of the state: what an env's ``info`` reports every step."""
        return chassis_state(self.data.qpos, self.data.qvel)

    def forward_velocity(self) -> float:
        """The chassis' velocity along its heading, m/s."""
        heading = self.heading()
        return float(self.data.qvel[0] * math.cos(heading) + self.data.qvel[1] * math.sin(heading))

    def yaw_rate(self) -> float:
        """The chassis' angular velocity about the world's z axis, rad/s."""
        return float(self.data.qvel[5])

    def quaternion(self) -> tuple[float, float, float, float]:
        """The chassis' orientation as a unit quaternion (w, x, y, z), world frame."""
        w, x, y, z = self.data.qpos[3:7]
        return float(w), float(x), float(y), float(z)

    def orientation(self) -> np.ndarray:
        """The chassis' rotation matrix (3 x 3, body axes as columns, world frame)."""
        return self.data.xmat[self.chassis_id].reshape(3, 3)

    def angular_velocity(self) -> np.ndarray:
        """The chassis' angular velocity in the world frame, rad/s."""
        return self.data.cvel[self.chassis_id][:3]

    def mass(self) -> float:
        """The robot's whole mass (chassis and everything it carries), kg."""
        return float(self.model.body_subtreemass[self.chassis_id])

    def read_sensors(self) -> list[float]:
        """What the board's sensors read, as plain floats, in :data:`SENSOR_ORDER`.

        Gyroscope (rad/s) and accelerometer (m/s^2) in the IMU frame, IMU orientation, wheel
        angles and speeds relative to the legs (rad, rad/s), leg extensions (m).
        """
        return self.data.sensordata.tolist()

    # ------------------------------------------------------------------ actuators

    def set_wheel_commands(self, left: float, right: float) -> None:
        """Hub motor commands, servo units (see :func:`~xgo_gym.sim.actuators.hub_command`),
        positive driving forward."""
        ctrl = self.data.ctrl
        ctrl[self._ctrl_left_wheel] = left
        ctrl[self._ctrl_right_wheel] = right

    def set_leg_targets(self, left: float, right: float) -> None:
        """Leg servo position targets, m of extension."""
        ctrl = self.data.ctrl
        ctrl[self._ctrl_left_leg] = left
        ctrl[self._ctrl_right_leg] = right

    def push(self, impulse_x: float, impulse_y: float = 0.0) -> None:
        """Apply a horizontal impulse (N s) to the chassis, as an instant change of its velocity."""
        change_x, change_y = self.velocity_change(impulse_x, impulse_y)
        self.data.qvel[0] += change_x
        self.data.qvel[1] += change_y

    def velocity_change(self, impulse_x: float, impulse_y: float = 0.0) -> tuple[float, float]:
        """The change of the chassis' velocity (x, y, m/s) that a horizontal impulse (N s) makes."""
        mass = float(self.model.body_mass.sum())
        return impulse_x / mass, impulse_y / mass

    def set_external_wrench(
        self, force: tuple[float, float, float], torque: tuple[float, float, float]
    ) -> None:
        """A force and torque on the chassis centre, world frame, until changed."""
        self.data.xfrc_applied[self.chassis_id, :3] = force
        self.data.xfrc_applied[self.chassis_id, 3:] = torque

    def set_led_color(self, index: int, rgb: tuple[int, int, int]) -> None:
        """Show LED ``index`` (0-3) in a colour; black looks like an unlit lens."""
        r, g, b = (c / 255.0 for c in rgb)
        lit = max(r, g, b) > 0
        self.model.geom_rgba[self.led_geom_ids[index]] = (r, g, b, 1.0) if lit else (0.05, 0.05, 0.05, 1.0)

    # ------------------------------------------------------------------ randomization

    def set_mass(
        self, scale: float = 1.0, payload: float = 0.0, com_offset_x: float = 0.0, com_offset_z: float = 0.0
    ) -> None:
        """Scale the chassis mass, add a payload on its top and shift its centre of mass forward
        and up (the robot's centre of mass was never measured).

        Inertia scales with the mass; the payload (a point mass 3 cm above the chassis centre)
        raises the centre of mass. Everything is relative to the model as loaded.
        """
        m, body = self.model, self.chassis_id
        base = self.nominal_body_mass[body] * scale
        total = base + payload
        ipos = self.nominal_body_ipos[body].copy()
        ipos[0] += com_offset_x
        ipos[2] = (base * (ipos[2] + com_offset_z) + payload * 0.03) / total
        m.body_mass[body] = total
        m.body_ipos[body] = ipos
        m.body_inertia[body] = self.nominal_body_inertia[body] * (total / self.nominal_body_mass[body])
        # The compiler marks a body whose inertial frame is its own frame ("same frame") and then
        # ignores body_ipos: without this, an offset centre of mass would not move at all.
        m.body_sameframe[body] = 0 if ipos.any() else self.nominal_sameframe

    def set_motor_strength(self, scale: float) -> None:
        """The hub motors' torque per unit: ``scale`` times the model's."""
        for actuator in self.wheel_actuators:
            self.model.actuator_gainprm[actuator, 0] = self.nominal_wheel_gain * scale

    def set_drive_timing(self, dead_time: float, lag: float) -> None:
        """The hub drive's dead time and first-order lag, s."""
        m = self.model
        capacity = self._history_span(int(m.actuator_history[self._ctrl_left_wheel, 0]))
        if not 0.0 <= dead_time <= capacity + 1e-12:
            raise XgoError(f"the drive's dead time must be within [0, {capacity:g}] s, got {dead_time!r}")
        if not lag > 0.0:
            raise XgoError(f"the drive's lag must be positive, got {lag!r}")
        for actuator in self.wheel_actuators:
            m.actuator_delay[actuator] = dead_time
            m.actuator_dynprm[actuator, 0] = lag

    def set_wheel_friction(self, torque: float) -> None:
        """The hubs' Coulomb friction, N m."""
        self.model.dof_frictionloss[self._wheel_dofs] = torque

    def set_imu_delay(self, seconds: float) -> None:
        """How late the IMU reports (gyro, accelerometer, attitude), s."""
        m = self.model
        capacity = self._history_span(int(m.sensor_history[self._imu_sensors[0], 0]))
        if not 0.0 <= seconds <= capacity + 1e-12:
            raise XgoError(f"the IMU delay must be within [0, {capacity:g}] s, got {seconds!r}")
        m.sensor_delay[self._imu_sensors] = seconds

    def set_friction(self, scale: float = 1.0) -> None:
        """Scale the sliding friction of every geom relative to the model as loaded."""
        self.model.geom_friction[:, 0] = self.nominal_friction[:, 0] * scale

    def set_slope(self, angle: float, heading: float = 0.0) -> None:
        """Tilt the floor by ``angle`` (rad), rising along ``heading``; takes effect at :meth:`stand`.

        Only scenes whose floor hangs on a mocap body named ``ground`` (the flat scene) can tilt.
        """
        if self._ground_mocap < 0:
            if angle:
                raise XgoError(f"the {self.scene!r} scene's ground cannot be tilted")
            return
        # Rotation about the horizontal axis perpendicular to the heading: uphill ahead.
        half = -angle / 2.0
        axis = (-math.sin(heading), math.cos(heading), 0.0)
        self._ground_quat = (math.cos(half), *(math.sin(half) * a for a in axis))

    # ------------------------------------------------------------------ model facts

    def wheel_damping(self) -> float:
        """The hubs' viscous drag, both together, N m s / rad."""
        return float(self.model.dof_damping[self._wheel_dofs].sum())

    def balance_pitch(self) -> float:
        """The pitch at which the robot, at its current pose, has its centre of mass above the
        axle (rad, positive leaning forward): the body's centre sits ahead of the axle."""
        com, axle = self._body_centre()
        return -math.atan2(float(com[0] - axle[0]), float(com[2] - axle[2]))

    def _body_centre(self) -> tuple[np.ndarray, np.ndarray]:
        """At the current pose: the centre of mass of everything above the axle (chassis and
        legs) and the axle's midpoint, world frame, m."""
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        ids = self._body_ids
        masses = m.body_mass[ids]
        com = (masses[:, None] * d.xipos[ids]).sum(axis=0) / masses.sum()
        return com, np.mean([d.xpos[w] for w in self._wheel_ids], axis=0)

    def pendulum_parameters(self) -> PendulumParameters:
        """The sagittal pendulum at the current pose, for the firmware's LQR design."""
        m, d = self.model, self.data
        com, axle = self._body_centre()
        ids = self._body_ids
        inertia = sum(
            m.body_inertia[i][1]
            + m.body_mass[i] * ((d.xipos[i][0] - com[0]) ** 2 + (d.xipos[i][2] - com[2]) ** 2)
            for i in ids
        )
        return PendulumParameters(
            wheel_radius=WHEEL_RADIUS,
            wheel_mass=float(m.body_mass[self._wheel_ids].sum()),
            wheel_inertia=float(m.body_inertia[self._wheel_ids][:, 1].sum()),
            body_mass=float(m.body_mass[ids].sum()),
            body_com_height=float(com[2] - axle[2]),
            body_inertia=float(inertia),
            wheel_damping=self.wheel_damping(),
        )

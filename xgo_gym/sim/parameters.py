"""The physical parameters of a virtual Rider, by name: what randomization draws, ``xgo-gym serve
--set`` fixes and calibration fits.

Each parameter has the units of the task files' ``[randomization]`` table, physically meaningful
bounds (beyond them the simulation diverges or means nothing) and a nominal value, the model as
sourced in ``models/README.md``. :func:`apply_parameters` puts a set of values into a board.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

from xgo_gym.checks import is_finite_number
from xgo_gym.errors import ParameterError

if TYPE_CHECKING:  # the table is read where MuJoCo is not needed (task files)
    from xgo_gym.sim.virtual_rider import VirtualRider


@dataclass(frozen=True)
class Parameter:
    """One physical parameter of the virtual Rider."""

    name: str
    low: float
    high: float
    nominal: float
    unit: str
    meaning: str


#: The parameters in the order randomization draws them (keep it: seeds reproduce episodes).
PARAMETERS: dict[str, Parameter] = {
    p.name: p
    for p in (
        Parameter("body_mass_scale", 0.5, 2.0, 1.0, "", "chassis mass (and inertia) relative to the model"),
        Parameter("payload_mass", 0.0, 0.5, 0.0, "kg", "a point mass 3 cm above the chassis centre"),
        Parameter("com_offset_x", -0.03, 0.03, 0.0, "m", "the chassis centre of mass moved forward"),
        Parameter("friction_scale", 0.05, 5.0, 1.0, "", "sliding friction of every contact"),
        Parameter("motor_strength_scale", 0.1, 3.0, 1.0, "", "the hub motors' torque (constant and limit)"),
        Parameter("gain_scale", 0.2, 5.0, 1.0, "", "the firmware's balance (LQR) gains"),
        Parameter("latency", 0.0, 0.5, 0.0, "s", "host to board: a write takes effect this late"),
        Parameter("sensor_noise_scale", 0.0, 20.0, 1.0, "", "the IMU's noise relative to the nominal"),
        Parameter(
            "servo_delay", 0.0, 0.2, 0.06, "s", "leg servo command to motion (the bus runs every 20 ms)"
        ),
        Parameter("wheel_friction", 0.0, 0.03, 0.0, "N m", "the hubs' Coulomb friction"),
        Parameter("drive_dead_time", 0.0, 0.014, 0.002, "s", "hub drive: wheel command to torque, dead time"),
        Parameter("drive_lag", 0.001, 0.03, 0.0072, "s", "hub drive: the torque's first-order lag"),
        Parameter(
            "dead_zone",
            0.0,
            100.0,
            0.0,
            "units",
            "the hub servos' dead zone: a smaller command moves nothing",
        ),
        Parameter("imu_delay", 0.0, 0.014, 0.0025, "s", "how late the IMU reports"),
        # Last: a new parameter draws after the others, so that seeds still give the same robots.
        Parameter("com_offset_z", -0.02, 0.02, 0.0, "m", "the chassis centre of mass moved up"),
        Parameter(
            "tick_period",
            0.004,
            0.0066,
            0.0059,
            "s",
            "the stock firmware's mean control tick (the LQR's is 4 ms)",
        ),
        Parameter(
            "leg_backlash",
            0.0,
            0.005,
            0.0,
            "m",
            "the leg linkages' play: half the band a leg target moves in unfelt",
        ),
    )
}
#: The nominal robot.
NOMINAL: dict[str, float] = {name: p.nominal for name, p in PARAMETERS.items()}


def check_parameters(values: Mapping[str, object], where: str = "parameters") -> dict[str, float]:
    """``values`` as floats, each known and within its bounds; else a :class:`ParameterError`
    naming the key and what is allowed."""
    if not isinstance(values, Mapping):
        raise ParameterError(f"{where} must be a table of parameter values, got {type(values).__name__}")
    checked = {}
    for name, value in values.items():
        parameter = PARAMETERS.get(name)
        if parameter is None:
            raise ParameterError(f"{where}: unknown parameter {name!r}; known: {', '.join(PARAMETERS)}")
        if not is_finite_number(value) or not parameter.low <= value <= parameter.high:
            unit = f" {parameter.unit}" if parameter.unit else ""
            raise ParameterError(
                f"{where}.{name} must be a number within [{parameter.low:g}, {parameter.high:g}]{unit}, "
                f"got {value!r}"
            )
        checked[name] = float(value)
    return checked


def parse_assignments(assignments: list[str] | tuple[str, ...]) -> dict[str, float]:
    """``["payload_mass=0.1", ...]`` (``xgo-gym serve --set``) as checked values."""
    values: dict[str, object] = {}
    for text in assignments:
        name, sep, value = text.partition("=")
        if not sep:
            raise ParameterError(f"--set takes KEY=VALUE, got {text!r}")
        try:
            values[name.strip()] = float(value)
        except ValueError:
            raise ParameterError(f"--set {name.strip()}: {value!r} is not a number") from None
    return check_parameters(values, "--set")


def apply_parameters(board: VirtualRider, values: Mapping[str, float], noise_seed: int | None = 0) -> None:
    """Give ``board`` the robot ``values`` describe (absent names: nominal); takes effect at the
    board's next :meth:`~VirtualRider.reset`. The sensor noise restarts from ``noise_seed``."""
    from xgo_gym.sim.sensors import DEFAULT_SENSOR_NOISE, SensorNoise

    v = {**NOMINAL, **values}
    physics = board.physics
    physics.set_mass(
        scale=v["body_mass_scale"],
        payload=v["payload_mass"],
        com_offset_x=v["com_offset_x"],
        com_offset_z=v["com_offset_z"],
    )
    physics.set_friction(v["friction_scale"])
    board.motor_strength = v["motor_strength_scale"]
    board.gain_scale = v["gain_scale"]
    board.latency = v["latency"]
    board.servo_delay = v["servo_delay"]
    board.tick_period = v["tick_period"]
    physics.set_wheel_friction(v["wheel_friction"])
    physics.set_drive_timing(v["drive_dead_time"], v["drive_lag"])
    board.dead_zone = v["dead_zone"]
    board.leg_backlash = v["leg_backlash"]
    physics.set_imu_delay(v["imu_delay"])
    scale = v["sensor_noise_scale"]
    nominal = DEFAULT_SENSOR_NOISE
    noise = (
        SensorNoise(nominal.gyro * scale, nominal.accel * scale, nominal.attitude * scale)
        if scale > 0
        else None
    )
    board.seed_noise(noise_seed, noise)

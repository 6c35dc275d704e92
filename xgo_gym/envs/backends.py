"""What stands behind an environment: the virtual Rider in-process, or a robot on a serial port.

A backend opens a :class:`~xgo_gym.rider.Rider` client and does what only it can: put the robot
into an initial state, disturb it, report simulator-only truth, render. The environment talks to
the robot only through the client, so the same code runs on both backends; :func:`make_backend`
builds one by name (:data:`BACKENDS`), and :class:`Backend` is all the environment relies on.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from xgo_gym.envs.tasks import Randomization
from xgo_gym.errors import RobotNotReadyError, XgoError
from xgo_gym.link.base import DEFAULT_BAUDRATE
from xgo_gym.link.faults import FaultProfile
from xgo_gym.protocol.profile import DEFAULT_PROFILE, RobotProfile
from xgo_gym.protocol.registers import RiderMode
from xgo_gym.rider import Rider
from xgo_gym.sim import DEFAULT_FIRMWARE, FIRMWARES, SCENES, require_simulation


class Backend(Protocol):
    """What the environment needs of whatever stands behind it."""

    deterministic: bool

    def open(self) -> Rider:
        """Connect and return the client (sends nothing)."""

    def reset(self, rng: np.random.Generator, randomization: Randomization) -> None:
        """Bring the robot into an episode's initial state."""

    def disturb(self, rng: np.random.Generator) -> float:
        """Maybe push the robot; the impulse applied, N s."""

    def truth(self) -> dict[str, float]:
        """Simulator-only state (empty on hardware)."""

    def fault_counters(self) -> dict[str, dict[str, int]] | None:
        """What fault injection has done, if any."""

    def render(self, mode: str):
        """A frame or a viewer update."""

    def close(self) -> None:
        """Stop the robot and release everything."""


def make_backend(
    name: str,
    *,
    scene: str = "flat",
    port: str | None = None,
    baudrate: int = DEFAULT_BAUDRATE,
    wire_time: bool = False,
    render_mode: str | None = None,
    render_size: tuple[int, int] = (480, 360),
    camera: str = "follow",
    faults: dict[str, Any] | None = None,
    ready_timeout: float = 10.0,
    profile: RobotProfile = DEFAULT_PROFILE,
    parameters: dict[str, float] | None = None,
    firmware: str | None = None,
) -> Backend:
    """The backend called ``name`` (``"sim"`` or ``"serial"``); options that do not apply to it are errors."""
    if firmware is not None and firmware not in FIRMWARES:
        raise XgoError(f"firmware must be one of {', '.join(FIRMWARES)}, got {firmware!r}")
    if name == "sim":
        if scene not in SCENES:
            raise XgoError(f"unknown scene {scene!r}; choose one of {', '.join(SCENES)}")
        SimBackend, check_render_options = _simulation()
        check_render_options(scene, render_size, camera)
        try:
            fault_profile = FaultProfile.from_dict(faults) if faults else None
        except (TypeError, ValueError) as exc:
            raise XgoError(f"invalid fault profile: {exc}") from None
        return SimBackend(
            scene,
            wire_time=wire_time,
            render_size=render_size,
            camera=camera,
            faults=fault_profile,
            profile=profile,
            parameters=parameters,
            firmware=firmware or DEFAULT_FIRMWARE,
        )
    if name == "serial":
        if firmware is not None:
            raise XgoError(
                'firmware= chooses the simulated robot\'s firmware (backend="sim"); a real robot runs its own'
            )
        if parameters:
            raise XgoError('a calibration describes the simulated robot (backend="sim"), not a real one')
        if faults:
            raise XgoError('faults are injected in simulation only (backend="sim")')
        if render_mode is not None:
            raise XgoError('render_mode needs backend="sim": a real robot is filmed, not rendered')
        return SerialBackend(port, baudrate, ready_timeout, profile=profile)
    raise XgoError(f"backend must be one of {', '.join(BACKENDS)}, got {name!r}")


def _simulation():
    """The simulation backend, imported when first asked for: the serial path runs on a robot's
    own computer without MuJoCo, which only the ``sim`` extra installs."""
    require_simulation('backend="sim"')
    from xgo_gym.envs.sim_backend import SimBackend, check_render_options

    return SimBackend, check_render_options


class SerialBackend:
    """A real Rider (or anything that speaks its protocol) behind a serial port or URL.

    Args:
        port: device path or pyserial URL.
        baudrate: line speed.
        ready_timeout: how long :meth:`reset` waits for the robot to report balancing, s.
    """

    deterministic = False

    def __init__(
        self,
        port: str,
        baudrate: int = DEFAULT_BAUDRATE,
        ready_timeout: float = 10.0,
        profile: RobotProfile = DEFAULT_PROFILE,
    ) -> None:
        if not port or not isinstance(port, str):
            raise XgoError('backend="serial" needs a port, e.g. port="/dev/ttyAMA0"')
        self.port = port
        self.baudrate = baudrate
        self.ready_timeout = ready_timeout
        self.profile = profile
        self.rider: Rider | None = None

    def __getstate__(self) -> dict:
        if self.rider is not None:
            raise XgoError(
                f"an env on the serial port {self.port!r} cannot be copied or pickled while the port "
                "is open: two copies would drive one robot (close() it, or copy a simulated env)"
            )
        return dict(self.__dict__)

    def open(self) -> Rider:
        """Open the port (exclusively) and create the client; sends nothing."""
        if self.rider is None:
            self.rider = Rider.open(self.port, self.baudrate, profile=self.profile)
        return self.rider

    def reset(self, rng: np.random.Generator, randomization: Randomization) -> None:
        """No teleporting: stop, wait until the robot balances, zero heading and odometer."""
        rider = self.rider
        rider.stop()
        mode = rider.wait_for_balancing(self.ready_timeout, _MODES_TO_WAIT_OUT)
        if mode not in _MODES_TO_WAIT_OUT and mode != RiderMode.BALANCING:
            # A fault, a stop, a calibration: nothing to wait for.
            raise RobotNotReadyError(
                f"the robot on {self.port} reports {RiderMode.describe(mode)}, not balancing: "
                "clear that on the robot (a fault, a stop, a calibration or a low battery) and reset again"
            )
        if mode != RiderMode.BALANCING:
            advice = (
                "hold it upright and still until it starts"
                if mode == RiderMode.WAITING_UPRIGHT
                else "stand it up (by hand, or action 255)"
            )
            raise RobotNotReadyError(
                f"the robot on {self.port} still reports {RiderMode.describe(mode)}, not balancing, "
                f"after {self.ready_timeout:g} s: {advice} and reset again"
            )
        rider.set_origin()

    def disturb(self, rng: np.random.Generator) -> float:
        """Nothing: the real world disturbs the robot by itself."""
        return 0.0

    def truth(self) -> dict[str, float]:
        """Nothing: a real robot has no simulator truth."""
        return {}

    def fault_counters(self) -> None:
        """Nothing: faults are injected in simulation only."""
        return None

    def render(self, mode: str):
        """A real robot is not rendered."""
        raise XgoError("rendering needs the simulator backend; a real robot is filmed, not rendered")

    def close(self) -> None:
        """Stop the robot and release the port."""
        if self.rider is not None:
            try:
                if self.rider.link.is_open:
                    self.rider.stop()
            finally:
                self.rider.close()
                self.rider = None


#: The modes a reset waits out: a stock robot's start (it waits for an upright, still robot), and a
#: fall (somebody stands it up).
_MODES_TO_WAIT_OUT = (RiderMode.WAITING_UPRIGHT, RiderMode.FALLEN)

#: The backends' names: the virtual Rider (:mod:`xgo_gym.envs.sim_backend`) and a robot on a port.
BACKENDS = ("sim", "serial")

"""The virtual Rider: a MuJoCo model of the robot and an emulation of its driver board.

* :mod:`.model` -- loading the scenes in ``models/``.
* :mod:`.physics` -- the model's sensors and actuators, by name.
* :mod:`.sensors` -- the IMU's noise and one tick's measurement.
* :mod:`.actuators` -- hub motors, leg servos, battery: their constants.
* :mod:`.controller` -- the design of the firmware's LQR balance controller.
* :mod:`.firmware` -- the emulated firmware, once: a board's state as one record, its loops compiled
  over N >= 1 boards.
* :mod:`.motions` -- built-in actions and periodic motions.
* :mod:`.register_file` -- the board's side of the wire: frames, register memory, replies.
* :mod:`.virtual_rider` -- one board: register handlers, motions, the stand-up, the stream, around the
  firmware's loops.
* :mod:`.parameters` -- the robot's physical parameters by name (randomization, ``serve --set``, fits).
* :mod:`.board_batch` -- N boards stepped together: the same firmware over N rows, one physics call.

Importing this package is cheap; the modules above import MuJoCo, which only the ``sim`` extra
installs (:func:`require_simulation`).
"""

from importlib.util import find_spec

from xgo_gym.errors import SimulationExtraError

#: The scenes of ``models/``: a flat floor, a 5 degree ramp, rough ground.
SCENES = ("flat", "slope", "rough")
#: The firmwares a virtual Rider emulates: the emulation's own LQR at a 4 ms tick, or the stock
#: firmware R-1.1.6's cascade at its own jittered tick (:class:`.virtual_rider.VirtualRider`).
FIRMWARES = ("lqr", "stock")
#: What a board on each firmware answers a read of 0x07 with: the emulation's own string, and the
#: stock firmware's version (a real stock robot's).
FIRMWARE_VERSIONS = {"lqr": "R-SIM-1.0", "stock": "R-1.1.6"}
#: The firmware a virtual Rider runs unless told otherwise: the stock one, as a Rider ships.
DEFAULT_FIRMWARE = "stock"
#: The firmware a served robot (``xgo-gym serve``) runs unless told otherwise: the stock one. A
#: served robot stands in for a real one (for the probe, the hardware evaluation, third-party
#: clients), so it answers and behaves as a stock Rider does.
SERVED_FIRMWARE = "stock"


def firmware_of(version: str | None) -> str:
    """The firmware a robot that reports ``version`` (register 0x07) runs, as the emulation
    models it: ``"lqr"`` for the emulation's own string, ``"stock"`` for anything else (a real
    Rider's, or one that does not say)."""
    return "lqr" if version is not None and version.strip() == FIRMWARE_VERSIONS["lqr"] else "stock"


#: What the virtual Rider imports beyond the base install: the ``sim`` extra.
SIMULATION_PACKAGES = ("mujoco", "numba")


def require_simulation(what: str = "the virtual Rider") -> None:
    """A :class:`SimulationExtraError` naming the extra unless MuJoCo and numba are installed."""
    missing = [name for name in SIMULATION_PACKAGES if not _installed(name)]
    if missing:
        raise SimulationExtraError(
            f"{what} needs {' and '.join(missing)}, which this install lacks: "
            'pip install "xgo_gym[sim]" (a robot needs only backend="serial")'
        )


def _installed(name: str) -> bool:
    try:
        return find_spec(name) is not None
    except (ImportError, ValueError):  # a module blocked in sys.modules, or a broken install
        return False

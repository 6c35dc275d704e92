"""xgo_gym: a Gymnasium environment for the XGO Rider over its serial protocol.

Layers, from the wire up (each imports only those below it):

* :mod:`xgo_gym.protocol` -- frames, parser, register map, codecs, feedback layout (no I/O).
* :mod:`xgo_gym.link` -- byte links: a serial port, or the in-process virtual Rider.
* :mod:`xgo_gym.rider` -- the client: set-points and reads in SI units, safe stop.

Every exception the project raises on purpose is in :mod:`xgo_gym.errors` and exported here.
"""

from xgo_gym.errors import (
    ActionError,
    CalibrationError,
    FeedbackError,
    FeedbackFallbackWarning,
    FeedbackRateWarning,
    LinkClosedError,
    LinkDisconnectedError,
    LinkError,
    ParameterError,
    PolicyFileError,
    PortBusyError,
    PortNotFoundError,
    PreflightError,
    ProbeError,
    ProfileError,
    ProtocolError,
    ReadTimeoutError,
    RecordingError,
    RegisterError,
    RenderError,
    RobotNotReadyError,
    SimulationError,
    SimulationExtraError,
    TaskFileError,
    WriteTypeWarning,
    XgoError,
)
from xgo_gym.rendering import select_gl_platform  # noqa: E402
from xgo_gym.version import __version__

# Before anything imports MuJoCo, which reads MUJOCO_GL once: headless machines render with EGL.
select_gl_platform()

from xgo_gym.envs import ENV_IDS  # noqa: E402 - registers the environments with Gymnasium

__all__ = [
    "ENV_IDS",
    "ActionError",
    "CalibrationError",
    "FeedbackError",
    "FeedbackFallbackWarning",
    "FeedbackRateWarning",
    "WriteTypeWarning",
    "LinkClosedError",
    "LinkDisconnectedError",
    "LinkError",
    "ParameterError",
    "PolicyFileError",
    "PortBusyError",
    "PortNotFoundError",
    "PreflightError",
    "ProbeError",
    "ProfileError",
    "ProtocolError",
    "ReadTimeoutError",
    "RecordingError",
    "RegisterError",
    "RenderError",
    "RobotNotReadyError",
    "SimulationError",
    "SimulationExtraError",
    "TaskFileError",
    "XgoError",
    "__version__",
]

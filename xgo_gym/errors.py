"""The project's exceptions.

Every failure that a user can cause or meet on real hardware surfaces as a subclass of
:class:`XgoError`, so that ``except XgoError`` catches the project's own problems and nothing else.
"""

from __future__ import annotations


class XgoError(Exception):
    """Base class of every error raised on purpose by xgo_gym."""


class ProtocolError(XgoError, ValueError):
    """A value cannot be encoded as, or decoded from, the XGO wire format."""


class RegisterError(ProtocolError):
    """A register is unknown, or is used against its access rights or its value range."""


class ProfileError(XgoError, ValueError):
    """A robot profile is missing, is not valid JSON, or holds a wrong value (the message names the key)."""


class FeedbackError(XgoError):
    """No usable feedback: nothing arrives, frames match no layout, or a field is not provided."""


class ActionError(XgoError, ValueError):
    """An action is not three finite real numbers (neutral set-points have been sent)."""


class SimulationError(XgoError):
    """The simulation stopped being physical (MuJoCo diverged and reset itself)."""


class SimulationExtraError(XgoError, ImportError):
    """Simulation was asked for on an install without the ``sim`` extra (MuJoCo, numba)."""


class LinkError(XgoError, OSError):
    """The byte link to the robot failed."""


class PortNotFoundError(LinkError):
    """The serial port does not exist (wrong path, adapter unplugged)."""


class PortBusyError(LinkError):
    """The serial port is held by another process."""


class LinkDisconnectedError(LinkError):
    """The serial port vanished or stopped working while it was open."""


class LinkClosedError(LinkError):
    """An operation was attempted on a link that has been closed."""


class ReadTimeoutError(XgoError, TimeoutError):
    """The robot did not answer a read request in time, after every retry."""


class TaskFileError(XgoError, ValueError):
    """A task file is missing, is not valid TOML, or breaks the schema."""


class RobotNotReadyError(XgoError):
    """The real robot did not report the balancing state in time."""


class PolicyFileError(XgoError, ValueError):
    """A policy file is missing, corrupt, or not an exported xgo_gym policy."""


class ProbeError(XgoError):
    """The probe could not run (nothing answers, the robot is not balancing, it fell, ...)."""


class PreflightError(XgoError):
    """The robot is not in a state to run a policy on."""


class RunFolderError(XgoError):
    """A run folder is missing, damaged or foreign (config, model or normalization file)."""


class ParameterError(XgoError, ValueError):
    """A robot parameter (``--set``, a fit) is unknown or outside its physical bounds."""


class RenderError(XgoError, RuntimeError):
    """MuJoCo cannot render here (no display and no working EGL or OSMesa), or a video cannot be written."""


class RecordingError(XgoError, ValueError):
    """A recording is missing, empty, truncated, or does not fit the others (profile, set-points)."""


class CalibrationError(XgoError):
    """A calibration cannot run, did not converge, or its fit file is damaged."""


class FeedbackFallbackWarning(UserWarning):
    """``feedback="auto"`` found no usable stream and fell back to polling (the message says why)."""


class FeedbackRateWarning(UserWarning):
    """The robot streams feedback more slowly than one packet per 20 ms step (the message says how
    fast): each step then waits for a packet, and a policy runs slower than it was trained to."""


class WriteTypeWarning(UserWarning):
    """The robot obeyed writes of the other TYPE (0x00 or 0x01) than its profile's first, and the
    client switched to it (the message says which, and what to put in the profile)."""


class ProfileFormatWarning(UserWarning):
    """A robot profile file was written before a key of the current format existed; it was loaded
    with that key's stated default (the message names the key and the value)."""

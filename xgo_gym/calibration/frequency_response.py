"""The virtual Rider's frequency response, measured as the real robot's was, and fitted to one.

:func:`frequency_response` probes a board (nominal, or any robot parameters) with a sinusoid on
the common wheel command while it balances; :func:`load_frequency_response` reads a measured
response (the real robot's is ``models/measured_frf.json``) and refuses one with other fields,
bins or units; :func:`fit_frequency_response` finds the drive's parameters that make the probe
answer as the measurement does, by bounded least squares on the log-magnitude ratios and the phase
differences, each over its target (9 % and 9 degrees: the bar the robot's manufacturer sets its
own simulator).

The drive's dead time is not fitted: the actuator history MuJoCo keeps is sampled at the 2 ms
physics step, so the response moves in steps of it and has no gradient in between; the lag, the
IMU delay and the motor's strength move it smoothly.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from xgo_gym.calibration.fit_file import fitted_parameters
from xgo_gym.calibration.replay import CALIBRATION_FIRMWARE
from xgo_gym.data import model_folder
from xgo_gym.errors import CalibrationError
from xgo_gym.files import read_user_json
from xgo_gym.protocol.feedback import STOCK_SPEED_REGISTER_RATIO
from xgo_gym.sim import DEFAULT_FIRMWARE
from xgo_gym.sim.parameters import NOMINAL, PARAMETERS, apply_parameters
from xgo_gym.sim.physics import SENSOR_INDEX
from xgo_gym.sim.virtual_rider import Mode, VirtualRider

__all__ = [
    "FRF_FIT",
    "FRF_MAGNITUDE_TOLERANCE",
    "FRF_PHASE_TOLERANCE_DEG",
    "FRF_PROBE_UNITS",
    "OUTPUTS",
    "FrequencyResponseFit",
    "fit_frequency_response",
    "frequency_response",
    "load_frequency_response",
    "measured_frequency_response",
    "measured_phasor",
    "response_ratios",
]

#: The probe's amplitude, in units of the wheel command: small beside the balance loop's own
#: commands, large beside its noise (the manufacturer's own simulator check probes with the same).
FRF_PROBE_UNITS = 100.0
#: The targets at every frequency (the bar the manufacturer's simulator sets itself): the
#: simulated magnitude within 9 % of the measured one, the phase within 9 degrees.
FRF_MAGNITUDE_TOLERANCE = 0.09
FRF_PHASE_TOLERANCE_DEG = 9.0
#: The two outputs, each per unit of the common wheel command: the firmware's pitch rate and the
#: wheel speed register over 27.5 mm, both rad/s.
OUTPUTS = ("rate", "wheel")
#: What a frequency-response fit fits unless told otherwise (see the module's docstring).
FRF_FIT = ("motor_strength_scale", "drive_lag", "imu_delay")
#: The seed of the probe's sensor noise.
SEED = 3
#: The fields of a measured response, each a list with one value per frequency.
_FIELDS = ("freqs_hz", "rate_mag", "rate_phase_deg", "wheel_mag", "wheel_phase_deg")
#: Magnitudes a Rider's response can have, rad/s per unit of command: the real robot's are 4e-3 to
#: 1.5e-2 from 5 to 14 Hz. A file outside is in other units (per N m, per 1/1023, in deg/s).
_PLAUSIBLE_MAGNITUDE = (1e-4, 1.0)
#: The frequencies a 20 ms feedback stream and the balance loop can show, Hz.
_PLAUSIBLE_HZ = (0.5, 25.0)


def measured_frequency_response() -> dict:
    """The real robot's frequency response (``models/measured_frf.json``, with its source): per
    frequency, the pitch rate's and the wheel speed's magnitude and phase per unit of command."""
    return load_frequency_response(model_folder() / "measured_frf.json")


def load_frequency_response(source: str | Path | Mapping) -> dict:
    """A measured frequency response from a JSON file (or its content), checked: the five
    fields of ``models/measured_frf.json`` as lists of one finite number per frequency, the
    frequencies rising within 0.5-25 Hz, the magnitudes in rad/s per unit of command, the phases
    in degrees. Anything else is a :class:`~xgo_gym.errors.CalibrationError` that says what."""
    where = "frequency response"
    if isinstance(source, (str, Path)):
        where = str(source)
        data = read_user_json(source, CalibrationError, "frequency-response file")
    else:
        data = source
    if not isinstance(data, Mapping):
        raise CalibrationError(f"{where}: a frequency response is a table of {', '.join(_FIELDS)}")
    missing = [f for f in _FIELDS if f not in data]
    if missing:
        raise CalibrationError(f"{where}: missing {', '.join(missing)} (fields: {', '.join(_FIELDS)})")
    columns = {}
    for name in _FIELDS:
        values = data[name]
        if (
            not isinstance(values, list)
            or not values
            or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in values
            )
        ):
            raise CalibrationError(f"{where}: {name} must be a non-empty list of finite numbers")
        columns[name] = [float(v) for v in values]
    if len({len(v) for v in columns.values()}) != 1:
        lengths = ", ".join(f"{n} {len(v)}" for n, v in columns.items())
        raise CalibrationError(f"{where}: every field needs one value per frequency ({lengths})")
    hz = columns["freqs_hz"]
    if any(b <= a for a, b in zip(hz, hz[1:])) or not _PLAUSIBLE_HZ[0] <= hz[0] <= hz[-1] <= _PLAUSIBLE_HZ[1]:
        raise CalibrationError(f"{where}: freqs_hz must rise within {_PLAUSIBLE_HZ[0]}-{_PLAUSIBLE_HZ[1]} Hz")
    low, high = _PLAUSIBLE_MAGNITUDE
    for output in OUTPUTS:
        if not all(low <= m <= high for m in columns[f"{output}_mag"]):
            raise CalibrationError(
                f"{where}: {output}_mag must be rad/s per unit of wheel command, within {low:g}-{high:g}"
            )
        phases = columns[f"{output}_phase_deg"]
        if not all(-360.0 <= p <= 180.0 for p in phases):
            raise CalibrationError(f"{where}: {output}_phase_deg must be degrees, within -360 to 180")
        if all(abs(p) <= math.pi for p in phases):
            # A wheel command's response lags by about 90 degrees and more: within +-pi throughout,
            # these are radians.
            raise CalibrationError(
                f"{where}: {output}_phase_deg looks like radians (all within ±π): give degrees"
            )
    return {**dict(data), **columns}


def measured_phasor(measured: Mapping, output: str, i: int) -> complex:
    """The measured response of ``output`` at its ``i``-th frequency, as a complex number."""
    return measured[f"{output}_mag"][i] * complex(np.exp(1j * np.radians(measured[f"{output}_phase_deg"][i])))


def response_ratios(simulated: Mapping, measured: Mapping, i: int) -> tuple[complex, ...]:
    """Simulated over measured, per output, at the ``i``-th frequency."""
    return tuple(simulated[o] / measured_phasor(measured, o, i) for o in OUTPUTS)


def frequency_response(
    hz: float,
    amplitude: float = FRF_PROBE_UNITS,
    seconds: float = 24.0,
    settle: float = 8.0,
    seed: int = SEED,
    parameters: Mapping[str, float] | None = None,
    firmware: str = DEFAULT_FIRMWARE,
) -> dict:
    """The virtual Rider's response at ``hz``, as the real robot's was measured.

    The board is the nominal robot, or the one ``parameters`` describe (the task files' names).
    While it balances at neutral set-points, a sinusoid of ``amplitude`` units is added to both
    wheels' command (:attr:`VirtualRider.excitation`), after the firmware's and before the hub
    servos, as a common (forward) command. The input is the common command the servos then get
    (the firmware's plus the probe, in servo units of
    :data:`~xgo_gym.sim.actuators.HUB_TORQUE_PER_UNIT` N m each, through the drive's dead time
    and lag); the outputs are the IMU's pitch rate, sign flipped (positive leaning back, as the
    stock firmware reports it) and the stock speed register's wheel speed over its 27.5 mm wheel
    (the register reads :data:`~xgo_gym.protocol.feedback.STOCK_SPEED_REGISTER_RATIO` of that).
    After ``settle`` s, each is taken at ``hz`` over a whole number of periods (one DFT bin); the
    probe is independent of the loop's noise, so the ratio is unbiased in closed loop. Returns the
    complex responses ``rate`` and ``wheel`` (rad/s per unit) and whether the robot stayed up.
    ``firmware`` is the board's (the stock one's ticks vary in length: each sample is weighted
    by its tick's duration).
    """
    board = VirtualRider("flat", seed=seed, firmware=firmware)
    if parameters:
        apply_parameters(board, parameters, noise_seed=seed)
        board.reset()
    ctrl = board.physics.data.ctrl
    sensors = board.physics.data.sensordata
    actuators = list(board.physics.wheel_actuators)
    gyro_y = SENSOR_INDEX["gyro"] + 1
    speeds = [SENSOR_INDEX["left_wheel_speed"], SENSOR_INDEX["right_wheel_speed"]]
    ticks = round(seconds / board.tick_time)
    t, command, rate, wheel = (np.empty(ticks) for _ in range(4))
    for k in range(ticks):
        now = board.time
        if now >= seconds:
            t, command, rate, wheel = t[:k], command[:k], rate[:k], wheel[:k]
            break
        board.excitation = amplitude * math.sin(2 * math.pi * hz * now) if now >= settle / 2 else 0.0
        # Stamped as the robot's log stamps them: the readings the firmware acts on at ``now``, and
        # the command it then sends.
        t[k] = now
        rate[k] = -sensors[gyro_y]
        wheel[k] = STOCK_SPEED_REGISTER_RATIO * float(np.mean(sensors[speeds]))
        board.tick()
        command[k] = float(np.mean(ctrl[actuators]))
    board.excitation = 0.0
    upright = board.mode is Mode.BALANCING
    start = int(np.searchsorted(t, settle))
    periods = math.floor((t[-1] - t[start]) * hz)
    if firmware == "lqr":  # a regular tick: the plain DFT bin
        window = slice(start, start + round(periods / hz / board.tick_time))
        durations = np.ones(window.stop - window.start)
    else:
        window = slice(start, int(np.searchsorted(t, t[start] + periods / hz - 1e-9)))
        durations = np.diff(t, append=t[-1] + board.tick_time)[window]
    phasor = np.exp(-2j * math.pi * hz * t[window]) * durations

    def at_probe(x: np.ndarray) -> complex:
        x = x[window]
        return complex(np.sum((x - np.average(x, weights=durations)) * phasor))

    u = at_probe(command)
    return {"rate": at_probe(rate) / u, "wheel": at_probe(wheel) / u, "upright": upright}


@dataclass
class FrequencyResponseFit:
    """A fit to a measured frequency response: the values, their 95 % intervals, and the worst
    magnitude ratio and phase difference (degrees) over the bins before (nominal) and after."""

    names: tuple[str, ...]
    values: dict[str, float]
    intervals: dict[str, tuple[float, float]]
    converged: bool
    message: str
    evaluations: int
    seconds: float
    before: dict[str, float]
    after: dict[str, float]

    def to_dict(self) -> dict:
        """A ``fit.json`` (:func:`xgo_gym.calibration.fit_file.load_calibration` reads it)."""
        return {
            "parameters": fitted_parameters(self.names, self.values, self.intervals),
            "converged": self.converged,
            "message": self.message,
            "evaluations": self.evaluations,
            "seconds": round(self.seconds, 1),
            "frequency_response": {"before": self.before, "after": self.after},
        }


def _worst(residuals: np.ndarray) -> dict[str, float]:
    """The largest magnitude error (as a ratio's distance from 1) and phase difference (degrees)
    of normalized residuals (:func:`fit_frequency_response`'s)."""
    log_ratio, phase = (
        residuals[0::2] * math.log1p(FRF_MAGNITUDE_TOLERANCE),
        residuals[1::2] * FRF_PHASE_TOLERANCE_DEG,
    )
    return {
        "worst_magnitude_error": float(np.max(np.abs(np.expm1(log_ratio)))),
        "worst_phase_difference_deg": float(np.max(np.abs(phase))),
    }


def fit_frequency_response(
    measured: Mapping,
    names: Sequence[str] = FRF_FIT,
    max_evaluations: int = 40,
    progress: Callable[[int, float], None] | None = None,
) -> FrequencyResponseFit:
    """The parameters ``names`` (the task files' names; the others nominal) that make
    :func:`frequency_response` answer as ``measured`` (:func:`load_frequency_response`'s) does.

    On the board calibration is built on (:data:`~xgo_gym.calibration.replay.CALIBRATION_FIRMWARE`).
    Residuals, per frequency and output: the log of the magnitude ratio over log(1.09) and the
    phase difference over 9 degrees, so that a residual of 1 is a target's edge. Intervals are
    ``s^2 (J^T J)^-1`` (the bins are independent), clipped to each parameter's bounds.
    """
    from scipy.optimize import least_squares

    names = tuple(names)
    for name in names:
        if name not in PARAMETERS:
            raise CalibrationError(f"unknown parameter {name!r}; known: {', '.join(PARAMETERS)}")
        if name == "drive_dead_time":
            raise CalibrationError(
                "drive_dead_time moves the response in 2 ms steps: it cannot be fitted this way"
            )
    measured = load_frequency_response(measured)
    started = time.perf_counter()
    evaluations = 0

    def residuals(x: np.ndarray) -> np.ndarray:
        nonlocal evaluations
        values = dict(zip(names, (float(v) for v in x)))
        out = []
        for i, hz in enumerate(measured["freqs_hz"]):
            simulated = frequency_response(hz, parameters=values, firmware=CALIBRATION_FIRMWARE)
            for ratio in response_ratios(simulated, measured, i):
                out.append(math.log(abs(ratio)) / math.log1p(FRF_MAGNITUDE_TOLERANCE))
                out.append(math.degrees(np.angle(ratio)) / FRF_PHASE_TOLERANCE_DEG)
        evaluations += 1
        r = np.array(out)
        if progress is not None:
            progress(evaluations, float(np.sqrt(np.mean(r**2))))
        return r

    x0 = np.array([NOMINAL[n] for n in names])
    low = np.array([PARAMETERS[n].low for n in names])
    high = np.array([PARAMETERS[n].high for n in names])
    before = residuals(x0)
    # Steps well above the probe's own scatter (its estimate moves by ~1e-3 between seeds).
    steps = np.array([0.02 if n.endswith("scale") else 0.0005 for n in names])
    solution = least_squares(
        residuals, x0, bounds=(low, high), x_scale=steps / 0.02, diff_step=steps / np.maximum(np.abs(x0), 1e-3),
        max_nfev=max_evaluations,
    )  # fmt: skip
    x, r, j = solution.x, solution.fun, solution.jac
    variance = float(r @ r) / max(1, len(r) - len(x))
    sigma = np.sqrt(np.clip(np.diag(variance * np.linalg.pinv(j.T @ j)), 0.0, None))
    intervals = {
        n: (float(max(lo, v - 1.959964 * s)), float(min(hi, v + 1.959964 * s)))
        for n, v, s, lo, hi in zip(names, x, sigma, low, high)
    }
    return FrequencyResponseFit(
        names=names,
        values={n: float(v) for n, v in zip(names, x)},
        intervals=intervals,
        converged=bool(solution.success) and solution.status > 0,
        message=str(solution.message),
        evaluations=evaluations,
        seconds=time.perf_counter() - started,
        before=_worst(before),
        after=_worst(r),
    )

"""The real robot's firmware trace as a time-domain check: the logged wheel commands replayed
through the simulated plant, over short horizons, from the logged state.

The trace (``models/real_robot_trace.csv``, the first 2.9 s of one of the manufacturer's logs,
with its source and licence) holds, every 18 ms, the firmware's pitch and pitch rate, both wheel
commands and both wheel speed registers, while an earlier policy balanced the robot. The same
signals as the frequency response: the input is the common wheel command ``(cmd11 - cmd21) / 2``,
the outputs the firmware's pitch rate and the wheel speed register over 27.5 mm, both rad/s.

:func:`replay` starts a window at every logged sample (where a whole window of the trace
follows), sets the simulated robot to the logged state and runs the logged commands open loop
(the firmware out of the loop: the servos get what the log says they got, held for each 18 ms
sample), and compares the predicted outputs with the logged ones at every sample of the window.
Next to it stands the model the manufacturer identified from these traces (:func:`integrator`): the
pitch rate and the wheel speed each integrate the common command, delayed by 13 ms, with the
gains of the measured frequency response.

What the log does not hold is set from the simulated robot: the pitch is the logged one relative
to where the robot balanced over the trace (its median), added to the simulated robot's own
balance pitch, since the firmware's pitch carries an offset of its own (-10 degrees here); the
legs stand at the middle of their travel; the drive has held the window's previous command. The
pitch rate is the logged one, and the wheels turn at the logged register speed over the
register's :data:`~xgo_gym.protocol.feedback.STOCK_SPEED_REGISTER_RATIO`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from xgo_gym.calibration.frequency_response import measured_frequency_response
from xgo_gym.data import model_folder
from xgo_gym.errors import CalibrationError
from xgo_gym.geometry import LEG_TRAVEL, WHEEL_RADIUS
from xgo_gym.protocol.feedback import STOCK_SPEED_REGISTER_RATIO
from xgo_gym.sim.parameters import NOMINAL, apply_parameters
from xgo_gym.sim.physics import SENSOR_INDEX, SUBSTEPS
from xgo_gym.sim.virtual_rider import VirtualRider

__all__ = [
    "INTEGRATOR_LATENCY",
    "TRACE_PERIOD",
    "Trace",
    "integrator",
    "load_trace",
    "replay",
]

#: The trace's sample period: the firmware logs every third 6 ms control tick, s.
TRACE_PERIOD = 0.018
#: The wheel the stock firmware's speed register assumes (its conversions use a 55 mm wheel), m.
REGISTER_WHEEL_RADIUS = 0.0275
#: The latency of the manufacturer's integrator model, s: the measured phase reads as an
#: integrator plus about 13 ms.
INTEGRATOR_LATENCY = 0.013
#: The replay's horizons, s: one sample, three, and the 0.1-0.5 s of a balance loop's reach.
HORIZONS = (0.018, 0.054, 0.1, 0.2, 0.5)
_COLUMNS = ("seq", "pitch", "pitch_rate", "cmd11", "cmd21", "sp11", "sp21")


@dataclass(frozen=True)
class Trace:
    """A firmware trace in the frequency response's signals, one row per 18 ms sample.

    Attributes:
        pitch: the firmware's pitch, rad (positive leaning forward, with the firmware's offset).
        rate: the firmware's pitch rate, rad/s (its sign: positive pitching back).
        command: the common wheel command ``(cmd11 - cmd21) / 2``, servo units.
        commands: each wheel's command, forward positive, ``(n, 2)`` servo units.
        wheel: the wheel speed registers' mean over 27.5 mm, rad/s.
    """

    pitch: np.ndarray
    rate: np.ndarray
    command: np.ndarray
    commands: np.ndarray
    wheel: np.ndarray

    def __len__(self) -> int:
        return len(self.rate)


def load_trace(path: str | Path | None = None) -> Trace:
    """A trace in the shipped file's columns (default: ``models/real_robot_trace.csv``)."""
    path = Path(path) if path is not None else model_folder() / "real_robot_trace.csv"
    try:
        lines = [line for line in path.read_text().splitlines() if line and not line.startswith("#")]
    except OSError as exc:
        raise CalibrationError(f"cannot read the trace {path}: {exc}") from None
    if not lines or tuple(lines[0].split(",")) != _COLUMNS:
        raise CalibrationError(f"{path}: a trace's first line must name the columns {','.join(_COLUMNS)}")
    try:
        rows = np.array([[int(v) for v in line.split(",")] for line in lines[1:]], dtype=np.float64)
    except ValueError as exc:
        raise CalibrationError(f"{path}: every value of a trace is an integer ({exc})") from None
    if rows.ndim != 2 or len(rows) < 2 or rows.shape[1] != len(_COLUMNS):
        raise CalibrationError(f"{path}: a trace needs two or more rows of {len(_COLUMNS)} values")
    if np.any(np.diff(rows[:, 0]) != 1):
        raise CalibrationError(f"{path}: samples are missing (seq must count up by one)")
    _, pitch, rate, cmd11, cmd21, sp11, sp21 = rows.T
    return Trace(
        pitch=np.radians(pitch / 100.0),
        rate=rate / 1000.0,
        command=(cmd11 - cmd21) / 2.0,
        commands=np.stack([cmd11, -cmd21], axis=1),
        wheel=(sp11 + sp21) / 2.0 / 1000.0 / REGISTER_WHEEL_RADIUS,
    )


@functools.cache
def integrator_gains() -> tuple[float, float]:
    """The integrator model's gains, pitch rate and wheel speed, rad/s^2 per unit of command: the
    measured response's magnitude times 2 pi f, the median over its frequencies (read once)."""
    measured = measured_frequency_response()
    omega = 2.0 * math.pi * np.asarray(measured["freqs_hz"])
    rate, wheel = (float(np.median(np.asarray(measured[f"{o}_mag"]) * omega)) for o in ("rate", "wheel"))
    return rate, wheel


def integrator(trace: Trace, start: int, samples: int, latency: float = INTEGRATOR_LATENCY) -> np.ndarray:
    """The manufacturer's model's prediction of (rate, wheel) at the ``samples`` samples after
    ``start``, ``(samples, 2)``: each output is its logged value at ``start`` plus the integral of
    the common command ``latency`` s earlier (held for each sample), times its integrator gain (the
    measured response's magnitude times 2 pi f, the median over its frequencies)."""
    gains = integrator_gains()
    # The integral of a piecewise-constant command, shifted by the latency, sampled on the grid.
    fine = 1e-3
    steps = round(samples * TRACE_PERIOD / fine)
    times = start * TRACE_PERIOD + (np.arange(steps) + 0.5) * fine - latency
    index = np.clip(np.floor(times / TRACE_PERIOD).astype(int), 0, len(trace) - 1)
    integral = np.cumsum(trace.command[index]) * fine
    at_samples = integral[np.round(np.arange(1, samples + 1) * TRACE_PERIOD / fine).astype(int) - 1]
    initial = np.array([trace.rate[start], trace.wheel[start]])
    return initial + at_samples[:, None] * np.array(gains)


def replay(
    trace: Trace | None = None,
    horizons: Sequence[float] = HORIZONS,
    parameters: Mapping[str, float] | None = None,
) -> dict:
    """The predictions at every horizon: per output (``rate``, ``wheel``), the RMS of the
    prediction error over every sample of every window, the simulation's, the integrator's and
    that of no change at all (the window's first logged value held), next to the logged output's
    own RMS about its mean; and the number of windows.
    ``parameters`` (the task files' names) give the simulated robot (default: nominal)."""
    trace = trace if trace is not None else load_trace()
    board = VirtualRider("flat", seed=0)
    values = {**NOMINAL, **(parameters or {})}
    apply_parameters(board, values, noise_seed=0)
    board.reset()
    physics = board.physics
    balanced = float(np.median(trace.pitch))
    results = {}
    for horizon in horizons:
        samples = round(horizon / TRACE_PERIOD)
        if samples < 1 or samples >= len(trace):
            raise CalibrationError(f"a {horizon} s horizon does not fit a trace of {len(trace)} samples")
        starts = range(1, len(trace) - samples)
        simulated, integrated, logged = [], [], []
        for start in starts:
            simulated.append(_simulate(physics, trace, start, samples, values["dead_zone"], balanced))
            integrated.append(integrator(trace, start, samples))
            window = slice(start + 1, start + samples + 1)
            logged.append(np.stack([trace.rate[window], trace.wheel[window]], axis=1))
        sim, fit, log = np.array(simulated), np.array(integrated), np.array(logged)
        held = np.stack([trace.rate[1 : len(trace) - samples], trace.wheel[1 : len(trace) - samples]], axis=1)
        scale = np.stack([trace.rate, trace.wheel], axis=1)
        results[horizon] = {
            "windows": len(starts),
            **{
                output: {
                    "simulation": _rms(sim[..., j] - log[..., j]),
                    "integrator": _rms(fit[..., j] - log[..., j]),
                    "hold": _rms(held[:, None, j] - log[..., j]),
                    "logged": _rms(scale[:, j] - scale[:, j].mean()),
                }
                for j, output in enumerate(("rate", "wheel"))
            },
        }
    return results


def _simulate(
    physics, trace: Trace, start: int, samples: int, dead_zone: float, balanced: float
) -> np.ndarray:
    """The simulated (rate, wheel) at the ``samples`` samples after ``start``, from its state
    (``balanced``: the logged pitch the robot balanced at)."""
    physics.stand(LEG_TRAVEL / 2)
    offset = trace.pitch[start] - balanced
    physics.lean(physics.balance_pitch() + offset)
    pitch_rate = -trace.rate[start]  # the firmware's sign is the physical one flipped
    wheel_speed = trace.wheel[start] / STOCK_SPEED_REGISTER_RATIO  # relative to the legs, rad/s
    physics.kick(WHEEL_RADIUS * (wheel_speed + pitch_rate), pitch_rate)
    physics.hold_wheel_commands(*_dead(trace.commands[start - 1], dead_zone))
    gyro_y = SENSOR_INDEX["gyro"] + 1
    speeds = [SENSOR_INDEX["left_wheel_speed"], SENSOR_INDEX["right_wheel_speed"]]
    ticks = round(TRACE_PERIOD / physics.tick_time)
    out = np.empty((samples, 2))
    sensors = physics.data.sensordata
    for k in range(samples):
        physics.set_wheel_commands(*_dead(trace.commands[start + k], dead_zone))
        physics.advance(ticks * SUBSTEPS)
        out[k] = -sensors[gyro_y], STOCK_SPEED_REGISTER_RATIO * float(np.mean(sensors[speeds]))
    return out


def _dead(commands: np.ndarray, dead_zone: float) -> tuple[float, float]:
    """The servos' commands as they act: within the dead zone, nothing."""
    return tuple(float(c) if abs(c) >= dead_zone else 0.0 for c in commands)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))

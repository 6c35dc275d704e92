"""The calibration fit: the robot's parameters that make the virtual Rider replay its recordings.

Over 500 lines: the fit, its stages, its intervals and identifiability report, with
the measurements behind each choice written here where the choice is made.

Each recording's set-points are replayed through the whole virtual Rider (:mod:`.replay`), and
the residuals -- simulated minus recorded pitch, pitch rate, wheel speed, odometer and yaw rate,
both low-passed at :data:`SMOOTHING_HZ` (:func:`smooth`), each divided by the recorded signal's
standard deviation -- are minimized by scipy's bounded ``least_squares`` (trust-region
reflective). The replay RMSEs of the report compare the same low-passed signals.

Why low-passed: the IMU's white noise fills the stream's band up to its 25 Hz Nyquist frequency,
and no replay can reproduce it. Compared raw, it sets a floor under the replay error that the
true parameters themselves do not get below (a normalized RMSE of 0.070 on a robot whose nominal
replay is at 0.31, `laden_late` of ``train/calibration_check.py``); at 5 Hz, above the sequence's
chirp (3 Hz) and the balance loop's response to it, that floor is 0.032. A robot on the stock
firmware is not compared sample by sample at all: its cascade turns the IMU's noise into an
oscillation whose phase no replay reproduces (two runs of one nominal robot differ by a pitch RMS
of 0.069 rad at 5 Hz, against 0.134 rad for 100 g of payload; at 1 Hz, 0.015 against 0.025), so
it is fitted on statistics of its motion instead, against the mean of noisy replays
(:mod:`.statistics`, :data:`FITTED_ON_STATISTICS`), in one least-squares stage from the start.

Why least squares and not CMA-ES: the residual is a long vector of a few smooth parameters, which
is what Gauss-Newton is for -- it converges in a handful of Jacobians (each one replay per
parameter, spread over both cores), where CMA-ES needs hundreds of evaluations and says nothing
about uncertainty; the Jacobian at the optimum gives the 95 % intervals, as ``mujoco.sysid``
does. The replay is deterministic (no sensor noise), and the two parameters the emulation applies
in steps (latency: a 4 ms tick; servo delay: mixed between 20 ms bus periods) get finite-
difference steps no smaller than those, so the Jacobian sees them. Its limit, measured: along the
valley where payload, motor strength and gain scale trade against each other the residual is not
smooth at that scale, and least squares can stop beside the truth at a higher residual than the
truth's (``heavy_slow`` of ``train/calibration_check.py``: 74 g for 120 g, 2026-12-13). Payload
was then profiled after the last stage (held at ±40 and ±80 g while the others were solved for,
the fit restarting from the cheapest point: 114 g); a CMA-ES stage walked the valley too, slower
and not as far (99 g). On the fit as it is now (its stages, weights, steps and scans) the
profiles found no cheaper point on any of 15 fits -- ``calibration_check.py``'s three robots, ten
of its random draws, two fits without scanned parameters -- for 31-67 % of each fit's evaluations
(2026-12-25), and were taken out.

Each signal's residual is divided by its own residual RMS after the first stage (iteratively
reweighted: each signal counts by how well the model follows it, not by its size).

A trial step smaller than :data:`RESOLVED_STEP` of every difference step is not replayed: at that
scale the residual moves by the replay's roughness (latency's whole ticks, the stock firmware's
ensemble), not by the step. Least squares ends each stage by shrinking its trust region until the
step is negligible; those last trials had been a third of a stock-firmware fit's replays, and a
trial that won by chance cost a Jacobian more.

Intervals: ``s^2 (J^T J)^-1`` with ``s^2`` the residual variance, widened by the residuals'
integrated autocorrelation time (neighbouring samples of a closed loop's time series are far from
independent), widened by the emulation's resolution (a latency: one 4 ms tick), then clipped to
the parameter's bounds.

Identifiability: a parameter whose interval is wider than its :data:`TOLERANCES` is *not
identified*: the recordings cannot tell its value within what matters, usually because another
parameter's effect on them is nearly the same (payload against motor strength: a heavier robot
and a weaker motor lean and accelerate alike). The fit reports which one, from the correlation
of the two estimates, and never presents such a value as a fit (:meth:`FitResult.verdict`).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from xgo_gym.calibration.fit_file import fitted_parameters
from xgo_gym.calibration.recordings import ExcitationRecording, check_same_robot
from xgo_gym.calibration.replay import SIGNALS, Replayer, signals
from xgo_gym.calibration.statistics import (
    ENSEMBLE_SEEDS,
    comparison_spread,
    ensemble_statistics,
    motion_statistics,
    realized_covariance,
)
from xgo_gym.errors import CalibrationError
from xgo_gym.rider import FEEDBACK_PERIOD
from xgo_gym.sim.parameters import NOMINAL, PARAMETERS

#: What a fit fits unless told otherwise.
DEFAULT_FIT = (
    "payload_mass",
    "com_offset_x",
    "motor_strength_scale",
    "gain_scale",
    "latency",
    "servo_delay",
    "friction_scale",
)
#: Finite-difference steps, in each parameter's units (others: 2 % of their range). Latency's is
#: two 4 ms ticks, so that the Jacobian does not fall between them.
STEPS: dict[str, float] = {
    "body_mass_scale": 0.03,
    "payload_mass": 0.003,
    "com_offset_x": 0.0005,
    "com_offset_z": 0.002,
    "friction_scale": 0.1,
    "motor_strength_scale": 0.01,
    "gain_scale": 0.01,
    "latency": 0.008,
    "servo_delay": 0.01,
}
#: Fitted only in the last stage: weakly observed, it trades against motor strength and payload
#: and would lead the first steps into a valley beside the truth.
LATE_PARAMETERS = ("friction_scale",)
#: On statistics, a Jacobian column whose energy the ensemble's roughness makes up this share of
#: or more is taken for no information (:func:`rough_columns`).
ROUGH_SHARE_LIMIT = 0.5
#: The board's tick, s: a latency takes effect in whole ticks.
TICK = 0.004
#: How finely the emulation resolves a parameter (its units): an interval is at least this wide
#: either side (a latency takes effect at a whole tick: any value within one is the same robot).
RESOLUTION: dict[str, float] = {"latency": TICK}
#: Parameters whose residual has steps or several valleys, scanned on a grid (their units) after
#: the first stage: latency over the ticks around its estimate, servo delay over its likely range.
SCANS: dict[str, Callable[[float], list[float]]] = {
    # Half a tick early: a write due then is applied at the tick, as any latency up to it.
    "latency": lambda value: [max(0.0, (round(value / TICK) + k - 0.5) * TICK) for k in range(-8, 9)],
    "servo_delay": lambda value: [0.01 * k for k in range(0, 17)],
}
#: The smallest trial step least squares replays, as a share of each parameter's difference step
#: (the largest over the parameters): below it the residual moves by the replay's roughness, not
#: by the step (``heavy_slow``: the cost went 5290, 5292, 5287 over steps of 1e-4-1e-5 of one; a
#: stock-firmware fit's 279, 297, 284 over 3e-5-2e-6), so such a step is taken as no better, the
#: trust region shrinks to its end unreplayed, and no Jacobian is taken where a step won by chance.
RESOLVED_STEP = 0.01
#: Parameters a fit cannot take: the replay runs without sensor noise.
NOT_FITTABLE = ("sensor_noise_scale",)
#: The normalized residual of a sample the replay could not produce (the simulated robot diverged).
MISSING_RESIDUAL = 10.0
#: The compared signals are low-passed at this frequency, Hz, per firmware (see the module's docstring).
SMOOTHING_HZ = {"lqr": 5.0, "stock": 1.0}
#: The firmwares whose robots are fitted on statistics of their motion (:mod:`.statistics`),
#: not on its time series.
FITTED_ON_STATISTICS = ("stock",)
#: The least a signal's residual weight can be, as a share of its recorded spread: a signal the
#: model follows almost exactly (the legs' positions) does not outweigh all the others.
WEIGHT_FLOOR = 0.01
#: z of a two-sided 95 % interval.
Z95 = 1.959964
#: How closely a fit must pin each parameter down to count as identified: the largest half-width
#: of its 95 % interval, in its units. A wider interval means the recordings cannot tell the
#: parameter's value within what matters for a robot like this one (a payload within 15 g, a
#: motor within 10 %, a latency within two ticks), and the fit says so rather than report it.
TOLERANCES: dict[str, float] = {
    "body_mass_scale": 0.05,
    "payload_mass": 0.015,
    "com_offset_x": 0.003,
    "friction_scale": 0.3,
    "motor_strength_scale": 0.10,
    "gain_scale": 0.10,
    "latency": 0.008,
    "servo_delay": 0.02,
    "wheel_friction": 0.003,
    "drive_dead_time": 0.002,
    "drive_lag": 0.003,
    "dead_zone": 10.0,
    "imu_delay": 0.002,
    "com_offset_z": 0.005,
    "tick_period": 0.0005,
    "leg_backlash": 0.0004,
}
#: A parameter that is not identified is said to trade against another when their estimates'
#: correlation is at least this large (in magnitude).
STRONG_CORRELATION = 0.5


@dataclass
class FitResult:
    """A fit: values and intervals, and the replay errors before (nominal) and after."""

    names: tuple[str, ...]
    values: dict[str, float]
    intervals: dict[str, tuple[float, float]]
    converged: bool
    message: str
    evaluations: int
    seconds: float
    signals: tuple[str, ...]
    scales: dict[str, float]
    """Each signal's normalization (its recorded standard deviation, low-passed)."""
    rmse: dict[str, dict[str, dict[str, float]]] = field(default_factory=dict)
    """recording -> ``"before"``/``"after"`` (and ``"reference"``, given one) -> signal (or
    ``"normalized"``) -> RMSE; for a fit on statistics (:data:`FITTED_ON_STATISTICS`), the RMS
    of the motion statistics' errors, each over its spread over runs."""
    holdout: tuple[str, ...] = ()
    """Which recordings of :attr:`rmse` were held out of the fit."""
    simulated: dict[str, dict[str, dict[str, np.ndarray]]] = field(default_factory=dict)
    """recording -> ``"before"``/``"after"`` -> signal -> the replayed series (not in fit.json)."""
    correlations: dict[str, dict[str, float]] = field(default_factory=dict)
    """name -> other name -> the correlation of their estimates (from the intervals' covariance)."""
    firmware: str = "lqr"
    """The firmware the recordings' robot runs, and the replays ran (:data:`~xgo_gym.sim.FIRMWARES`)."""

    def identified(self, name: str) -> bool:
        """Whether the fit pins ``name`` down within its :data:`TOLERANCES` (its interval's
        larger half-width)."""
        low, high = self.intervals[name]
        value = self.values[name]
        return bool(max(value - low, high - value) <= TOLERANCES.get(name, math.inf))

    def partner(self, name: str) -> tuple[str, float] | None:
        """The parameter ``name``'s estimate is most correlated with, and that correlation, if
        it is at least :data:`STRONG_CORRELATION` in magnitude."""
        others = self.correlations.get(name, {})
        if not others:
            return None
        other = max(others, key=lambda n: abs(others[n]))
        return (other, others[other]) if abs(others[other]) >= STRONG_CORRELATION else None

    def verdict(self, name: str) -> str:
        """``"identified"``, or why not: ``"not identified (correlated with X, r = -0.93)"``, or
        ``"not identified (the recordings barely move it)"``."""
        if self.identified(name):
            return "identified"
        partner = self.partner(name)
        if partner is None:
            return "not identified (the recordings barely move it)"
        return f"not identified (correlated with {partner[0]}, r = {partner[1]:+.2f})"

    def to_dict(self, profile: dict[str, Any] | None = None) -> dict[str, Any]:
        """The ``fit.json`` content (:mod:`xgo_gym.calibration.fit_file` reads it)."""
        return {
            "parameters": {
                name: {
                    **entry,
                    "tolerance": TOLERANCES.get(name),
                    "identified": self.identified(name),
                    "verdict": self.verdict(name),
                    "correlations": self.correlations.get(name, {}),
                }
                for name, entry in fitted_parameters(self.names, self.values, self.intervals).items()
            },
            "converged": self.converged,
            "message": self.message,
            "evaluations": self.evaluations,
            "seconds": round(self.seconds, 1),
            "signals": {name: {"unit": SIGNALS[name], "scale": self.scales[name]} for name in self.signals},
            "rmse": self.rmse,
            "holdout": list(self.holdout),
            "robot_profile": profile,
            "firmware": self.firmware,
        }


def check_names(names: Sequence[str]) -> tuple[str, ...]:
    """Parameter names to fit, each known and fittable (else a :class:`CalibrationError`)."""
    names = tuple(names)
    for name in names:
        if name not in PARAMETERS or name in NOT_FITTABLE:
            fittable = ", ".join(n for n in PARAMETERS if n not in NOT_FITTABLE)
            raise CalibrationError(f"cannot fit {name!r}: the fittable parameters are {fittable}")
    if not names or len(set(names)) != len(names):
        raise CalibrationError(f"name each parameter to fit once, got {', '.join(names) or 'none'}")
    return names


# ---------------------------------------------------------------------- replays, in workers

_WORKER: dict[str, Any] = {}


def _start_worker(profile_dict: dict, feedback_source: str, firmware: str, jobs: list[tuple]) -> None:
    # One replayer per process, built once; torch is not involved, numpy threads stay at one.
    from xgo_gym.protocol.profile import resolve_profile

    _WORKER["replayer"] = Replayer(resolve_profile(profile_dict), feedback_source, firmware)
    _WORKER["jobs"] = jobs


def _replay(task: tuple[int, dict[str, float], int | None]) -> np.ndarray:
    index, parameters, noise_seed = task
    setpoints, initial, battery = _WORKER["jobs"][index]
    rows = _WORKER["replayer"].run(setpoints, parameters, initial, battery, noise_seed)
    return np.stack(list(signals(rows).values()), axis=1)


class _Replays:
    """Replays parameter sets on every recording, in a pool of processes (or in this one)."""

    def __init__(self, recordings: list[ExcitationRecording], workers: int) -> None:
        first = recordings[0]
        jobs = [(r.setpoints, r.initial_state, r.battery) for r in recordings]
        args = (first.profile.to_dict(), first.feedback_source, first.firmware, jobs)
        if workers > 1:
            self._pool = ProcessPoolExecutor(workers, initializer=_start_worker, initargs=args)
            self._map = lambda tasks: list(self._pool.map(_replay, tasks))
        else:
            self._pool = None
            _start_worker(*args)
            self._map = lambda tasks: [_replay(t) for t in tasks]

    def __call__(self, parameter_sets: list[dict[str, float]], which: range) -> list[list[np.ndarray]]:
        """For each parameter set, the simulated signals of the recordings ``which`` selects
        (noiseless replays)."""
        return [runs[0] for runs in self.ensembles(parameter_sets, which, (None,))]

    def ensembles(
        self, parameter_sets: list[dict[str, float]], which: range, seeds: Sequence[int | None]
    ) -> list[list[list[np.ndarray]]]:
        """For each parameter set and each noise seed (None: no noise), the simulated signals of
        the recordings ``which`` selects."""
        tasks = [(i, p, seed) for p in parameter_sets for seed in seeds for i in which]
        results = iter(self._map(tasks))
        return [[[next(results) for _ in which] for _ in seeds] for _ in parameter_sets]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()


# ---------------------------------------------------------------------- the fit


def smooth(series: np.ndarray, firmware: str = "lqr") -> np.ndarray:
    """Each column of a 50 Hz series low-passed at :data:`SMOOTHING_HZ` of the robot's firmware (a
    second-order Butterworth run forwards and backwards: no lag). NaN stays NaN; the filter
    bridges the gaps."""
    from scipy.signal import butter, filtfilt

    b, a = butter(2, SMOOTHING_HZ[firmware] * 2.0 * FEEDBACK_PERIOD)
    smoothed = np.full(series.shape, np.nan)
    samples = np.arange(len(series))
    for j, column in enumerate(series.T):
        finite = np.isfinite(column)
        if finite.sum() <= 3 * max(len(a), len(b)):  # too short for the filter: left as it is
            smoothed[:, j] = column
            continue
        bridged = np.interp(samples, samples[finite], column[finite])
        smoothed[:, j] = np.where(finite, filtfilt(b, a, bridged), np.nan)
    return smoothed


def _raw_matrix(recording: ExcitationRecording, observed: tuple[str, ...]) -> np.ndarray:
    """The recording's ``observed`` signals as recorded (samples x signals)."""
    return np.stack([recording.signals[name] for name in observed], axis=1)


def _signal_matrix(recording: ExcitationRecording, observed: tuple[str, ...]) -> np.ndarray:
    return smooth(_raw_matrix(recording, observed), recording.firmware)


def fit(
    recordings: list[ExcitationRecording],
    holdout: Sequence[ExcitationRecording] = (),
    names: Sequence[str] = DEFAULT_FIT,
    *,
    start: dict[str, float] | None = None,
    workers: int | None = None,
    max_evaluations: int = 40,
    progress: Callable[[int, float], None] | None = None,
    reference: Mapping[str, float] | None = None,
) -> FitResult:
    """Fit ``names`` to ``recordings`` (all of one robot), from the nominal model (or ``start``).

    A robot of :data:`FITTED_ON_STATISTICS` is fitted on statistics of its motion (one
    least-squares stage; intervals from the ensemble's runs: :mod:`.statistics`). Any other
    in stages, because the residual has valleys beside the truth: least squares on everything
    but the scanned (:data:`SCANS`) and the late (:data:`LATE_PARAMETERS`) parameters; a grid scan
    of each scanned one; least squares on all but the late ones; then on everything, whose
    Jacobian gives the intervals; then the scans again, each restarting the last stage from a
    cheaper point if one is found. ``max_evaluations`` bounds each least-squares stage.

    ``holdout`` recordings are only replayed, before and after (and with ``reference``'s values of
    ``names``, where they are known: a hidden robot's truth, the floor a fit can reach, reported
    as ``"reference"``). ``progress(evaluations, rms)`` is
    called after each evaluation of the residuals (``rms``: of the weighted residuals). A fit that stops before
    converging (``max_evaluations`` reached, or no step reduces the residuals) is returned with
    ``converged=False`` and its best values.
    """
    from scipy.optimize import least_squares

    names = check_names(names)
    everything = list(recordings) + list(holdout)
    observed = check_same_robot(everything)
    workers = workers or min(2, os.cpu_count() or 1)
    recorded = [_signal_matrix(r, observed) for r in everything]
    fit_range = range(0, len(recordings))
    stacked = np.concatenate([recorded[i] for i in fit_range])
    scales = np.array([max(float(np.nanstd(stacked[:, j])), 1e-6) for j in range(len(observed))])
    columns = [list(SIGNALS).index(n) for n in observed]
    # What the residuals are divided by: first each signal's recorded spread, then (after the
    # first stage) its residual RMS there, so that each signal counts by how well the model can
    # follow it (maximum likelihood for per-signal noise levels) and not by how large it is.
    weights = scales.copy()
    cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
    evaluations = 0
    started = time.perf_counter()
    replays = _Replays(everything, workers)
    firmware = everything[0].firmware

    def differences_of(parameter_sets: list[dict[str, float]]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Simulated minus recorded (0 where nothing was recorded), and where the replay failed."""
        nonlocal evaluations
        keys = [tuple(sorted(p.items())) for p in parameter_sets]
        missing = {k: p for p, k in zip(parameter_sets, keys) if k not in cache}
        if missing:
            for k, sims in zip(missing, replays(list(missing.values()), fit_range)):
                sim = np.concatenate([smooth(sim[:, columns], firmware) for sim in sims])
                cache[k] = (np.nan_to_num(sim - stacked), np.isfinite(stacked) & ~np.isfinite(sim))
            evaluations += len(missing)
        return [cache[k] for k in keys]

    def residuals_of(parameter_sets: list[dict[str, float]]) -> list[np.ndarray]:
        if on_statistics:
            return [(runs.mean(axis=0) - target) / spread for runs in statistics_of(parameter_sets)]
        return [
            np.where(failed, MISSING_RESIDUAL, d / weights).ravel()
            for d, failed in differences_of(parameter_sets)
        ]

    def statistics_of(parameter_sets: list[dict[str, float]]) -> list[np.ndarray]:
        """Each parameter set's motion statistics over the fitted recordings, one row per run of
        the ensemble."""
        nonlocal evaluations
        keys = [tuple(sorted(p.items())) for p in parameter_sets]
        missing = {k: p for p, k in zip(parameter_sets, keys) if k not in ensembles}
        if missing:
            runs = replays.ensembles(list(missing.values()), fit_range, ENSEMBLE_SEEDS)
            for k, per_seed in zip(missing, runs):
                ensembles[k] = ensemble_statistics([[sim[:, columns] for sim in sims] for sims in per_seed])
            evaluations += len(missing)
        return [ensembles[k] for k in keys]

    def report_statistics(parameter_sets: list[dict[str, float]]) -> list[list[np.ndarray]]:
        """For each parameter set, each recording's statistics (a row per run of the ensemble): of
        the fitted recordings, the fit's own where it replayed the set (the same runs, bit for
        bit); replayed for the rest."""
        bounds = np.cumsum([0] + [len(s) for s in recorded_statistics])
        known = [tuple(sorted(p.items())) in ensembles for p in parameter_sets]
        everywhere = iter(
            replays.ensembles(
                [p for p, k in zip(parameter_sets, known) if not k], range(len(everything)), ENSEMBLE_SEEDS
            )
        )
        held_out = range(len(recordings), len(everything))
        only_held_out = iter(
            replays.ensembles([p for p, k in zip(parameter_sets, known) if k], held_out, ENSEMBLE_SEEDS)
        )
        out = []
        for parameters, fitted in zip(parameter_sets, known):
            if fitted:
                rows = statistics_of([parameters])[0]
                kept = [rows[:, start:end] for start, end in zip(bounds[:-1], bounds[1:])]
                per_seed = next(only_held_out)
            else:
                kept, per_seed = [], next(everywhere)
            replayed = [
                ensemble_statistics([[sims[i][:, columns]] for sims in per_seed])
                for i in range(len(per_seed[0]))
            ]
            out.append(kept + replayed)
        return out

    def roughness(values: dict[str, float], at_values: np.ndarray) -> float:
        """The mean square change of the weighted residuals over a thousandth of the first
        parameter's difference step: how rough the ensemble's mean is at ``values``."""
        first = names[0]
        tiny = 1e-3 * difference_step(first, on_statistics)
        nudged = values[first] + (tiny if values[first] + tiny <= PARAMETERS[first].high else -tiny)
        return float(np.mean((residuals_of([{**values, first: nudged}])[0] - at_values) ** 2))

    def solve(subset: tuple[str, ...], base: dict[str, float], limit: int = max_evaluations):
        low = np.array([PARAMETERS[n].low for n in subset])
        high = np.array([PARAMETERS[n].high for n in subset])
        steps = np.array([difference_step(n, on_statistics) for n in subset])

        def full(x: np.ndarray) -> dict[str, float]:
            return {**base, **{n: float(v) for n, v in zip(subset, x)}}

        # Least squares' current point (where it last took the Jacobian) and its residuals.
        current: list[np.ndarray] = []

        def fun(x: np.ndarray) -> np.ndarray:
            if current and np.max(np.abs(x - current[0]) / steps) < RESOLVED_STEP:
                return current[1]  # too small a step to replay (RESOLVED_STEP): no better
            r = residuals_of([full(x)])[0]
            if progress is not None:
                progress(evaluations, float(np.sqrt(np.mean(r**2))))
            return r

        def jac(x: np.ndarray) -> np.ndarray:
            # Forward differences, stepping inwards at a bound.
            signs = np.where(x + steps <= high, 1.0, -1.0)
            shifted = []
            for i in range(len(x)):
                xi = x.copy()
                xi[i] += signs[i] * steps[i]
                shifted.append(full(xi))
            base_r, *others = residuals_of([full(x), *shifted])
            current[:] = [x.copy(), base_r]
            return np.stack([(o - base_r) / (signs[i] * steps[i]) for i, o in enumerate(others)], axis=1)

        x0 = np.clip([base[n] for n in subset], low, high)
        solution = least_squares(
            fun, x0, jac=jac, bounds=(low, high), x_scale=steps, method="trf", max_nfev=limit
        )
        return full(solution.x), solution, low, high

    values = {n: {**NOMINAL, **(start or {})}[n] for n in names}
    on_statistics = firmware in FITTED_ON_STATISTICS
    ensembles: dict[tuple, np.ndarray] = {}

    def series_stages(values: dict[str, float]):
        """The stages of a fit to the time series (see above); (values, last solve, bounds)."""
        nonlocal weights
        early = tuple(n for n in names if n not in LATE_PARAMETERS and n not in SCANS)
        scanned = [n for n in names if n in SCANS]
        for name in scanned:
            values = _scan(name, values, residuals_of)
        if early:
            values, _, _, _ = solve(early, values)
        d, failed = differences_of([values])[0]
        weights = np.maximum(np.sqrt(np.mean(d[~failed.any(axis=1)] ** 2, axis=0)), WEIGHT_FLOOR * scales)
        for name in scanned:
            values = _scan(name, values, residuals_of)
        middle = tuple(n for n in names if n not in LATE_PARAMETERS)
        if scanned and middle and len(middle) < len(names):
            values, _, _, _ = solve(middle, values)
        values, solution, low, high = solve(names, values)
        # The scans ran with the other parameters still off, and a valley they chose may lie
        # beside the truth (servo delay: 0.06 s for a robot of 0.08 s): solve again from a grid
        # point that is cheaper now, and keep whichever ends cheaper.
        for name in scanned:
            rescanned = _scan(name, values, residuals_of)
            if rescanned != values:
                candidate = solve(names, rescanned)
                if _cost(residuals_of([candidate[0]])[0]) < _cost(residuals_of([values])[0]):
                    values, solution, low, high = candidate
        return values, solution, low, high

    try:
        if on_statistics:
            recorded_statistics = [motion_statistics(_raw_matrix(everything[i], observed)) for i in fit_range]
            target = np.concatenate(recorded_statistics)
            spread = comparison_spread(statistics_of([values])[0], recorded_statistics, len(observed))
            values, solution, low, high = solve(names, values)
        else:
            values, solution, low, high = series_stages(values)
        converged = bool(solution.success) and solution.status > 0
        x = np.array([values[n] for n in names])
        r = residuals_of([values])[0]
        resolution = np.array([RESOLUTION.get(n, 0.0) for n in names])
        if on_statistics:
            runs = statistics_of([values])[0]
            covariance = realized_covariance(solution.jac, (runs - runs.mean(axis=0)) / spread)
            # What the runs do not explain (the model's own misses) widens it further.
            covariance = covariance * max(1.0, float(r @ r) / max(1, len(r) - len(names)))
            steps = np.array([difference_step(n, on_statistics) for n in names])
            rough = rough_columns(solution.jac, steps, roughness(values, r))
            intervals, correlation = _intervals(x, covariance, solution.jac, low, high, resolution, rough)
        else:
            intervals, correlation = _uncertainty(x, solution.jac, r, low, high, len(observed), resolution)
        # Report: every recording (held-out ones too), nominal and fitted.
        nominal = {n: NOMINAL[n] for n in names}
        compared = [nominal, values] + ([{n: float(reference[n]) for n in names}] if reference else [])
        before, after, *at_reference = replays(compared, range(len(everything)))
        if on_statistics:
            compared_statistics = report_statistics(compared)
    finally:
        replays.close()
    result = FitResult(
        names=names,
        values=values,
        intervals={n: (float(lo), float(hi)) for n, (lo, hi) in zip(names, intervals)},
        converged=converged,
        message=str(solution.message),
        evaluations=evaluations,
        seconds=time.perf_counter() - started,
        signals=observed,
        scales={n: float(s) for n, s in zip(observed, scales)},
        holdout=tuple(r.label for r in holdout),
        firmware=firmware,
        correlations={
            a: {b: float(correlation[i, k]) for k, b in enumerate(names) if k != i}
            for i, a in enumerate(names)
        },
    )
    for i, recording in enumerate(everything):
        result.simulated[recording.label] = {
            "before": dict(zip(SIGNALS, before[i].T)),
            "after": dict(zip(SIGNALS, after[i].T)),
        }
        if on_statistics:
            result.rmse[recording.label] = _statistics_rmse(
                [per_recording[i] for per_recording in compared_statistics],
                _raw_matrix(recording, observed),
                observed,
            )
            continue
        result.rmse[recording.label] = {
            "before": _rmse(smooth(before[i][:, columns], firmware), recorded[i], observed, scales),
            "after": _rmse(smooth(after[i][:, columns], firmware), recorded[i], observed, scales),
        }
        if at_reference:
            replayed = smooth(at_reference[0][i][:, columns], firmware)
            result.rmse[recording.label]["reference"] = _rmse(replayed, recorded[i], observed, scales)
    return result


def difference_step(name: str, on_statistics: bool = False) -> float:
    """The finite-difference step of ``name``: :data:`STEPS`; on statistics, half its tolerance,
    because the ensemble's mean is smooth only on a coarser scale than a time series is (a run's
    phase still moves with the parameters, and sixteen runs average it out only so far)."""
    if on_statistics and name in TOLERANCES:
        return 0.5 * TOLERANCES[name]
    return STEPS.get(name, 0.02 * (PARAMETERS[name].high - PARAMETERS[name].low))


def _cost(residuals: np.ndarray) -> float:
    return float(residuals @ residuals)


def _scan(name: str, values: dict[str, float], residuals_of) -> dict[str, float]:
    """``values`` with ``name`` set to the grid value (:data:`SCANS`) of the smallest residual."""
    bounds = PARAMETERS[name]
    grid = sorted({min(bounds.high, max(bounds.low, c)) for c in SCANS[name](values[name])})
    sets = [{**values, name: c} for c in grid]
    costs = [_cost(r) for r in residuals_of(sets)]
    return sets[int(np.argmin(costs))]


def _rmse(
    sim: np.ndarray, rec: np.ndarray, observed: tuple[str, ...], scales: np.ndarray
) -> dict[str, float]:
    both = np.isfinite(sim) & np.isfinite(rec)
    out = {}
    squares = []
    for j, name in enumerate(observed):
        d = (sim[both[:, j], j] - rec[both[:, j], j]) if both[:, j].any() else np.array([math.nan])
        out[name] = float(np.sqrt(np.mean(d**2)))
        squares.append(out[name] / scales[j])
    # A replay that diverged counts its missing samples at MISSING_RESIDUAL.
    missing = np.isfinite(rec) & ~np.isfinite(sim)
    share = missing.sum() / max(1, np.isfinite(rec).sum())
    mean_square = (1 - share) * float(np.mean(np.square(squares))) + share * MISSING_RESIDUAL**2
    out["normalized"] = float(math.sqrt(mean_square))
    return out


def _statistics_rmse(
    statistics: list[np.ndarray], recorded: np.ndarray, observed: tuple[str, ...]
) -> dict[str, dict[str, float]]:
    """A recording's errors on statistics, nominal (``"before"``), fitted (``"after"``) and at the
    reference, each the RMS of the statistics' errors over their spread (the nominal runs'), per
    signal and over all (``"normalized"``). ``statistics``: per parameter set, the ensemble's
    statistics of the recording's replays (a row per run)."""
    target = motion_statistics(recorded)
    spread = comparison_spread(statistics[0], [target], len(observed))
    out = {}
    for stage, runs in zip(("before", "after", "reference"), statistics):
        z = ((runs.mean(axis=0) - target) / spread).reshape(2, -1, len(observed))
        out[stage] = {name: float(np.sqrt(np.mean(z[:, :, j] ** 2))) for j, name in enumerate(observed)}
        out[stage]["normalized"] = float(np.sqrt(np.mean(z**2)))
    return out


def _uncertainty(
    x: np.ndarray,
    j: np.ndarray,
    r: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    n_signals: int,
    resolution: np.ndarray,
) -> tuple[list[tuple[float, float]], np.ndarray]:
    """The 95 % intervals (see the module's docstring) and the estimates' correlation matrix (0
    for a direction the data do not constrain)."""
    m, n = j.shape
    variance = float(r @ r) / max(1, m - n)
    covariance = variance * _correlation_time(r.reshape(-1, n_signals)) * np.linalg.pinv(j.T @ j)
    return _intervals(x, covariance, j, low, high, resolution)


def rough_columns(j: np.ndarray, steps: np.ndarray, roughness: float) -> np.ndarray:
    """Which columns of a forward-difference Jacobian ``j`` (of steps ``steps``) of the ensemble's
    mean are mostly its roughness (:mod:`.statistics` says why it has any): the mean square change
    ``roughness`` per statistic between two nearby parameter sets, over the step, makes up at
    least :data:`ROUGH_SHARE_LIMIT` of the column's energy."""
    noise = j.shape[0] * roughness / steps**2
    return np.sum(j**2, axis=0) <= noise / ROUGH_SHARE_LIMIT


def _intervals(
    x: np.ndarray,
    covariance: np.ndarray,
    j: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    resolution: np.ndarray,
    rough: np.ndarray | None = None,
) -> tuple[list[tuple[float, float]], np.ndarray]:
    """The 95 % intervals of estimates ``x`` of that ``covariance`` (widened by the emulation's
    ``resolution``, clipped to the bounds; the whole range where ``rough``: :func:`rough_columns`)
    and their correlation matrix."""
    sigma = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
    half_width = Z95 * sigma + resolution
    # A direction the data do not constrain (a zero column, or one of roughness): the whole range.
    unconstrained = ~np.isfinite(sigma) | (np.abs(j).sum(axis=0) == 0)
    if rough is not None:
        unconstrained |= rough
    lo = np.where(unconstrained, low, np.maximum(low, x - half_width))
    hi = np.where(unconstrained, high, np.minimum(high, x + half_width))
    with np.errstate(divide="ignore", invalid="ignore"):
        correlation = covariance / np.outer(sigma, sigma)
    correlation = np.where(np.isfinite(correlation), np.clip(correlation, -1.0, 1.0), 0.0)
    if rough is not None:  # a column of roughness correlates with nothing but by chance
        correlation[rough, :] = correlation[:, rough] = 0.0
    np.fill_diagonal(correlation, 1.0)
    return list(zip(lo, hi)), correlation


def _correlation_time(series: np.ndarray, max_lag: int = 500) -> float:
    """How many samples one independent sample is worth: the integrated autocorrelation time
    ``1 + 2 sum rho_k`` of the residual series (summed until rho first drops below zero), the
    largest over the signals. Residuals of a closed loop wander slowly, so this is far above 1."""
    worst = 1.0
    for column in series.T:
        c = column - column.mean()
        power = float(c @ c)
        if power <= 0:
            continue
        spectrum = np.fft.rfft(c, 2 * len(c))
        rho = np.fft.irfft(spectrum * np.conj(spectrum))[: min(max_lag, len(c))] / power
        negative = np.nonzero(rho < 0)[0]
        cut = negative[0] if negative.size else len(rho)
        worst = max(worst, 1.0 + 2.0 * float(rho[1:cut].sum()))
    return worst

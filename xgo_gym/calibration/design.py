"""An excitation designed for the fitted parameters: motions chosen by the information they give.

The fixed sequence (:data:`~xgo_gym.calibration.excitation.SEGMENTS`) was written by hand. A
designed plan extends it with motions chosen from :data:`CANDIDATES` -- speed steps, turns,
height steps, holds and chirps at the three heights, each within the excitation's caps and
starting from a held stand -- by Bayesian optimal design, for the parameters nearest to not
being identified:

* for each candidate and each design robot (robots drawn from where real ones lie), the
  sensitivity ``J`` of the compared signals (:func:`~xgo_gym.calibration.replay.signals`, low-passed
  as the fit compares them) to each parameter, by finite differences of replays
  (:class:`~xgo_gym.calibration.replay.Replayer`, steps of the fit's
  :data:`~xgo_gym.calibration.fitting.STEPS`), each signal divided by its noise: what a replay with
  the robot's sensor noise differs from one without, low-passed the same way;
* its information ``J^T J`` over the residuals' correlation time, added to what is chosen so far;
* greedily, after the fixed sequence (whose information it starts from), the candidate that most
  lowers the worst parameter's expected half-width over its tolerance per second it takes (summed
  over the design robots; a weak prior -- a quarter of each parameter's range as its standard
  deviation -- keeps the information invertible), until the plan's extra time is used.

:func:`expected_half_widths` gives the 95 % half-widths a fit of a plan should reach, from the
same information: those of sensor noise alone, so a lower bound (a fit's residual also holds
what the model gets wrong). ``train/design_excitation.py`` writes a plan, ``train/excite.py
--plan`` runs it.

For a robot on a firmware fitted on statistics (the stock one,
:data:`~xgo_gym.calibration.fitting.FITTED_ON_STATISTICS`) ``J`` is that of the statistics the
fit compares (:mod:`.statistics`): the mean over an ensemble of noisy replays, differenced as the
fit differences it (half a tolerance), each statistic over its spread across the runs. Its
information, taken as if the statistics were independent, ranks the candidates; the half-widths
a plan expects are those the fit's intervals start from, the spread of fits over the ensemble's
runs (which does not take the statistics as independent, and is wider).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from xgo_gym.calibration.excitation import (
    HIGH_HEIGHT,
    LOW_HEIGHT,
    MAX_SPEED,
    MAX_YAW_RATE,
    MIDDLE_HEIGHT,
    SEGMENTS,
    Segment,
    segment_setpoints,
)
from xgo_gym.calibration.fitting import (
    FITTED_ON_STATISTICS,
    RESOLUTION,
    TOLERANCES,
    WEIGHT_FLOOR,
    Z95,
    _correlation_time,
    difference_step,
    smooth,
)
from xgo_gym.calibration.replay import CALIBRATION_FIRMWARE, Replayer, signals
from xgo_gym.calibration.statistics import (
    ENSEMBLE_SEEDS,
    comparison_spread,
    ensemble_statistics,
    realized_covariance,
)
from xgo_gym.errors import CalibrationError
from xgo_gym.files import read_user_json
from xgo_gym.protocol.profile import RobotProfile
from xgo_gym.sim.parameters import NOMINAL, PARAMETERS

__all__ = [
    "CANDIDATES",
    "Plan",
    "design",
    "expected_half_widths",
    "load_plan",
]

#: What a plan file says it is.
PLAN_KIND = "xgo_gym excitation plan"
#: How long each candidate holds its stand before it moves, s.
LEAD_IN = 1.0


def _candidates() -> tuple[tuple[Segment, ...], ...]:
    heights = {"low": LOW_HEIGHT, "middle": MIDDLE_HEIGHT, "high": HIGH_HEIGHT}
    out = []
    for label, h in heights.items():
        hold = Segment(f"hold at {label}", LEAD_IN, height=h)
        for speed in (0.5 * MAX_SPEED, MAX_SPEED, -0.5 * MAX_SPEED, -MAX_SPEED):
            out.append((hold, Segment(f"speed step {speed:+.2f} at {label}", 1.5, speed=speed, height=h),
                        Segment(f"stop at {label}", 1.0, height=h)))  # fmt: skip
        for yaw_rate in (MAX_YAW_RATE, -MAX_YAW_RATE):
            out.append((hold, Segment(f"turn {yaw_rate:+.1f} at {label}", 1.5, yaw_rate=yaw_rate, height=h),
                        Segment(f"turn stop at {label}", 1.0, height=h)))  # fmt: skip
        out.append((hold, Segment(f"speed chirp at {label}", 3.0, height=h, chirp=True)))
        for other_label, other in heights.items():
            if other != h:
                out.append((hold, Segment(f"height {label} to {other_label}", 1.5, height=other)))
    return tuple(out)


#: The motions a plan is made of, each a few segments from a held stand.
CANDIDATES: tuple[tuple[Segment, ...], ...] = _candidates()


@dataclass(frozen=True)
class Plan:
    """A designed excitation: its segments in order, what it was designed for, and the 95 %
    half-widths it should reach (sensor noise alone) next to the fixed sequence's."""

    segments: tuple[Segment, ...]
    names: tuple[str, ...]
    profile: str
    expected: dict[str, float]
    fixed_expected: dict[str, float]
    firmware: str = CALIBRATION_FIRMWARE
    """The firmware whose robots it was designed for (:data:`~xgo_gym.sim.FIRMWARES`)."""

    @property
    def seconds(self) -> float:
        return sum(s.seconds for s in self.segments)

    def setpoints(self) -> np.ndarray:
        """The set-points, one row per feedback period, neutral last."""
        return segment_setpoints(self.segments)

    def save(self, path: str | Path) -> Path:
        data = {"kind": PLAN_KIND, **asdict(self), "segments": [asdict(s) for s in self.segments]}
        Path(path).write_text(json.dumps(data, indent=1) + "\n")
        return Path(path)


def load_plan(path: str | Path) -> Plan:
    """A plan :meth:`Plan.save` wrote; anything else, or a motion beyond the excitation's caps, is
    a :class:`~xgo_gym.errors.CalibrationError`."""
    data = read_user_json(path, CalibrationError, "excitation plan")
    if not isinstance(data, dict) or data.get("kind") != PLAN_KIND:
        raise CalibrationError(f"{path} is not an excitation plan (train/design_excitation.py writes them)")
    try:
        segments = tuple(Segment(**s) for s in data["segments"])
        plan = Plan(
            segments=segments,
            names=tuple(data["names"]),
            profile=str(data["profile"]),
            expected={k: float(v) for k, v in data["expected"].items()},
            fixed_expected={k: float(v) for k, v in data["fixed_expected"].items()},
            firmware=str(data.get("firmware", CALIBRATION_FIRMWARE)),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise CalibrationError(f"{path} is not a readable excitation plan: {exc}") from None
    check_caps(plan.segments, str(path))
    return plan


def check_caps(segments: Sequence[Segment], where: str) -> None:
    """Refuse motions beyond the excitation's caps (speed, yaw rate, the height register's span)."""
    for s in segments:
        if not (
            math.isfinite(s.seconds) and 0 < s.seconds <= 10
            and abs(s.speed) <= MAX_SPEED and abs(s.yaw_rate) <= MAX_YAW_RATE
            and LOW_HEIGHT <= s.height <= HIGH_HEIGHT
        ):  # fmt: skip
            raise CalibrationError(
                f"{where}: segment {s.name!r} ({s.seconds} s, {s.speed} m/s, {s.yaw_rate} rad/s, {s.height} m) "
                f"exceeds the excitation's caps ({MAX_SPEED} m/s, {MAX_YAW_RATE} rad/s, "
                f"{LOW_HEIGHT}-{HIGH_HEIGHT} m, 10 s a segment)"
            )


class _Sensitivity:
    """Normalized sensitivities of a set-point sequence's signals, for one profile and firmware."""

    def __init__(
        self,
        profile: RobotProfile,
        names: Sequence[str],
        feedback_source: str = "stream",
        firmware: str = CALIBRATION_FIRMWARE,
    ) -> None:
        self.replayer = Replayer(profile, feedback_source, firmware)
        self.names = tuple(names)
        self.firmware = firmware
        self._reference: np.ndarray | None = None
        self._statistics_cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}

    def __call__(self, setpoints: np.ndarray, robot: Mapping[str, float]) -> tuple[np.ndarray, float]:
        """(J, correlation time): J's columns are the parameters, its rows what the fit compares
        (the samples of every compared signal, each divided by that signal's noise; or, on a
        firmware fitted on statistics, the motion's statistics over their spread)."""
        base = {**NOMINAL, **robot}
        if self.firmware in FITTED_ON_STATISTICS:
            return self._on_statistics(setpoints, base)[0], 1.0
        clean = self._signals(setpoints, base)
        noisy = self._signals(setpoints, base, noise_seed=11)
        compared = [j for j in range(clean.shape[1]) if np.isfinite(clean[:, j]).any()]
        clean, noise = clean[:, compared], (noisy - clean)[:, compared]
        # As the fit weighs a signal: by its residual's RMS, at least a hundredth of its spread.
        spread = np.nanstd(clean, axis=0)
        sigma = np.maximum(np.sqrt(np.nanmean(noise**2, axis=0)), np.maximum(WEIGHT_FLOOR * spread, 1e-9))
        tau = _correlation_time(np.nan_to_num(noise / sigma))
        columns = []
        for name, sign, step in self._steps(base):
            shifted = self._signals(setpoints, {**base, name: base[name] + sign * step})[:, compared]
            columns.append(np.nan_to_num((shifted - clean) / (sign * step) / sigma).ravel())
        return np.stack(columns, axis=1), tau

    def covariance(self, setpoints: np.ndarray, robot: Mapping[str, float]) -> np.ndarray:
        """The covariance of a fit's estimates from one recording of ``setpoints``: the inverse
        of the information; on statistics, the spread of fits over the ensemble's runs, as the
        fit's own intervals (:func:`~xgo_gym.calibration.statistics.realized_covariance`)."""
        if self.firmware in FITTED_ON_STATISTICS:
            return realized_covariance(*self._on_statistics(setpoints, {**NOMINAL, **robot}))
        return np.linalg.pinv(_information(*self(setpoints, robot)))

    def _on_statistics(self, setpoints: np.ndarray, base: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
        """(J, deviations) of the statistics a fit on statistics compares (:mod:`.statistics`): J
        of the ensemble's mean, differenced as the fit differences it, and each run's statistics
        minus that mean, each over its spread across the runs. Kept per sequence and robot: the
        design asks for the fixed sequence's twice (its information, then its widths), and each
        is a few hundred replays."""
        key = (setpoints.tobytes(), tuple(sorted(base.items())))
        if key not in self._statistics_cache:
            self._statistics_cache[key] = self._measure_statistics(setpoints, base)
        return self._statistics_cache[key]

    def _measure_statistics(
        self, setpoints: np.ndarray, base: dict[str, float]
    ) -> tuple[np.ndarray, np.ndarray]:
        runs = self._ensemble(setpoints, base)
        compared = [j for j in range(runs[0].shape[1]) if np.isfinite(runs[0][:, j]).any()]

        def statistics_of(runs: list[np.ndarray]) -> np.ndarray:
            return ensemble_statistics([[run[:, compared]] for run in runs])

        statistics = statistics_of(runs)
        # A candidate's few windows barely spread, and a fit sees it within a whole recording:
        # the floor comes from the fixed sequence's windows, on the nominal robot.
        if self._reference is None:
            self._reference = statistics_of(self._ensemble(segment_setpoints(SEGMENTS), NOMINAL)).mean(axis=0)
        mean = statistics.mean(axis=0)
        spread = comparison_spread(statistics, [mean], len(compared), [self._reference])
        columns = []
        for name, sign, step in self._steps(base):
            moved = statistics_of(self._ensemble(setpoints, {**base, name: base[name] + sign * step})).mean(
                axis=0
            )
            columns.append((moved - mean) / (sign * step) / spread)
        return np.stack(columns, axis=1), (statistics - mean) / spread

    def _steps(self, base: Mapping[str, float]):
        """(name, sign, step) of each parameter's finite difference, as the fit takes it (stepping
        inwards at a bound)."""
        on_statistics = self.firmware in FITTED_ON_STATISTICS
        for name in self.names:
            step = difference_step(name, on_statistics)
            yield name, (1.0 if base[name] + step <= PARAMETERS[name].high else -1.0), step

    def _ensemble(self, setpoints, parameters) -> list[np.ndarray]:
        return [self._raw(setpoints, parameters, seed) for seed in ENSEMBLE_SEEDS]

    def _raw(self, setpoints, parameters, noise_seed=None) -> np.ndarray:
        rows = self.replayer.run(setpoints, parameters, noise_seed=noise_seed)
        return np.stack(list(signals(rows).values()), axis=1)

    def _signals(self, setpoints, parameters, noise_seed=None) -> np.ndarray:
        return smooth(self._raw(setpoints, parameters, noise_seed), self.firmware)


def _information(j: np.ndarray, tau: float) -> np.ndarray:
    return j.T @ j / tau


def _prior(names: Sequence[str]) -> np.ndarray:
    return np.diag([1.0 / (0.25 * (PARAMETERS[n].high - PARAMETERS[n].low)) ** 2 for n in names])


def expected_half_widths(
    setpoints: np.ndarray,
    profile: RobotProfile,
    names: Sequence[str],
    robot: Mapping[str, float] | None = None,
    firmware: str = CALIBRATION_FIRMWARE,
) -> dict[str, float]:
    """The 95 % half-widths a fit of ``setpoints`` recorded once should reach on ``robot``
    (default nominal) running ``firmware`` from sensor noise alone (see the module's docstring),
    by parameter."""
    sensitivity = _Sensitivity(profile, names, firmware=firmware)
    return _half_widths(sensitivity.covariance(setpoints, robot or {}), names)


def _half_widths(covariance: np.ndarray, names: Sequence[str]) -> dict[str, float]:
    return {
        n: float(Z95 * math.sqrt(max(covariance[i, i], 0.0)) + RESOLUTION.get(n, 0.0))
        for i, n in enumerate(names)
    }


def design(
    profile: RobotProfile,
    names: Sequence[str],
    robots: Sequence[Mapping[str, float]],
    seconds: float = 10.0,
    progress: Callable[[int, int], None] | None = None,
    profile_label: str = "",
    base: Sequence[Segment] | None = None,
    firmware: str = CALIBRATION_FIRMWARE,
) -> Plan:
    """A plan: the ``base`` segments (default: the fixed sequence's) followed by about
    ``seconds`` of :data:`CANDIDATES` chosen for ``robots`` (each a parameter assignment; the
    nominal one if empty). Each pick is the candidate that most lowers, per second it takes, the
    worst parameter's expected half-width over its tolerance (summed over the robots, the prior
    and the base's information included): the motions go where a parameter is nearest to not
    being identified. Adding information only narrows every interval, so a plan is never expected
    to do worse than its base."""
    base = tuple(SEGMENTS if base is None else base)
    robots = list(robots) or [{}]
    sensitivity = _Sensitivity(profile, names, firmware=firmware)
    # Each candidate (and the base) on each robot, then the plan's and the fixed sequence's widths.
    total = (len(CANDIDATES) + (1 if base else 0)) * len(robots) + 2
    done = 0

    def information_of(segments) -> list[np.ndarray]:
        nonlocal done
        out = []
        for robot in robots:
            j, tau = sensitivity(segment_setpoints(segments), robot)
            out.append(_information(j, tau))
            done += 1
            if progress is not None:
                progress(done, total)
        return out

    prior = _prior(names)
    base_information = information_of(base) if base else []
    accumulated = [prior + i for i in base_information] if base else [prior.copy() for _ in robots]
    informations = [information_of(candidate) for candidate in CANDIDATES]
    tolerances = np.array([TOLERANCES.get(n, math.inf) for n in names])

    def worst(matrices) -> float:
        return sum(
            float(np.max(Z95 * np.sqrt(np.clip(np.diag(np.linalg.inv(m)), 0.0, None)) / tolerances))
            for m in matrices
        )

    durations = [sum(s.seconds for s in candidate) for candidate in CANDIDATES]
    chosen: list[int] = []
    used = 0.0
    while True:
        now = worst(accumulated)
        best, best_gain = None, 0.0
        for c, info in enumerate(informations):
            if c in chosen or used + durations[c] > seconds + 1e-9:
                continue
            gain = (now - worst([a + i for a, i in zip(accumulated, info)])) / durations[c]
            if gain > best_gain:
                best, best_gain = c, gain
        if best is None:
            break
        chosen.append(best)
        accumulated = [a + i for a, i in zip(accumulated, informations[best])]
        used += durations[best]
    if not chosen and not base:
        raise CalibrationError(f"no candidate motion fits in {seconds} s: give the plan more time")
    segments = base + tuple(s for c in chosen for s in CANDIDATES[c])
    check_caps(segments, "the designed plan")
    nominal = robots[0]
    widths = []
    for sequence in (segments, SEGMENTS):
        widths.append(_half_widths(sensitivity.covariance(segment_setpoints(sequence), nominal), names))
        done += 1
        if progress is not None:
            progress(done, total)
    return Plan(
        segments=segments,
        names=tuple(names),
        profile=profile_label,
        expected=widths[0],
        fixed_expected=widths[1],
        firmware=firmware,
    )

"""Hidden robots for the calibration: robots the fit does not know, recorded in process and fitted.

Each hidden robot (:data:`HIDDEN_ROBOTS`, written as ``xgo-gym serve --set`` takes them) is
served in-process on simulated time -- the same parameter checks and board set-up as ``serve
--set`` -- with its own sensor noise; the excitation is recorded once per noise seed
(:func:`record_hidden`), and :func:`fit_hidden` fits three recordings and holds one out.
``train/calibration_check.py`` prints the table of all three; the tests fit them too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from xgo_gym.calibration.excitation import run_excitation
from xgo_gym.calibration.fitting import DEFAULT_FIT, FITTED_ON_STATISTICS, TOLERANCES, FitResult, fit
from xgo_gym.calibration.recordings import load_excitation
from xgo_gym.calibration.replay import CALIBRATION_FIRMWARE
from xgo_gym.errors import CalibrationError
from xgo_gym.link.sim_link import SimLink
from xgo_gym.protocol.profile import RICH_PROFILE
from xgo_gym.rider import Rider
from xgo_gym.sim.parameters import NOMINAL, apply_parameters, parse_assignments
from xgo_gym.sim.virtual_rider import VirtualRider

__all__ = [
    "HIDDEN_ROBOTS",
    "SERVO_DELAY_RANGE",
    "draw_robots",
    "fit_hidden",
    "fit_ranges",
    "record_hidden",
    "summary",
    "table_row",
]


#: Three robots the fit does not know.
HIDDEN_ROBOTS: dict[str, list[str]] = {
    "heavy_slow": [
        "payload_mass=0.12",
        "latency=0.04",
        "motor_strength_scale=0.85",
        "gain_scale=1.2",
        "com_offset_x=0.003",
        "servo_delay=0.08",
        "friction_scale=0.8",
    ],
    "light_strong": [
        "payload_mass=0.05",
        "latency=0.02",
        "motor_strength_scale=1.1",
        "gain_scale=0.9",
        "com_offset_x=-0.002",
        "servo_delay=0.05",
    ],
    "laden_late": [
        "payload_mass=0.2",
        "latency=0.06",
        "motor_strength_scale=0.95",
        "gain_scale=1.1",
        "servo_delay=0.1",
    ],
}


def record_hidden(
    folder: Path, assignments: list[str], seeds=range(4), segments=None, **board_options
) -> list[Path]:
    """Excitation runs of the robot ``assignments`` describe, one per noise seed (of a designed
    plan's ``segments``, or the fixed sequence)."""
    paths = []
    # The rich simulation stream unless told otherwise: the fit's parameter set was chosen for its
    # pitch rate, wheel speed, odometer and yaw rate (a stock robot's stand-ins for them are
    # coarser: calibration.replay.signals).
    board_options.setdefault("profile", RICH_PROFILE)
    board_options.setdefault("firmware", CALIBRATION_FIRMWARE)
    for seed in seeds:
        board = VirtualRider("flat", seed=seed, **board_options)
        apply_parameters(board, parse_assignments(assignments), noise_seed=seed)
        board.reset()
        rider = Rider(SimLink(board), profile=board.profile)
        paths.append(
            run_excitation(rider, folder / f"run{seed}", feedback="stream", watchdog=None, segments=segments)
        )
    return paths


def fit_hidden(
    folder: Path, assignments: list[str], segments=None, names: Sequence[str] = DEFAULT_FIT, **board_options
) -> FitResult:
    """Record four runs of a hidden robot (of a designed plan's ``segments``; ``board_options``:
    the board's, a ``profile`` say); fit ``names`` to three, hold one out."""
    recordings = [
        load_excitation(p) for p in record_hidden(folder, assignments, segments=segments, **board_options)
    ]
    truth = {**NOMINAL, **parse_assignments(assignments)}
    return fit(recordings[:3], holdout=recordings[3:], names=names, reference=truth)


def table_row(name: str, assignments: list[str], result: FitResult) -> str:
    """A markdown row: each parameter true -> fitted [interval], the held-out replay's error (nominal
    -> fitted, and at the truth), the time and the replays' evaluations (and whether the fit
    stopped before it converged)."""
    truth = {**NOMINAL, **parse_assignments(assignments)}
    cells = [f"`{name}`"]
    for n in result.names:
        lo, hi = result.intervals[n]
        fitted = f"{result.values[n]:.3g}" if result.identified(n) else "not identified"
        cells.append(f"{truth[n]:.3g} → {fitted} [{lo:.3g}, {hi:.3g}]")
    held = result.rmse[result.holdout[0]]
    before, after = held["before"]["normalized"], held["after"]["normalized"]
    cells.append(f"{before:.3f} → {after:.3f} ({before / after:.1f}×)")
    cells.append(f"{held['reference']['normalized']:.3f}" if "reference" in held else "")
    stopped = "" if result.converged else ", not converged"
    cells.append(f"{result.seconds:.0f} s, {result.evaluations} evaluations{stopped}")
    return "| " + " | ".join(cells) + " |"


#: Servo delay's range for drawn robots (the task files do not randomize it): the 40-100 ms
#: measured on XGO servos, s.
SERVO_DELAY_RANGE = (0.04, 0.10)
#: The stock firmware's mean tick for drawn robots (the task files do not randomize it): about the
#: 5.9 ms measured, up to the 6.6 ms a period of 3 ticks allows, s.
TICK_PERIOD_RANGE = (0.005, 0.0066)
#: Ranges of drawn robots' parameters that the task files do not randomize.
DRAW_RANGES = {"servo_delay": SERVO_DELAY_RANGE, "tick_period": TICK_PERIOD_RANGE}


def fit_ranges(randomization: Mapping[str, Any], names: Sequence[str]) -> dict[str, tuple[float, float]]:
    """Where drawn robots lie: each of ``names`` over a task's ``randomization`` range (its
    ``as_dict()``), servo delay and tick period over :data:`DRAW_RANGES`; a parameter the task
    does not randomize is a :class:`~xgo_gym.errors.CalibrationError`."""
    ranges = {n: randomization.get(n, DRAW_RANGES.get(n)) for n in names}
    missing = [n for n, span in ranges.items() if span is None]
    if missing:
        raise CalibrationError(
            f"the task does not randomize {', '.join(missing)}: no range to draw robots from"
        )
    return {n: (float(span[0]), float(span[1])) for n, span in ranges.items()}


def draw_robots(ranges: Mapping[str, tuple[float, float]], count: int, seed: int) -> list[list[str]]:
    """``count`` robots drawn uniformly from ``ranges`` (name -> (low, high), in the task files'
    units), as ``xgo-gym serve --set`` assignments: robots nobody chose."""
    rng = np.random.default_rng(seed)
    names = sorted(ranges)
    return [[f"{n}={rng.uniform(*ranges[n]):.6g}" for n in names] for _ in range(count)]


def summary(robots: list[tuple[list[str], FitResult]]) -> list[str]:
    """Markdown rows, one per fitted parameter, over many fits of known robots: how far the fits
    landed from the truth (median and largest error), how often the 95 % interval held the truth
    (coverage), how often the parameter was identified, and of those how often it was within its
    tolerance."""
    rows = [
        "| parameter | tolerance | median error | largest error | coverage | identified | identified and within tolerance |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in robots[0][1].names:
        errors, covered, identified, within = [], 0, 0, 0
        for assignments, result in robots:
            truth = {**NOMINAL, **parse_assignments(assignments)}[name]
            error = abs(result.values[name] - truth)
            errors.append(error)
            low, high = result.intervals[name]
            covered += low <= truth <= high
            if result.identified(name):
                identified += 1
                within += error <= TOLERANCES.get(name, math.inf)
        n = len(robots)
        share = f"{within}/{identified}" if identified else "-"
        rows.append(
            f"| `{name}` | ±{TOLERANCES.get(name, math.inf):.3g} | {np.median(errors):.3g} | {max(errors):.3g} | "
            f"{covered}/{n} | {identified}/{n} | {share} |"
        )
    converged = sum(result.converged for _, result in robots)
    if converged < len(robots):
        rows.append(
            f"\n{len(robots) - converged} of {len(robots)} fits stopped before they converged (at their "
            "evaluations' limit, or where no step made the residuals smaller), with their best values."
        )
    held = [result.rmse[result.holdout[0]] for _, result in robots if result.holdout]
    floors = [(h["after"]["normalized"], h["reference"]["normalized"]) for h in held if "reference" in h]
    if floors:
        ratios = [after / truth for after, truth in floors]
        below = sum(after < truth for after, truth in floors)
        if robots[0][1].firmware in FITTED_ON_STATISTICS:
            reading = (
                "compared on the motion's statistics, as fitted, where another run of the truth "
                "differs from the mean of its replays by its own noise"
            )
        elif below:
            reading = (
                "where it does, the recordings hold what the replay does not model (another run's "
                "noise and tick lengths), and the fit follows that"
            )
        else:
            reading = "the fit reaches the floor the truth sets"
        rows.append(
            f"\nThe fit replays the held-out run more closely than the truth does on {below} of "
            f"{len(floors)} robots (held-out RMSE, fit / truth: median {np.median(ratios):.2f}, from "
            f"{min(ratios):.2f} to {max(ratios):.2f}): {reading}."
        )
    return rows

# How well the calibration recovers robots it does not know: the figures docs/calibration.md quotes.
"""Fit hidden robots from in-process excitation runs and print what the fit recovers.

    python train/calibration_check.py [--out DIR]
    python train/calibration_check.py --random 10 [--seed 7100]
    python train/calibration_check.py --robot-profile stock [--random 10] [--plan plan.json]

Each hidden robot (``HIDDEN_ROBOTS`` in :mod:`xgo_gym.calibration.hidden_robots`, written as ``xgo-gym serve --set`` takes them) is
served in-process on simulated time -- the same parameter checks and board set-up as ``serve
--set`` -- with its own sensor noise; ``train/excite.py``'s run is recorded four times (different
noise seeds), three recordings are fitted and one is held out. Prints a markdown table: each
parameter true -> fitted [95 % interval] ("not identified" where the interval is wider than the
parameter's tolerance), the held-out replay's normalized RMSE before and after (and at the truth),
and the fit's time and evaluations (and "not converged" for a fit that stopped before it did).

``--random N`` fits N robots drawn at random instead, each parameter of the fit uniform over the
balance task's randomization range (servo delay, which the task does not randomize, over the
40-100 ms measured on XGO servos), from ``--seed`` (no test uses the default), and adds a summary:
per parameter, the fits' errors against the truth, the intervals' coverage, how often the
parameter was identified and, when it was, how often within its tolerance; and how many fits
stopped before they converged, if any did.

The hidden robots stream the rich simulation layout unless ``--robot-profile stock`` (or a
profile file) says otherwise: a stock robot's stream has no gyroscope, wheel speeds or odometer,
and the fit compares its stand-ins (forward acceleration, legs, heading) instead. ``--plan``
records a designed excitation plan (``train/design_excitation.py``) instead of the fixed sequence.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from xgo_gym.calibration.design import load_plan
from xgo_gym.calibration.fitting import DEFAULT_FIT, FITTED_ON_STATISTICS
from xgo_gym.calibration.hidden_robots import (
    HIDDEN_ROBOTS,
    draw_robots,
    fit_hidden,
    fit_ranges,
    summary,
    table_row,
)
from xgo_gym.calibration.replay import CALIBRATION_FIRMWARE
from xgo_gym.calibration.statistics import ENSEMBLE
from xgo_gym.envs.tasks import load_task
from xgo_gym.errors import XgoError
from xgo_gym.measurements import add_report_argument, recorded_output
from xgo_gym.protocol.profile import named_profile
from xgo_gym.sim import FIRMWARES


def main(argv: list[str] | None = None) -> list[str]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=None, help="where the recordings go (default: a temporary folder)")
    parser.add_argument("--random", type=int, default=0, metavar="N", help="fit N robots drawn at random")
    parser.add_argument("--seed", type=int, default=RANDOM_SEED, help="seed of the --random draw")
    parser.add_argument(
        "--robot-profile",
        default="rich",
        help="what the hidden robots stream: rich (the simulation layout), stock (the shipped "
        "default, firmware R-1.1.6), or a profile file",
    )
    parser.add_argument("--plan", default=None, help="record this designed excitation plan instead")
    parser.add_argument(
        "--firmware",
        choices=FIRMWARES,
        default=CALIBRATION_FIRMWARE,
        help="the hidden robots' firmware (the fit replays it)",
    )
    parser.add_argument(
        "--fit",
        nargs="+",
        default=list(DEFAULT_FIT),
        metavar="NAME",
        help="the parameters to fit (and to draw)",
    )
    add_report_argument(parser)
    args = parser.parse_args(argv)
    try:
        segments = None if args.plan is None else load_plan(args.plan).segments
        profile = named_profile(args.robot_profile)
    except XgoError as exc:
        raise SystemExit(f"calibration_check: {exc}") from None
    if args.random < 0:
        raise SystemExit("calibration_check: --random takes a number of robots, 0 or more")
    started = time.perf_counter()
    robots = dict(HIDDEN_ROBOTS) if not args.random else random_robots(args.random, args.seed, args.fit)
    header = [
        "hidden robot",
        *args.fit,
        "held-out normalized RMSE"
        + (" of the motion's statistics" if args.firmware in FITTED_ON_STATISTICS else "")
        + ", nominal → fit",
        "at the truth",
        "fit time, evaluations",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    fits = []
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(args.out or scratch)
        for name, assignments in robots.items():
            try:
                result = fit_hidden(
                    root / name, assignments, segments, args.fit, profile=profile, firmware=args.firmware
                )
            except XgoError as exc:
                raise SystemExit(f"calibration_check: {name}: {exc}") from None
            fits.append((assignments, result))
            lines.append(table_row(name, assignments, result))
            print(lines[-1], file=sys.stderr, flush=True)  # progress; the table follows on stdout
    title = "Calibration on hidden robots" + (f" drawn at random (seed {args.seed})" if args.random else "")
    if args.robot_profile != "rich":
        title += f", streaming as the {args.robot_profile} robot"
    if args.plan is not None:
        title += f", excited by the plan {args.plan}"
    if args.firmware != CALIBRATION_FIRMWARE:
        title += f", on the {args.firmware} firmware"
    with recorded_output(args.report, title, markdown=True):
        print("Each cell: true → fitted [95 % interval]; three recordings fitted, one held out per robot.")
        if args.firmware in FITTED_ON_STATISTICS:
            print(
                f"Fitted on statistics of the motion, against the mean of {ENSEMBLE} noisy replays "
                "(xgo_gym/calibration/statistics.py)."
            )
        print()
        print("\n".join(lines))
        if args.random:
            print("\nOver the robots:\n")
            print("\n".join(summary(fits)))
        print(f"\ntotal {time.perf_counter() - started:.0f} s")
    return lines


#: The default seed of ``--random``: no test draws robots from it.
RANDOM_SEED = 7100


def random_robots(count: int, seed: int, names=DEFAULT_FIT) -> dict[str, list[str]]:
    """``count`` robots, each parameter of the fit (``names``) drawn over the balance task's range."""
    try:
        ranges = fit_ranges(load_task("rider_balance_v1").randomization.as_dict(), names)
    except XgoError as exc:
        raise SystemExit(f"calibration_check: {exc}") from None
    return {f"random_{seed}_{i}": a for i, a in enumerate(draw_robots(ranges, count, seed))}


if __name__ == "__main__":
    main()

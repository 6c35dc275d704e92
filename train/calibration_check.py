# How well the calibration recovers robots it does not know: the figures docs/calibration.md quotes.
"""Fit three hidden robots from in-process excitation runs and print what the fit recovers.

    python train/calibration_check.py [--out DIR]

Each hidden robot (:data:`HIDDEN_ROBOTS`, written as ``xgo-gym serve --set`` takes them) is
served in-process on simulated time -- the same parameter checks and board set-up as ``serve
--set`` -- with its own sensor noise; ``train/excite.py``'s run is recorded four times (different
noise seeds), three recordings are fitted and one is held out. Prints a markdown table: each
parameter true -> fitted [95 % interval], the held-out replay's normalized RMSE before and after,
and the fit's time.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from xgo_gym.benchmarks import add_report_argument, recorded_output
from xgo_gym.calibration.excitation import run_excitation
from xgo_gym.calibration.fitting import DEFAULT_FIT, FitResult, fit
from xgo_gym.calibration.recordings import load_excitation
from xgo_gym.link.sim_link import SimLink
from xgo_gym.protocol.profile import RICH_PROFILE
from xgo_gym.rider import Rider
from xgo_gym.sim.parameters import NOMINAL, apply_parameters, parse_assignments
from xgo_gym.sim.virtual_rider import VirtualRider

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


def record_hidden(folder: Path, assignments: list[str], seeds=range(4), **board_options) -> list[Path]:
    """Excitation runs of the robot ``assignments`` describe, one per noise seed."""
    paths = []
    # The rich simulation stream: the fit's parameter set was chosen for its pitch, pitch rate and
    # yaw rate (a stock robot streams the pitch alone; its own parameter set is still to come).
    board_options.setdefault("profile", RICH_PROFILE)
    for seed in seeds:
        board = VirtualRider("flat", seed=seed, **board_options)
        apply_parameters(board, parse_assignments(assignments), noise_seed=seed)
        board.reset()
        rider = Rider(SimLink(board), profile=board.profile)
        paths.append(run_excitation(rider, folder / f"run{seed}", feedback="stream", watchdog=None))
    return paths


def fit_hidden(folder: Path, assignments: list[str]) -> FitResult:
    """Record four runs of a hidden robot; fit three, hold one out."""
    recordings = [load_excitation(p) for p in record_hidden(folder, assignments)]
    return fit(recordings[:3], holdout=recordings[3:])


def table_row(name: str, assignments: list[str], result: FitResult) -> str:
    truth = {**NOMINAL, **parse_assignments(assignments)}
    cells = [f"`{name}`"]
    for n in DEFAULT_FIT:
        lo, hi = result.intervals[n]
        cells.append(f"{truth[n]:.3g} → {result.values[n]:.3g} [{lo:.3g}, {hi:.3g}]")
    held = result.rmse[result.holdout[0]]
    before, after = held["before"]["normalized"], held["after"]["normalized"]
    cells.append(f"{before:.3f} → {after:.3f} ({before / after:.1f}×)")
    cells.append(f"{result.seconds:.0f} s")
    return "| " + " | ".join(cells) + " |"


def main(argv: list[str] | None = None) -> list[str]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default=None, help="where the recordings go (default: a temporary folder)")
    add_report_argument(parser)
    args = parser.parse_args(argv)
    started = time.perf_counter()
    header = ["hidden robot", *DEFAULT_FIT, "held-out normalized RMSE, nominal → fit", "fit time"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(args.out or scratch)
        for name, assignments in HIDDEN_ROBOTS.items():
            lines.append(table_row(name, assignments, fit_hidden(root / name, assignments)))
            print(lines[-1], file=sys.stderr, flush=True)  # progress; the table follows on stdout
    with recorded_output(args.report, "Calibration on hidden robots", markdown=True):
        print("Each cell: true → fitted [95 % interval]; three recordings fitted, one held out per robot.\n")
        print("\n".join(lines))
        print(f"\ntotal {time.perf_counter() - started:.0f} s")
    return lines


if __name__ == "__main__":
    main()

# How well the calibration recovers robots it does not know: the figures docs/calibration.md quotes.
"""Fit three hidden robots from in-process excitation runs and print what the fit recovers.

    python train/calibration_check.py [--out DIR]

Each hidden robot (``HIDDEN_ROBOTS`` in :mod:`xgo_gym.calibration.hidden_robots`, written as ``xgo-gym serve --set`` takes them) is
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

from xgo_gym.calibration.fitting import DEFAULT_FIT
from xgo_gym.calibration.hidden_robots import HIDDEN_ROBOTS, fit_hidden, table_row
from xgo_gym.measurements import add_report_argument, recorded_output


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

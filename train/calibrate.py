# Fit the virtual Rider to a robot's excitation recordings (system identification).
"""Fit the virtual Rider's physical parameters to excitation recordings of one robot.

    python train/calibrate.py recordings/excite/episode_00{0,1,2}.npz --holdout recordings/excite/episode_003.npz --out fit.json

Each recording's set-points are replayed through the whole virtual Rider (board and physics) and
the parameters (default: payload mass, CoM offset, motor strength, gain scale, latency, servo
delay, friction; ``--parameters`` names others from the task files' ``[randomization]``) are fitted
by bounded least squares on the normalized residuals of pitch, pitch rate, wheel speed, odometer
and yaw rate, low-passed at 5 Hz (``xgo_gym/calibration/fitting.py`` says how, and why). Writes
``fit.json`` (values, 95 % intervals, RMSE before and after per recording and signal), a markdown
report and a PNG per recording next to it. A parameter whose interval is wider than its tolerance
(``xgo_gym/calibration/fitting.py``: ``TOLERANCES``) is reported "not identified", with the
parameter it trades against, instead of a value. A fit that does not converge is written, marked so,
and the exit status is 3. Use the fit with ``gym.make(..., calibration="fit.json")``,
``train/train.py --calibration fit.json`` or ``xgo-gym serve --calibration fit.json``.

    python train/calibrate.py --frf models/measured_frf.json --out fit.json

fits to a measured frequency response instead (``xgo_gym/calibration/frequency_response.py``:
the virtual Rider probed as the real robot was; default parameters: motor strength, drive lag,
IMU delay), and prints the probed response before and after against it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from xgo_gym.calibration.fitting import (
    DEFAULT_FIT,
    FITTED_ON_STATISTICS,
    STRONG_CORRELATION,
    TOLERANCES,
    FitResult,
    fit,
)
from xgo_gym.calibration.frequency_response import FRF_FIT, fit_frequency_response, load_frequency_response
from xgo_gym.calibration.recordings import ExcitationRecording, load_excitation
from xgo_gym.calibration.replay import SIGNALS
from xgo_gym.errors import XgoError
from xgo_gym.sim.parameters import NOMINAL, PARAMETERS

#: Exit status of a fit that stopped before it converged.
NOT_CONVERGED = 3


def report(result: FitResult, recordings: list[ExcitationRecording], out: Path) -> Path:
    """``out``'s markdown report with a PNG per recording (recorded, nominal and fitted replays)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = [
        f"# Calibration: {out.name}",
        "",
        f"{'Converged' if result.converged else '**Did not converge**'} ({result.message}); "
        f"{result.evaluations} replays of each recording, {result.seconds:.0f} s.",
        "",
        "| parameter | unit | nominal | fitted | 95 % interval | tolerance |",
        "|---|---|---|---|---|---|",
    ]
    for name in result.names:
        lo, hi = result.intervals[name]
        fitted = f"{result.values[name]:.4g}" if result.identified(name) else result.verdict(name)
        lines.append(
            f"| `{name}` | {PARAMETERS[name].unit or '-'} | {NOMINAL[name]:.4g} | {fitted} | "
            f"[{lo:.4g}, {hi:.4g}] | ±{TOLERANCES.get(name, math.inf):.4g} |"
        )
    lines += ["", "Correlations of the estimates (|r| of 0.5 or more):", ""]
    strong = [
        f"`{a}` and `{b}`: r = {r:+.2f}"
        for i, a in enumerate(result.names)
        for b, r in result.correlations.get(a, {}).items()
        if result.names.index(b) > i and abs(r) >= STRONG_CORRELATION
    ]
    lines += [f"- {line}" for line in strong] or ["- none"]
    compared = (
        "the motion's statistics, each error over its spread over runs"
        if result.firmware in FITTED_ON_STATISTICS
        else "the low-passed signals"
    )
    lines += ["", f"Replay RMSE of {compared}, nominal model → fitted (held-out recordings marked):", ""]
    header = ["recording", *result.signals, "normalized"]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name, rmse in result.rmse.items():
        cells = [f"{name}{' (held out)' if name in result.holdout else ''}"]
        for signal in [*result.signals, "normalized"]:
            cells.append(f"{rmse['before'][signal]:.4g} → {rmse['after'][signal]:.4g}")
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    for recording in recordings:
        rec = recording.signals
        before, after = (result.simulated[recording.label][which] for which in ("before", "after"))
        fig, axes = plt.subplots(len(result.signals), 1, figsize=(8, 1.8 * len(result.signals)), sharex=True)
        axes = np.atleast_1d(axes)
        t = np.arange(len(recording.rows)) * 0.02
        for ax, signal in zip(axes, result.signals):
            ax.plot(t, rec[signal], label="recorded", linewidth=1.0)
            ax.plot(t, before[signal], label="nominal model", linewidth=0.8, linestyle=":")
            ax.plot(t, after[signal], label="fitted model", linewidth=0.8, linestyle="--")
            ax.set_ylabel(f"{signal}\n({SIGNALS[signal]})", fontsize=8)
        axes[0].legend(fontsize=7, ncol=3)
        axes[0].set_title(recording.path.name, fontsize=9)
        axes[-1].set_xlabel("time (s)")
        fig.tight_layout()
        png = out.with_name(f"{out.stem}_{recording.path.parent.name}_{recording.path.stem}.png")
        fig.savefig(png, dpi=100)
        plt.close(fig)
        lines.append(f"![{recording.path.name}]({png.name})")
    path = out.with_suffix(".md")
    path.write_text("\n".join(lines) + "\n")
    return path


def main(argv: list[str] | None = None) -> int:
    """Fit, write fit.json and the report; returns the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("recordings", nargs="*", help="excitation recordings (train/excite.py) of one robot")
    parser.add_argument("--frf", default=None, help="fit to this measured frequency response (JSON) instead")
    parser.add_argument("--holdout", action="append", default=[], help="a recording to check the fit on only")
    parser.add_argument("--out", default="fit.json", help="the fit file (report and plots beside it)")
    parser.add_argument(
        "--parameters", default=None, help="comma-separated names to fit (default: see above)"
    )
    parser.add_argument("--workers", type=int, default=None, help="replay processes (default: 2 cores)")
    parser.add_argument("--max-evaluations", type=int, default=40, help="per least-squares stage")
    args = parser.parse_args(argv)
    if args.frf is not None:
        if args.recordings or args.holdout:
            raise SystemExit("calibrate: --frf fits a frequency response alone, without recordings")
        return fit_to_frequency_response(args)
    if not args.recordings:
        raise SystemExit("calibrate: give excitation recordings (train/excite.py), or --frf FILE")
    try:
        fitted = [load_excitation(p) for p in args.recordings]
        held = [load_excitation(p) for p in args.holdout]
        names = _names(args.parameters, DEFAULT_FIT)
        bar = _progress_bar()
        result = fit(
            fitted, held, names, workers=args.workers, max_evaluations=args.max_evaluations, progress=bar
        )
        bar.close()
    except XgoError as exc:
        raise SystemExit(f"calibrate: {exc}") from None
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result.to_dict(fitted[0].profile.to_dict()), indent=1))
    markdown = report(result, fitted + held, out)
    for name in result.names:
        lo, hi = result.intervals[name]
        unit = PARAMETERS[name].unit
        if result.identified(name):
            print(
                f"{name:>22}: {result.values[name]:.4g} {unit} [{lo:.4g}, {hi:.4g}] (nominal {NOMINAL[name]:.4g})"
            )
        else:
            print(
                f"{name:>22}: {result.verdict(name)}: anything in [{lo:.4g}, {hi:.4g}] {unit} replays as well "
                f"(tolerance ±{TOLERANCES[name]:.4g}; nominal {NOMINAL[name]:.4g})"
            )
    for name, rmse in result.rmse.items():
        before, after = rmse["before"]["normalized"], rmse["after"]["normalized"]
        ratio = before / after if after > 0 else math.inf
        print(
            f"{name}{' (held out)' if name in result.holdout else ''}: normalized RMSE {before:.4f} -> {after:.4f} ({ratio:.1f}x)"
        )
    print(f"fit: {out} ({result.seconds:.0f} s), report: {markdown}")
    if not result.converged:
        print(
            f"the fit did NOT converge: {result.message}; the best values so far are in {out}",
            file=sys.stderr,
        )
        return NOT_CONVERGED
    return 0


def _names(text: str | None, default: tuple[str, ...]) -> list[str]:
    return list(default) if text is None else [n.strip() for n in text.split(",") if n.strip()]


def fit_to_frequency_response(args) -> int:
    """``--frf``: fit, write fit.json, print the result; returns the exit status."""
    try:
        measured = load_frequency_response(args.frf)
        bar = _progress_bar()
        result = fit_frequency_response(
            measured, _names(args.parameters, FRF_FIT), max_evaluations=args.max_evaluations, progress=bar
        )
        bar.close()
    except XgoError as exc:
        raise SystemExit(f"calibrate: {exc}") from None
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result.to_dict(), indent=1))
    for name in result.names:
        lo, hi = result.intervals[name]
        print(
            f"{name:>22}: {result.values[name]:.4g} {PARAMETERS[name].unit} [{lo:.4g}, {hi:.4g}] "
            f"(nominal {NOMINAL[name]:.4g})"
        )
    for label, worst in (("nominal", result.before), ("fitted", result.after)):
        print(
            f"{label}: worst magnitude error {worst['worst_magnitude_error']:.1%}, "
            f"worst phase difference {worst['worst_phase_difference_deg']:.1f} deg over {len(measured['freqs_hz'])} frequencies"
        )
    print(
        f"fit: {out} ({result.seconds:.0f} s); per frequency: python train/fidelity.py --only frf --calibration {out}"
    )
    if not result.converged:
        print(f"the fit did NOT converge: {result.message}", file=sys.stderr)
        return NOT_CONVERGED
    return 0


def _progress_bar():
    from tqdm import tqdm

    bar = tqdm(desc="replays", unit="set", leave=False)

    def update(evaluations: int, rmse: float) -> None:  # rmse of the weighted residuals
        bar.n = evaluations
        bar.set_postfix(residual=f"{rmse:.4f}", refresh=True)

    update.close = bar.close
    return update


if __name__ == "__main__":
    raise SystemExit(main())

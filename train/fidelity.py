# Print the virtual Rider's fidelity figures (what docs/virtual-rider.md quotes), measured in simulated time.
"""The virtual Rider's fidelity figures, through the real client path, in simulated time.

    python train/fidelity.py [--only scenarios|frf|traces] [--bode FILE.png] [--calibration fit.json] [--frf FILE]

Standing still, a speed step, yaw-rate tracking, the height range, a push, every corner of the
protocol's set-point range at three heights (on the flat and on +-6 deg slopes with the task's
payload range), and the wheels after a fall. The tests hold each figure to at most twice this.

Then the frequency response against the real robot's measured one (``frf``): at each measured
frequency the pitch rate's and the wheel speed's response per unit of wheel command, simulated
as the real one was measured, the magnitude ratio and the phase difference, against the targets
(within 9 % and 9 degrees); ``--bode`` draws both. ``--calibration`` probes the robot a fit
(``train/calibrate.py``, with ``--frf`` or recordings) describes instead of the nominal one, and
``--frf`` compares with another measured response than the real robot's published one, and
``--firmware lqr`` probes a board running the emulation's LQR instead of the stock firmware
R-1.1.6 (a calibration's own firmware by default).

Then the real robot's trace (``traces``, ``models/real_robot_trace.csv``): its wheel commands
replayed open loop through the simulated plant from the logged state, over horizons of 18 ms to
0.5 s, the RMS error of the predicted pitch rate and wheel speed against the log, next to the
manufacturer's integrator-plus-13-ms model and to no change at all
(:mod:`xgo_gym.calibration.traces`). ``--calibration`` replays through the fitted robot.
"""

from __future__ import annotations

import argparse
import cmath
import math
import time
from pathlib import Path

from xgo_gym.calibration.fit_file import load_calibration
from xgo_gym.calibration.frequency_response import load_frequency_response
from xgo_gym.calibration.traces import INTEGRATOR_LATENCY, TRACE_PERIOD, load_trace, replay
from xgo_gym.errors import XgoError
from xgo_gym.evaluation import fidelity
from xgo_gym.evaluation.reports import plot_frequency_response
from xgo_gym.measurements import add_report_argument, recorded_output
from xgo_gym.sim import DEFAULT_FIRMWARE, FIRMWARES
from xgo_gym.sim.actuators import HUB_TORQUE_PER_UNIT


def main(argv: list[str] | None = None) -> dict:
    """Measure and print; returns the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--only", choices=("scenarios", "frf", "traces"), default=None, help="measure only these"
    )
    parser.add_argument("--bode", type=Path, default=None, help="draw the frequency responses to this PNG")
    parser.add_argument(
        "--calibration", default=None, help="probe the robot of this fit.json (frequency response)"
    )
    parser.add_argument("--frf", default=None, help="a measured frequency response to compare with (JSON)")
    parser.add_argument(
        "--firmware",
        choices=FIRMWARES,
        default=None,
        help=f"the board's firmware (default: the calibration's, else {DEFAULT_FIRMWARE})",
    )
    add_report_argument(parser)
    args = parser.parse_args(argv)
    try:
        calibration = load_calibration(args.calibration)
        measured = None if args.frf is None else load_frequency_response(args.frf)
    except XgoError as exc:
        raise SystemExit(f"fidelity: {exc}") from None
    with recorded_output(args.report, "Virtual Rider fidelity"):
        started = time.perf_counter()
        parameters = None if calibration is None else calibration.values
        if args.firmware is None:
            args.firmware = calibration.firmware if calibration is not None else DEFAULT_FIRMWARE
        figures = scenarios(args.firmware) if args.only in (None, "scenarios") else {}
        if args.only in (None, "frf"):
            figures["frequency_response"] = frequency_response(args.bode, parameters, measured, args.firmware)
        if args.only in (None, "traces"):
            figures["traces"] = trace_replay(parameters)
        print(
            f"({time.perf_counter() - started:.0f} s of wall time; simulated time, noise seed {fidelity.SEED})"
        )
        return figures


def scenarios(firmware: str = DEFAULT_FIRMWARE) -> dict:
    """The scenarios' figures on a board of ``firmware``, printed."""
    figures = {
        "standing 10 s": fidelity.standing(firmware=firmware),
        "speed step 0 -> 0.5 m/s": fidelity.speed_step(firmware=firmware),
        "yaw rate 90 deg/s": fidelity.yaw_tracking(firmware=firmware),
        "height lowest -> highest -> lowest": fidelity.height_span(firmware=firmware),
        "push 0.2 N s": fidelity.push(0.2, firmware=firmware),
        "knocked over (2 N s)": fidelity.wheels_after_a_fall(firmware=firmware),
    }
    for name, values in figures.items():
        print(f"{name}: " + ", ".join(f"{k} {v:.4g}" for k, v in values.items()))
    print("set-points at the protocol's limits, 4 s each (speed m/s, yaw rate rad/s: reached / tracked):")
    limits = {}
    for slope, payload in ((0.0, 0.0), (6.0, 0.0), (6.0, 0.15), (-6.0, 0.0), (-6.0, 0.15)):
        for height in fidelity.LIMIT_HEIGHTS:
            for speed, yaw_rate in fidelity.LIMIT_COMMANDS:
                r = fidelity.command_at_the_limits(speed, yaw_rate, height, slope, payload, firmware)
                limits[(slope, payload, height, speed, yaw_rate)] = r
                if height == 0.090 or r["fell"]:
                    print(
                        f"  slope {slope:+.0f} deg, payload {payload:.2f} kg, height {height:.3f} m, command "
                        f"{speed:+.2f} {yaw_rate:+.2f}: {'FELL' if r['fell'] else 'no fall'}, "
                        f"{r['speed']:+.3f} / {r['tracked_speed']:+.3f}, {r['yaw_rate']:+.3f} / {r['tracked_yaw_rate']:+.3f}"
                    )
    falls = sum(r["fell"] for r in limits.values())
    worst = max(abs(r["speed"] - r["tracked_speed"]) for r in limits.values() if not r["fell"])
    print(
        f"  {len(limits)} runs, {falls:.0f} falls; largest speed gap to the tracked set-point {worst:.3f} m/s"
    )
    figures["limits"] = limits
    return figures


def frequency_response(
    bode: Path | None, parameters=None, measured=None, firmware: str = "lqr"
) -> list[dict]:
    """The frequency-response table of the robot ``parameters`` describe (nominal: ``None``)
    against ``measured`` (the real robot's: ``None``), printed (and drawn to ``bode``)."""
    rows = fidelity.frequency_response_table(parameters=parameters, measured=measured, firmware=firmware)
    robot = "nominal" if not parameters else ", ".join(f"{n} {v:.4g}" for n, v in parameters.items())
    robot += " (stock firmware)" if firmware == "stock" else ""
    print(
        f"\nfrequency response per unit of wheel command (probe {fidelity.FRF_PROBE_UNITS:g} units, "
        f"{HUB_TORQUE_PER_UNIT:g} N m each) of the {robot} robot, against "
        f"{'the real robot' + chr(39) + 's measured one' if measured is None else 'the measured one given'}; targets: "
        f"magnitude within {fidelity.FRF_MAGNITUDE_TOLERANCE:.0%}, phase within {fidelity.FRF_PHASE_TOLERANCE_DEG:g} deg"
    )
    print(
        "f (Hz) | pitch rate: measured, simulated (x1e-3 rad/s, deg) ratio dphase | wheel: measured, simulated ratio dphase | met"
    )
    for row in rows:
        cells = [f"{row['hz']:6.2f}"]
        for output in ("rate", "wheel"):
            r = row[output]
            cells.append(
                f"{_phasor(r['measured'])}, {_phasor(r['simulated'])}  {r['magnitude_ratio']:.2f} "
                f"{r['phase_difference_deg']:+6.1f}"
            )
        cells.append(("yes" if row["met"] else "no") + ("" if row["upright"] else " (fell)"))
        print(" | ".join(cells))
    print(f"{sum(row['met'] for row in rows)} of {len(rows)} frequencies meet both targets")
    if bode is not None:
        print(f"bode plot: {plot_frequency_response(rows, bode)}")
    return rows


def trace_replay(parameters=None) -> dict:
    """The real trace's open-loop replay (see the module's docstring), printed."""
    trace = load_trace()
    results = replay(trace, parameters=parameters)
    robot = "nominal" if not parameters else "fitted"
    print(
        f"\nthe real robot's trace ({len(trace)} samples of {TRACE_PERIOD * 1e3:.0f} ms) replayed open "
        f"loop through the {robot} simulated plant: RMS prediction error, rad/s (a window starts at "
        f"every sample; integrator: the manufacturer's model, {INTEGRATOR_LATENCY * 1e3:.0f} ms late; "
        "hold: no change)"
    )
    print("horizon | windows | pitch rate: simulation, integrator, hold (logged RMS) | wheel speed: the same")
    for horizon, row in results.items():
        cells = [f"{horizon * 1e3:5.0f} ms", f"{row['windows']:3d}"]
        for output in ("rate", "wheel"):
            r = row[output]
            cells.append(f"{r['simulation']:.3f}, {r['integrator']:.3f}, {r['hold']:.3f} ({r['logged']:.3f})")
        print(" | ".join(cells))
    return results


def _phasor(value: complex) -> str:
    return f"{abs(value) * 1e3:.2f} {math.degrees(cmath.phase(value)):+.1f}"


if __name__ == "__main__":
    main()

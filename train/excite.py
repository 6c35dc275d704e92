# Record the calibration's excitation sequence on a robot (real, or served by xgo-gym serve).
"""Drive a Rider through the fixed excitation sequence and record it for train/calibrate.py.

    python train/excite.py --port /dev/ttyAMA0 --out recordings/excite [--robot-profile robot.json] [--plan plan.json]

The sequence (20 s; speed <= 0.3 m/s, yaw rate <= 1 rad/s; the table is in
``xgo_gym/calibration/excitation.py``) runs with the hardware evaluation's safety: a preflight
(firmware, battery, balancing), the operator's confirmation unless ``--yes``, a watchdog that
sends neutral set-points when the loop stalls, and neutral set-points on every exit. Each run
is one ``episode_NNN.npz`` + ``.json`` in ``--out`` (the hardware evaluation's recording format),
with the robot profile; run it three or four times for a fit and a held-out check. ``--plan``
runs a plan ``train/design_excitation.py`` designed instead (checked against the same caps), and
prints the 95 % half-widths it expects before anything moves.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from xgo_gym.calibration.design import load_plan
from xgo_gym.calibration.excitation import run_excitation
from xgo_gym.cli import baud_argument, preflight_arguments, rerun_arguments
from xgo_gym.errors import XgoError
from xgo_gym.hardware import stop_on_signals
from xgo_gym.link.base import DEFAULT_BAUDRATE
from xgo_gym.protocol.profile import resolve_profile
from xgo_gym.rider import FEEDBACK_PERIOD, FEEDBACK_SOURCES, Rider


def ask(question: str) -> bool:
    """The operator's yes, on standard input."""
    return input(f"{question} [yes/no] ").strip().lower() in ("y", "yes")


def main(argv: list[str] | None = None) -> int:
    """Record one excitation run; returns the exit status (0, 1 not confirmed, 130 interrupted)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--port", required=True, help="serial device or pyserial URL")
    parser.add_argument("--out", default="recordings/excite", help="recordings folder")
    parser.add_argument("--baud", type=baud_argument, default=DEFAULT_BAUDRATE, help="line speed")
    parser.add_argument(
        "--robot-profile", default=None, help="the robot's profile (xgo-gym probe); default shipped"
    )
    parser.add_argument("--feedback", default="auto", choices=FEEDBACK_SOURCES, help="feedback source")
    parser.add_argument("--yes", action="store_true", help="do not ask the operator to confirm")
    parser.add_argument(
        "--plan", default=None, help="a designed excitation plan (train/design_excitation.py)"
    )
    preflight_arguments(parser)
    parser.add_argument(
        "--watchdog",
        type=float,
        default=3 * FEEDBACK_PERIOD,
        help="neutral set-points after this loop stall, s",
    )
    rerun_arguments(parser)
    args = parser.parse_args(argv)
    stop_on_signals()
    telemetry = None
    try:
        if args.rerun or args.rerun_spawn:
            from xgo_gym.telemetry import Telemetry

            telemetry = Telemetry(args.rerun, spawn=args.rerun_spawn, application="xgo_gym excite")
        profile = resolve_profile(args.robot_profile)
        plan = None
        if args.plan is not None:
            plan = load_plan(args.plan)
            print(
                f"plan {args.plan}: {plan.seconds:g} s, {len(plan.segments)} segments, for a robot on the "
                f"{plan.firmware} firmware; 95 % half-widths it expects"
            )
            print("from one recording's sensor noise (the fixed sequence's in brackets):")
            for name, width in plan.expected.items():
                print(f"  {name}: ±{width:.3g} (±{plan.fixed_expected[name]:.3g})")
        with Rider.open(args.port, args.baud, profile=profile) as rider:
            path = run_excitation(
                rider,
                Path(args.out),
                feedback=args.feedback,
                min_battery=args.min_battery,
                firmware_prefix=args.firmware_prefix,
                watchdog=args.watchdog,
                confirm=None if args.yes else ask,
                metadata={"port": args.port},
                telemetry=telemetry,
                segments=None if plan is None else plan.segments,
            )
    except KeyboardInterrupt:
        print("interrupted: neutral set-points sent, the run so far is recorded")
        return 130
    except XgoError as exc:
        raise SystemExit(f"excite: {exc}") from None
    finally:
        if telemetry is not None:
            telemetry.close()
    if path is None:
        print("not confirmed: nothing was sent")
        return 1
    print(f"recording: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The ``xgo-gym`` command line (also ``python -m xgo_gym``)."""

from __future__ import annotations

import argparse
import math
import sys

from xgo_gym.link.base import DEFAULT_BAUDRATE
from xgo_gym.sim import FIRMWARES, SERVED_FIRMWARE


def rerun_arguments(parser) -> None:
    """``--rerun FILE.rrd`` and ``--rerun-spawn``: telemetry to a Rerun file or a live viewer."""
    parser.add_argument("--rerun", default=None, help="record telemetry to this Rerun file (.rrd)")
    parser.add_argument(
        "--rerun-spawn", action="store_true", help="show the telemetry in a live Rerun viewer"
    )


def preflight_arguments(parser) -> None:
    """``--min-battery`` and ``--firmware-prefix``: what :func:`~xgo_gym.hardware.preflight` checks
    before anything moves."""
    from xgo_gym.hardware import RIDER_FIRMWARE_PREFIX

    parser.add_argument("--min-battery", type=int, default=30, help="preflight battery threshold, %%")
    parser.add_argument(
        "--firmware-prefix",
        default=RIDER_FIRMWARE_PREFIX,
        help="preflight: how the firmware version must start (default %(default)r, a Rider's; '' accepts any)",
    )


def non_negative_seconds(text: str) -> float:
    """An argparse type: a finite number of seconds, 0 or more."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be a number of seconds, 0 or more, got {text!r}")
    return value


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``xgo-gym`` console script."""
    parser = argparse.ArgumentParser(prog="xgo-gym", description="XGO Rider tools")
    commands = parser.add_subparsers(dest="command", required=True)
    serve = commands.add_parser(
        "serve",
        help="serve the virtual Rider on a pseudo-terminal, in real time",
        description="Serve the virtual Rider on a pty. The first line printed is the device path; "
        "point any serial client at it (this project's Rider client, the vendor's xgolib, ...). "
        "Runs until SIGINT or SIGTERM.",
    )
    serve.add_argument("--scene", default="flat", choices=("flat", "slope", "rough"))
    serve.add_argument("--seed", type=int, default=0, help="seed of rough ground and sensor noise")
    serve.add_argument(
        "--baud", type=baud_argument, default=DEFAULT_BAUDRATE, help="pace output to this baud rate"
    )
    serve.add_argument("--viewer", action="store_true", help="open a MuJoCo viewer window")
    serve.add_argument(
        "--profile", default=None, help="robot profile JSON: serve a robot with this wire format"
    )
    serve.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a physical parameter of the served robot, named as in the task files' [randomization] "
        "(payload_mass=0.1, latency=0.03, motor_strength_scale=0.9, ...; repeatable)",
    )
    serve.add_argument(
        "--calibration", default=None, help="fit.json (train/calibrate.py): serve the fitted robot"
    )
    serve.add_argument(
        "--upright-wait",
        type=non_negative_seconds,
        default=0.0,
        metavar="SECONDS",
        help="power on as the stock firmware does: mode 253 (waiting for an upright start) this long",
    )
    serve.add_argument(
        "--firmware",
        default=None,
        choices=FIRMWARES,
        help="the emulated firmware: the emulation's LQR at a 4 ms tick, or the stock R-1.1.6 cascade at its own ~6 ms tick "
        f"(default: the calibration's, else {SERVED_FIRMWARE}: a served robot stands in for a real one)",
    )
    rerun_arguments(serve)
    probe = commands.add_parser(
        "probe",
        help="commission a robot: read everything, infer its profile (stream, signs, units)",
        description="Probe a Rider on a serial port. Without --move it only reads: firmware, battery, "
        "status, every readable register, read latency and the 0x08 stream. With --move it runs short "
        "capped motions (<= 0.15 m/s, <= 60 deg/s, <= 1.5 s each; neutral set-points on every exit) and "
        "infers the robot's profile: stream layout, set-point signs, IMU units, int16 attitude scale. "
        "Writes the profile (with evidence and a confidence per item) and prints a report.",
    )
    probe.add_argument("--port", required=True, help="serial device or pyserial URL")
    probe.add_argument(
        "--baud",
        type=baud_argument,
        default=None,
        help=f"line speed (default: {DEFAULT_BAUDRATE}, and if nothing answers, the common rates in turn)",
    )
    probe.add_argument("--out", default="robot.json", help="where to write the inferred profile")
    probe.add_argument("--move", action="store_true", help="run the capped motions and infer the profile")
    probe.add_argument("--yes", action="store_true", help="do not ask before moving the robot")
    probe.add_argument(
        "--profile", default=None, help="the profile to compare against and to start from (default: shipped)"
    )
    rerun_arguments(probe)
    args = parser.parse_args(argv)
    from xgo_gym.errors import XgoError

    try:
        if args.command == "serve":
            from xgo_gym.sim import require_simulation

            require_simulation("xgo-gym serve")
            from xgo_gym.server import serve as run_server
            from xgo_gym.sim.parameters import parse_assignments

            return run_server(
                args.scene,
                args.seed,
                args.baud,
                args.viewer,
                profile=args.profile,
                parameters=parse_assignments(args.set),
                calibration=args.calibration,
                rerun=args.rerun,
                rerun_spawn=args.rerun_spawn,
                upright_wait=args.upright_wait,
                firmware=args.firmware,
            )
        if args.command == "probe":
            from xgo_gym.probe import main as run_probe

            return run_probe(args)
    except XgoError as exc:
        print(f"xgo-gym {args.command}: {exc}", file=sys.stderr)
        return 1
    return 2


def baud_argument(text: str) -> int:
    """A positive integer baud rate (argparse type)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"baud rate must be an integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"baud rate must be positive, got {value}")
    return value


if __name__ == "__main__":
    sys.exit(main())

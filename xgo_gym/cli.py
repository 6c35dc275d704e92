"""The ``xgo-gym`` command line (also ``python -m xgo_gym``)."""

from __future__ import annotations

import argparse
import sys

from xgo_gym.link.base import DEFAULT_BAUDRATE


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
    serve.add_argument("--baud", type=int, default=DEFAULT_BAUDRATE, help="pace output to this baud rate")
    serve.add_argument("--viewer", action="store_true", help="open a MuJoCo viewer window")
    args = parser.parse_args(argv)
    if args.command == "serve":
        from xgo_gym.sim.server import serve as run_server

        return run_server(args.scene, args.seed, args.baud, args.viewer)
    return 2


if __name__ == "__main__":
    sys.exit(main())

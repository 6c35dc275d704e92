# Soak test of the protocol path under injected faults: a million frames, nothing lost that survived.
"""Push feedback frames through a faulty line into the parser and account for every one.

    python train/soak.py [--frames 1000000] [--drop 0.001] [--flip 0.001] [--duplicate 0.0005] [--burst 0.0002]
                         [--profile robot.json]

What it pushes, checks and reports: :mod:`xgo_gym.link.soak`.
"""

from __future__ import annotations

import argparse
import sys

from xgo_gym.link.faults import FaultProfile
from xgo_gym.link.soak import soak
from xgo_gym.measurements import add_report_argument, recorded_output


def main(argv: list[str] | None = None) -> int:
    """Run and print; exit status 1 if a check fails."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=1_000_000)
    parser.add_argument("--drop", type=float, default=0.001, help="per-byte drop probability")
    parser.add_argument("--flip", type=float, default=0.001, help="per-byte bit-flip probability")
    parser.add_argument("--duplicate", type=float, default=0.0005, help="per-byte duplication probability")
    parser.add_argument("--burst", type=float, default=0.0002, help="per-byte noise-burst probability")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--profile", default=None, help="robot profile JSON whose stream to soak (default: shipped)"
    )
    add_report_argument(parser)
    args = parser.parse_args(argv)
    with recorded_output(args.report, "Parser soak"):
        profile = FaultProfile(
            drop=args.drop, flip=args.flip, duplicate=args.duplicate, burst=args.burst, seed=args.seed
        )
        figures = soak(args.frames, profile, seed=args.seed, robot=args.profile)
        print(f"stream: {figures['stream']}")
        print(
            f"{figures['frames_sent']} frames ({figures['bytes_sent']} bytes) in {figures['seconds']:.1f} s "
            f"({figures['frames_per_second']:.0f} frames/s)"
        )
        print(f"injected: {figures['injected']}")
        print(
            f"untouched frames {figures['frames_untouched']}, recovered {figures['untouched_recovered']}; "
            f"touched but still valid {figures['touched_but_valid']}; accepted but not a sent frame (framing and checksum's blind spot) {figures['spurious_frames']}"
        )
        hit, through = figures["frames_hit"], figures["spurious_frames"]
        caught = figures["spurious_caught_by_plausibility"]
        harm = figures["spurious_accepted_harmful"]
        print(
            f"corrupted frames accepted by the framing and checksum: {through} of {hit} frames hit ({through / max(hit, 1):.2e}); "
            f"after the plausibility check: {through - caught} ({(through - caught) / max(hit, 1):.2e}), of which "
            f"{harm} ({harm / max(hit, 1):.2e}) further from the sent frame than a sensor's resolution; "
            f"sent frames it rejected: {figures['sent_frames_rejected_by_plausibility']}"
        )
        print(f"parser: {figures['parser']}, max pending {figures['max_pending_bytes']} bytes")
        print(
            f"memory: {figures['rss_after_first_tenth_mib']:.1f} MiB after the first tenth, "
            f"{figures['rss_at_end_mib']:.1f} MiB at the end"
        )
        for name, passed in figures["checks"].items():
            print(f"  {'PASS' if passed else 'FAIL'}  {name}")
        return 0 if figures["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())

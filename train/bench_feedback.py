# Benchmark: feedback packets per second over a real pty served at 115200 baud, streamed and polled.
"""How fast feedback arrives over a serial line: the 0x08 stream against polling the documented
registers, through the client, over a pseudo-terminal served by ``xgo-gym serve`` in real time
(output paced to 115200 baud, as on the robot's UART).

    python train/bench_feedback.py [--seconds 10] [--profile robot.json]

Prints, for each source, packets per second, the mean and largest interval between packets, the
reads and bytes on the line per packet. The aims, as shares of the robot's stream rate (its
profile's: 47 Hz for the stock robot, 50 for the documented stream): streamed >= 98 %, polled
>= 90 % (49 and 45 Hz at 50).
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import subprocess
import sys
import time

import numpy as np

from xgo_gym.measurements import add_report_argument, recorded_output
from xgo_gym.profiles import shipped_profile_path
from xgo_gym.protocol.feedback import DOCUMENTED_STREAM_RATE
from xgo_gym.protocol.profile import RobotProfile
from xgo_gym.rider import Rider

#: Each source's aim, a share of the profile's stream rate.
AIMS = {"stream": 0.98, "polled": 0.90}


@contextlib.contextmanager
def served(profile: str):
    """``xgo-gym serve --profile PROFILE`` in a subprocess; yields its device path."""
    process = subprocess.Popen(
        [sys.executable, "-m", "xgo_gym", "serve", "--profile", profile],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        yield process.stdout.readline().strip()
    finally:
        process.send_signal(signal.SIGINT)
        process.wait(timeout=10)
        process.stdout.close()


def measure(device: str, profile: str, source: str, seconds: float) -> dict[str, float]:
    """Packets per second of one feedback source over ``seconds`` of wall time."""
    with Rider.open(device, profile=profile) as rider:
        rider.start_feedback(source)
        rider.next_feedback(timeout=0.5)  # the first packet starts the clock
        reads, received = rider.counters.reads, rider.parser.counters.bytes_fed
        times = [time.monotonic()]
        missed = 0
        while times[-1] - times[0] < seconds:
            if rider.next_feedback(timeout=0.1) is None:
                missed += 1
            else:
                times.append(time.monotonic())
        rider.set_feedback(False)
        packets = len(times) - 1
        intervals = np.diff(times)
        return {
            "hz": packets / (times[-1] - times[0]),
            "mean_ms": float(intervals.mean() * 1e3),
            "max_ms": float(intervals.max() * 1e3),
            "missed": missed,
            "reads_per_packet": (rider.counters.reads - reads) / packets,
            "bytes_in_per_packet": (rider.parser.counters.bytes_fed - received) / packets,
        }


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    """Measure both sources; print and return the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="wall seconds per source")
    parser.add_argument("--profile", default=str(shipped_profile_path()), help="the served robot's profile")
    add_report_argument(parser)
    args = parser.parse_args(argv)
    layout = RobotProfile.load(args.profile).stream
    rate = layout.rate_hz if layout is not None else DOCUMENTED_STREAM_RATE
    with recorded_output(args.report, "Feedback rates over a pty"):
        results = {}
        with served(args.profile) as device:
            for source in ("stream", "polled"):
                results[source] = figures = measure(device, args.profile, source, args.seconds)
                aim = AIMS[source] * rate
                verdict = "meets" if figures["hz"] >= aim else "MISSES"
                print(
                    f"{source:6s}: {figures['hz']:5.1f} packets/s ({verdict} the aim of {aim:.1f}, "
                    f"{AIMS[source]:.0%} of the stream's {rate:g}), "
                    f"interval mean {figures['mean_ms']:.1f} ms, max {figures['max_ms']:.1f} ms, "
                    f"{figures['reads_per_packet']:.1f} reads and {figures['bytes_in_per_packet']:.0f} bytes in "
                    f"per packet, {figures['missed']} timeouts"
                )
        return results


if __name__ == "__main__":
    main()

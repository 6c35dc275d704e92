# Design an excitation plan for the calibration: the motions that tell the fitted parameters apart.
"""Extend the fixed excitation sequence with motions chosen for the information they give about
the fitted parameters (Bayesian optimal design over robots drawn from the task's randomization,
for the parameter nearest to not being identified; the method is in
``xgo_gym/calibration/design.py``), print the 95 % half-widths the plan should reach next to the
fixed sequence's, and write the plan for ``train/excite.py --plan``.

    python train/design_excitation.py --out plan.json [--seconds 10] [--robot-profile stock] [--robots 3] [--firmware stock]

``--firmware stock`` designs for a robot on the stock firmware, whose fit compares statistics of
its motion (each candidate is then an ensemble of noisy replays, and the design takes minutes).

Every motion is within the excitation's caps (speed <= 0.3 m/s, yaw rate <= 1 rad/s, heights
0.066-0.114 m) and starts from a held stand; the robot is never moved here (the design runs
on the virtual Rider).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from xgo_gym.calibration.design import design
from xgo_gym.calibration.fitting import DEFAULT_FIT, TOLERANCES, check_names
from xgo_gym.calibration.hidden_robots import fit_ranges
from xgo_gym.calibration.replay import CALIBRATION_FIRMWARE
from xgo_gym.envs.tasks import load_task
from xgo_gym.errors import XgoError
from xgo_gym.protocol.profile import named_profile
from xgo_gym.sim import FIRMWARES


def design_robots(names, count: int, seed: int) -> list[dict[str, float]]:
    """The nominal robot and ``count - 1`` drawn over the balance task's randomization ranges."""
    ranges = fit_ranges(load_task("rider_balance_v1").randomization.as_dict(), names)
    rng = np.random.default_rng(seed)
    return [{}] + [{n: float(rng.uniform(*ranges[n])) for n in names} for _ in range(count - 1)]


def main(argv: list[str] | None = None):
    """Design and write the plan; returns it."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", required=True, help="the plan file to write (JSON)")
    parser.add_argument(
        "--seconds",
        type=float,
        default=10.0,
        help="how long the designed motions after the fixed sequence take, s",
    )
    parser.add_argument(
        "--robot-profile",
        default="stock",
        help="what the robot streams: stock (default), rich, or a profile file",
    )
    parser.add_argument("--parameters", nargs="+", default=list(DEFAULT_FIT), help="the parameters to fit")
    parser.add_argument("--robots", type=int, default=3, help="design robots: the nominal one and drawn ones")
    parser.add_argument("--seed", type=int, default=0, help="seed of the drawn design robots")
    parser.add_argument(
        "--firmware",
        default=CALIBRATION_FIRMWARE,
        choices=FIRMWARES,
        help=f"the firmware the robot runs (default {CALIBRATION_FIRMWARE})",
    )
    args = parser.parse_args(argv)
    if not 3.0 <= args.seconds <= 100.0 or args.robots < 1:
        raise SystemExit("design_excitation: --seconds takes 3 to 100, --robots 1 or more")
    try:
        names = check_names(args.parameters)
        profile = named_profile(args.robot_profile)
        robots = design_robots(names, args.robots, args.seed)
        from tqdm import tqdm

        with tqdm(total=1, desc="candidate motions", unit="replay set", file=sys.stderr) as bar:

            def progress(done: int, total: int) -> None:
                bar.total = total
                bar.update(done - bar.n)

            plan = design(
                profile,
                names,
                robots,
                args.seconds,
                progress,
                profile_label=args.robot_profile,
                firmware=args.firmware,
            )
    except XgoError as exc:
        raise SystemExit(f"design_excitation: {exc}") from None
    print(
        f"plan of {plan.seconds:g} s for the {args.robot_profile} robot on the {plan.firmware} firmware, "
        f"designed over {len(robots)} robot(s):"
    )
    for segment in plan.segments:
        print(f"  {segment.seconds:4.1f} s  {segment.name}")
    print("\n95 % half-width expected from one recording's sensor noise (a lower bound: a fit's residual")
    print("also holds what the model misses), nominal robot:\n")
    print("| parameter | tolerance | fixed sequence | designed plan | plan / fixed |")
    print("|---|---|---|---|---|")
    for name in names:
        fixed, designed = plan.fixed_expected[name], plan.expected[name]
        print(
            f"| `{name}` | ±{TOLERANCES.get(name, float('inf')):.3g} | ±{fixed:.3g} | ±{designed:.3g} | "
            f"{designed / fixed:.2f} |"
        )
    print(f"\nwritten: {plan.save(args.out)}")
    return plan


if __name__ == "__main__":
    main()

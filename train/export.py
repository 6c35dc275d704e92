# Export a trained run's policy for the robot: one JSON file, run by xgo_gym.deploy with numpy only.
"""Export a run's policy as plain data (weights, activation, normalization, action bounds).

    python train/export.py runs/RiderBalance-v1__ppo__1__... [--out policy.json]

The exported policy is checked against SB3's own deterministic ``predict`` on observations from
the environment; the largest difference is printed, and the export fails if it exceeds 1e-4.
Load the file on the robot with ``xgo_gym.deploy.ExportedPolicy.load``: no SB3, no torch, no pickle.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from xgo_gym.errors import RunFolderError
from xgo_gym.runs import EXPORT_TOLERANCE, export_difference, export_run


def main(argv: list[str] | None = None) -> Path:
    """Export and verify; returns the written file."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", help="a run folder made by train/train.py")
    parser.add_argument("--out", default=None, help="output file (default: <run>/policy.json)")
    args = parser.parse_args(argv)
    run_dir = Path(args.run)
    try:
        policy, model, norm = export_run(run_dir)
    except RunFolderError as exc:
        raise SystemExit(str(exc)) from None
    difference = export_difference(policy, model, norm, policy.metadata["env_id"])
    if difference > EXPORT_TOLERANCE:
        raise SystemExit(f"exported policy differs from SB3's by {difference:.2e} (> {EXPORT_TOLERANCE:g})")
    out = Path(args.out) if args.out else run_dir / "policy.json"
    policy.save(out)
    print(
        f"wrote {out} ({out.stat().st_size} bytes); largest difference from SB3's predict: {difference:.2e}"
    )
    return out


if __name__ == "__main__":
    sys.exit(0 if main() else 1)

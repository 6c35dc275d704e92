# Benchmark report: env throughput, PPO training speed, a run's learning curve and evaluation table.
"""Write a markdown benchmark report with plots.

    python train/run_report.py --run runs/RiderBalance-v1__ppo__1__... [--out benchmark]

Measured in this run, on this machine: env steps per second for every registered id against the
physics-only bound and Hopper-v5 (``bench_env.py``'s method), and PPO training frames per second
on a short fresh run. Read from the given run folders: the learning curve (``tb/progress.csv``,
``evaluations.npz``) and the evaluation table (``eval/results.json``, written by evaluate.py).
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

from xgo_gym.benchmarks import env_throughput, ppo_frames_per_second, throughput_table
from xgo_gym.measurements import measurement_header
from xgo_gym.training import load_hyperparams

HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"


def learning_curve(run: Path, out: Path) -> Path | None:
    """Training episode return and evaluation return against steps, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    progress = run / "tb" / "progress.csv"
    if not progress.exists():
        return None
    rows = [r for r in csv.DictReader(progress.open()) if r.get("rollout/ep_rew_mean")]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(
        [float(r["time/total_timesteps"]) for r in rows],
        [float(r["rollout/ep_rew_mean"]) for r in rows],
        label="training episodes (with exploration)",
    )
    evaluations = run / "evaluations.npz"
    if evaluations.exists():
        data = np.load(evaluations)
        ax.errorbar(
            data["timesteps"],
            data["results"].mean(axis=1),
            yerr=data["results"].std(axis=1),
            fmt="o-",
            label="evaluation (deterministic)",
            capsize=2,
        )
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode return")
    ax.set_title(run.name, fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = out / f"learning_curve_{run.name}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> Path:
    """Measure, collect and write ``report.md``; returns its path."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", action="append", default=[], help="a trained run folder (repeatable)")
    parser.add_argument("--out", default="benchmark", help="output folder")
    parser.add_argument("--steps", type=int, default=250, help="env steps per throughput trial")
    parser.add_argument("--trials", type=int, default=7)
    parser.add_argument("--ppo-timesteps", type=int, default=20_480, help="steps of the PPO speed run")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)

    throughput = env_throughput(args.steps, args.trials)
    env_id = "XGO/RiderBalance-v1"
    fps = ppo_frames_per_second(
        env_id, args.ppo_timesteps, load_hyperparams(HYPERPARAMS_DIR / "ppo.yml", env_id)
    )
    lines = [
        measurement_header(
            "xgo_gym benchmark", argv=None if argv is None else ["train/run_report.py", *argv]
        ),
        "## Environment throughput (one step = 20 ms simulated)",
        "",
        throughput_table(throughput),
        "",
        f"PPO training speed (XGO/RiderBalance-v1, hyperparams/ppo.yml, {args.ppo_timesteps} steps): "
        f"**{fps:.0f} frames/s**.",
    ]
    for run in map(Path, args.run):
        lines += ["", f"## Run {run.name}", ""]
        curve = learning_curve(run, out)
        if curve is not None:
            lines.append(f"![learning curve]({curve.name})")
        results = run / "eval" / "report.md"
        if results.exists():
            lines += ["", results.read_text().strip()]
            for png in ("metrics.png", "trajectory_slopes.png"):
                if (run / "eval" / png).exists():
                    (out / f"{run.name}_{png}").write_bytes((run / "eval" / png).read_bytes())
                    lines.append(f"\n![{png}]({run.name}_{png})")
        config = run / "config.json"
        if config.exists():
            data = json.loads(config.read_text())
            lines.append(
                f"\nTrained {data['total_timesteps']} steps of {data['args']['algo']} on {data['args']['env_id']}."
            )
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"\nreport: {report}")
    return report


if __name__ == "__main__":
    main()

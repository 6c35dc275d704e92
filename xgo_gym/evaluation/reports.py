"""Reports of the evaluation suite: the markdown table, ``results.json`` and PNG plots."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from xgo_gym.evaluation.suite import METRICS, PERIOD


def markdown_table(results: dict) -> str:
    """One row per family and metric, one column per policy: mean [95 % interval]."""
    families = list(results["summary"])
    names = list(results["summary"][families[0]])
    lines = [
        f"Suite {results['suite']} on {results['env_id']}: {results['episodes']} episodes of "
        f"{results['steps']} steps (20 ms) per family, seeds {results['seed']}..{results['seed'] + results['episodes'] - 1}.",
        "",
        "| family | metric | " + " | ".join(names) + " |",
        "|---|---|" + "---|" * len(names),
    ]
    for family in families:
        for metric in METRICS:
            cells = []
            for name in names:
                s = results["summary"][family][name][metric]
                cells.append("-" if s["n"] == 0 else f"{s['mean']:.3f} [{s['low']:.3f}, {s['high']:.3f}]")
            if all(c == "-" for c in cells):
                continue
            lines.append(f"| {family} | {metric} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(results: dict, out: Path) -> list[Path]:
    """Bar charts of each metric with intervals, and one example trajectory; returns the files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    families = list(results["summary"])
    names = list(results["summary"][families[0]])
    shown = [m for m in METRICS if any(results["summary"][f][n][m]["n"] for f in families for n in names)]
    fig, axes = plt.subplots(1, len(shown), figsize=(3.2 * len(shown), 3.4), squeeze=False)
    width = 0.8 / len(names)
    for ax, metric in zip(axes[0], shown):
        for k, name in enumerate(names):
            s = [results["summary"][f][name][metric] for f in families]
            means = np.array([v["mean"] for v in s])
            err = np.array([[v["mean"] - v["low"], v["high"] - v["mean"]] for v in s]).T
            ax.bar(
                np.arange(len(families)) + k * width,
                means,
                width,
                yerr=np.nan_to_num(err),
                capsize=2,
                label=name,
            )
        ax.set_xticks(
            np.arange(len(families)) + width * (len(names) - 1) / 2, families, rotation=45, ha="right"
        )
        ax.set_title(metric, fontsize=9)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(names), fontsize=8)
    fig.suptitle(f"{results['env_id']} - suite {results['suite']} (95 % intervals)", fontsize=10)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    bars = out / "metrics.png"
    fig.savefig(bars, dpi=110)
    plt.close(fig)

    family = "slopes" if "slopes" in families else families[0]
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True)
    for name in names:
        episode = results["episodes_detail"][family][name][0]
        t = np.arange(len(episode.series["pitch"])) * PERIOD
        top.plot(t, np.degrees(episode.series["pitch"]), label=name)
        bottom.plot(t, episode.series["odometer"], label=name)
    top.set_ylabel("pitch (deg)")
    bottom.set_ylabel("odometer (m)")
    bottom.set_xlabel("time (s)")
    top.legend(fontsize=8)
    top.set_title(f"{family}, episode seed {results['seed']}", fontsize=10)
    fig.tight_layout()
    trajectory = out / f"trajectory_{family}.png"
    fig.savefig(trajectory, dpi=110)
    plt.close(fig)
    return [bars, trajectory]


def write_outputs(results: dict, out: Path) -> str:
    """report.md, results.json and the plots; returns the markdown."""
    out.mkdir(parents=True, exist_ok=True)
    table = markdown_table(results)
    (out / "report.md").write_text(table + "\n")
    serializable = {k: v for k, v in results.items() if k != "episodes_detail"}
    serializable["episodes"] = {
        family: {name: [{"seed": e.seed, **e.metrics} for e in runs] for name, runs in by_policy.items()}
        for family, by_policy in results["episodes_detail"].items()
    }
    (out / "results.json").write_text(json.dumps(serializable, indent=1))
    plot(results, out)
    return table

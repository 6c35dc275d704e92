"""Reports of the evaluation suite: the markdown table, ``results.json`` and PNG plots."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from xgo_gym.evaluation.statistics import PROPORTIONS
from xgo_gym.evaluation.suite import METRICS
from xgo_gym.evaluation.verdicts import paired_metric


def summarized_metrics(results: dict) -> list[str]:
    """The metrics the results summarize (a task's own: :func:`~.suite.metrics_of`), in suite order."""
    first = next(iter(results["summary"].values()))
    return [m for m in METRICS if m in next(iter(first.values()))]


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
        for metric in summarized_metrics(results):
            cells = []
            for name in names:
                s = results["summary"][family][name][metric]
                cells.append("-" if s["n"] == 0 else f"{s['mean']:.3f} [{s['low']:.3f}, {s['high']:.3f}]")
            if all(c == "-" for c in cells):
                continue
            lines.append(f"| {family} | {metric} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def paired_table(results: dict, reference: str = "reference") -> str:
    """Each other policy minus ``reference`` on the same episodes (seeds): the mean difference of
    every metric that is not a rate, with its 95 % interval and the number of pairs; empty if
    there is no other policy or no metric has two pairs."""
    detail = results["episodes_detail"]
    families = list(detail)
    others = [name for name in detail[families[0]] if name != reference]
    if reference not in detail[families[0]] or not others:
        return ""
    lines = [
        f"Paired on the same episodes ({', '.join(others)} minus {reference}; n: pairs where both are defined):",
        "",
        "| family | metric | " + " | ".join(others) + " |",
        "|---|---|" + "---|" * len(others),
    ]
    for family in families:
        for metric in summarized_metrics(results):
            if metric in PROPORTIONS:
                continue
            cells = []
            for name in others:
                d = paired_metric(results, family, metric, name, reference)
                cells.append(
                    "-"
                    if d["n"] < 2
                    else f"{d['mean']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}] (n {d['n']})"
                )
            if all(c == "-" for c in cells):
                continue
            lines.append(f"| {family} | {metric} | " + " | ".join(cells) + " |")
    return "\n".join(lines) if len(lines) > 4 else ""  # no metric with two pairs: no table


def plot(results: dict, out: Path) -> list[Path]:
    """Bar charts of each metric with intervals, and one example trajectory; returns the files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    families = list(results["summary"])
    names = list(results["summary"][families[0]])
    shown = [
        m
        for m in summarized_metrics(results)
        if any(results["summary"][f][n][m]["n"] for f in families for n in names)
    ]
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
        t = np.arange(len(episode.series["pitch"])) * episode.period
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
    if results["episodes_detail"][family][names[0]][0].course is not None:
        return [bars, trajectory, plot_courses(results, out)]
    return [bars, trajectory]


def plot_courses(results: dict, out: Path, per_family: int = 3, filename: str = "courses.png") -> Path:
    """A waypoint task's first ``per_family`` courses of each family, each policy's path on them
    (odometry frame, as the robot dead-reckoned it); ``out / filename``."""
    import matplotlib.pyplot as plt

    detail = results["episodes_detail"]
    families = list(detail)
    names = list(detail[families[0]])
    fig, axes = plt.subplots(
        len(families), per_family, figsize=(3.2 * per_family, 3.2 * len(families)), squeeze=False
    )
    for row, family in zip(axes, families):
        for k, ax in enumerate(row):
            reference = detail[family][names[0]]
            if k >= len(reference):
                ax.axis("off")
                continue
            course = np.vstack([[0.0, 0.0], reference[k].course])
            ax.plot(course[:, 0], course[:, 1], "k--", lw=0.8, marker="o", ms=4, label="course")
            for name in names:
                episode = detail[family][name][k]
                # Each axis names only the outcome: the policies' names (run folders, often long)
                # are the figure's one legend, where they fit.
                outcome = f"{episode.end_reason}, {len(episode.series['x']) * episode.period:.1f} s"
                ax.plot(episode.series["x"], episode.series["y"], lw=1.2, label=outcome)
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_title(f"{family}, seed {reference[k].seed}", fontsize=9)
            ax.legend(fontsize=6, loc="best")
    handles = axes[0][0].get_lines()
    fig.legend(handles, ["course", *names], loc="lower center", ncol=len(names) + 1, fontsize=8)
    fig.suptitle(
        f"{results['env_id']}: paths by dead reckoning (x forward, y left at the start, m)", fontsize=10
    )
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    path = out / filename
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_outputs(results: dict, out: Path) -> str:
    """report.md (the table, then the paired differences), results.json and the plots; returns the
    markdown."""
    out.mkdir(parents=True, exist_ok=True)
    table = markdown_table(results)
    paired = paired_table(results)
    if paired:
        table += "\n\n" + paired
    (out / "report.md").write_text(table + "\n")
    serializable = {k: v for k, v in results.items() if k != "episodes_detail"}
    serializable["episodes"] = {
        family: {name: [{"seed": e.seed, **e.metrics} for e in runs] for name, runs in by_policy.items()}
        for family, by_policy in results["episodes_detail"].items()
    }
    (out / "results.json").write_text(json.dumps(serializable, indent=1))
    plot(results, out)
    return table


def plot_frequency_response(rows: list[dict], path: Path) -> Path:
    """A Bode plot of :func:`~xgo_gym.evaluation.fidelity.frequency_response_table`'s rows: the
    pitch rate's and the wheel speed's magnitude and phase per unit of wheel command, measured on
    the real robot and simulated, against frequency."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hz = [row["hz"] for row in rows]
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for column, (output, title) in enumerate((("rate", "pitch rate"), ("wheel", "wheel speed"))):
        magnitude, phase = axes[0][column], axes[1][column]
        for key, style, label in (
            ("measured", "o-", "real robot (measured)"),
            ("simulated", "s--", "virtual Rider"),
        ):
            values = np.array([row[output][key] for row in rows])
            magnitude.loglog(hz, np.abs(values), style, label=label)
            phase.semilogx(hz, np.degrees(np.angle(values)), style, label=label)
        magnitude.set_title(f"{title} per unit of wheel command")
        magnitude.set_ylabel("rad/s per unit")
        phase.set_ylabel("phase (deg)")
        phase.set_xlabel("frequency (Hz)")
        magnitude.grid(True, which="both", alpha=0.3)
        phase.grid(True, which="both", alpha=0.3)
    axes[0][0].legend()
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path

# Sweep hyperparameters, reward weights and randomization ranges on Ray Tune, judged by the suite.
"""Run a sweep: Optuna proposes configurations, ASHA stops weak trials, the suite decides.

    python train/sweep.py train/sweeps/balance_pushes.yml                  # Ray in this process
    python train/sweep.py SWEEP.yml --address 10.0.0.1:6379               # join a cluster
    python train/sweep.py SWEEP.yml --out sweeps/balance_pushes --resume  # after an interruption

The sweep file's format is in ``xgo_gym/sweep_file.py``. Outputs in ``--out`` (default
``sweeps/<file name>``): ``tune/`` (Ray Tune's experiment, one folder per trial holding the
trial's task file and a run folder per seed with its evaluation report), ``trials.md`` and
``trials.json`` (every trial), ``best_hyperparams.yml`` (and ``best_task.toml`` if rewards or
randomization varied) for ``train/train.py``, and ``objective.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from xgo_gym.errors import XgoError
from xgo_gym.measurements import add_report_argument, recorded_output
from xgo_gym.sweeps import (
    UNFINISHED,
    best_row,
    load_sweep,
    plot_objective,
    run_sweep,
    trials_table,
    write_best,
)

HYPERPARAMS_DIR = Path(__file__).resolve().parent / "hyperparams"


def main(argv: list[str] | None = None) -> int:
    """Sweep and write the results; 0 if some trial finished, 1 if none did."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sweep", help="the sweep file (YAML)")
    parser.add_argument("--out", default=None, help="output folder (default: sweeps/<sweep file name>)")
    parser.add_argument(
        "--address",
        default=None,
        help="HOST:PORT of a Ray cluster to join (default: RAY_ADDRESS, else run here)",
    )
    parser.add_argument(
        "--resume", action="store_true", help="restore an interrupted sweep in --out and finish it"
    )
    parser.add_argument("--trials", type=int, default=None, help="override the file's number of trials")
    add_report_argument(parser)
    args = parser.parse_args(argv)
    if args.trials is not None and args.trials < 1:
        parser.error(f"--trials must be at least 1, got {args.trials}")

    try:
        spec = load_sweep(args.sweep, HYPERPARAMS_DIR)
        spec.trials = args.trials or spec.trials
        out = Path(args.out or Path("sweeps") / Path(args.sweep).stem)
        started = time.perf_counter()
        rows = run_sweep(spec, out, address=args.address, resume=args.resume)
    except XgoError as exc:
        raise SystemExit(f"sweep: {exc}") from None
    elapsed = time.perf_counter() - started

    table = trials_table(rows, spec)
    (out / "trials.md").write_text(table + "\n")
    (out / "trials.json").write_text(json.dumps(rows, indent=1, default=str))
    plot = plot_objective(rows, spec, out / "objective.png")
    best = best_row(rows, spec)
    with recorded_output(args.report, f"Sweep {Path(args.sweep).name}", markdown=True):
        print(table)
        finished = sum(r["status"] == "done" for r in rows)
        print(
            f"\n{len(rows)} trials ({finished} finished, {len(rows) - finished} stopped early or failed) in "
            f"{elapsed:.0f} s of wall time"
        )
        if any(r["status"] == UNFINISHED for r in rows) or len(rows) < spec.trials:
            print(f"\ninterrupted: finish it with python train/sweep.py {args.sweep} --out {out} --resume")
        if best is None:
            print("\nno trial finished: nothing to recommend")
        else:
            written = write_best(best, spec, out)
            print(f"\nbest: trial {best['trial']}, {spec.metric} on {spec.family} = {best['objective']:.4g}")
            print(f"\nwritten: {', '.join(str(p) for p in written)}, {out / 'trials.md'}, {plot}")
    return 0 if best is not None else 1


if __name__ == "__main__":
    sys.exit(main())

"""Smoke tests of the reference tuning and the benchmark table, at tiny budgets (as subprocesses:
no test imports a script)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def run(name: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "train" / name), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.mark.slow
def test_tune_controllers_tunes_and_compares_held_out(tmp_path):
    report = tmp_path / "tune.md"
    result = run("tune_controllers.py", "--trials", "3", "--episodes", "1", "--held-out", "2", "--workers", "1",
                 "--report", str(report), cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    text = report.read_text()
    assert "3 Optuna trials (TPE, seed 0) x 1 episodes of XGO/RiderBalance-v1" in text
    ranks = [line for line in text.splitlines() if line.startswith(("| 1 |", "| 2 |", "| 3 |", "| 4 |"))]
    assert len(ranks) == 3
    for row in ("| tuned |", "| task file |", "| neutral |", "| PD hold (1 /s, 0.3) |"):
        assert row in text
    assert "[reference]\nposition_kp = " in text


@pytest.mark.slow
def test_tuning_the_velocity_reference_counts_its_yaw_rate_too(tmp_path):
    report = tmp_path / "tune.md"
    result = run("tune_controllers.py", "--env-id", "XGO/RiderVelocity-v1", "--trials", "2", "--episodes", "1",
                 "--held-out", "2", "--workers", "1", "--report", str(report), cwd=tmp_path)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    text = report.read_text()
    # In units of the task's tracking rewards' sigmas (envs/rider_velocity_v1.toml): speed alone
    # let the tuning drop the yaw feed-forward.
    assert (
        "Objective: the mean speed_rmse / 0.15 plus yaw_rate_rmse / 0.4 on the training distribution" in text
    )
    assert "yaw_feedforward = " in text


def test_the_scripts_refuse_budgets_of_nothing(tmp_path):
    assert "--trials must be at least 1" in run("tune_controllers.py", "--trials", "0", cwd=tmp_path).stderr
    assert "--timesteps must be at least 1" in run("benchmark.py", "--timesteps", "0", cwd=tmp_path).stderr
    refused = run("benchmark.py", "--env-ids", "XGO/Nothing-v0", cwd=tmp_path)
    assert refused.returncode != 0 and "unknown id 'XGO/Nothing-v0'" in refused.stderr


@pytest.mark.slow
def test_the_benchmark_table_at_a_tiny_budget(tmp_path):
    runs, report = tmp_path / "runs", tmp_path / "results" / "benchmark.md"
    args = ("--algos", "ppo", "td3", "--env-ids", "XGO/RiderBalance-v1", "--seeds", "2", "--timesteps", "600",
            "--episodes", "1", "--runs-dir", str(runs), "--report", str(report), "--bootstrap", "200")  # fmt: skip
    result = run("benchmark.py", *args, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-3000:]
    text = report.read_text()
    assert "2 algorithms x 1 tasks x 2 seeds, 600 env steps each" in text
    assert "| XGO/RiderBalance-v1 |" in text
    for algo in ("ppo", "td3"):
        (row,) = [line for line in text.splitlines() if line.startswith(f"| {algo} | ")]
        assert (
            row.count("[") == 4
        )  # IQM, mean, optimality gap, P(better than reference): each with its interval
    for png in ("benchmark_aggregates.png", "benchmark_curves_steps.png", "benchmark_curves_time.png"):
        assert (report.parent / png).stat().st_size > 5000
        assert f"]({png})" in text
    data = json.loads((runs / "benchmark.json").read_text())
    assert len(data["runs"]) == 4 and set(data["scripted"]["XGO/RiderBalance-v1"]) == {"neutral", "reference"}
    # A second run finds the runs trained: it evaluates them again, trains nothing, scores the same.
    again = run("benchmark.py", *args, cwd=tmp_path)
    assert again.returncode == 0 and "trained 600 steps" not in again.stdout
    assert json.loads((runs / "benchmark.json").read_text())["scores"] == data["scores"]


def test_td3_takes_rl_zoo3_noise_keys_and_refuses_unknown_noise(tmp_path):
    from xgo_gym.errors import RunFolderError
    from xgo_gym.training import TrainSettings, load_hyperparams, train

    hyperparams = load_hyperparams(ROOT / "train" / "hyperparams" / "td3.yml", "XGO/RiderBalance-v1")
    assert hyperparams["noise_type"] == "normal" and hyperparams["noise_std"] > 0
    settings = TrainSettings(algo="td3", total_timesteps=64, runs_dir=str(tmp_path), vec_env="dummy",
                             progress_bar=False, eval_freq=10**9, checkpoint_freq=10**9)  # fmt: skip
    with pytest.raises(RunFolderError, match="noise_type must be one of normal, ornstein-uhlenbeck"):
        train(settings, {**hyperparams, "noise_type": "pink", "learning_starts": 10})
    settings.run_name = "noisy"  # the refused run's folder is there already, named by the second
    run_dir = train(settings, {**hyperparams, "learning_starts": 10, "n_timesteps": 64})
    assert (run_dir / "final_model.zip").exists()


def test_the_results_quote_the_benchmark_file():
    # The findings page states the aggregates the benchmark measured, as its file has them.
    table = (ROOT / "docs" / "results" / "benchmark.md").read_text()
    findings = (ROOT / "docs" / "results" / "README.md").read_text().replace("−", "-")
    rows = {
        line.split(" | ")[0].strip("| "): line.split(" | ")[1:]
        for line in table.splitlines()
        if line.startswith("| ppo |") or line.startswith("| sac |") or line.startswith("| td3 |")
    }
    for algo, name in (("ppo", "PPO"), ("sac", "SAC"), ("td3", "TD3")):
        iqm = rows[algo][0]
        assert f"{iqm} ({name})" in " ".join(findings.split()), (algo, iqm)
    gaps = [rows[a][2].split(" ")[0] for a in ("ppo", "sac", "td3")]
    assert f"the optimality gaps {gaps[0]}, {gaps[1]} and {gaps[2]}" in " ".join(findings.split())


def test_the_readme_says_how_often_the_main_jobs_verdict_held():
    import re

    readme = " ".join((ROOT / "README.md").read_text().split())
    said = re.search(r"for (\d) of (\d) seeds \(\[docs/results/main_job.md\]", readme)
    assert said, "the README says how often the main job's verdict holds"
    measured = (ROOT / "docs" / "results" / "main_job.md").read_text()
    assert f"The same verdict for {said[1]} of {said[2]} seeds." in measured

"""Sweeps on Ray Tune (embedded, interrupted and resumed, on a two-node loopback cluster), their bad
input, and rl-zoo3 running the project's hyperparameter files unchanged."""

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from test_serve import wait_until

from xgo_gym.sweeps import SweepError, check_address, load_sweep
from xgo_gym.training import load_hyperparams

ROOT = Path(__file__).resolve().parents[1]
HYPERPARAMS = ROOT / "train" / "hyperparams"

TINY_HYPERPARAMS = {
    "XGO/RiderBalance-v1": {
        "n_timesteps": 512,
        "policy": "MlpPolicy",
        "n_envs": 2,
        "normalize": True,
        "n_steps": 64,
        "batch_size": 64,
        "n_epochs": 2,
        "policy_kwargs": {"net_arch": [16, 16]},
    }
}


def tiny_sweep(folder: Path, **changes) -> Path:
    """A two-trial sweep of 512 steps per trial, evaluated on one short pushes episode."""
    (folder / "h.yml").write_text(yaml.safe_dump(TINY_HYPERPARAMS))
    sweep = {
        "env_id": "XGO/RiderBalance-v1",
        "algo": "ppo",
        "hyperparams": "h.yml",
        "total_timesteps": 512,
        "seeds": [1],
        "trials": 2,
        "max_concurrent": 2,
        "eval_freq": 256,
        "eval_episodes": 1,
        "objective": {"family": "pushes", "metric": "drift_m", "episodes": 1, "steps": 50},
        "search_space": {
            "hyperparams": {"learning_rate": {"loguniform": [1.0e-4, 1.0e-3]}},
            "rewards": {"drift": {"uniform": [2.0, 20.0]}},
            "randomization": {"push_impulse": {"choice": [[0.05, 0.25], [0.1, 0.35]]}},
        },
        "asha": {"grace_period": 256},
        **changes,
    }
    path = folder / "tiny.yml"
    path.write_text(yaml.safe_dump(sweep))
    return path


@pytest.fixture(autouse=True)
def trials_at_the_priority_of_the_tests_beside_them(monkeypatch):
    # Ray starts its workers at nice 15 (its worker_niceness) so that its own daemons keep
    # priority. Beside the other pytest worker's calibration fits, at nice 0, a trial then got a
    # few percent of a core: the two-node test took 263 s instead of 27 s, the resume test 207 s.
    monkeypatch.setenv("RAY_worker_niceness", "0")


def sweep_command(*args: str) -> list[str]:
    return [sys.executable, str(ROOT / "train" / "sweep.py"), *args]


@pytest.mark.slow
def test_a_sweep_on_the_embedded_runtime_resumes_where_it_stopped_and_writes_its_trials(tmp_path):
    """Two trials, interrupted half-way through the first and resumed: what a finished sweep writes
    (one test rather than two: a sweep costs half a minute of CI)."""
    sweep = tiny_sweep(tmp_path, total_timesteps=2048, max_concurrent=1)
    out = tmp_path / "out"
    process = subprocess.Popen(
        sweep_command(str(sweep), "--out", str(out)),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=tmp_path,
    )

    def half_way() -> bool:  # the first trial has checkpointed twice
        assert process.poll() is None, "the sweep ended before its first trial was half-way"
        return bool(list(out.glob("tune/*/checkpoint_000002")))

    # In CI the first trial shares the cores with the other worker's tests: 151 s for this whole
    # test on two workers; on three it missed a deadline of 120 s.
    wait_until(half_way, 300, "a checkpoint half-way through the first trial")
    process.send_signal(signal.SIGINT)
    stdout, _ = process.communicate(timeout=120)
    assert "interrupted: finish it with" in stdout and "--resume" in stdout

    result = subprocess.run(
        sweep_command(str(sweep), "--out", str(out), "--resume"),
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    rows = json.loads((out / "trials.json").read_text())
    assert len(rows) == 2 and all(r["status"] in ("done", "stopped by ASHA") for r in rows), rows
    # The trial that was interrupted continued its run from the run folder's last checkpoint.
    resumed = [
        r
        for r in rows
        if r["trial_folder"]
        and "resumed" in json.loads((Path(r["trial_folder"]) / "seed_1" / "config.json").read_text())
    ]
    assert len(resumed) == 1, rows
    assert "started Ray in this process" in result.stdout
    done = [r for r in rows if r["status"] == "done"]
    assert done, rows
    for row in done:
        # Each finished trial is a normal run folder per seed, trained on the trial's own task file.
        run = Path(row["trial_folder"]) / "seed_1"
        config = json.loads((run / "config.json").read_text())
        assert config["args"]["task"].endswith("task.toml") and config["args"]["torch_threads"] == 1
        assert (run / "final_model.zip").exists() and (run / "normalization.json").exists()
        assert "| pushes | drift_m |" in (run / "eval" / "report.md").read_text()
        task = (run / "task.toml").read_text()
        assert f"weight = {row['values']['rewards']['drift']!r}" in task
        report = json.loads((run / "eval" / "results.json").read_text())
        assert row["objective"] == pytest.approx(report["summary"]["pushes"]["seed_1"]["drift_m"]["mean"])
    # The best configuration is a hyperparameter file train.py (and rl-zoo3) read, and a task file.
    best = min(done, key=lambda r: r["objective"])
    entry = load_hyperparams(out / "best_hyperparams.yml", "XGO/RiderBalance-v1")
    assert entry["learning_rate"] == pytest.approx(best["values"]["hyperparams"]["learning_rate"])
    assert entry["n_steps"] == 64
    assert f"weight = {best['values']['rewards']['drift']!r}" in (out / "best_task.toml").read_text()
    table = (out / "trials.md").read_text().splitlines()
    assert table[0].startswith("| trial | status |") and len(table) == 4  # header, rule, two trials
    assert (out / "objective.png").stat().st_size > 5000


@pytest.mark.slow
def test_a_sweep_joins_a_two_node_cluster_and_trials_land_on_both(tmp_path):
    sweep = tiny_sweep(tmp_path)
    result = subprocess.run(
        [
            sys.executable,
            str(ROOT / "train" / "local_cluster_sweep.py"),
            str(sweep),
            "--out",
            str(tmp_path / "out"),
        ],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    assert "joined the Ray cluster at 127.0.0.1:" in result.stdout
    assert "2 trials on 2 nodes" in result.stdout, result.stdout[-2000:]
    nodes = {r["node_id"] for r in json.loads((tmp_path / "out" / "trials.json").read_text())}
    assert len(nodes) == 2 and "" not in nodes


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"trails": 3}, "trails is not a sweep key; known: env_id"),
        (
            {"objective": {"family": "pushes", "metric": "drift"}},
            "objective.metric 'drift' is not a suite metric; known: fell",
        ),
        (
            {"objective": {"family": "windy", "metric": "drift_m"}},
            "objective.family 'windy' is not a scenario family",
        ),
        (
            {"objective": {"family": "pushes", "metric": "drift_m", "mode": "lowest"}},
            "objective.mode must be min or max",
        ),
        (
            {"search_space": {"hyperparams": {"learning_rat": {"uniform": [0.1, 0.2]}}}},
            "search_space.hyperparams.learning_rat is not a key this sweep can vary; known: ",
        ),
        (
            {"search_space": {"rewards": {"dirft": {"uniform": [1, 2]}}}},
            "search_space.rewards.dirft is not a key",
        ),
        ({"search_space": {"physics": {}}}, "search_space has unknown sections ['physics']"),
        (
            {"search_space": {"hyperparams": {"gamma": {"normal": [0.9, 0.1]}}}},
            "search_space.hyperparams.gamma must be one search space (uniform, loguniform, randint, choice)",
        ),
        (
            {"search_space": {"hyperparams": {"learning_rate": {"loguniform": [0, 1e-3]}}}},
            "loguniform takes [low, high] with low < high > 0",
        ),
        ({"seeds": []}, "seeds must be a non-empty list of integers"),
        ({"algo": "ddpg"}, "algo 'ddpg' is not an algorithm; known: ppo, sac, td3"),
        ({"hyperparams": "nosuch.yml"}, "hyperparams unusable: cannot read the hyperparameter file"),
    ],
)
def test_a_bad_sweep_file_is_a_one_line_error(tmp_path, changes, message):
    with pytest.raises(SweepError) as caught:
        load_sweep(tiny_sweep(tmp_path, **changes))
    assert message in str(caught.value) and "\n" not in str(caught.value)


def test_a_missing_key_and_an_unreadable_file_are_one_line_errors(tmp_path):
    sweep = tiny_sweep(tmp_path)
    data = yaml.safe_load(sweep.read_text())
    del data["objective"]
    sweep.write_text(yaml.safe_dump(data))
    with pytest.raises(SweepError, match="objective is missing"):
        load_sweep(sweep)
    with pytest.raises(SweepError, match="cannot read the sweep file"):
        load_sweep(tmp_path / "nosuch.yml")


@pytest.mark.slow
def test_an_unreachable_cluster_is_a_one_line_error_within_a_second(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens here once the socket closes
    started = time.monotonic()
    with pytest.raises(SweepError, match=f"cannot reach a Ray cluster at 127.0.0.1:{port}"):
        check_address(f"127.0.0.1:{port}")
    assert time.monotonic() - started < 1.0
    with pytest.raises(SweepError, match="--address must be HOST:PORT"):
        check_address("headnode")
    result = subprocess.run(
        sweep_command(
            str(tiny_sweep(tmp_path)), "--address", f"127.0.0.1:{port}", "--out", str(tmp_path / "o")
        ),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert (
        result.stderr.strip().startswith("sweep: cannot reach a Ray cluster")
        and result.stderr.count("\n") == 1
    )


def test_the_shipped_sweep_file_is_valid():
    spec = load_sweep(ROOT / "train" / "sweeps" / "balance_pushes.yml", HYPERPARAMS)
    assert spec.metric == "drift_m" and spec.mode == "min" and spec.trials == 8
    assert set(spec.space) == {"hyperparams", "rewards", "randomization"}


@pytest.mark.slow
# PPO: two rollouts of the file's 8 x 256 steps; SAC: 200 steps past the file's learning_starts of
# 5000, 25 of its training rounds (its collection of random steps before them is most of the time).
@pytest.mark.parametrize("algo, steps", [("ppo", 4096), ("sac", 5200)])
def test_rl_zoo3_trains_with_each_hyperparameter_file_unchanged(tmp_path, algo, steps):
    entry = load_hyperparams(HYPERPARAMS / f"{algo}.yml", "XGO/RiderBalance-v1")
    assert steps >= 2 * entry.get("n_steps", 0) * entry["n_envs"] and steps > entry.get("learning_starts", 0)
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "rl_zoo3.train",
            "--algo",
            algo,
            "--env",
            "XGO/RiderBalance-v1",
            "--gym-packages",
            "xgo_gym",
            "--conf-file",
            str(HYPERPARAMS / f"{algo}.yml"),
            "-n",
            str(steps),
            "--eval-freq",
            "-1",
            "--seed",
            "0",
            "--log-folder",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    (run,) = (tmp_path / algo).iterdir()
    assert (run / "XGO-RiderBalance-v1.zip").exists()
    # rl-zoo3 took the file's entry as it is (its saved config lists the same keys and values).
    text = (run / "XGO-RiderBalance-v1" / "config.yml").read_text()
    (pairs,) = yaml.safe_load(text.replace("!!python/object/apply:collections.OrderedDict", ""))
    saved = dict(pairs)
    # rl-zoo3 adds its own defaults to policy_kwargs (use_sde for SAC); everything else is the file's.
    assert saved.pop("policy_kwargs").items() >= entry.pop("policy_kwargs").items()
    assert saved == entry


def test_ray_address_in_the_environment_is_joined_like_address(monkeypatch):
    from xgo_gym.sweeps import start_ray

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    monkeypatch.setenv("RAY_ADDRESS", f"127.0.0.1:{port}")
    with pytest.raises(SweepError, match=f"cannot reach a Ray cluster at 127.0.0.1:{port}"):
        start_ray(None)

"""Tiny-budget smoke runs of every training-script path (CleanRL style), and the statistics."""

import json
import math
import re
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from xgo_gym.errors import XgoError
from xgo_gym.evaluation import statistics, suite, verdicts

ROOT = Path(__file__).resolve().parents[1]


def script(name: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    result = subprocess.run(
        [sys.executable, str(ROOT / "train" / name), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    return result


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory) -> Path:
    runs = tmp_path_factory.mktemp("runs")
    script(
        "train.py",
        "--total-timesteps",
        "2048",
        "--runs-dir",
        str(runs),
        "--run-name",
        "tiny",
        "--eval-freq",
        "2048",
        "--eval-episodes",
        "1",
        "--checkpoint-freq",
        "2048",
        "--no-progress-bar",
        cwd=runs,
    )
    return runs / "tiny"


@pytest.mark.slow
def test_train_writes_a_complete_run_folder(ppo_run):
    for name in (
        "config.json",
        "final_model.zip",
        "normalization.json",
        "evaluations.npz",
        "best/best_model.zip",
        "best/normalization.json",
    ):
        assert (ppo_run / name).exists(), name
    # The best model is loaded with the statistics it was evaluated with, not the final ones.
    from xgo_gym.runs import load_run

    _, _, norm, model_path = load_run(ppo_run)
    assert model_path == ppo_run / "best" / "best_model.zip"
    assert norm == json.loads((ppo_run / "best" / "normalization.json").read_text())


def test_the_evaluation_callback_meets_every_checkpoint_with_the_same_episodes(tmp_path):
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import VecNormalize

    from xgo_gym.training import SeededEvalCallback, make_env

    def two_evaluations(callback_class, *args) -> list:
        """The returns of two evaluations of one unchanged model, pushes and payloads drawn."""
        env = VecNormalize(make_env("XGO/RiderBalance-v1", 1, 0, "dummy", max_episode_steps=100))
        eval_env = make_env("XGO/RiderBalance-v1", 1, 7, "dummy", max_episode_steps=100)
        eval_env = VecNormalize(eval_env, training=False, norm_reward=False)
        model = PPO("MlpPolicy", env, n_steps=64, seed=0, device="cpu")
        model.set_logger(Logger(None, []))  # configure() would leave an empty folder in /tmp
        callback = callback_class(
            eval_env, *args, n_eval_episodes=2, eval_freq=1, log_path=str(tmp_path), verbose=0
        )
        callback.init_callback(model)
        callback.on_step(), callback.on_step()
        env.close(), eval_env.close()
        return callback.evaluations_results

    first, second = two_evaluations(SeededEvalCallback, 7)
    assert first == second
    first, second = two_evaluations(EvalCallback)  # SB3's own draws new episodes each time
    assert first != second


@pytest.mark.slow
def test_a_best_model_without_its_normalization_is_passed_over_for_the_final_one(ppo_run, tmp_path):
    import shutil

    from xgo_gym.runs import load_run

    older = tmp_path / "older"  # a run written before best/normalization.json existed
    shutil.copytree(ppo_run, older)
    (older / "best" / "normalization.json").unlink()
    _, _, norm, model_path = load_run(older)
    assert model_path == older / "final_model.zip"
    assert norm == json.loads((older / "normalization.json").read_text())
    assert list((ppo_run / "checkpoints").glob("model_*_steps.zip"))
    assert list((ppo_run / "tb").glob("events.out.tfevents.*"))
    config = json.loads((ppo_run / "config.json").read_text())
    assert config["args"]["env_id"] == "XGO/RiderBalance-v1" and config["hyperparams"]["n_envs"] == 8
    normalization = json.loads((ppo_run / "normalization.json").read_text())
    assert len(normalization["obs_mean"]) == 15 and normalization["count"] > 1000  # the stock set


@pytest.mark.slow
def test_resume_continues_from_the_last_checkpoint(ppo_run):
    result = script(
        "train.py", "--resume", str(ppo_run), "--total-timesteps", "4096", "--no-progress-bar", cwd=ppo_run
    )
    assert "resuming" in result.stdout and "model_2048_steps.zip" in result.stdout
    steps = sorted(int(p.stem.split("_")[1]) for p in (ppo_run / "checkpoints").glob("model_*_steps.zip"))
    assert steps[-1] >= 4096
    config = json.loads((ppo_run / "config.json").read_text())
    assert config["resumed"] and config["args"]["total_timesteps"] == 2048  # the original is kept


@pytest.mark.slow
def test_sac_path_trains(tmp_path):
    hyperparams = tmp_path / "sac.yml"
    hyperparams.write_text(
        "XGO/RiderVelocity-v1:\n  n_timesteps: 300\n  n_envs: 1\n  normalize: true\n"
        "  learning_starts: 100\n  batch_size: 32\n  buffer_size: 1000\n  policy_kwargs: {net_arch: [16, 16]}\n"
    )
    script(
        "train.py",
        "--algo",
        "sac",
        "--env-id",
        "XGO/RiderVelocity-v1",
        "--hyperparams",
        str(hyperparams),
        "--runs-dir",
        str(tmp_path),
        "--run-name",
        "sac",
        "--eval-freq",
        "300",
        "--eval-episodes",
        "1",
        "--no-progress-bar",
        cwd=tmp_path,
    )
    assert (tmp_path / "sac" / "final_model.zip").exists()


@pytest.mark.slow
def test_evaluate_writes_table_json_and_plots(ppo_run, tmp_path):
    out = tmp_path / "eval"
    result = script(
        "evaluate.py",
        "--run",
        str(ppo_run),
        "--episodes",
        "2",
        "--steps",
        "40",
        "--families",
        "nominal,pushes",
        "--out",
        str(out),
        cwd=tmp_path,
    )
    assert "| nominal | fell |" in result.stdout
    data = json.loads((out / "results.json").read_text())
    # The printed verdict is the one the saved intervals give, whatever it is.
    found = verdicts.wins(data, "tiny", "reference")
    verdict = ", ".join(f"{metric} ({family})" for family, metric in found) if found else "nothing"
    assert f"tiny beats the reference, with non-overlapping 95 % intervals, on: {verdict}" in result.stdout
    assert set(data["summary"]["pushes"]) == {"neutral", "reference", "tiny"}
    assert len(data["episodes"]["nominal"]["tiny"]) == 2
    assert (out / "report.md").read_text().startswith(f"Suite {suite.SUITE_VERSION} ")
    # The paired differences are those of the saved episodes, seed by seed.
    tilts = {
        name: [e["tilt_rms_deg"] for e in data["episodes"]["pushes"][name]] for name in ("tiny", "reference")
    }
    paired = statistics.paired_difference(tilts["tiny"], tilts["reference"])
    assert f"| pushes | tilt_rms_deg | {paired['mean']:+.3f} [" in result.stdout
    assert "| pushes | fell |" not in result.stdout.split("Paired on the same episodes")[1]
    for png in ("metrics.png", "trajectory_nominal.png"):
        assert (out / png).stat().st_size > 5000


@pytest.mark.slow
def test_evaluate_the_scripted_controllers_alone_on_the_velocity_task(tmp_path):
    result = script(
        "evaluate.py",
        "--env-id",
        "XGO/RiderVelocity-v1",
        "--episodes",
        "1",
        "--steps",
        "30",
        "--families",
        "nominal",
        "--out",
        str(tmp_path),
        cwd=tmp_path,
    )
    assert "speed_rmse" in result.stdout


@pytest.mark.slow
def test_evaluate_and_tune_on_the_stock_firmware_when_told(tmp_path):
    def nominal_tilt(*firmware: str) -> str:
        out = tmp_path / "-".join(firmware or ("default",))
        common = ("--episodes", "1", "--steps", "60", "--families", "nominal", "--out", str(out))
        result = script("evaluate.py", "--env-id", "XGO/RiderBalance-v1", *common, *firmware, cwd=tmp_path)
        return next(
            line for line in result.stdout.splitlines() if line.startswith("| nominal | tilt_rms_deg |")
        )

    # Neutral and the reference on the LQR are another robot than on the stock cascade (the default).
    assert nominal_tilt("--firmware", "lqr") != nominal_tilt() == nominal_tilt("--firmware", "stock")
    refused = subprocess.run(
        [sys.executable, str(ROOT / "train" / "evaluate.py"), "--backend", "serial", "--port", "loop://",
         "--firmware", "stock", "--yes"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert refused.returncode != 0 and "a real robot runs its own" in refused.stderr
    tuned = tmp_path / "tune.md"
    script(
        "tune_pursuit.py", "--episodes", "1", "--workers", "1", "--grid", "cruise=1;lookahead=0.45;slowdown=0;spin=2",
        "--firmware", "stock", "--report", str(tuned), cwd=tmp_path,
    )  # fmt: skip
    assert "episodes of XGO/RiderWaypoints-v1 on the stock firmware" in tuned.read_text()


@pytest.mark.slow
def test_evaluate_the_pursuit_reference_on_the_waypoint_families(tmp_path):
    result = script(
        "evaluate.py",
        "--env-id",
        "XGO/RiderWaypoints-v1",
        "--episodes",
        "2",
        "--out",
        str(tmp_path),
        cwd=tmp_path,
    )
    # The task's own families and metrics, over its whole episode; its paths drawn on the courses.
    assert "500 steps" not in result.stdout and "1000 steps" in result.stdout
    rows = {
        line.split(" | ")[0] + " | " + line.split(" | ")[1]: line
        for line in result.stdout.splitlines()
        if " | " in line
    }
    for family in suite.WAYPOINT_FAMILIES:
        # Columns: neutral (which never leaves the start), then the pursuit, which gets there.
        neutral, pursuit = rows[f"| {family} | success"].split(" | ")[2:4]
        assert neutral.startswith("0.000 ") and pursuit.startswith("1.000 ")
        assert f"| {family} | time_to_goal_s |" in result.stdout
    assert "speed_rmse" not in result.stdout and "| pushes |" not in result.stdout
    assert (tmp_path / "courses.png").stat().st_size > 20_000


@pytest.mark.slow
def test_tune_pursuit_ranks_grid_points_and_prints_the_gains_for_the_task_file(tmp_path):
    out = tmp_path / "tune.md"
    result = script(
        "tune_pursuit.py",
        "--episodes",
        "2",
        "--workers",
        "1",
        "--grid",
        "cruise=0.2,1.0;lookahead=0.45;slowdown=1;spin=2",
        "--report",
        str(out),
        cwd=tmp_path,
    )
    rows = [
        line for line in out.read_text().splitlines() if line.startswith("| 1 |") or line.startswith("| 2 |")
    ]
    # The faster cruise wins: a fifth of the speed does not even finish in the time limit.
    assert rows[0].startswith("| 1 | 1 | 0.45 | 1 | 2 |") and rows[1].startswith("| 2 | 0.2 |")
    assert "cruise = 1\nlookahead = 0.45\nslowdown = 1\nspin = 2" in result.stdout
    bad = subprocess.run(
        [sys.executable, str(ROOT / "train" / "tune_pursuit.py"), "--grid", "spin=-1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode != 0 and "--grid.spin must be a number in [0, 20]" in bad.stderr


@pytest.mark.slow
def test_waypoint_headroom_reports_each_course_and_what_a_policy_must_beat(tmp_path):
    out, plot = tmp_path / "headroom.md", tmp_path / "paths.png"
    result = script(
        "waypoint_headroom.py",
        *("--episodes", "2", "--generations", "2", "--population", "4", "--sigma", "0.15", "--workers", "1"),
        *("--report", str(out), "--plot", str(plot)),
        cwd=tmp_path,
    )
    report = out.read_text()
    rows = [line.split(" | ") for line in report.splitlines() if line.startswith("| 100")]
    # The pursuit's times are the physics' own; the search's depend on CMA-ES's draws. Measured
    # (2 generations of 4, the stock firmware): seed 1000 7.379 s, which 8 rollouts bring to
    # 4.336 s (the LQR: 4.195 s, 2 % found), seed 1001 3.844 s.
    assert [(r[0], r[1]) for r in rows] == [("| 1000", "7.379"), ("| 1001", "3.844")]
    assert all(0.5 <= float(r[3]) <= 1.0 for r in rows)
    assert "% faster on average" in report and "interval is ±3.46 s" in report
    assert "paths:" in result.stdout
    assert plot.stat().st_size > 20_000
    for args, message in (
        (("--env-id", "XGO/RiderBalance-v1"), "not a waypoint task"),
        (("--population", "1"), "population >= 2"),
    ):
        bad = subprocess.run(
            [sys.executable, str(ROOT / "train" / "waypoint_headroom.py"), *args],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert bad.returncode == 2 and message in bad.stderr


def test_waypoint_headroom_leaves_a_course_the_pursuit_did_not_finish_out_of_the_mean():
    from xgo_gym.evaluation.headroom import CourseHeadroom, Search, headroom_report

    def course(seed, pursuit, optimized, finished=True):
        found = CourseHeadroom(seed, pursuit, optimized, finished, True, 1201, np.zeros((2, 3)))
        times = {"pursuit": pursuit if finished else float("nan"), "optimized": optimized}
        episodes = {n: suite.Episode("waypoints", seed, {"time_to_goal_s": t}, {}) for n, t in times.items()}
        return {"found": found, "episodes": episodes}

    courses = [course(1000, 4.0, 3.9), course(1001, 4.4, 4.2), course(1002, 35.8, 4.266, finished=False)]
    report = headroom_report(courses, "XGO/RiderWaypoints-v1", "waypoints", Search(), elapsed=1.0)
    assert "| 1002 | did not finish | 4.266 | nan |" in report
    # (2.5 % + 4.5 %) / 2 over the two courses both finished, not 1 - 4.266 / 35.8 in the mean.
    assert "3.5 % faster on average (from 2.5 to 4.5 %) over the 2 courses both finished" in report
    assert (
        "The pursuit did not finish course 1002; optimized for that course, it finished in 4.266 s." in report
    )


@pytest.mark.slow
def test_the_suite_gives_the_same_results_in_worker_processes(ppo_run):
    from xgo_gym.runs import load_run_policy

    policies = {"reference": None, "policy": load_run_policy(ppo_run)}
    options = {"episodes": 2, "steps": 60, "families": ["nominal", "pushes"]}
    here = suite.evaluate("XGO/RiderBalance-v1", policies, workers=1, **options)
    there = suite.evaluate("XGO/RiderBalance-v1", policies, workers=2, **options)
    assert repr(here) == repr(there)  # every series and metric, NaN included
    assert len(here["episodes_detail"]["pushes"]["policy"]) == 2


def test_a_policy_that_does_not_pickle_is_evaluated_here():
    import threading

    lock = threading.Lock()  # no pickle of it exists

    def neutral(obs):
        with lock:
            return np.zeros(3, dtype=np.float32)

    families = ["nominal", "payload"]  # two pairs: worker processes, were the policy to pickle
    results = suite.evaluate(
        "XGO/RiderBalance-v1", {"neutral": neutral}, episodes=1, steps=10, families=families, workers=2
    )
    assert [results["summary"][f]["neutral"]["fell"]["mean"] for f in families] == [0.0, 0.0]


def test_evaluate_refuses_a_folder_that_is_not_a_run(tmp_path):
    result = subprocess.run(
        [sys.executable, str(ROOT / "train" / "evaluate.py"), "--run", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert result.returncode != 0 and "not a run folder" in result.stderr


@pytest.mark.parametrize(
    ("successes", "n", "low", "high"),
    # Reference values of the Wilson score interval at z = 1.96.
    [(0, 20, 0.0, 0.1611), (10, 20, 0.2993, 0.7007), (20, 20, 0.8389, 1.0), (1, 10, 0.0179, 0.4042)],
)
def test_wilson_interval(successes, n, low, high):
    lo, hi = statistics.wilson_interval(successes, n)
    assert lo == pytest.approx(low, abs=1e-3) and hi == pytest.approx(high, abs=1e-3)


def test_a_paired_difference_cancels_the_spread_between_episodes():
    reference = [4.0, 5.0, 6.0, float("nan"), 3.0]
    candidate = [3.9, 4.9, 5.9, 4.0, float("nan")]  # 0.1 faster on every course both finished
    d = statistics.paired_difference(candidate, reference)
    assert d["n"] == 3 and d["mean"] == pytest.approx(-0.1) and d["high"] - d["low"] < 1e-9
    separate = (
        statistics.summarize(candidate, "time_to_goal_s"),
        statistics.summarize(reference, "time_to_goal_s"),
    )
    assert separate[0]["high"] > separate[1]["low"]  # the separate intervals overlap
    with pytest.raises(XgoError, match="same episodes"):
        statistics.paired_difference([1.0], [1.0, 2.0])


def test_settle_time_counts_until_the_pitch_stays_calm():
    pitch = np.array([0.0] * 5 + [0.2] * 10 + [0.0] * 30)
    assert suite.settle_time(pitch, [5]) == pytest.approx(10 * 0.02)
    assert math.isnan(suite.settle_time(pitch, []))
    assert suite.settle_time(np.full(20, 0.2), [0]) == pytest.approx(20 * 0.02)


def test_summary_intervals():
    s = statistics.summarize([1.0, 2.0, 3.0, float("nan")], "drift_m")
    assert s["n"] == 3 and s["mean"] == 2.0 and s["low"] < 2.0 < s["high"]
    fall = statistics.summarize([0.0, 1.0, 0.0, 0.0], "fell")
    assert fall["mean"] == 0.25 and 0.0 < fall["low"] < 0.25 < fall["high"] < 1.0


@pytest.mark.slow
def test_export_gives_the_same_actions_without_sb3(ppo_run, tmp_path):
    out = tmp_path / "policy.json"
    result = script("export.py", str(ppo_run), "--out", str(out), cwd=tmp_path)
    assert "largest difference" in result.stdout
    # The runner in a fresh interpreter with SB3 and torch made unimportable.
    check = (
        "import sys; sys.modules['stable_baselines3'] = None; sys.modules['torch'] = None\n"
        "import numpy as np, gymnasium as gym, xgo_gym\n"
        "from xgo_gym.deploy import ExportedPolicy\n"
        f"policy = ExportedPolicy.load({str(out)!r})\n"
        "env = gym.make('XGO/RiderBalance-v1'); obs, _ = env.reset(seed=0)\n"
        "for _ in range(20): obs, *_ = env.step(policy(obs))\n"
        "print(policy(obs).shape)\n"
    )
    run = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True)
    assert run.returncode == 0 and run.stdout.strip() == "(3,)", run.stderr


@pytest.mark.slow
def test_export_matches_sb3_predict_in_process(ppo_run):
    from xgo_gym.runs import export_difference, export_run

    policy, model, norm = export_run(ppo_run)
    assert export_difference(policy, model, norm, "XGO/RiderBalance-v1", steps=50) < 1e-5


@pytest.mark.slow
def test_run_report_writes_a_report(ppo_run, tmp_path):
    script(
        "evaluate.py",
        "--run",
        str(ppo_run),
        "--episodes",
        "1",
        "--steps",
        "20",
        "--families",
        "slopes",
        cwd=tmp_path,
    )
    out = tmp_path / "bench"
    result = script(
        "run_report.py",
        "--run",
        str(ppo_run),
        "--out",
        str(out),
        "--steps",
        "20",
        "--trials",
        "1",
        "--ppo-timesteps",
        "2048",
        cwd=tmp_path,
    )
    report = (out / "report.md").read_text()
    assert "| XGO/RiderBalance-v1 |" in report and "Hopper-v5" in report and "frames/s" in report
    assert "| slopes | drift_m |" in report
    assert (out / f"learning_curve_{ppo_run.name}.png").stat().st_size > 5000
    assert "report:" in result.stdout


@pytest.mark.slow
def test_a_documented_set_policy_balances_on_a_served_robot_without_a_stream(tmp_path):
    """Train (tiny budget) on what a stream-less robot provides, export, and run the hardware
    evaluation over a pty against such a robot; a stream-set policy is refused there."""
    from robots import NO_STREAM
    from test_serve import served

    from xgo_gym.hardware import load_recording

    profile = tmp_path / "no_stream.json"
    profile.write_text(json.dumps(NO_STREAM))
    runs = tmp_path / "runs"
    common = ("--total-timesteps", "2048", "--runs-dir", str(runs), "--eval-freq", "2048", "--eval-episodes", "1",
              "--checkpoint-freq", "2048", "--no-progress-bar")  # fmt: skip
    script("train.py", "--run-name", "documented", "--observation-set", "documented", "--robot-profile",
           str(profile), "--feedback", "polled", *common, cwd=tmp_path)  # fmt: skip
    config = json.loads((runs / "documented" / "config.json").read_text())
    assert config["observation_set"] == "documented" and config["robot_profile"]["stream"] is None
    script("export.py", str(runs / "documented"), "--out", str(tmp_path / "documented.json"), cwd=tmp_path)
    exported = json.loads((tmp_path / "documented.json").read_text())
    assert exported["metadata"]["observation_set"] == "documented"
    with served("--profile", str(profile)) as (device, _):
        evaluation = [sys.executable, str(ROOT / "train" / "evaluate.py"), "--backend", "serial", "--port", device,
                      "--yes", "--episodes", "1", "--steps", "150", "--robot-profile", str(profile)]  # fmt: skip
        result = subprocess.run(
            [*evaluation, "--policy", str(tmp_path / "documented.json"), "--out", str(tmp_path / "rec")],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert result.returncode == 0, result.stdout + result.stderr
        # The stream-set baseline observes wheels and odometer, which this robot does not provide.
        refused = subprocess.run([*evaluation, "--out", str(tmp_path / "rec2")], capture_output=True, text=True,
                                 timeout=120)  # fmt: skip
    meta = load_recording(tmp_path / "rec" / "episode_000.npz")["metadata"]
    assert meta["feedback_source"] == "polled" and meta["observation_set"] == "documented"
    assert meta["end_reason"] == "time limit" and meta["metrics"]["fell"] == 0.0 and meta["steps"] == 150
    assert refused.returncode == 1
    # The default (stock) set's legs are in the stream alone.
    assert "'left_leg'" in refused.stderr and "feedback source 'polled'" in refused.stderr
    assert "Traceback" not in refused.stderr


@pytest.mark.slow
def test_main_job_trains_evaluates_and_states_its_verdict(tmp_path):
    # A task file given with --task is what the run trains on, and it keeps a copy.
    task = tmp_path / "my_balance.toml"
    task.write_text(
        (ROOT / "envs" / "rider_balance_v1.toml")
        .read_text()
        .replace("alive = { weight = 0.5 }", "alive = { weight = 0.4 }")
    )
    assert "alive = { weight = 0.4 }" in task.read_text()
    # So is a hyperparameter file given with --hyperparams.
    hyperparams = tmp_path / "my_ppo.yml"
    hyperparams.write_text(
        (ROOT / "train" / "hyperparams" / "ppo.yml").read_text().replace("n_steps: 256", "n_steps: 128", 1)
    )
    result = subprocess.run(
        [
            sys.executable,
            str(ROOT / "train" / "main_job.py"),
            "--task",
            str(task),
            "--hyperparams",
            str(hyperparams),
            "--total-timesteps",
            "2048",
            "--episodes",
            "1",
            "--runs-dir",
            str(tmp_path / "runs"),
            "--no-progress-bar",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    (run,) = (tmp_path / "runs").iterdir()
    assert (run / "task.toml").read_text() == task.read_text()
    assert json.loads((run / "config.json").read_text())["hyperparams"]["n_steps"] == 128
    report = (run / "eval" / "report.md").read_text()
    assert "| nominal | tilt_rms_deg |" in report and "| latency |" in report
    assert "Paired on the same episodes" not in report  # one episode per family: no pairs to compare
    # The main job films its task's pushes episode, policy beside the reference, and links it.
    assert (run / "eval" / "video_pushes.mp4").stat().st_size > 10_000
    assert "[pushes](video_pushes.mp4)" in report
    # The verdict against the reference controller, one line per criterion of the balance task.
    criteria = [x for x in result.stdout.splitlines() if x.startswith(("- PASS ", "- FAIL "))]
    assert len(criteria) == 3 * 4 + 2, result.stdout
    assert any(" nominal tilt_rms_deg: " in x for x in criteria)
    assert any(" slopes drift_m: " in x for x in criteria)
    failed = any(x.startswith("- FAIL") for x in criteria)
    assert ("Not worth deploying" in result.stdout) == failed
    # Not on a terminal, the evaluation says how far it has come, pair by pair.
    assert (
        "evaluated nominal / reference (" in result.stdout
        and "(15 of 15 pairs, 1 episodes each)" in result.stdout
    )
    # The job's status says it ran; the verdict is its result either way (--strict makes it the status).
    assert result.returncode == 0, result.stderr[-2000:]


@pytest.mark.slow
def test_main_job_judges_each_seed_and_says_how_often_the_verdict_agrees(tmp_path):
    report = tmp_path / "main_job.md"
    result = subprocess.run(
        [sys.executable, str(ROOT / "train" / "main_job.py"), "--seed", "3", "4", "--total-timesteps", "512",
         "--episodes", "1", "--video-family", "", "--runs-dir", str(tmp_path / "runs"), "--no-progress-bar",
         "--strict", "--report", str(report)],
        cwd=tmp_path, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    text = report.read_text()
    assert len(list((tmp_path / "runs").iterdir())) == 2
    rows = [line for line in text.splitlines() if line.startswith(("| 3 |", "| 4 |"))]
    verdicts_of = [row.split(" | ")[1] for row in rows]
    assert len(rows) == 2 and set(verdicts_of) <= {"worth deploying", "not worth deploying"}
    agreeing = max(verdicts_of.count("worth deploying"), verdicts_of.count("not worth deploying"))
    assert f"The same verdict for {agreeing} of 2 seeds." in text
    # --strict: the status is the verdict, every seed's.
    assert result.returncode == (0 if verdicts_of == ["worth deploying"] * 2 else 1), result.stderr[-2000:]


def _summary(candidate: dict, baseline: dict, env_id: str = "XGO/RiderBalance-v1") -> dict:
    """Suite results whose families all have the given per-metric (mean, low, high)."""

    def block(values):
        return {m: {"mean": v[0], "low": v[1], "high": v[2], "n": 20} for m, v in values.items()}

    return {
        "env_id": env_id,
        "summary": {
            family: {"policy": block(candidate[family]), "reference": block(baseline[family])}
            for family in suite.FAMILIES
        },
    }


def test_the_results_state_the_deployment_criteria_of_the_suite():
    criteria = verdicts.DEPLOYMENT_CRITERIA["XGO/RiderBalance-v1"]
    text = " ".join((ROOT / "docs" / "results" / "README.md").read_text().split())
    tolerance = criteria.tolerances
    assert (
        f"on the {', '.join(criteria.hold[:-1])} and {criteria.hold[-1]} families no more falls than the reference "
        f"and at most {tolerance['tilt_rms_deg']:g}° more tilt RMS, {tolerance['drift_m'] * 1000:g} mm more drift "
        f"and {tolerance['yaw_rate_rmse']:g} rad/s more yaw-rate RMSE; on {' and '.join(criteria.better)} less drift, "
        "judged on the same episodes: the 95 % interval of the paired difference"
    ) in text
    assert tolerance["fell"] == 0 and set(criteria.better.values()) == {"drift_m"} and criteria.paired


def test_the_results_state_the_waypoint_criteria_and_families_of_the_suite():
    criteria = verdicts.DEPLOYMENT_CRITERIA["XGO/RiderWaypoints-v1"]
    text = " ".join((ROOT / "docs" / "results" / "README.md").read_text().split())
    assert criteria.hold == suite.WAYPOINT_FAMILIES and criteria.tolerances == {"success": 0.0, "fell": 0.0}
    assert criteria.better == {"waypoints": "time_to_goal_s"}
    assert (
        "worth deploying if its success rate is no lower and it falls no more often in every family, and "
        "its time to goal on `waypoints` is lower with non-overlapping 95 % intervals"
    ) in text
    assert (
        "its own families: `nominal`, `waypoints` (slopes up to ±4°, payload up to 0.1 kg, latency up to 40 ms"
        in text
    )
    family = suite.FAMILIES["waypoints"]
    assert family["slope_deg"] == [-4.0, 4.0] and family["payload_mass"] == [0.0, 0.10]
    assert family["latency"] == [0.0, 0.04]


def _paired_results(values: dict, env_id: str = "XGO/RiderBalance-v1") -> dict:
    """Suite results from per-episode values: family -> policy name -> metric -> one value per seed."""
    summary, detail = {}, {}
    for family, by_name in values.items():
        for name, metrics in by_name.items():
            summary.setdefault(family, {})[name] = {m: statistics.summarize(v, m) for m, v in metrics.items()}
            detail.setdefault(family, {})[name] = [
                suite.Episode(family, suite.FIRST_SEED + i, {m: float(v[i]) for m, v in metrics.items()}, {})
                for i in range(len(next(iter(metrics.values()))))
            ]
    return {"env_id": env_id, "summary": summary, "episodes_detail": detail}


def test_a_policy_is_worth_deploying_only_if_no_worse_where_the_firmware_does_well_and_better_elsewhere():
    rng = np.random.default_rng(0)
    n = 20

    def calm(tilt=0.10):
        return {"fell": [0.0] * n, "tilt_rms_deg": tilt + 0.002 * rng.standard_normal(n), "drift_m": [0.0004] * n,
                "yaw_rate_rmse": [0.01] * n}  # fmt: skip

    carried_off = {f: rng.uniform(0.05, 0.35, n) for f in ("pushes", "slopes")}  # hard and soft pushes

    def results(policy_drift, **policy_families):
        values = {}
        for family in suite.COMMAND_FAMILIES:
            baseline, policy = calm(), policy_families.get(family, calm())
            if family in carried_off:
                baseline = {**baseline, "drift_m": carried_off[family]}
                policy = {**policy, "drift_m": policy_drift(carried_off[family])}
            values[family] = {"policy": policy, "reference": baseline}
        return _paired_results(values)

    # A quarter less drift on every episode: the separate intervals overlap, the paired one is clear of 0.
    good = results(lambda drift: 0.75 * drift)
    pushes = good["summary"]["pushes"]
    assert pushes["policy"]["drift_m"]["high"] > pushes["reference"]["drift_m"]["low"]
    deployable, lines = verdicts.judge(good, "policy")
    assert deployable and all(x.startswith("PASS") for x in lines) and len(lines) == 14
    assert lines[-2].startswith("PASS pushes drift_m: paired difference -0.05")
    assert "(n 20) below 0 (separate intervals [0.12" in lines[-2]
    # Worse on flat ground than the tolerance (0.05 deg of tilt): not deployable, and it says where.
    wobbly = results(lambda drift: 0.75 * drift, nominal=calm(tilt=0.16))
    deployable, lines = verdicts.judge(wobbly, "policy")
    assert not deployable and [x.split(":")[0] for x in lines if x.startswith("FAIL")] == [
        "FAIL nominal tilt_rms_deg"
    ]
    # Less drift on average, by luck of the episodes: the paired interval holds 0, not deployable.
    lucky = results(lambda drift: drift - 0.01 + 0.08 * rng.standard_normal(n))
    deployable, lines = verdicts.judge(lucky, "policy")
    assert not deployable and [x.split(":")[0] for x in lines if x.startswith("FAIL")] == [
        "FAIL pushes drift_m",
        "FAIL slopes drift_m",
    ]


def test_a_waypoint_policy_must_succeed_as_often_as_the_pursuit_and_arrive_sooner():
    pursuit = {"success": (0.95, 0.76, 0.99), "fell": (0.05, 0.01, 0.24), "time_to_goal_s": (4.4, 4.1, 4.7)}
    baseline = {f: pursuit for f in suite.FAMILIES}
    faster = {f: {**pursuit, "time_to_goal_s": (3.6, 3.4, 3.8)} for f in suite.FAMILIES}
    env_id = "XGO/RiderWaypoints-v1"
    deployable, lines = verdicts.judge(_summary(faster, baseline, env_id), "policy")
    assert (
        deployable and len(lines) == 3 * 2 + 1 and "waypoints time_to_goal_s: [3.4, 3.8] below" in lines[-1]
    )
    # Success counts upwards: succeeding less often fails however fast, and more often is a win.
    careless = {**faster, "rough": {**faster["rough"], "success": (0.9, 0.7, 0.97)}}
    deployable, lines = verdicts.judge(_summary(careless, baseline, env_id), "policy")
    assert not deployable and [x.split(":")[0] for x in lines if x.startswith("FAIL")] == [
        "FAIL rough success"
    ]
    surer = {**baseline, "nominal": {**pursuit, "success": (1.0, 0.995, 1.0)}}
    assert ("nominal", "success") in verdicts.wins(_summary(surer, baseline, env_id), "policy", "reference")
    assert ("nominal", "success") not in verdicts.wins(
        _summary(baseline, surer, env_id), "policy", "reference"
    )
    # Faster, but not with non-overlapping intervals: not deployable.
    close = {f: {**pursuit, "time_to_goal_s": (4.2, 3.9, 4.5)} for f in suite.FAMILIES}
    deployable, _ = verdicts.judge(_summary(close, baseline, env_id), "policy")
    assert not deployable


def test_stolen_fraction_is_the_hosts_share_of_the_cpu_time_since(monkeypatch):
    from xgo_gym import measurements

    monkeypatch.setattr(measurements, "cpu_times", lambda: (130, 1300))
    assert measurements.stolen_fraction((100, 1000)) == pytest.approx(0.1)
    assert measurements.stolen_fraction(None) is None
    assert measurements.stolen_fraction((130, 1300)) is None  # no time has passed
    monkeypatch.undo()
    if sys.platform == "linux":
        stolen, total = measurements.cpu_times()
        assert 0 <= stolen <= total


@pytest.mark.realtime
@pytest.mark.slow
def test_bench_env_writes_a_stamped_measurement_file(tmp_path):
    out = tmp_path / "m" / "bench_env.md"
    args = tuple("--steps 20 --trials 1 --ppo-timesteps 256 --ppo-trials 2 --sizes 1 4".split())
    script("bench_env.py", *args, "--report", str(out), cwd=tmp_path)
    text = out.read_text()
    assert text.startswith("# Environment throughput\n")
    assert (
        "by `python " in text
        and "bench_env.py " + " ".join(args) + " --report" in text
        and "(commit " in text
    )
    assert "| XGO/RiderBalance-v1 |" in text and "| Hopper-v5 |" in text
    hopper = next(line.split("|")[1:-1] for line in text.splitlines() if line.startswith("| Hopper-v5 |"))
    assert 0.25 < float(hopper[4]) < 1.0 and hopper[5].strip() == "1.00"  # its own bound: 0.56 measured
    # The vector env one by one, batched (one thread, every core), in two processes at each size,
    # each cell "µs (× bound)"; PPO on both envs, memory.
    rows = [line.split("|")[1:-1] for line in text.splitlines() if re.match(r"\| \d+ \|", line)]
    assert [int(row[0]) for row in rows] == [1, 4]
    cell = re.compile(r"^ (\d+\.\d) \((\d+\.\d\d)\) $")
    for row in rows:
        for value in row[1:4] + (row[4:5] if row is not rows[0] else []):
            us, ratio = map(float, cell.match(value).groups())
            assert us > 0 and 0.2 < ratio < 20  # alone on the CPU: make test runs it after the rest
    assert (
        rows[0][4].strip() == "" and rows[0][5].strip() == "" and all(float(row[5]) > 0 for row in rows[1:])
    )
    shipped = [line.split("|")[1:-1] for line in text.splitlines() if re.match(r"\| \d+, shipped \|", line)]
    assert [row[0].strip() for row in shipped] == ["1, shipped", "4, shipped"]
    assert all(cell.match(value) for row in shipped for value in row[1:4])
    ppo = re.search(
        r"rider / Hopper-v5: (\d+\.\d\d), the median of the runs' ratios \(aim >= 1; run by run: (\d+\.\d\d), (\d+\.\d\d)\)",
        text,
    )
    # each printed to 0.01: the median of two, and the mean of their printed values, within 0.01
    assert ppo and float(ppo[1]) == pytest.approx((float(ppo[2]) + float(ppo[3])) / 2, abs=0.0101)
    if sys.platform == "linux":
        assert re.search(r"took \d+\.\d% of its CPU time during the run \(steal", text)
    batching = [
        line.split("|")[1:-1]
        for line in text.splitlines()
        if line.startswith(("| mujoco.rollout", "| mujoco.batch", "| loop of"))
    ]
    assert [row[0].split(",")[0].strip() for row in batching] == [
        "loop of mj_step over MjData",
        "mujoco.rollout per tick",
        "mujoco.rollout per tick",
        "mujoco.batch per tick",
        "mujoco.batch per tick",
        "mujoco.rollout per env step (open loop)",
    ]
    assert float(batching[0][2]) == 1.0 and all(float(row[1]) > 0 for row in batching)
    assert re.search(r"no messages between them, give \d+\.\d\dx one such process", text)
    assert re.search(r"Memory: \d+\.\d MiB .* env, \d+\.\d MiB per env of a batch", text)


def test_hyperparameter_files_hold_only_keys_the_algorithms_or_rl_zoo3_know():
    import inspect

    from xgo_gym.runs import algorithms
    from xgo_gym.training import RUN_KEYS, load_hyperparams

    for algo, cls in algorithms().items():
        known = set(inspect.signature(cls.__init__).parameters) | set(RUN_KEYS)
        for env_id in ("XGO/RiderBalance-v1", "XGO/RiderVelocity-v1"):
            entry = load_hyperparams(ROOT / "train" / "hyperparams" / f"{algo}.yml", env_id)
            assert set(entry) <= known, (algo, env_id, set(entry) - known)


@pytest.mark.slow
@pytest.mark.parametrize(
    "content, message",
    [
        (
            "XGO/RiderVelocity-v1: {n_envs: 1}\n",
            "has no entry for XGO/RiderBalance-v1; it has: XGO/RiderVelocity-v1",
        ),
        ("[unclosed\n", "cannot read the hyperparameter file"),
        ("", "has no entry for XGO/RiderBalance-v1; it has: nothing"),
    ],
)
def test_train_refuses_a_bad_hyperparameter_file_in_one_line(tmp_path, content, message):
    path = tmp_path / "h.yml"
    path.write_text(content)
    result = subprocess.run(
        [
            sys.executable,
            str(ROOT / "train" / "train.py"),
            "--hyperparams",
            str(path),
            "--runs-dir",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 1 and message in result.stderr and "Traceback" not in result.stderr


def test_the_env_docs_quote_the_vector_env_figures_of_bench_env_md():
    """docs/environments.md's vector-env figures are those of the committed measurement file."""
    bench = (ROOT / "docs" / "results" / "bench_env.md").read_text()
    text = " ".join((ROOT / "docs" / "environments.md").read_text().split())
    tables = {"": {}, ", shipped": {}}
    for line in bench.splitlines():
        match = re.match(r"\| (\d+)(, shipped)? \|", line)
        if match:
            tables[match.group(2) or ""][int(match.group(1))] = [c.strip() for c in line.split("|")[1:-1]]
    rich, shipped = tables[""], tables[", shipped"]

    def cell(rows: dict, n: int, column: int) -> tuple[str, str]:  # "60.8 (0.91)": µs and × bound
        return re.match(r"(\d+\.\d) \((\d+\.\d\d)\)", rows[n][column]).groups()

    ceiling = re.search(r"give (\d+\.\d\d)x one such process", bench).group(1)
    ppo = re.search(r"rider / Hopper-v5: (\d+\.\d\d)", bench).group(1)
    us16, bound16 = cell(rich, 16, 4)
    shipped16, shipped_bound16 = cell(shipped, 16, 4)
    assert (
        f"16 envs in two processes, a batch each, stepped at {us16} µs per env-step, {bound16}× the physics "
        f"bound ({cell(rich, 16, 1)[1]}× one by one in one process, {cell(rich, 16, 3)[1]}× as one batch "
        f"with a thread per core), and 64 at {cell(rich, 64, 4)[1]}×; as shipped, 16 envs in two processes "
        f"stepped at {shipped16} µs, {shipped_bound16}× ({cell(shipped, 16, 1)[1]}× one by one in one "
        f"process); two processes stepped 16 envs {rich[16][5]}× and 64 envs {rich[64][5]}× as fast as one "
        f"batched process with one physics thread, against {ceiling}× for two processes"
    ) in text
    assert f"trained at {ppo}× its speed on Hopper-v5" in text
    hopper = re.search(r"\| Hopper-v5 \| [\d.]+ \| \d+ \| [\d.]+ \| (\d\.\d\d) \|", bench).group(1)
    assert (
        f"Hopper-v5 itself, measured against its own physics in the same run, gets {hopper} of its bound"
        in text
    )
    balance = re.search(
        r"\| XGO/RiderBalance-v1 \| [\d.]+ \| \d+ \| [\d.]+ \| (\d\.\d\d) \| (\d\.\d\d) \|", bench
    )
    assert f"as fast as Hopper: {balance[1]} and {balance[2]} for the balance task" in text


def test_the_results_quote_the_waypoint_headroom_of_its_measurement_file():
    """docs/results' case that the pursuit leaves a policy too little room is the committed file's."""
    headroom = (ROOT / "docs" / "results" / "waypoint_headroom.md").read_text()
    text = " ".join((ROOT / "docs" / "results" / "README.md").read_text().split())
    generations, population = re.search(r"CMA-ES \((\d+) generations of (\d+) rollouts", headroom).groups()
    found, low, high = re.search(
        r"is (\d+\.\d) % faster on average \(from (\d+\.\d) to (\d+\.\d) %\)", headroom
    ).groups()
    pursuit, optimized = re.search(
        r"pursuit (\S+ \[\S+, \S+\]) s, optimized (\S+ \[\S+, \S+\]) s", headroom
    ).groups()
    episodes, needed_s, needed = re.search(
        r"With (\d+) episodes .* needs a mean (\S+) s \((\S+) %\)", headroom
    ).groups()
    assert f"CMA-ES, {generations} generations of {population} rollouts of the course" in text
    assert (
        f"the pursuit is {found} % faster on average (from {low} to {high} %): {optimized} s against {pursuit} s"
        in text
    )
    assert (
        f"intervals over {episodes} episodes need a mean {needed_s} s ({needed} %) below the pursuit's"
        in text
    )
    assert round(float(needed) / float(found)) == 3 and "three times what the search found" in text
    # The courses for which intervals as wide as the search's gain would just not overlap.
    courses = int(episodes) * (float(needed) / float(found)) ** 2
    assert f"about {round(courses, -2):.0f} courses for {found} %" in text
    # The same search on the family the criterion judges, where the pursuit missed a course.
    family = (ROOT / "docs" / "results" / "waypoint_headroom_waypoints.md").read_text()
    w_found, w_low, w_high, w_n = re.search(
        r"is (\S+) % faster on average \(from (\S+) to (\S+) %\) over the (\d+)", family
    ).groups()
    unfinished = re.search(
        r"did not finish course (\d+); optimized for that course, it finished in (\S+) s", family
    )
    w_needed_s, w_needed = re.search(r"needs a mean (\S+) s \((\S+) %\)", family).groups()
    assert "family `waypoints`" in family
    assert (
        f"search finds {w_found} % (from {w_low} to {w_high} %) over the {w_n} courses both finished" in text
    )
    assert f"Non-overlapping intervals there need {w_needed_s} s ({w_needed} %)" in text
    if unfinished:  # a course the pursuit did not finish is named with the searched time
        assert f"pursuit did not (course {unfinished[1]}, in {unfinished[2]} s)" in text


def test_training_off_a_terminal_prints_a_flushed_progress_line_every_30_seconds():
    import io

    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import Logger

    from xgo_gym.training import ProgressLines

    class Clock:  # ten seconds pass at every step of training
        now = 0.0

        def __call__(self):
            self.now += 10.0
            return self.now

    out = io.StringIO()
    model = PPO("MlpPolicy", "CartPole-v1", n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.set_logger(Logger(None, []))  # SB3's default leaves an empty folder in /tmp
    model.learn(192, callback=ProgressLines(192, every=30.0, stream=out, clock=Clock()))
    lines = out.getvalue().splitlines()
    # 192 steps of 10 s: a line every third step.
    assert 60 <= len(lines) <= 64, lines[:3]
    assert lines[0].startswith("training: 3/192 steps (2 %), 0.1 steps/s, 30 s elapsed, about 31.5 min left")
    assert lines[0].endswith("best evaluation none yet")


@pytest.mark.realtime
@pytest.mark.slow
def test_first_contact_with_a_stock_robot_probe_env_and_the_trained_policy(ppo_run, tmp_path):
    """The path docs/hardware.md's first contact walks, over a real pty against the virtual Rider served as
    a stock robot (waiting upright at power-on): the probe writes its profile, the serial env runs
    the default observations, and the hardware evaluation runs a policy trained with the defaults."""

    def offsets(layout):
        position, out = 0, []
        for f in layout.fields:
            out.append(position)
            position += struct.calcsize(f.type)
        return out

    import gymnasium as gym
    from robots import STOCK
    from test_serve import served

    from xgo_gym.hardware import load_recording
    from xgo_gym.protocol.profile import RobotProfile

    profile = tmp_path / "robot.json"
    with served("--upright-wait", "1.0", "--seed", "2") as (device, _):
        probe = subprocess.run(
            [sys.executable, "-m", "xgo_gym", "probe", "--port", device, "--move", "--yes", "--out", str(profile)],
            capture_output=True, text=True, timeout=180,
        )  # fmt: skip
        assert probe.returncode == 0, probe.stdout + probe.stderr
        probed, stock = RobotProfile.load(profile), RobotProfile.from_dict(STOCK)
        assert (probed.stream.framing.name, probed.stream.frame_size) == ("bare", 45)
        assert (probed.imu_order, probed.read_replies) == ("accel_attitude", "fixed")

        # Over a pty in real time the probe names battery, legs, attitude, accel z and odometry
        # every time; accel x and y it tells apart from the next best decoding by 2-3x only (seed 0
        # in process), and in one of three runs here it left accel y unnamed (evidence: low).
        def fields(layout):
            return {f.name: (offset, f.type, f.scale) for f, offset in zip(layout.fields, offsets(layout))}

        expected = fields(stock.stream)
        named = {n: v for n, v in fields(probed.stream).items() if not n.startswith("_")}
        assert {n: expected[n] for n in named} == named
        assert set(expected) - {"accel_x", "accel_y"} <= set(named)
        # The stock robot's own profile, as shipped: what its owner runs it with.
        env = gym.make("XGO/RiderBalance-v1", backend="serial", port=device)
        obs, info = env.reset(seed=0)
        assert obs.shape == (15,) and info["feedback_source"] == "stream"
        for _ in range(10):
            obs, reward, terminated, _, info = env.step(np.zeros(3, dtype=np.float32))
            assert np.isfinite(reward) and not terminated
        env.close()
        evaluation = subprocess.run(
            [
                sys.executable, str(ROOT / "train" / "evaluate.py"), "--backend", "serial", "--port", device,
                "--yes", "--episodes", "1", "--steps", "40", "--run", str(ppo_run), "--out", str(tmp_path / "rec"),
            ],
            capture_output=True, text=True, timeout=180,
        )  # fmt: skip
    assert evaluation.returncode == 0, evaluation.stdout + evaluation.stderr
    meta = load_recording(tmp_path / "rec" / "episode_000.npz")["metadata"]
    assert meta["observation_set"] == "stock" and meta["feedback_source"] == "stream" and meta["steps"] == 40

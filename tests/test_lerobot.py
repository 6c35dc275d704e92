"""Recordings as LeRobot datasets (v3.0): export, import, the format's layout, bad input."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import xgo_gym  # noqa: F401 - registers the environments
from xgo_gym.envs.observations import element_names
from xgo_gym.errors import RecordingError
from xgo_gym.evaluation.suite import reference_policy, run_episode
from xgo_gym.hardware import EpisodeRecorder, load_recording

pq = pytest.importorskip("pyarrow.parquet")
from xgo_gym.lerobot import read_dataset, write_dataset  # noqa: E402 - needs pyarrow

ROOT = Path(__file__).resolve().parents[1]
ENV_ID = "XGO/RiderBalance-v1"


def run_script(name: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "train" / name), *args],
        capture_output=True,
        text=True,
        timeout=300,
        env=dict(os.environ),
    )


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> list[Path]:
    """Two episodes of the served stock robot, recorded as the hardware evaluation records them."""
    folder = tmp_path_factory.mktemp("recordings")
    env = gym.make(ENV_ID, max_episode_steps=25)
    recorder = EpisodeRecorder(folder, {"env_id": ENV_ID, "observation_set": "stock"})
    rider_env = env.unwrapped
    paths = []
    for seed in (3, 4):
        recorder.start()
        episode = run_episode(
            env,
            reference_policy(env),
            seed,
            "nominal",
            on_step=lambda obs, action, reward, info: recorder.step(
                obs, action, reward, None if info["stale"] else rider_env.rider.latest_feedback_bytes
            ),
            on_reset=recorder.observe_reset,
        )
        paths.append(recorder.finish({"seed": seed, "end_reason": episode.end_reason}))
    env.close()
    return paths


def test_recordings_go_to_lerobot_and_come_back_bit_for_bit(recorded, tmp_path):
    dataset = tmp_path / "xgo" / "rider-balance"
    made = run_script(
        "export_dataset.py", "--format", "lerobot", "--recordings", *map(str, recorded),
        "--dataset-id", "xgo/rider-balance", "--root", str(dataset),
    )  # fmt: skip
    assert made.returncode == 0, made.stderr
    assert "2 episodes" in made.stdout

    info = json.loads((dataset / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 47  # the stock robot's stream
    assert info["total_episodes"] == 2 and info["total_frames"] == 50
    assert info["features"]["observation.state"]["names"] == list(element_names("stock"))
    longest = max(len(f) for path in recorded for f in load_recording(path)["raw_frames"])
    assert info["features"]["next.feedback_bytes"]["shape"] == [longest] and longest >= 45
    data = pq.read_table(dataset / "data" / "chunk-000" / "file-000.parquet").to_pydict()
    state, after = np.array(data["observation.state"]), np.array(data["next.observation.state"])
    assert np.array_equal(state[1:25], after[:24])  # a frame acts on what the step before gave
    assert data["next.done"].count(True) == 2 and data["timestamp"][24] == pytest.approx(24 / 47)
    tasks = pq.read_table(dataset / "meta" / "tasks.parquet").to_pandas()
    assert list(tasks.index) == [ENV_ID] and list(tasks["task_index"]) == [0]

    out = tmp_path / "imported"
    back = run_script("import_dataset.py", str(dataset), "--out", str(out))
    assert back.returncode == 0, back.stderr
    for original, path in zip(recorded, sorted(out.glob("episode_*.npz"))):
        a, b = load_recording(original), load_recording(path)
        for key in (
            "time",
            "initial_observation",
            "observation",
            "action",
            "reward",
            "frames",
            "frame_lengths",
        ):
            assert np.array_equal(a[key], b[key]), key
        assert a["metadata"] == b["metadata"] and b["raw_frames"][0][:2] == b"\x55\x00"


def test_a_recording_without_its_reset_observation_starts_at_its_second_step(tmp_path):
    rng = np.random.default_rng(0)
    recording = {
        "time": np.arange(4) * 0.02,
        "observation": rng.normal(size=(4, 5)).astype(np.float32),
        "action": rng.uniform(-1, 1, (4, 3)).astype(np.float32),
        "reward": rng.normal(size=4),
        "metadata": {"env_id": ENV_ID},
    }
    write_dataset(tmp_path / "d", [recording], fps=50, task=ENV_ID)
    (back,) = read_dataset(tmp_path / "d")
    assert np.array_equal(back["initial_observation"], recording["observation"][0])
    assert np.array_equal(back["observation"], recording["observation"][1:])
    assert np.array_equal(back["action"], recording["action"][1:]) and back["raw_frames"] == [b""] * 3


def test_bad_datasets_and_recordings_are_refused_and_change_nothing(tmp_path):
    good = {
        "time": np.arange(3) * 0.02,
        "initial_observation": np.zeros(5),
        "observation": np.zeros((3, 5)),
        "action": np.zeros((3, 3)),
        "reward": np.zeros(3),
        "metadata": {},
    }
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "keep.txt").write_text("mine")
    cases = (
        (taken, [good], {}, "not an empty folder"),
        (tmp_path / "a", [good, {**good, "observation": np.zeros((3, 6)), "initial_observation": np.zeros(6)}],
         {}, "observes 6 values"),
        (tmp_path / "b", [{**good, "action": np.zeros((3, 2))}], {}, "three action values"),
        (tmp_path / "c", [{**good, "time": np.array([0.0, np.nan, 0.04])}], {}, "finite times"),
        (tmp_path / "d", [good], {"fps": 47.5}, "positive integer"),
        (tmp_path / "e", [good], {"observation_names": ["x"]}, "1 observation names for 5"),
        (tmp_path / "f", [], {}, "no episodes"),
    )  # fmt: skip
    for root, recordings, options, message in cases:
        with pytest.raises(RecordingError, match=message):
            write_dataset(root, recordings, task=ENV_ID, **{"fps": 50, **options})
        assert not root.exists() or root == taken
    assert sorted(p.name for p in taken.iterdir()) == ["keep.txt"]

    with pytest.raises(RecordingError, match="not a readable LeRobot dataset"):
        read_dataset(tmp_path / "missing")
    write_dataset(tmp_path / "old", [good], fps=50, task=ENV_ID)
    info_path = tmp_path / "old" / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info_path.write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    with pytest.raises(RecordingError, match="'v2.1' dataset; this reads v3.0"):
        read_dataset(tmp_path / "old")
    refused = run_script("import_dataset.py", str(tmp_path / "old"), "--out", str(tmp_path / "out"))
    assert refused.returncode == 1 and "v2.1" in refused.stderr and not (tmp_path / "out").exists()

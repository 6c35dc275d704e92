"""Episodes as LeRobot datasets (LeRobotDataset v3.0, the convention for real-robot logs).

:func:`write_dataset` turns episodes (the hardware evaluation's recordings, or simulated ones)
into a dataset folder in the layout LeRobot's own ``LeRobotDataset(repo_id, root=FOLDER)`` reads::

    meta/info.json                          fps, features, totals, paths
    meta/stats.json                         min, max, mean, std and count of each numeric feature
    meta/tasks.parquet                      the task (the env id) and its index
    meta/episodes/chunk-000/file-000.parquet one row per episode, with its recording's metadata
    data/chunk-000/file-000.parquet          one row per step

A frame is one env step, as LeRobot's convention has it: ``observation.state`` the observation the
action was chosen on (named after the env's ``observation_structure``), ``action`` the action
(normalized set-points), then what the step gave: ``next.observation.state``, ``next.reward``,
``next.done``, ``wall_time`` (the host's clock when the step ended) and the wire bytes behind
``next.observation.state`` (``next.feedback_bytes``: the stream packet and the read replies that
completed it, zero-padded, with its length; length 0 for a stale step). ``timestamp`` is the frame index over
``fps``, as LeRobot requires; the measured time stays in ``wall_time``.

A recording holds each step's observation after it, and the reset's observation only where the
recorder was given it (``initial_observation``, recordings made since it was): a recording without
one starts the dataset's episode at its second step. :func:`read_dataset` gives the episodes back
in the recordings' own form (:func:`xgo_gym.hardware.load_recording`'s dict), bit for bit for a
recording with an initial observation.

Only pyarrow is needed (the ``calibrate`` extra); LeRobot itself is not: its ``datasets`` and
``huggingface_hub`` pins cannot share an environment with rl-zoo3's.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from xgo_gym.errors import RecordingError

__all__ = ["ACTION_NAMES", "CODEBASE_VERSION", "ROBOT_TYPE", "read_dataset", "write_dataset"]

#: The LeRobot format version written and read.
CODEBASE_VERSION = "v3.0"
#: ``info.json``'s robot type.
ROBOT_TYPE = "xgo_rider"
#: The env's action, element by element (normalized set-points).
ACTION_NAMES = ("forward_speed", "yaw_rate", "body_height")

_INFO = "meta/info.json"
_STATS = "meta/stats.json"
_TASKS = "meta/tasks.parquet"
_EPISODES = "meta/episodes/chunk-000/file-000.parquet"
_DATA = "data/chunk-000/file-000.parquet"
_CHUNK_PATTERN = "chunk-{chunk_index:03d}/file-{file_index:03d}"
#: The features every LeRobot dataset has, besides its own.
_INDEX_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
#: The column of the episodes table that keeps each recording's metadata (JSON).
_METADATA_COLUMN = "xgo_gym/metadata"


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise RecordingError(
            "LeRobot datasets need pyarrow: pip install 'xgo_gym[calibrate]' (or pip install pyarrow)"
        ) from None
    return pa, pq


def write_dataset(
    root: str | Path,
    recordings: list[dict[str, Any]],
    *,
    fps: int,
    task: str,
    observation_names: list[str] | None = None,
    robot_type: str = ROBOT_TYPE,
) -> Path:
    """Write ``recordings`` (dicts as :func:`~xgo_gym.hardware.load_recording` returns) as a
    LeRobot v3.0 dataset in the new folder ``root``; returns it.

    Args:
        root: the dataset's folder; it must not exist yet, or be empty.
        recordings: episodes, each with ``time``, ``observation``, ``action`` and ``reward`` arrays
            of one row per step, ``metadata`` (a JSON-able dict) and optionally ``raw_frames``.
        fps: the steps per second (the env's ``1 / dt``, rounded), LeRobot's ``fps``.
        task: the task's name in the dataset (the env id).
        observation_names: one name per observation element (default ``state_0``, ...).
        robot_type: ``info.json``'s robot type.
    """
    pa, pq = _pyarrow()
    root = Path(root)
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise RecordingError(f"{root} exists and is not an empty folder: a dataset is written anew")
    if not isinstance(fps, int) or isinstance(fps, bool) or fps <= 0:
        raise RecordingError(f"fps must be a positive integer (LeRobot's), got {fps!r}")
    episodes = [_checked(recording, i) for i, recording in enumerate(recordings)]
    if not episodes:
        raise RecordingError("no episodes to write")
    state_size = episodes[0]["next_state"].shape[1]
    for i, episode in enumerate(episodes):
        if episode["next_state"].shape[1] != state_size:
            raise RecordingError(
                f"episode {i} observes {episode['next_state'].shape[1]} values, episode 0 {state_size}"
            )
    names = list(observation_names) if observation_names else [f"state_{j}" for j in range(state_size)]
    if len(names) != state_size:
        raise RecordingError(f"{len(names)} observation names for {state_size} observed values")
    frame_size = max((len(f) for e in episodes for f in e["raw_frames"]), default=0)
    with_frames = frame_size > 0

    columns = _data_columns(episodes, fps, frame_size if with_frames else 0)
    features = {
        "observation.state": {"dtype": "float32", "shape": [state_size], "names": names},
        "action": {"dtype": "float32", "shape": [len(ACTION_NAMES)], "names": list(ACTION_NAMES)},
        "next.observation.state": {"dtype": "float32", "shape": [state_size], "names": names},
        "next.reward": {"dtype": "float64", "shape": [1], "names": None},
        "next.done": {"dtype": "bool", "shape": [1], "names": None},
        "wall_time": {"dtype": "float64", "shape": [1], "names": None},
    }
    if with_frames:
        features["next.feedback_bytes"] = {"dtype": "uint8", "shape": [frame_size], "names": None}
        features["next.feedback_bytes_length"] = {"dtype": "int64", "shape": [1], "names": None}
    features.update(_INDEX_FEATURES)

    root.mkdir(parents=True, exist_ok=True)
    for relative in (_DATA, _EPISODES):
        (root / relative).parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(_table(pa, columns, features), root / _DATA)
    pq.write_table(_episodes_table(pa, episodes, task), root / _EPISODES)
    pq.write_table(_tasks_table(pa, task), root / _TASKS)
    total = int(sum(len(e["time"]) for e in episodes))
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type,
        "total_episodes": len(episodes),
        "total_frames": total,
        "total_tasks": 1,
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": "data/" + _CHUNK_PATTERN + ".parquet",
        "video_path": None,
        "features": features,
    }
    (root / _INFO).write_text(json.dumps(info, indent=4))
    (root / _STATS).write_text(json.dumps(_stats(columns, features), indent=4))
    return root


def read_dataset(root: str | Path) -> list[dict[str, Any]]:
    """The episodes of a dataset :func:`write_dataset` wrote, as recordings (``time``,
    ``initial_observation``, ``observation``, ``action``, ``reward``, ``frames``,
    ``frame_lengths``, ``raw_frames``, ``metadata``); anything else is a
    :class:`~xgo_gym.errors.RecordingError`."""
    _, pq = _pyarrow()
    root = Path(root)
    try:
        info = json.loads((root / _INFO).read_text())
        data = pq.read_table(root / _DATA).to_pydict()
        table = pq.read_table(root / _EPISODES).to_pydict()
    except (OSError, ValueError) as exc:
        raise RecordingError(f"{root} is not a readable LeRobot dataset: {exc}") from None
    if info.get("codebase_version") != CODEBASE_VERSION:
        raise RecordingError(
            f"{root} is a LeRobot {info.get('codebase_version')!r} dataset; this reads {CODEBASE_VERSION}"
        )
    features = info.get("features", {})
    needed = ("observation.state", "action", "next.observation.state", "next.reward", "wall_time")
    missing = [name for name in needed if name not in features or name not in data]
    if missing or _METADATA_COLUMN not in table:
        what = missing or [_METADATA_COLUMN]
        raise RecordingError(f"{root} lacks {what[0]!r}: not a dataset of xgo_gym recordings")
    frames = "next.feedback_bytes" in data
    state = np.array(data["observation.state"], dtype=np.float32)
    next_state = np.array(data["next.observation.state"], dtype=np.float32)
    action = np.array(data["action"], dtype=np.float32)
    reward = np.array(data["next.reward"], dtype=np.float64)
    wall_time = np.array(data["wall_time"], dtype=np.float64)
    if frames:
        frame_rows = np.array(data["next.feedback_bytes"], dtype=np.uint8)
        lengths = np.array(data["next.feedback_bytes_length"], dtype=np.int64)
    recordings = []
    for begin, end, metadata in zip(
        table["dataset_from_index"], table["dataset_to_index"], table[_METADATA_COLUMN]
    ):
        rows = slice(begin, end)
        raw = (
            [row[:n].tobytes() for row, n in zip(frame_rows[rows], lengths[rows])]
            if frames
            else [b""] * (end - begin)
        )
        recordings.append(
            {
                "time": wall_time[rows],
                "initial_observation": state[begin],
                "observation": next_state[rows],
                "action": action[rows],
                "reward": reward[rows],
                "frames": np.frombuffer(b"".join(raw), dtype=np.uint8),
                "frame_lengths": np.array([len(f) for f in raw], dtype=np.int32),
                "raw_frames": raw,
                "metadata": json.loads(metadata),
            }
        )
    return recordings


def _checked(recording: dict[str, Any], i: int) -> dict[str, Any]:
    """A recording's steps as transitions: the observation each action was chosen on, and the
    step's own arrays."""
    try:
        time = np.asarray(recording["time"], dtype=np.float64)
        observation = np.asarray(recording["observation"], dtype=np.float32)
        action = np.asarray(recording["action"], dtype=np.float32)
        reward = np.asarray(recording["reward"], dtype=np.float64)
        initial = recording.get("initial_observation")
        initial = None if initial is None else np.asarray(initial, dtype=np.float32)
        metadata = recording.get("metadata", {})
        json.dumps(metadata)
    except (KeyError, TypeError, ValueError) as exc:
        raise RecordingError(f"episode {i} is not a recording: {exc}") from None
    steps = len(time)
    if observation.ndim != 2 or action.shape != (steps, len(ACTION_NAMES)) or reward.shape != (steps,):
        raise RecordingError(
            f"episode {i}: {steps} times, observations {observation.shape}, actions {action.shape}, "
            f"rewards {reward.shape}: one row of each per step, three action values"
        )
    if len(observation) != steps or not np.isfinite(time).all():
        raise RecordingError(f"episode {i}: {len(observation)} observations for {steps} finite times")
    raw = recording.get("raw_frames")
    if raw is not None and len(raw) != steps:
        raise RecordingError(f"episode {i}: {len(raw)} raw frames for {steps} steps")
    # A step without a frame (a stale one, or a simulated episode) keeps an empty one.
    raw = [bytes(f) for f in raw] if raw is not None else [b""] * steps
    if initial is not None and initial.shape != observation.shape[1:]:
        raise RecordingError(
            f"episode {i}: initial observation {initial.shape}, observations {observation.shape}"
        )
    first = 0 if initial is not None else 1  # without it, the first step's observation opens the episode
    if steps - first < 1:
        raise RecordingError(f"episode {i} has {steps} step(s): too short for a transition")
    before = np.concatenate([[initial], observation[:-1]]) if initial is not None else observation[:-1]
    return {
        "state": before,
        "next_state": observation[first:],
        "action": action[first:],
        "reward": reward[first:],
        "time": time[first:],
        "raw_frames": raw[first:],
        "metadata": metadata,
    }


def _data_columns(episodes: list[dict], fps: int, frame_size: int) -> dict[str, np.ndarray]:
    steps = [len(e["time"]) for e in episodes]
    frame_index = np.concatenate([np.arange(n) for n in steps])
    columns = {
        "observation.state": np.concatenate([e["state"] for e in episodes]),
        "action": np.concatenate([e["action"] for e in episodes]),
        "next.observation.state": np.concatenate([e["next_state"] for e in episodes]),
        "next.reward": np.concatenate([e["reward"] for e in episodes]),
        "next.done": np.concatenate([np.arange(n) == n - 1 for n in steps]),
        "wall_time": np.concatenate([e["time"] for e in episodes]),
    }
    if frame_size:
        raw = [f for e in episodes for f in e["raw_frames"]]
        padded = np.zeros((len(raw), frame_size), dtype=np.uint8)
        for row, frame in zip(padded, raw):
            row[: len(frame)] = np.frombuffer(frame, dtype=np.uint8)
        columns["next.feedback_bytes"] = padded
        columns["next.feedback_bytes_length"] = np.array([len(f) for f in raw], dtype=np.int64)
    columns["timestamp"] = (frame_index / fps).astype(np.float32)
    columns["frame_index"] = frame_index.astype(np.int64)
    columns["episode_index"] = np.repeat(np.arange(len(episodes)), steps).astype(np.int64)
    columns["index"] = np.arange(sum(steps), dtype=np.int64)
    columns["task_index"] = np.zeros(sum(steps), dtype=np.int64)
    return columns


def _table(pa, columns: dict[str, np.ndarray], features: dict):
    arrays = {}
    for name, values in columns.items():
        if features[name]["shape"] == [1]:
            arrays[name] = pa.array(values)
        else:  # a vector feature: a fixed-size list, as the format's Sequence(length=n)
            arrays[name] = pa.FixedSizeListArray.from_arrays(pa.array(values.ravel()), values.shape[1])
    return pa.table(arrays)


def _episodes_table(pa, episodes: list[dict], task: str):
    steps = np.array([len(e["time"]) for e in episodes], dtype=np.int64)
    ends = np.cumsum(steps)
    n = len(episodes)
    return pa.table(
        {
            "episode_index": pa.array(np.arange(n, dtype=np.int64)),
            "tasks": pa.array([[task]] * n, type=pa.list_(pa.string())),
            "length": pa.array(steps),
            "data/chunk_index": pa.array(np.zeros(n, dtype=np.int64)),
            "data/file_index": pa.array(np.zeros(n, dtype=np.int64)),
            "dataset_from_index": pa.array(ends - steps),
            "dataset_to_index": pa.array(ends),
            "meta/episodes/chunk_index": pa.array(np.zeros(n, dtype=np.int64)),
            "meta/episodes/file_index": pa.array(np.zeros(n, dtype=np.int64)),
            _METADATA_COLUMN: pa.array([json.dumps(e["metadata"]) for e in episodes]),
        }
    )


def _tasks_table(pa, task: str):
    """The tasks table as pandas writes it (LeRobot reads it with ``pandas.read_parquet``: the task
    string is the frame's index), written without pandas."""
    pandas_metadata = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [
            {"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
             "metadata": {"encoding": "UTF-8"}},
        ],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None},
        ],
        "attributes": {},
        "creator": {"library": "pyarrow", "version": pa.__version__},
    }  # fmt: skip
    table = pa.table({"task_index": pa.array([0], type=pa.int64()), "__index_level_0__": pa.array([task])})
    return table.replace_schema_metadata({"pandas": json.dumps(pandas_metadata)})


def _stats(columns: dict[str, np.ndarray], features: dict) -> dict:
    stats = {}
    for name, values in columns.items():
        if features[name]["dtype"] == "bool":
            values = values.astype(np.float64)
        table = np.asarray(values, dtype=np.float64).reshape(len(values), -1)
        stats[name] = {
            "min": table.min(axis=0).tolist(),
            "max": table.max(axis=0).tolist(),
            "mean": table.mean(axis=0).tolist(),
            "std": table.std(axis=0).tolist(),
            "count": [len(table)],
        }
    return stats

"""Gymnasium environments of the XGO Rider, registered from the task files in ``envs/``.

``import xgo_gym`` registers, for each task file, its id (``XGO/RiderBalance-v1``, ...) on the
simulator by default, with a vector entry point (:mod:`xgo_gym.envs.vector`), and a hardware twin
(``XGO/RiderBalanceSerial-v1``, ...) registered as nondeterministic with Gymnasium's passive
checker off, which needs ``port=...`` (and has no vector entry point: one robot per port).
"""

from __future__ import annotations

import gymnasium as gym

from xgo_gym.envs.tasks import load_task, task_files

ENTRY_POINT = "xgo_gym.envs.rider_env:RiderEnv"
#: The entry point of a task with a ``[waypoints]`` table.
WAYPOINTS_ENTRY_POINT = "xgo_gym.envs.waypoints_env:RiderWaypointsEnv"


def serial_id(task_id: str) -> str:
    """The hardware twin of an id: ``XGO/RiderBalance-v1`` -> ``XGO/RiderBalanceSerial-v1``."""
    name, _, version = task_id.rpartition("-")
    return f"{name}Serial-{version}"


#: The vector entry point of every simulation id (a string, so that specs serialize).
VECTOR_ENTRY_POINT = "xgo_gym.envs.vector:make_task_vector_env"
#: Task name -> its simulation id, as registered.
TASK_IDS: dict[str, str] = {}


def register_envs() -> list[str]:
    """Register every task of the catalogue (idempotent); returns the simulation ids."""
    ids = []
    for path in task_files():
        spec = load_task(path)
        entry_point = ENTRY_POINT if spec.waypoints is None else WAYPOINTS_ENTRY_POINT
        if spec.id not in gym.registry:
            gym.register(
                id=spec.id,
                entry_point=entry_point,
                kwargs={"task": spec.name},
                max_episode_steps=spec.max_episode_steps,
                # gym.make_vec: one batch in this process (or shared with a worker per spare core)
                vector_entry_point=VECTOR_ENTRY_POINT,
            )
            gym.register(
                id=serial_id(spec.id),
                entry_point=entry_point,
                kwargs={"task": spec.name, "backend": "serial"},
                max_episode_steps=spec.max_episode_steps,
                nondeterministic=True,
                disable_env_checker=True,
            )
        TASK_IDS[spec.name] = spec.id
        ids.append(spec.id)
    return ids


ENV_IDS = register_envs()

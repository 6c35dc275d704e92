"""The shared vector envs: SB3's (WorkerVecEnv, against DummyVecEnv) and Gymnasium's (the ids' vector
entry point, against SyncVectorEnv), the same transitions bitwise, spread over worker processes."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
from test_serve import wait_until

from xgo_gym.envs.vector import RiderVectorEnv
from xgo_gym.envs.workers import MIN_BATCH, EnvMaker, SharedEnvs
from xgo_gym.errors import ActionError, XgoError
from xgo_gym.vec_env import WorkerError, WorkerVecEnv, default_workers

ENV = "xgo_gym:XGO/RiderBalance-v1"
#: Short episodes, so that the autoreset happens within a test.
SHORT = {"max_episode_steps": 40}


def _same(a, b) -> bool:
    """Equal, arrays included (bitwise, dtype too), through dicts, lists and tuples."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return type(a) is type(b) and a.dtype == b.dtype and np.array_equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(map(_same, a, b))
    return a == b


def _pair(n_envs: int, workers: int, env_id: str = ENV, **env_kwargs):
    kwargs = {"n_envs": n_envs, "seed": 7, "env_kwargs": {**SHORT, **env_kwargs}}
    dummy = make_vec_env(env_id, vec_env_cls=DummyVecEnv, **kwargs)
    shared = make_vec_env(env_id, vec_env_cls=WorkerVecEnv, vec_env_kwargs={"workers": workers}, **kwargs)
    return dummy, shared


@pytest.mark.slow
@pytest.mark.parametrize(
    ("env_id", "n_envs", "workers"),
    [
        (ENV, 1, 0),
        (ENV, 4, 1),
        ("xgo_gym:XGO/RiderVelocity-v1", 4, 1),
        ("xgo_gym:XGO/RiderWaypoints-v1", 3, 2),
    ],
)
def test_the_same_transitions_as_dummy_vec_env_bitwise(env_id, n_envs, workers):
    dummy, shared = _pair(n_envs, workers, env_id)
    try:
        assert np.array_equal(dummy.reset(), shared.reset())
        assert _same(dummy.reset_infos, shared.reset_infos)
        rng = np.random.default_rng(0)
        ends = 0
        for _ in range(90):  # two and a bit episodes of 40 steps
            actions = rng.uniform(-1, 1, (n_envs, 3)).astype(np.float32)
            expected, got = dummy.step(actions), shared.step(actions)
            for a, b in zip(expected[:3], got[:3]):
                assert a.dtype == b.dtype and np.array_equal(a, b)
            for a, b in zip(expected[3], got[3]):
                for info in (a, b):  # Monitor's episode record holds its wall time, which differs
                    info.get("episode", {}).pop("t", None)
                assert _same(a, b)
            assert _same(dummy.reset_infos, shared.reset_infos)
            ends += int(expected[2].sum())
        assert ends >= 2 * n_envs
    finally:
        dummy.close()
        shared.close()


@pytest.mark.slow
def test_attributes_methods_and_wrappers_are_reached_in_env_order():
    envs = make_vec_env(ENV, n_envs=5, seed=0, vec_env_cls=WorkerVecEnv, vec_env_kwargs={"workers": 2})
    try:
        assert envs.get_attr("render_mode") == ["rgb_array"] * 5
        envs.set_attr("tag", "two", indices=[2])
        envs.set_attr("tag", "four", indices=[4])
        assert envs.get_attr("tag", indices=[4, 2]) == ["four", "two"]
        assert envs.env_is_wrapped(Monitor) == [True] * 5
        lengths = envs.env_method("get_episode_lengths", indices=[3, 0])
        assert lengths == [[], []]
        with pytest.raises(AttributeError):
            envs.get_attr("no_such_attribute")
        assert envs.get_attr("tag", indices=[2]) == ["two"]  # the failure lost nothing
    finally:
        envs.close()


@pytest.mark.slow
def test_a_nan_action_in_a_worker_is_raised_as_itself_and_the_envs_go_on():
    envs = make_vec_env(ENV, n_envs=2, seed=0, vec_env_cls=WorkerVecEnv, vec_env_kwargs={"workers": 1})
    try:
        envs.reset()
        actions = np.zeros((2, 3), dtype=np.float32)
        actions[1, 0] = np.nan  # env 1 lives in the worker
        started = time.monotonic()
        with pytest.raises(ActionError, match="finite"):
            envs.step(actions)
        assert time.monotonic() - started < 1.0
        envs.reset()
        obs, rewards, dones, infos = envs.step(np.zeros((2, 3), dtype=np.float32))
        assert obs.shape == (2, envs.observation_space.shape[0]) and np.isfinite(rewards).all()
    finally:
        envs.close()


@pytest.mark.slow
def test_a_dead_worker_is_a_clear_error_not_a_hang():
    envs = make_vec_env(ENV, n_envs=2, seed=0, vec_env_cls=WorkerVecEnv, vec_env_kwargs={"workers": 1})
    try:
        envs.reset()
        worker = envs.shared.processes[0]
        worker.kill()
        worker.join(timeout=5.0)
        started = time.monotonic()
        with pytest.raises(WorkerError, match="worker 1"):
            envs.step(np.zeros((2, 3), dtype=np.float32))
        assert time.monotonic() - started < 1.0
    finally:
        envs.close()


@pytest.mark.slow
def test_a_worker_outlives_neither_a_killed_training_process():
    """SIGKILL leaves no atexit to stop the workers: each must notice its line close and exit."""
    program = (
        "import sys\n"
        "from stable_baselines3.common.env_util import make_vec_env\n"
        "from xgo_gym.vec_env import WorkerVecEnv\n"
        "if __name__ == '__main__':\n"
        f"    envs = make_vec_env({ENV!r}, n_envs=3, vec_env_cls=WorkerVecEnv, vec_env_kwargs={{'workers': 2}})\n"
        "    print(*[p.pid for p in envs.shared.processes], flush=True)\n"
        "    sys.stdin.read()\n"
    )
    parent = subprocess.Popen(
        [sys.executable, "-c", program], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    try:
        workers = [int(pid) for pid in parent.stdout.readline().split()]
        assert len(workers) == 2 and all(_alive(pid) for pid in workers)
        parent.kill()
        parent.wait(timeout=10)
        wait_until(lambda: not any(_alive(pid) for pid in workers), 10.0, "the orphaned workers' exit")
    finally:
        parent.kill()


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split(") ")[-1][0] != "Z"
    except FileNotFoundError:
        return False


def test_an_unguarded_script_is_told_what_to_do(tmp_path):
    """Workers import the main module first: a script that makes a vector env at its top level
    would start workers from its workers; multiprocessing stops that, and the error says why."""
    script = tmp_path / "unguarded.py"
    script.write_text(
        'import gymnasium as gym\nimport xgo_gym\ngym.make_vec("XGO/RiderBalance-v1", num_envs=2, workers=1)\n'
    )
    result = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=120, cwd=tmp_path
    )
    assert result.returncode != 0
    assert (
        "WorkerError" in result.stderr
        and 'if __name__ == "__main__":' in result.stderr
        and "workers=0" in result.stderr
    )


@pytest.mark.slow
def test_an_env_that_cannot_be_built_is_reported_from_the_worker():
    with pytest.raises(XgoError, match="backend"):
        make_vec_env(
            ENV,
            n_envs=2,
            seed=0,
            env_kwargs={"backend": "no-such-backend"},
            vec_env_cls=WorkerVecEnv,
            vec_env_kwargs={"workers": 1},
        )


@pytest.mark.parametrize("workers", [-1, 2, 1.5, True, "1"])
def test_workers_must_leave_the_training_process_a_share(workers):
    with pytest.raises(XgoError, match="workers"):
        make_vec_env(ENV, n_envs=2, seed=0, vec_env_cls=WorkerVecEnv, vec_env_kwargs={"workers": workers})


def test_default_workers_use_the_spare_cores():
    cores = os.cpu_count() or 1
    assert default_workers(1) == 0
    assert default_workers(8) == min(7, cores - 1)


@pytest.mark.slow
def test_vec_normalize_over_workers_matches_dummy():
    dummy, shared = (VecNormalize(v) for v in _pair(4, 1))
    try:
        assert np.array_equal(dummy.reset(), shared.reset())
        for _ in range(45):
            actions = np.full((4, 3), 0.3, dtype=np.float32)
            assert np.array_equal(dummy.step(actions)[0], shared.step(actions)[0])
        assert np.array_equal(dummy.obs_rms.mean, shared.obs_rms.mean)
    finally:
        dummy.close()
        shared.close()


# ---------------------------------------------------------------------- Gymnasium's vector API


@pytest.mark.slow
@pytest.mark.parametrize(
    ("env_id", "num_envs", "workers"),
    [
        ("XGO/RiderBalance-v1", 1, 0),
        ("XGO/RiderBalance-v1", 4, 1),
        ("XGO/RiderVelocity-v1", 4, 1),
        ("XGO/RiderWaypoints-v1", 3, 2),
    ],
)
def test_the_vector_entry_point_gives_what_sync_vector_env_gives_bitwise(env_id, num_envs, workers):
    sync = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode="sync", **SHORT)
    shared = gym.make_vec(
        env_id, num_envs=num_envs, vectorization_mode="vector_entry_point", workers=workers, **SHORT
    )
    try:
        assert isinstance(shared.unwrapped, RiderVectorEnv) and shared.unwrapped.shared.workers == workers
        assert shared.single_observation_space == sync.single_observation_space
        assert (
            shared.action_space == sync.action_space
            and shared.metadata["autoreset_mode"] == sync.metadata["autoreset_mode"]
        )
        expected, got = sync.reset(seed=11), shared.reset(seed=11)
        assert _same(expected, got)
        rng = np.random.default_rng(1)
        ends = 0
        for _ in range(90):
            actions = rng.uniform(-1, 1, (num_envs, 3)).astype(np.float32)
            expected, got = sync.step(actions), shared.step(actions)
            assert _same(expected, got)
            ends += int(np.sum(expected[2] | expected[3]))
        assert ends >= 2 * num_envs
        # A partial reset: only the masked envs start again.
        mask = np.zeros(num_envs, dtype=bool)
        mask[-1] = True
        assert _same(
            sync.reset(seed=5, options={"reset_mask": mask}),
            shared.reset(seed=5, options={"reset_mask": mask}),
        )
        actions = np.zeros((num_envs, 3), dtype=np.float32)
        assert _same(sync.step(actions), shared.step(actions))
    finally:
        sync.close()
        shared.close()


def test_every_simulation_id_has_the_vector_entry_point_and_no_hardware_id_has():
    import xgo_gym
    from xgo_gym.envs import serial_id

    for env_id in xgo_gym.ENV_IDS:
        assert gym.spec(env_id).vector_entry_point is not None
        assert gym.spec(serial_id(env_id)).vector_entry_point is None  # one robot per port


def test_the_specs_still_serialize():
    import xgo_gym

    for env_id in xgo_gym.ENV_IDS:  # Minari datasets store the spec as JSON
        assert gym.envs.registration.EnvSpec.from_json(gym.spec(env_id).to_json()) == gym.spec(env_id)


@pytest.mark.slow
def test_a_task_file_given_to_make_vec_is_vectorized_under_its_id(tmp_path):
    from xgo_gym.data import task_folder

    source = (task_folder() / "rider_balance_v1.toml").read_text()
    own = tmp_path / "own.toml"
    own.write_text(source)
    envs = gym.make_vec("XGO/RiderBalance-v1", num_envs=2, task=str(own), workers=1, **SHORT)
    sync = gym.make_vec("XGO/RiderBalance-v1", num_envs=2, task=str(own), vectorization_mode="sync", **SHORT)
    try:
        assert _same(envs.reset(seed=3), sync.reset(seed=3))
        actions = np.full((2, 3), 0.2, dtype=np.float32)
        assert _same(envs.step(actions), sync.step(actions))
    finally:
        envs.close()
        sync.close()
    foreign = tmp_path / "foreign.toml"
    foreign.write_text(source.replace('id = "XGO/RiderBalance-v1"', 'id = "XGO/RiderOther-v1"'))
    assert 'id = "XGO/RiderOther-v1"' in foreign.read_text()
    with pytest.raises(XgoError, match="not registered"):
        gym.make_vec("XGO/RiderBalance-v1", num_envs=2, task=str(foreign))


@pytest.mark.slow
def test_make_vec_defaults_to_a_worker_per_spare_core_each_share_a_batch():
    # Simulated envs batch at any stream rate; the wire-time model's byte-by-byte envs do not.
    batch = gym.make_vec("XGO/RiderVelocity-v1", num_envs=2 * MIN_BATCH)
    try:  # a batch in each process, a physics thread each
        assert isinstance(batch.unwrapped, RiderVectorEnv)
        assert batch.unwrapped.shared.workers == default_workers(2 * MIN_BATCH)
        local = batch.unwrapped.shared.local
        assert local.refusal is None and local.threads == 1
    finally:
        batch.close()
    unbatched = gym.make_vec("XGO/RiderVelocity-v1", num_envs=2 * MIN_BATCH, wire_time=True)
    try:  # refused by the batch (BatchedEnvGroup.refusal): stepped one by one, shared the same way
        assert unbatched.unwrapped.shared.workers == default_workers(2 * MIN_BATCH)
        assert "wire-time" in unbatched.unwrapped.shared.local.refusal
    finally:
        unbatched.close()
    mixed = SharedEnvs([EnvMaker("XGO/RiderBalance-v1", {}), EnvMaker("XGO/RiderVelocity-v1", {})])
    try:  # a batch is one task: envs of two are shared too
        assert mixed.workers == default_workers(2)
    finally:
        mixed.close()
    envs = gym.make_vec("XGO/RiderVelocity-v1", num_envs=3, render_mode="rgb_array", batched=False)
    try:
        assert isinstance(envs.unwrapped, RiderVectorEnv)
        assert envs.unwrapped.shared.workers == default_workers(3)
        envs.reset(seed=0)
        assert envs.get_attr("render_mode") == ("rgb_array",) * 3
        assert [spec.id for spec in envs.call("spec")] == ["XGO/RiderVelocity-v1"] * 3
        envs.set_attr("tag", ["zero", "one", "two"])  # on 2 cores, envs 1 and 2 live in the worker
        assert envs.get_attr("tag") == ("zero", "one", "two")
        envs.set_attr("tag", "all")
        assert envs.get_attr("tag") == ("all",) * 3
        with pytest.raises(XgoError, match="one value per env"):
            envs.set_attr("tag", ["too", "few"])
        frames = envs.render()
        assert len(frames) == 3 and frames[0].ndim == 3
    finally:
        envs.close()


def test_a_bad_vector_request_is_a_clear_error():
    with pytest.raises(XgoError, match="num_envs"):
        gym.make_vec("XGO/RiderBalance-v1", num_envs=0, vectorization_mode="vector_entry_point")
    envs = gym.make_vec("XGO/RiderBalance-v1", num_envs=2, vectorization_mode="vector_entry_point", workers=1)
    try:
        with pytest.raises(XgoError, match="reset_mask"):
            envs.reset(options={"reset_mask": np.ones(2, dtype=bool)})  # before the first reset
        envs.reset(seed=0)
        with pytest.raises(XgoError, match="one seed per env"):
            envs.reset(seed=[1, 2, 3])
        actions = np.zeros((2, 3), dtype=np.float32)
        actions[1, 2] = np.inf
        with pytest.raises(ActionError):
            envs.step(actions)
        assert envs.step(np.zeros((2, 3), dtype=np.float32))[0].shape == (2, 15)
    finally:
        envs.close()

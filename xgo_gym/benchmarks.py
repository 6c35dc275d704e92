"""Measuring the environments: throughput against the physics bound and Hopper-v5, vector envs,
ways to step N robots' physics, PPO's speed and memory per env. The figures go to measurement files
(:mod:`xgo_gym.measurements`).
"""

from __future__ import annotations

import os
import statistics
import time

import gymnasium as gym
import mujoco
import numpy as np

from xgo_gym.envs import ENV_IDS
from xgo_gym.profiles import shipped_profile_path
from xgo_gym.sim.physics import SUBSTEPS
from xgo_gym.sim.virtual_rider import TICKS_PER_FEEDBACK

#: MuJoCo steps in one env step (20 ms): the physics-only bound of an env step.
PHYSICS_STEPS_PER_ENV_STEP = SUBSTEPS * TICKS_PER_FEEDBACK


def time_env(env: gym.Env, action: np.ndarray, steps: int) -> float:
    """Seconds per step over ``steps`` steps (resets excluded)."""
    spent = 0.0
    for _ in range(steps):
        started = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        spent += time.perf_counter() - started
        if terminated or truncated:
            env.reset()
    return spent / steps


def time_physics(
    model: mujoco.MjModel,
    source: mujoco.MjData,
    scratch: mujoco.MjData,
    steps: int,
    physics_steps: int = PHYSICS_STEPS_PER_ENV_STEP,
) -> float:
    """Seconds per env step of raw physics (``physics_steps`` MuJoCo steps), from a copy of the
    env's current state."""
    mujoco.mj_copyData(scratch, model, source)
    started = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, scratch, physics_steps)
    return (time.perf_counter() - started) / steps


#: The options the rider envs are measured with: the rich simulation stream, one frame per step,
#: which the batch steps (the stock robot's 47 a second are stepped one env at a time for now).
RIDER_OPTIONS: dict = {"robot_profile": str(shipped_profile_path("rider_rich")), "observation_set": "stream"}


def env_throughput(steps: int, trials: int, env_ids=ENV_IDS) -> list[dict]:
    """Per id: µs per step, the physics bound, the fraction of it, and speed relative to Hopper-v5.

    Env and physics trials alternate, so a burst of load on the shared machine hits both alike;
    each figure is the median over ``trials``. The last row is Hopper-v5 itself, against its own
    bound (``frame_skip`` MuJoCo steps): how near a Gymnasium env in Python gets to its physics.
    """
    hopper = gym.make("Hopper-v5")
    hopper.reset(seed=0)
    hopper_action = np.zeros(hopper.action_space.shape, dtype=np.float32)
    model, data = hopper.unwrapped.model, hopper.unwrapped.data
    scratch, frame_skip = mujoco.MjData(model), hopper.unwrapped.frame_skip
    hopper_costs, hopper_bounds = [], []
    for _ in range(trials):
        hopper_bounds.append(time_physics(model, data, scratch, steps, frame_skip))
        hopper_costs.append(time_env(hopper, hopper_action, steps))
    hopper.close()
    hopper_cost, hopper_bound = statistics.median(hopper_costs), statistics.median(hopper_bounds)
    rows = []
    for env_id in env_ids:
        env = gym.make(env_id, **RIDER_OPTIONS)
        env.reset(seed=0)
        physics = env.unwrapped.physics
        scratch = mujoco.MjData(physics.model)
        action = np.zeros(env.action_space.shape, dtype=np.float32)
        costs, bounds = [], []
        for _ in range(trials):
            bounds.append(time_physics(physics.model, physics.data, scratch, steps))
            costs.append(time_env(env, action, steps))
        env.close()
        cost, bound = statistics.median(costs), statistics.median(bounds)
        rows.append(
            {
                "env_id": env_id,
                "us_per_step": cost * 1e6,
                "steps_per_s": 1 / cost,
                "physics_us": bound * 1e6,
                "of_bound": bound / cost,
                "vs_hopper": hopper_cost / cost,
            }
        )
    rows.append(
        {
            "env_id": "Hopper-v5",
            "us_per_step": hopper_cost * 1e6,
            "steps_per_s": 1 / hopper_cost,
            "physics_us": hopper_bound * 1e6,
            "of_bound": hopper_bound / hopper_cost,
            "vs_hopper": 1.0,
        }
    )
    return rows


def time_vec_env(envs, steps: int) -> float:
    """Seconds per env-step of an SB3 vector env over ``steps`` steps with fixed actions."""
    actions = np.zeros((envs.num_envs, *envs.action_space.shape), dtype=envs.action_space.dtype)
    started = time.perf_counter()
    for _ in range(steps):
        envs.step(actions)
    return (time.perf_counter() - started) / (steps * envs.num_envs)


#: The vector env layouts :func:`vec_env_throughput` compares: WorkerVecEnv's options for each.
VEC_LAYOUTS = {
    "one by one": {"workers": 0, "batched": False},
    "batched, 1 thread": {"workers": 0, "threads": 1},
    "batched, every core": {"workers": 0},
    "two processes": {"workers": 1},
}


def vec_env_throughput(
    env_id: str,
    sizes: tuple[int, ...],
    steps: int,
    trials: int,
    physics_us: float,
    env_kwargs: dict | None = None,
) -> list[dict]:
    """Per number of envs N: µs per env-step of :class:`~xgo_gym.vec_env.WorkerVecEnv` in each of
    :data:`VEC_LAYOUTS` (the envs stepped one by one in this process; batched in this process with
    one physics thread and with a thread per core; batched in this process and one worker, a
    thread each), against the physics bound ``physics_us``, the envs made with ``env_kwargs``
    (default :data:`RIDER_OPTIONS`). The layouts alternate, trial by trial; each figure is a
    median. A process's share of fewer than :data:`~xgo_gym.envs.workers.MIN_BATCH` envs steps one
    by one whatever the layout asks."""
    env_kwargs = RIDER_OPTIONS if env_kwargs is None else env_kwargs
    from stable_baselines3.common.env_util import make_vec_env

    from xgo_gym.vec_env import WorkerVecEnv

    rows = []
    for n in sizes:
        layouts = {name: options for name, options in VEC_LAYOUTS.items() if n > 1 or not options["workers"]}
        envs = {
            name: make_vec_env(
                f"xgo_gym:{env_id}",
                n_envs=n,
                seed=0,
                vec_env_cls=WorkerVecEnv,
                vec_env_kwargs=options,
                env_kwargs=env_kwargs,
            )
            for name, options in layouts.items()
        }
        costs: dict[str, list[float]] = {name: [] for name in envs}
        for vec in envs.values():
            vec.reset()
            time_vec_env(vec, 10)  # warm up
        per_trial = max(10, steps // n)  # vector steps: about ``steps`` env-steps per trial
        for _ in range(trials):
            for name, vec in envs.items():
                costs[name].append(time_vec_env(vec, per_trial))
        for vec in envs.values():
            vec.close()
        us = {name: statistics.median(values) * 1e6 for name, values in costs.items()}
        row = {"n_envs": n, "physics_us": physics_us}
        for name in VEC_LAYOUTS:
            row[name] = us.get(name, float("nan"))
        row["scaling"] = row["batched, 1 thread"] / row["two processes"]
        rows.append(row)
    return rows


def _step_envs_alone(env_id: str, n_envs: int, steps: int, start, results) -> None:
    """One process of :func:`independent_scaling`: ``n_envs`` envs stepped in turn, timed from a
    common start; puts its seconds per env-step."""
    from xgo_gym.envs.env_group import EnvGroup
    from xgo_gym.envs.workers import EnvMaker

    group = EnvGroup([EnvMaker(env_id, RIDER_OPTIONS) for _ in range(n_envs)])
    group.reset(list(range(n_envs)), [None] * n_envs)
    space = group.envs[0].action_space
    actions = np.zeros((n_envs, *space.shape), dtype=space.dtype)
    group.step_and_reset(actions)
    start.wait()
    started = time.perf_counter()
    for _ in range(steps):
        group.step_and_reset(actions)
    results.put((time.perf_counter() - started) / (steps * n_envs))
    group.close()


def independent_scaling(env_id: str, n_envs: int, steps: int, processes: int = 2) -> float:
    """This machine's own ceiling for a vector env on ``processes`` cores: the throughput of
    ``processes`` independent processes, each stepping ``n_envs`` envs at the same time, over one
    such process's (no messages between them at all)."""
    import multiprocessing as mp

    context = mp.get_context("spawn")

    def run(count: int) -> float:
        start, results = context.Barrier(count), context.Queue()
        workers = [
            context.Process(target=_step_envs_alone, args=(env_id, n_envs, steps, start, results))
            for _ in range(count)
        ]
        for worker in workers:
            worker.start()
        costs = [results.get(timeout=600) for _ in workers]
        for worker in workers:
            worker.join()
        return sum(1.0 / cost for cost in costs)

    return run(processes) / run(1)


def physics_batching(
    env_id: str, n_envs: int, ticks: int, trials: int, threads: int | None = None
) -> list[dict]:
    """How fast the physics of ``n_envs`` robots can be stepped, per env-step (µs), by each way a
    batched simulator could step it, medians of alternating ``trials`` of ``ticks`` firmware ticks.

    The firmware closes its loop every tick (``SUBSTEPS`` mj_steps): it reads the sensors and sets
    the motors before the next. So the candidates step N states one tick at a time: a loop of
    ``mj_step`` over N ``MjData``; ``mujoco.rollout`` over the N states with one thread and with
    ``threads`` (default: every core; a persistent pool); and ``mujoco.batch`` (MuJoCo's many
    simulations of one model on a thread pool, bit-identical to the loop, with live arrays of the
    controls and sensors) with one thread and with ``threads``. For reference, a rollout of a
    whole env step at once, which only an open-loop controller could use.
    """
    from mujoco import batch, rollout

    env = gym.make(env_id, **RIDER_OPTIONS)
    env.reset(seed=0)
    model, source = env.unwrapped.physics.model, env.unwrapped.physics.data
    threads = threads or os.cpu_count() or 1
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state_size = mujoco.mj_stateSize(model, spec)
    datas = [mujoco.MjData(model) for _ in range(n_envs)]

    def fresh_states() -> np.ndarray:
        states = np.empty((n_envs, state_size))
        for data, state in zip(datas, states):
            mujoco.mj_copyData(data, model, source)
            mujoco.mj_getState(model, data, state, spec)
        return states

    def loop() -> float:
        fresh_states()
        ctrl = np.array(source.ctrl)
        started = time.perf_counter()
        for _ in range(ticks):
            for data in datas:
                data.ctrl[:] = ctrl
                mujoco.mj_step(model, data, SUBSTEPS)
                data.sensordata.tolist()  # what the firmware reads each tick
        return time.perf_counter() - started

    def wheel_travel(nthread: int, steps_per_call: int) -> float:
        states = fresh_states()
        control = np.tile(np.array(source.ctrl), (n_envs, steps_per_call, 1))
        state_out = np.empty((n_envs, steps_per_call, state_size))
        sensor_out = np.empty((n_envs, steps_per_call, model.nsensordata))
        thread_datas = [mujoco.MjData(model) for _ in range(nthread)]
        models = [model] * n_envs
        kwargs = dict(nstep=steps_per_call, state=state_out, sensordata=sensor_out, persistent_pool=True)
        rollout.rollout(models, thread_datas, states, control, **kwargs)  # starts the pool
        calls = ticks * SUBSTEPS // steps_per_call
        started = time.perf_counter()
        for _ in range(calls):
            rollout.rollout(models, thread_datas, states, control, skip_checks=True, **kwargs)
            states = state_out[:, -1]
        spent = time.perf_counter() - started
        rollout.shutdown_persistent_pool()
        return spent

    def batched(nthread: int) -> float:
        simulations = batch.Batch(model, nsim=n_envs, nthread=nthread)
        state = np.empty(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_INTEGRATION))
        mujoco.mj_getState(model, source, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        simulations.state[:] = state
        ctrl, sensordata = simulations.bind("ctrl"), simulations.bind("sensordata")
        control = np.array(source.ctrl)
        simulations.step(nstep=SUBSTEPS)  # starts the threads
        started = time.perf_counter()
        for _ in range(ticks):
            ctrl[:] = control
            simulations.step(nstep=SUBSTEPS)
            sensordata.tolist()
        return time.perf_counter() - started

    every_core = f"{threads} thread{'s' if threads > 1 else ''}"
    baseline = "loop of mj_step over MjData, per tick"
    candidates = {
        baseline: loop,
        "mujoco.rollout per tick, 1 thread": lambda: wheel_travel(1, SUBSTEPS),
        f"mujoco.rollout per tick, {every_core}": lambda: wheel_travel(threads, SUBSTEPS),
        "mujoco.batch per tick, 1 thread": lambda: batched(1),
        f"mujoco.batch per tick, {every_core}": lambda: batched(threads),
        f"mujoco.rollout per env step (open loop), {every_core}": lambda: wheel_travel(
            threads, PHYSICS_STEPS_PER_ENV_STEP
        ),
    }
    spent: dict[str, list[float]] = {name: [] for name in candidates}
    for _ in range(trials):
        for name, run in candidates.items():
            spent[name].append(run())
    env.close()
    env_steps = ticks * n_envs / TICKS_PER_FEEDBACK
    loop_us = statistics.median(spent[baseline]) / env_steps * 1e6
    rows = []
    for name, times in spent.items():
        us = statistics.median(times) / env_steps * 1e6
        rows.append({"method": name, "us_per_env_step": us, "vs_loop": loop_us / us})
    return rows


def physics_batching_table(rows: list[dict]) -> str:
    """The rows of :func:`physics_batching` as a markdown table."""
    lines = ["| physics of N robots | µs per env-step | speed vs the loop |", "|---|---|---|"]
    lines += [f"| {r['method']} | {r['us_per_env_step']:.1f} | {r['vs_loop']:.2f} |" for r in rows]
    return "\n".join(lines)


def vec_env_table(rows: list[dict], label: str = "") -> str:
    """The rows of :func:`vec_env_throughput` as a markdown table: µs per env-step and its ratio
    to the physics bound for each layout, and two processes' throughput over one (1 thread); each
    row's number of envs followed by ``label``."""
    header = " | ".join(f"{name}: µs (× bound)" for name in VEC_LAYOUTS)
    lines = [
        f"| envs | {header} | two processes / batched, 1 thread |",
        "|---" * (len(VEC_LAYOUTS) + 2) + "|",
    ]
    for row in rows:
        cells = [
            "" if np.isnan(row[name]) else f"{row[name]:.1f} ({row[name] / row['physics_us']:.2f})"
            for name in VEC_LAYOUTS
        ]
        scaling = "" if np.isnan(row["scaling"]) else f"{row['scaling']:.2f}"
        lines.append(f"| {row['n_envs']}{label} | {' | '.join(cells)} | {scaling} |")
    return "\n".join(lines)


def ppo_frames_per_second(env_id: str, timesteps: int, hyperparams: dict, vec_env: str = "workers") -> float:
    """PPO's training speed on ``env_id`` (any registered id, Hopper-v5 too) with ``hyperparams``
    (an entry of a hyperparameter file) on a short fresh run: frames per second, one torch thread."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.vec_env import VecNormalize

    from xgo_gym.training import RUN_KEYS, VEC_ENVS

    torch.set_num_threads(1)
    kwargs = {k: v for k, v in hyperparams.items() if k not in RUN_KEYS}
    module = "xgo_gym:" if env_id in ENV_IDS else ""
    envs = make_vec_env(
        f"{module}{env_id}",
        n_envs=int(hyperparams["n_envs"]),
        seed=0,
        vec_env_cls=VEC_ENVS[vec_env],
        env_kwargs=RIDER_OPTIONS if module else None,
    )
    envs = VecNormalize(envs) if hyperparams.get("normalize", True) else envs
    model = PPO(hyperparams["policy"], envs, seed=0, device="cpu", verbose=0, **kwargs)
    # A logger that writes nothing: SB3's default would leave an empty folder in /tmp per run.
    model.set_logger(Logger(None, []))
    started = time.perf_counter()
    model.learn(timesteps)
    fps = model.num_timesteps / (time.perf_counter() - started)
    envs.close()
    return fps


def _memory_growth(env_id: str, n_envs: int, batched: bool, results) -> None:
    """One process of :func:`memory_per_env`: puts the RSS growth (MiB) while its envs are made."""
    from xgo_gym.envs.workers import MIN_BATCH, EnvMaker, make_group

    def rss_mib() -> float:
        with open("/proc/self/statm") as statm:
            return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

    # Loads the libraries (and compiles the batch's kernels): the smallest group that batches.
    first = make_group([EnvMaker(env_id, RIDER_OPTIONS) for _ in range(MIN_BATCH)], batched)
    first.reset(list(range(MIN_BATCH)), [None] * MIN_BATCH)
    first.step_or_reset(np.zeros((MIN_BATCH, 3)), [False] * MIN_BATCH)
    before = rss_mib()
    group = make_group([EnvMaker(env_id, RIDER_OPTIONS) for _ in range(n_envs)], batched)
    group.reset(list(range(n_envs)), [None] * n_envs)
    group.step_or_reset(np.zeros((n_envs, 3)), [False] * n_envs)
    results.put(rss_mib() - before)


def memory_per_env(env_id: str, n_envs: int = 16, batched: bool = False) -> float:
    """Resident memory one more env costs, MiB: the growth of a fresh process's RSS while
    ``n_envs`` envs are made and reset (and, ``batched``, made into one batch and stepped once),
    divided by ``n_envs``. A fresh process, because a heap that has been used and freed (by PPO,
    say) takes new envs without growing."""
    import multiprocessing as mp

    context = mp.get_context("spawn")
    results = context.Queue()
    process = context.Process(target=_memory_growth, args=(env_id, n_envs, batched, results))
    process.start()
    growth = results.get(timeout=600)
    process.join()
    return growth / n_envs


def throughput_table(rows: list[dict]) -> str:
    """The rows of :func:`env_throughput` as a markdown table."""
    lines = [
        "| env | µs/step | steps/s | physics-only µs | of bound | vs Hopper-v5 |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        bound = "" if np.isnan(row["physics_us"]) else f"{row['physics_us']:.1f}"
        share = "" if np.isnan(row["of_bound"]) else f"{row['of_bound']:.2f}"
        lines.append(
            f"| {row['env_id']} | {row['us_per_step']:.1f} | {row['steps_per_s']:.0f} | {bound} | {share} | "
            f"{row['vs_hopper']:.2f} |"
        )
    return "\n".join(lines)

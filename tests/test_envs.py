"""Suite-wide properties of every registered environment, in the style of dm_control's suite tests."""

import copy
import math
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gymnasium_check_env

import xgo_gym
from xgo_gym.envs import serial_id
from xgo_gym.envs.observations import OBSERVATION_SETS, observation_groups
from xgo_gym.envs.rider_env import RiderEnv
from xgo_gym.envs.tasks import Randomization
from xgo_gym.errors import XgoError
from xgo_gym.protocol.profile import RICH_PROFILE

ENV_IDS = xgo_gym.ENV_IDS


def test_every_id_is_registered_with_a_time_limit():
    assert set(ENV_IDS) == {"XGO/RiderBalance-v1", "XGO/RiderVelocity-v1", "XGO/RiderWaypoints-v1"}
    for env_id in ENV_IDS:
        assert gym.spec(env_id).max_episode_steps == 1000


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_serial_twins_are_nondeterministic_and_unchecked(env_id):
    spec = gym.spec(serial_id(env_id))
    assert spec.nondeterministic and spec.disable_env_checker
    assert spec.kwargs["backend"] == "serial"
    assert not gym.spec(env_id).nondeterministic


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_check_env(env_id):
    env = gym.make(env_id)
    gymnasium_check_env(env.unwrapped, skip_render_check=True)
    env.close()


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_sb3_check_env(env_id):
    from stable_baselines3.common.env_checker import check_env

    env = gym.make(env_id)
    check_env(env, warn=True)
    env.close()


def rollout(env, seed: int, steps: int, action_seed: int = 0):
    rng = np.random.default_rng(action_seed)
    observations, rewards, infos = [], [], []
    obs, _ = env.reset(seed=seed)
    observations.append(obs)
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        observations.append(obs)
        rewards.append(reward)
        infos.append(info)
        if terminated or truncated:
            break
    return observations, rewards, infos


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_seeded_rollouts_are_bit_identical(env_id):
    a = rollout(gym.make(env_id), seed=11, steps=150)
    b = rollout(gym.make(env_id), seed=11, steps=150)
    assert len(a[0]) == len(b[0])
    assert all(np.array_equal(x, y) for x, y in zip(a[0], b[0]))
    assert a[1] == b[1]


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize(
    "copy_env", [copy.deepcopy, lambda env: pickle.loads(pickle.dumps(env))], ids=["deepcopy", "pickle"]
)
def test_a_copy_mid_episode_continues_exactly_as_the_original(env_id, copy_env):
    # As Gymnasium's MuJoCo envs: a planner or a checkpoint copies the whole simulation.
    env = gym.make(env_id, render_mode="rgb_array")
    rollout(env, seed=4, steps=25)
    env.render()  # a renderer (a GL context) is not copied: the copy opens its own
    twin = copy_env(env)
    actions = np.random.default_rng(1).uniform(-1, 1, (40, 3)).astype(np.float32)
    for action in actions:
        ours, theirs = env.step(action), twin.step(action)
        assert np.array_equal(ours[0], theirs[0])
        assert ours[1:4] == theirs[1:4]
    assert np.array_equal(env.render(), twin.render())


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_observations_stay_inside_the_space(env_id):
    env = gym.make(env_id)
    observations, _, _ = rollout(env, seed=3, steps=300)
    for obs in observations:
        assert obs.dtype == np.float32
        assert env.observation_space.contains(obs)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_reward_terms_sum_exactly_to_the_reward(env_id):
    _, rewards, infos = rollout(gym.make(env_id), seed=5, steps=100)
    for reward, info in zip(rewards, infos):
        terms = [v for k, v in info.items() if k.startswith("reward_")]
        assert len(terms) >= 3
        total = 0.0
        for value in terms:
            total += value
        assert total == reward


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_initial_state_is_randomized(env_id):
    env = gym.make(env_id)
    starts = [env.reset(seed=seed) for seed in range(16)]
    observations = [obs for obs, _ in starts]
    headings = np.array([info["heading"] for _, info in starts])
    assert len({obs.tobytes() for obs in observations}) == 16
    # Uniform in [-pi, pi): 16 draws spread over more than half the circle, in both halves.
    assert np.ptp(headings) > math.pi and (headings < 0).any() and (headings > 0).any()
    assert np.all(np.abs(headings) <= math.pi)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_observations_do_not_share_memory(env_id):
    env = gym.make(env_id)
    first, _ = env.reset(seed=0)
    second, *_ = env.step(env.action_space.sample())
    assert not np.shares_memory(first, second)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_observation_elements_are_not_constant(env_id):
    env = gym.make(env_id)
    observations, _, _ = rollout(env, seed=2, steps=400)  # longer than a command lasts
    spread = np.ptp(np.array(observations), axis=0)
    structure = env.unwrapped.observation_structure
    constant = {name for name, s in structure.items() if np.any(spread[s] == 0.0)}
    # The balance task commands standing still: its command is zero by design.
    allowed = {"command"} if env_id == "XGO/RiderBalance-v1" else set()
    assert constant <= allowed


@pytest.mark.parametrize("observation_set", list(OBSERVATION_SETS))
def test_observation_structure_covers_the_vector(observation_set):
    # The stock set needs a robot that streams the stock odometry.
    profile = None if observation_set == "stock" else RICH_PROFILE  # the default robot is the stock one
    env = RiderEnv(observation_set=observation_set, robot_profile=profile)
    total = sum(group.size for group in observation_groups(observation_set))
    assert env.observation_space.shape == (total,)
    assert total == {"stream": 18, "documented": 13, "stock": 15}[observation_set]
    covered = sorted(i for s in env.observation_structure.values() for i in range(s.start, s.stop))
    assert covered == list(range(total))


def test_simulator_truth_is_in_info_not_in_the_observation():
    env = gym.make("XGO/RiderVelocity-v1")
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([1.0, 0.0, 0.0], dtype=np.float32))
    for key in ("x_position", "y_position", "forward_velocity", "sim_time"):
        assert key in info
    assert "x_position" not in env.unwrapped.observation_structure


def test_dt_is_the_simulated_time_of_a_step_and_the_render_rate():
    env = gym.make("XGO/RiderWaypoints-v1")
    _, info = env.reset(seed=0)
    times = [info["sim_time"]] + [env.step(env.action_space.sample())[4]["sim_time"] for _ in range(47)]
    # The stock stream, 47 packets a second, sent at the end of the stock firmware's ticks (2-4
    # physics steps of 2 ms): each step whole physics steps, within a tick's 8 ms of 1/47 s.
    steps = np.diff(times) / 0.002
    assert np.allclose(steps, np.round(steps)) and np.all(np.abs(np.diff(times) - 1 / 47) <= 0.008)
    assert np.mean(np.diff(times)) == pytest.approx(env.unwrapped.dt, rel=0.02)
    # On the LQR's regular 4 ms tick: steps of 20 or 24 ms (whole ticks) in turn.
    lqr = gym.make("XGO/RiderWaypoints-v1", firmware="lqr")
    _, info = lqr.reset(seed=0)
    lqr_times = [info["sim_time"]] + [lqr.step(lqr.action_space.sample())[4]["sim_time"] for _ in range(47)]
    assert set(np.round(np.diff(lqr_times), 6)) == {0.02, 0.024}
    lqr.close()
    assert env.unwrapped.dt == pytest.approx(1 / 47) and env.metadata["render_fps"] == 47
    # The rich simulation stream comes at 50 a second: every step is 20 ms.
    rich = gym.make("XGO/RiderWaypoints-v1", robot_profile=RICH_PROFILE, observation_set="stream")
    _, info = rich.reset(seed=0)
    times = [info["sim_time"]] + [rich.step(rich.action_space.sample())[4]["sim_time"] for _ in range(10)]
    assert np.allclose(np.diff(times), rich.unwrapped.dt, rtol=0, atol=1e-9)
    assert rich.metadata["render_fps"] == round(1 / rich.unwrapped.dt) == 50


def test_actions_are_clipped_and_rate_limited():
    env = gym.make("XGO/RiderVelocity-v1", randomize=False)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([5.0, -5.0, 1.0], dtype=np.float32))
    assert info["applied_action"] == (0.25, -0.25, 0.25)
    for _ in range(5):
        _, _, _, _, info = env.step(np.array([5.0, -5.0, 1.0], dtype=np.float32))
    assert info["applied_action"] == (1.0, -1.0, 1.0)


def test_the_balance_deadzone_sends_neutral_and_stretches_the_rest():
    env = gym.make("XGO/RiderBalance-v1", randomize=False)
    env.reset(seed=0)
    spec = env.unwrapped.task.action
    assert spec.deadzone == 0.08
    _, _, _, _, info = env.step(np.array([0.07, -0.075, 0.2], dtype=np.float32))
    assert info["setpoints"][:2] == (0.0, 0.0) and info["setpoints"][2] > 0.090
    for _ in range(round(1.0 / spec.max_change)):  # rate-limited to max_change per step
        _, _, _, _, info = env.step(np.array([0.54, -1.0, 0.0], dtype=np.float32))
    speed, yaw_rate, _ = info["setpoints"]
    assert speed == pytest.approx(0.5 * spec.max_speed) and yaw_rate == pytest.approx(-spec.max_yaw_rate)
    # The robot drives as asked, the stock cascade beyond its 0.5 m/s target (42 LSB: 0.496), as
    # a P cascade on a drive with its own drag does: measured 0.612 m/s after catching up.
    speeds = [
        env.step(np.array([0.54, 0.0, 0.0], dtype=np.float32))[4]["forward_velocity"] for _ in range(200)
    ]
    assert np.mean(speeds[150:]) == pytest.approx(0.612, abs=0.03)


@pytest.mark.parametrize("bad", [[math.nan, 0, 0], [0, math.inf, 0], [0, 0, -math.inf]])
def test_non_finite_action_sends_neutral_then_raises(bad):
    env = gym.make("XGO/RiderVelocity-v1", randomize=False)
    env.reset(seed=0)
    for _ in range(5):
        env.step(np.array([1.0, 1.0, 0.0], dtype=np.float32))
    board = env.unwrapped.backend.board
    assert board.speed_setpoint > 0
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array(bad, dtype=np.float32))
    assert board.speed_setpoint == 0.0 and board.yaw_rate_setpoint == 0.0


def test_wrongly_shaped_action_is_a_clear_error():
    env = gym.make("XGO/RiderBalance-v1").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(4))


def test_a_fall_terminates_the_episode():
    env = gym.make("XGO/RiderBalance-v1", randomize=False)
    env.reset(seed=0)
    env.unwrapped.backend.board.physics.push(2.5)
    for _ in range(100):
        _, _, terminated, truncated, info = env.step(np.zeros(3, dtype=np.float32))
        if terminated:
            break
    assert terminated and not truncated
    assert info["end_reason"] in ("fallen", "tilt limit")


def test_deterministic_mode_turns_randomization_off():
    env = gym.make("XGO/RiderBalance-v1", randomize=False)
    env.reset(seed=0)
    backend = env.unwrapped.backend
    assert backend.board.motor_strength == 1.0 and backend.board.gain_scale == 1.0
    assert backend.board.latency == 0.0
    assert env.unwrapped.randomization == Randomization()


def test_randomization_overrides_apply_and_are_validated():
    env = gym.make("XGO/RiderBalance-v1", randomize=False, randomization={"latency": 0.03})
    env.reset(seed=0)
    assert env.unwrapped.backend.board.latency == 0.03
    with pytest.raises(XgoError, match="unknown randomization"):
        gym.make("XGO/RiderBalance-v1", randomization={"gravity": 3})


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"backend": "usb"}, "backend must be"),
        ({"backend": "serial"}, "needs a port"),
        ({"task": "no_such_task"}, "task file not found"),
        ({"render_mode": "ascii"}, "render_mode"),
    ],
)
def test_bad_arguments_are_clear_errors(kwargs, message):
    with pytest.raises(XgoError, match=message):
        RiderEnv(**kwargs)


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_gymnasium_vector_env_steps(mode):
    envs = gym.make_vec("XGO/RiderBalance-v1", num_envs=2, vectorization_mode=mode)
    obs, _ = envs.reset(seed=1)
    assert obs.shape == (2, 15)
    for _ in range(10):
        obs, rewards, *_ = envs.step(envs.action_space.sample())
    assert rewards.shape == (2,) and not np.array_equal(obs[0], obs[1])
    envs.close()


@pytest.mark.slow
def test_sb3_subproc_vec_env_steps():
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    # "module:id" makes each fresh worker process import xgo_gym, which registers the ids.
    envs = make_vec_env("xgo_gym:XGO/RiderVelocity-v1", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv)
    obs = envs.reset()
    for _ in range(10):
        obs, rewards, dones, infos = envs.step(np.zeros((2, 3), dtype=np.float32))
    assert obs.shape == (2, 15) and rewards.shape == (2,)
    envs.close()

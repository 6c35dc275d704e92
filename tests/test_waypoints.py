"""The waypoint task: courses, dead reckoning, the env's episode and reward, the pursuit baseline."""

import math

import gymnasium as gym
import numpy as np
import pytest
from robots import NO_STREAM

import xgo_gym  # noqa: F401 - registers the environments
from xgo_gym.envs.tasks import WaypointSpec, load_task, parse_task
from xgo_gym.envs.waypoints import DeadReckoning, course_length, draw_course
from xgo_gym.envs.waypoints_env import END_GOAL
from xgo_gym.errors import TaskFileError
from xgo_gym.evaluation.pursuit import PursuitGains, carrot, pursuit_action
from xgo_gym.evaluation.suite import reference_policy

ENV_ID = "XGO/RiderWaypoints-v1"


def test_a_course_has_the_declared_legs_and_turns():
    spec = WaypointSpec(count=5, segment_length=(0.5, 1.0), turn_deg=(20.0, 60.0), reach_radius=0.1)
    course = draw_course(spec, np.random.default_rng(3))
    legs = np.diff(np.vstack([[0.0, 0.0], course]), axis=0)
    lengths = np.hypot(legs[:, 0], legs[:, 1])
    assert course.shape == (5, 2)
    assert ((lengths >= 0.5) & (lengths <= 1.0)).all()
    headings = np.arctan2(legs[:, 1], legs[:, 0])
    turns = np.degrees(np.abs(np.diff(np.concatenate([[0.0], headings]))))
    turns = np.minimum(turns, 360 - turns)
    assert ((turns >= 20 - 1e-9) & (turns <= 60 + 1e-9)).all()
    assert course_length(course) == pytest.approx(lengths.sum())


def test_dead_reckoning_follows_an_arc_exactly_and_sees_points_from_the_robot():
    # A quarter circle of radius 1 m, left, in 50 steps: odometer and yaw grow linearly.
    reckoning = DeadReckoning(odometer=5.0, yaw=1.0)  # the frame starts wherever the robot is
    for k in range(1, 51):
        reckoning.update(5.0 + k * (math.pi / 2) / 50, 1.0 + k * (math.pi / 2) / 50)
    assert (reckoning.x, reckoning.y) == (pytest.approx(1.0, abs=1e-3), pytest.approx(1.0, abs=1e-3))
    assert reckoning.heading == pytest.approx(math.pi / 2)
    assert reckoning.path_length == pytest.approx(math.pi / 2)
    ahead, left = reckoning.to_robot_frame(np.array([1.0, 2.0]))  # 1 m further along +y
    assert (ahead, left) == (pytest.approx(1.0, abs=1e-3), pytest.approx(0.0, abs=1e-3))
    reckoning.update(math.nan, 2.0)  # a missed reading changes nothing
    assert reckoning.heading == pytest.approx(math.pi / 2)


def test_the_carrot_runs_along_the_course_and_stops_at_its_end():
    waypoints = np.array([[0.3, 0.0], [0.3, 1.0]])
    assert carrot(waypoints, 0.2) == pytest.approx((0.2, 0.0))
    assert carrot(waypoints, 0.5) == pytest.approx((0.3, 0.2))
    assert carrot(waypoints, 5.0) == pytest.approx((0.3, 1.0))
    gains = PursuitGains(cruise=1.0, lookahead=0.5, slowdown=2.0, spin=0.5)
    behind = pursuit_action(np.array([[-1.0, 0.0], [-1.0, 0.0]]), gains, 1.0, 3.0)
    assert behind[0] == 0.0 and abs(behind[1]) == pytest.approx(0.5 * math.pi / 3)  # turns on the spot
    left = pursuit_action(np.array([[1.0, 1.0], [1.0, 1.0]]), gains, 1.0, 3.0)
    assert 0 < left[0] < 1 and left[1] > 0


def test_the_pursuit_baseline_drives_the_course_to_its_goal():
    env = gym.make(ENV_ID, randomize=False)
    act = reference_policy(env)
    obs, info = env.reset(seed=4)
    course = info["course"]
    reached, index, distance, compared = 0, 0, math.hypot(*course[0]), 0
    while True:
        obs, reward, terminated, truncated, info = env.step(act(obs))
        reached += info["reward_waypoint"]
        if info["waypoint_index"] == index:  # progress: 10 per metre gained on the current waypoint
            assert info["reward_progress"] == pytest.approx(10.0 * (distance - info["distance_to_waypoint"]))
            compared += 1
        index, distance = info["waypoint_index"], info["distance_to_waypoint"]
        if terminated or truncated:
            break
    assert compared > 100
    assert terminated and not truncated and info["end_reason"] == END_GOAL and info["goal_reached"]
    assert info["waypoint_index"] == len(course) == 4 and reached == 4.0
    x, y, _ = info["odometry_pose"]
    assert math.hypot(x - course[-1][0], y - course[-1][1]) <= 0.15
    # Shorter than the course: the lookahead and the reach radius cut its corners (0.93 measured).
    assert info["path_length"] / info["course_length"] == pytest.approx(0.93, abs=0.05)
    env.close()


def test_the_observation_holds_the_next_two_waypoints_in_the_robot_frame():
    env = gym.make(ENV_ID, randomize=False)
    obs, info = env.reset(seed=0)
    first, second = obs[env.unwrapped.observation_structure["waypoints"]].reshape(2, 2)
    # At reset the robot frame is the odometry frame.
    np.testing.assert_allclose(first, info["course"][0], atol=1e-5)
    np.testing.assert_allclose(second, info["course"][1], atol=1e-5)
    for _ in range(50):  # drive off on an arc
        obs, *_, info = env.step(np.array([0.5, 0.3, 0.0], dtype=np.float32))
    x, y, heading = info["odometry_pose"]
    # It has turned left and moved on (measured on the stock firmware: 0.68 rad, 0.12 m).
    assert heading > 0.3 and x > 0.06
    target = env.unwrapped.course[info["waypoint_index"]]
    dx, dy = target[0] - x, target[1] - y
    ahead = math.cos(heading) * dx + math.sin(heading) * dy
    left = -math.sin(heading) * dx + math.cos(heading) * dy
    seen = obs[env.unwrapped.observation_structure["waypoints"]][:2]
    np.testing.assert_allclose(seen, (ahead, left), atol=1e-5)
    env.close()


def test_dead_reckoning_matches_the_simulator_within_a_tenth_of_the_path():
    env = gym.make(ENV_ID)  # randomized: payload, slopes, pushes, latency
    act = reference_policy(env)
    # Seed 0's robot tips over on the v1 body (the pursuit's gains were tuned on v0's): a tumbling
    # robot's odometry means nothing, so the courses are seeds 1-3.
    for seed in (1, 2, 3):
        obs, info = env.reset(seed=seed)
        x0, y0, h0 = info["x_position"], info["y_position"], info["heading"]
        while True:
            obs, _, terminated, truncated, info = env.step(act(obs))
            if terminated or truncated:
                break
        dx, dy = info["x_position"] - x0, info["y_position"] - y0
        true_x, true_y = math.cos(h0) * dx + math.sin(h0) * dy, -math.sin(h0) * dx + math.cos(h0) * dy
        x, y, _ = info["odometry_pose"]
        # Measured: 0.63, 1.5 and 4.8 % of the distance rolled (seeds 1-3), reckoned from the stock
        # odometry's distance and the yaw, which the stock firmware integrates only while it
        # turns faster than 2 deg/s (on the LQR board: 0.56-0.62 %).
        assert info["end_reason"] == "goal reached"
        assert math.hypot(true_x - x, true_y - y) <= 0.1 * info["path_length"]
    env.close()


def test_a_robot_without_an_odometer_reckons_from_the_odometry_register():
    # Polled, no stream at all: the distance comes from 0x0B after each poll, as on a stock robot.
    env = gym.make(ENV_ID, robot_profile=NO_STREAM, feedback="polled", observation_set="documented")
    act = reference_policy(env)
    obs, info = env.reset(seed=1)
    x0, y0, h0 = info["x_position"], info["y_position"], info["heading"]
    for _ in range(120):
        obs, _, terminated, truncated, info = env.step(act(obs))
        assert not (terminated or truncated)
    dx, dy = info["x_position"] - x0, info["y_position"] - y0
    true_x, true_y = math.cos(h0) * dx + math.sin(h0) * dy, -math.sin(h0) * dx + math.cos(h0) * dy
    x, y, _ = info["odometry_pose"]
    assert info["path_length"] > 1.0
    # Measured: 2.4 % of the distance rolled (the stock firmware's yaw, integrated only above
    # 2 deg/s, as in the test above).
    assert math.hypot(true_x - x, true_y - y) <= 0.05 * info["path_length"]
    env.close()


def test_waypoint_task_files_are_validated():
    data = _task_data()
    data["command"]["speed_range"] = [0.0, 0.5]
    with pytest.raises(TaskFileError, match="command ranges must be"):
        parse_task(data)
    data = _task_data()
    data["waypoints"]["pursuit"]["lookahead"] = -1.0
    with pytest.raises(TaskFileError, match=r"pursuit.lookahead must be a number in \[0.01, 5\]"):
        parse_task(data)
    data = _task_data()
    del data["waypoints"]["pursuit"]["spin"]
    with pytest.raises(TaskFileError, match="must give exactly"):
        parse_task(data)
    data = _task_data()
    data["waypoints"]["count"] = 2.5
    with pytest.raises(TaskFileError, match="count must be an integer"):
        parse_task(data)


def _task_data() -> dict:
    import tomllib

    return tomllib.loads(open(load_task("rider_waypoints_v1").path).read())


def test_the_env_docstring_states_the_task_files_numbers():
    from xgo_gym.envs.waypoints_env import RiderWaypointsEnv

    task = load_task("rider_waypoints_v1")
    spec = task.waypoints
    text = " ".join(RiderWaypointsEnv.__doc__.split())
    assert f"`waypoints.count` legs ({spec.count})" in text
    assert (
        f"`waypoints.segment_length` long ({spec.segment_length[0]:g} to {spec.segment_length[1]:g} m)"
        in text
    )
    assert f"`waypoints.turn_deg` ({spec.turn_deg[0]:g} to {spec.turn_deg[1]:g}°)" in text
    assert f"`waypoints.reach_radius` ({spec.reach_radius:g} m)" in text
    assert f"time limit ({task.max_episode_steps} steps, {task.max_episode_steps * 0.02:g} s)" in text
    action, velocity = task.action, load_task("rider_velocity_v1").action
    assert (action.max_speed, action.max_yaw_rate) == (velocity.max_speed, velocity.max_yaw_rate)
    assert f"(±{action.max_speed:.1f} m/s, ±{action.max_yaw_rate:.1f} rad/s at ±1)" in text


def _nominal_waypoints():
    from xgo_gym.evaluation.suite import family_env

    env = family_env("XGO/RiderWaypoints-v1", "nominal", 1000)
    env.reset(seed=0)
    return env, PursuitGains(**env.unwrapped.task.waypoints.pursuit)


def test_the_corrected_pursuit_with_no_correction_is_the_pursuit_to_within_a_step():
    from xgo_gym.evaluation.headroom import corrected_rollout
    from xgo_gym.evaluation.suite import pursuit_policy, run_episode

    env, gains = _nominal_waypoints()
    smooth, reached = corrected_rollout(env, gains, 1000, np.zeros((2, 3)), 0.3)
    counted = run_episode(env, pursuit_policy(env, gains), 1000, "nominal").metrics["time_to_goal_s"]
    # The smooth time ends where the robot crossed the reach radius, inside the last step.
    assert reached and counted - 0.02 <= smooth < counted
    # A correction that holds the speed action at 0 (the pursuit's +1 plus -1) never gets there.
    stalled, reached = corrected_rollout(env, gains, 1000, np.tile([-1.0, 0.0, 0.0], (2, 1)), 0.3)
    assert not reached and stalled > env.spec.max_episode_steps * 0.02 + 5.0
    env.close()


@pytest.mark.slow
def test_a_search_for_one_course_finds_a_faster_correction_that_replays_exactly():
    from xgo_gym.evaluation.headroom import Search, corrected_rollout, optimize_course

    env, gains = _nominal_waypoints()
    found = optimize_course(env, gains, 1000, Search(generations=3, population=8, sigma=0.15))
    # Measured on the stock firmware: 7.379 s -> 4.227 s in these 25 rollouts (on this course
    # a correction saves 3.2 s of the pursuit's 7.4; on the LQR board 4.195 -> 4.163).
    assert found.rollouts == 25 and found.correction.shape == (38, 3)
    assert 0.5 * found.pursuit_s < found.optimized_s < 0.75 * found.pursuit_s
    replayed, reached = corrected_rollout(env, gains, 1000, found.correction, 0.3)
    assert reached and replayed == found.optimized_s
    env.close()


def test_a_search_with_a_meaningless_budget_is_refused():
    from xgo_gym.errors import ParameterError
    from xgo_gym.evaluation.headroom import Search

    with pytest.raises(ParameterError, match="population >= 2"):
        Search(population=1)
    with pytest.raises(ParameterError, match="sigma > 0"):
        Search(sigma=float("nan"))


def test_a_course_the_pursuit_does_not_finish_has_no_ratio():
    from xgo_gym.evaluation.headroom import CourseHeadroom

    failed = CourseHeadroom(1012, 35.8, 4.27, False, True, 1201, np.zeros((2, 3)))
    assert math.isnan(failed.ratio)
    assert CourseHeadroom(1000, 4.0, 3.9, True, True, 1201, np.zeros((2, 3))).ratio == pytest.approx(0.975)

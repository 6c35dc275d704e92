"""The task catalogue: every file loads, and malformed task files are clear errors."""

from pathlib import Path

import pytest

from xgo_gym.envs.tasks import TaskFileError, load_task, parse_task, task_files, tomllib

GOOD = """
id = "XGO/Test-v0"
max_episode_steps = 100
[action]
max_speed = 0.5
max_yaw_rate = 1.0
height_range = [0.07, 0.11]
max_change = 0.25
[command]
speed_range = [0.0, 0.0]
yaw_rate_range = [0.0, 0.0]
resample_seconds = [1.0, 2.0]
[termination]
max_tilt = 0.6
[rewards]
upright_gate_sigma = 0.3
alive = { weight = 1.0 }
upright = { weight = 1.0, sigma = 0.1 }
[randomization]
latency = [0.0, 0.02]
"""


def test_the_catalogue_loads():
    names = [p.stem for p in task_files()]
    assert names == ["rider_balance_v1", "rider_velocity_v1", "rider_waypoints_v1"]
    for name in names:
        spec = load_task(name)
        assert spec.rewards and spec.max_episode_steps == 1000


def test_a_good_file_parses():
    spec = parse_task(tomllib.loads(GOOD))
    assert spec.id == "XGO/Test-v0" and spec.randomization.as_dict() == {"latency": (0.0, 0.02)}
    assert [t.name for t in spec.rewards] == ["alive", "upright"]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("max_episode_steps = 100", ""), "max_episode_steps is missing"),
        (("max_speed = 0.5", "max_speed = 9.0"), r"action.max_speed must be in \[0, 1.5\]"),
        (("max_speed = 0.5", 'max_speed = "fast"'), "must be a number"),
        (("height_range = [0.07, 0.11]", "height_range = [0.11, 0.07]"), "low <= high"),
        (("alive = { weight = 1.0 }", "jump = { weight = 1.0 }"), "rewards.jump is not a reward term"),
        (("upright = { weight = 1.0, sigma = 0.1 }", "upright = { weight = 1.0 }"), "takes parameters"),
        (("latency = [0.0, 0.02]", "gravity = [0.0, 0.02]"), "unknown randomization .gravity."),
        (('id = "XGO/Test-v0"', 'id = "test"'), "id must look like"),
        (("[termination]\nmax_tilt = 0.6", "[termination]\nmax_tilt = 0.6\nextra = 1"), "unknown key"),
    ],
)
def test_malformed_task_files_are_clear_errors(change, message):
    old, new = change
    with pytest.raises(TaskFileError, match=message):
        parse_task(tomllib.loads(GOOD.replace(old, new)))


def test_missing_and_invalid_files(tmp_path):
    with pytest.raises(TaskFileError, match="task file not found"):
        load_task("no_such_task")
    broken = tmp_path / "broken.toml"
    broken.write_text("id = [")
    with pytest.raises(TaskFileError, match="not valid TOML"):
        load_task(broken)


def test_the_env_docstring_reward_table_matches_the_task_files():
    import re

    from xgo_gym.envs.rider_env import RiderEnv
    from xgo_gym.envs.tasks import load_task

    tasks = {"balance": load_task("rider_balance_v1"), "velocity": load_task("rider_velocity_v1")}
    section = RiderEnv.__doc__.split("## Rewards")[1].split("## Starting State")[0]
    rows = re.findall(r"^\s*\| `(\w+)` \| [^|]*(?:\\\|[^|]*)*\| ([^|]+) \| ([^|]+) \|$", section, re.M)
    documented = {name: {"balance": b.strip(), "velocity": v.strip()} for name, b, v in rows}
    assert set(documented) == {t.name for task in tasks.values() for t in task.rewards}
    for task_name, task in tasks.items():
        declared = {t.name: t for t in task.rewards}
        for name, cells in documented.items():
            cell = cells[task_name]
            if name not in declared:
                assert cell == "-", (task_name, name)
                continue
            term = declared[name]
            expected = f"{term.weight:g}" + (
                f" (σ {term.params['sigma']:g})" if "sigma" in term.params else ""
            )
            assert cell.replace(".0 ", " ").removesuffix(".0") == expected, (task_name, name, cell)


def test_the_env_docstring_action_numbers_match_the_task_files():
    from xgo_gym.envs.rider_env import RiderEnv
    from xgo_gym.envs.tasks import load_task

    balance, velocity = load_task("rider_balance_v1").action, load_task("rider_velocity_v1").action
    section = " ".join(RiderEnv.__doc__.split("## Action Space")[1].split("## Observation Space")[0].split())
    assert (
        f"at most `action.max_change` per step ({balance.max_change:g} balance, {velocity.max_change:g} velocity)"
        in section
    )
    assert load_task("rider_waypoints_v1").action.max_change == velocity.max_change
    readme = " ".join((Path(__file__).parents[1] / "docs" / "environments.md").read_text().split())
    assert (
        f"rate-limited to {balance.max_change:g} per step (balance) or {velocity.max_change:g} (velocity"
        in readme
    )
    assert f"`±action.deadzone` ({balance.deadzone:g} balance, {velocity.deadzone:g} velocity)" in section

"""Robot profiles: the shipped default, validation, and a virtual Rider that speaks any profile."""

import json
import math
import warnings

import numpy as np
import pytest
from robots import ROBOTS

from xgo_gym.errors import ProfileError, ProfileFormatWarning
from xgo_gym.link.sim_link import SimLink
from xgo_gym.profiles import read_shipped_profile, shipped_profile_path
from xgo_gym.protocol import registers
from xgo_gym.protocol.feedback import DEFAULT_LAYOUT, FEEDBACK_FIELDS
from xgo_gym.protocol.profile import (
    DEFAULT_PROFILE,
    RICH_PROFILE,
    RobotProfile,
    named_profile,
    resolve_profile,
)
from xgo_gym.rider import Rider
from xgo_gym.sim.virtual_rider import VirtualRider

DEG = math.pi / 180


def test_the_default_profile_is_the_shipped_file_and_the_registers_follow_it():
    data = read_shipped_profile()
    assert RobotProfile.from_dict(data) == DEFAULT_PROFILE
    assert DEFAULT_PROFILE.stream == DEFAULT_LAYOUT
    assert (registers.SPEED_SIGN, registers.YAW_RATE_SIGN) == (data["speed_sign"], data["yaw_rate_sign"])
    # The stock firmware truncates the attitude to whole degrees in 0x66-0x68.
    assert registers.ATTITUDE_INT16_SCALE == data["attitude_int16_scale"] == pytest.approx(DEG)
    assert (DEFAULT_PROFILE.imu_order, DEFAULT_PROFILE.read_replies) == ("accel_attitude", "fixed")
    assert DEFAULT_PROFILE.registers["speed"].codec == registers.SPEED_CODEC
    # Round trip through a file.
    assert RobotProfile.from_dict(json.loads(json.dumps(DEFAULT_PROFILE.to_dict()))) == DEFAULT_PROFILE


@pytest.mark.parametrize("name", list(ROBOTS))
def test_every_test_robot_is_a_valid_profile_that_round_trips(name, tmp_path):
    profile = RobotProfile.from_dict(ROBOTS[name])
    assert RobotProfile.load(profile.save(tmp_path / "p.json")) == profile


def _broken(**changes):
    data = json.loads(shipped_profile_path().read_text())
    data.update(changes)
    return data


def _long_stream():
    stream = dict(read_shipped_profile()["stream"])
    stream["fields"] = [{"name": f"_f{i}", "type": "f", "scale": 1.0} for i in range(31)]  # 124 bytes
    return stream


@pytest.mark.parametrize(
    "data, message",
    [
        ({k: v for k, v in read_shipped_profile().items() if k != "speed_sign"}, "missing key 'speed_sign'"),
        (_broken(speed_sing=1), "unknown key 'speed_sing'"),
        (_broken(speed_sign=2), "'speed_sign' must be 1 or -1"),
        (_broken(yaw_rate_sign=True), "'yaw_rate_sign' must be 1 or -1"),
        (_broken(imu_order="xyz"), "'imu_order' must be one of"),
        (_broken(imu_gyro_scale=-1.0), "'imu_gyro_scale' must be a positive number"),
        (_broken(attitude_int16_scale="0.01"), "'attitude_int16_scale' must be a positive number"),
        (_broken(stream={"fields": [{"name": "speed", "type": "f"}]}), "'stream'.*not a Feedback field"),
        (_broken(stream={"fields": [{"name": "pitch", "type": "d"}]}), "'stream'.*type must be one of"),
        (_broken(stream={"fields": []}), "'stream'.*non-empty"),
        (_broken(stream=_long_stream()), "'stream'.*payload must be 1..120 bytes"),
        (
            _broken(stream={**read_shipped_profile()["stream"], "rate_hz": 0}),
            "'stream'.*rate_hz must be 1..1000",
        ),
        (
            _broken(stream={**read_shipped_profile()["stream"], "rate_hz": "50"}),
            "'stream'.*rate_hz must be 1..1000",
        ),
        ([1, 2], "must be a JSON object"),
    ],
)
def test_malformed_profiles_are_one_line_errors_naming_the_key(data, message):
    with pytest.raises(ProfileError, match=message) as caught:
        RobotProfile.from_dict(data)
    assert "\n" not in str(caught.value)


def test_unreadable_profile_files_are_clear_errors(tmp_path):
    with pytest.raises(ProfileError, match="not found"):
        RobotProfile.load(tmp_path / "missing.json")
    with pytest.raises(ProfileError, match="cannot be read"):
        RobotProfile.load(tmp_path)
    (tmp_path / "bad.json").write_text("{ nope")
    with pytest.raises(ProfileError, match="not valid JSON"):
        resolve_profile(tmp_path / "bad.json")
    with pytest.raises(ProfileError, match="a path, a dict or a RobotProfile"):
        resolve_profile(42)


def _served(profile, seed=0):
    board = VirtualRider(seed=seed, profile=profile)
    return board, Rider(SimLink(board), profile=profile)


@pytest.mark.parametrize("name", list(ROBOTS))
def test_the_virtual_rider_speaks_any_profile(name):
    profile = RobotProfile.from_dict(ROBOTS[name])
    board, rider = _served(profile)
    rider.set_feedback(True)
    feedback = rider.next_feedback()
    if profile.stream is None:
        assert feedback is None and board.counters.feedback_sent == 0
    else:
        truth = dict(zip(FEEDBACK_FIELDS, board.feedback_values()))
        for field in profile.stream.fields:
            if field.name.startswith("_"):
                continue
            # Within one wire step of the field (plus the 20 ms since the frame was sent).
            assert getattr(feedback, field.name) == pytest.approx(
                truth[field.name], abs=abs(field.scale) + 0.05
            )
    imu = rider.read_imu()
    assert np.linalg.norm(imu[:3]) == pytest.approx(9.81, abs=0.3)  # SI, whatever the wire carries
    assert rider.read("yaw_angle_int16") == pytest.approx(
        rider.read("yaw_angle"), abs=profile.attitude_int16_scale
    )


@pytest.mark.parametrize("name", ["reversed_speed", "reversed_yaw"])
def test_a_profile_changes_the_wire_not_the_physics(name):
    """The same SI command moves a robot with reversed signs the same way through a client that
    knows its profile, and the opposite way through one that assumes the default."""
    profile = RobotProfile.from_dict(ROBOTS[name])

    def motion(client_profile):
        board = VirtualRider(seed=0, profile=profile)
        # The board's write TYPE either way: this is about signs.
        rider = Rider(SimLink(board), profile=client_profile, write_type=profile.write_types[0])
        rider.set_speed(0.3)
        rider.set_yaw_rate(1.0)
        board.run(1.0)
        data = board.physics.data
        return float(data.qvel[0]), float(data.qvel[5])  # x velocity (heading 0), yaw rate

    default_board = VirtualRider(seed=0)
    rider = Rider(SimLink(default_board))
    rider.set_speed(0.3)
    rider.set_yaw_rate(1.0)
    default_board.run(1.0)
    reference = float(default_board.physics.data.qvel[0]), float(default_board.physics.data.qvel[5])
    assert motion(profile) == pytest.approx(reference, abs=0.02)
    wrong = motion(DEFAULT_PROFILE)
    flipped = 0 if name == "reversed_speed" else 1
    assert wrong[flipped] == pytest.approx(-reference[flipped], abs=0.1)
    assert reference[flipped] * wrong[flipped] < 0


def first_format(profile: dict) -> dict:
    """``profile`` as the format first published held it: no key added since."""
    return {key: value for key, value in profile.items() if key not in ("imu_order", "write_types", "name")}


def test_a_profile_of_the_first_format_loads_with_the_stated_defaults_and_a_warning_naming_each_key():
    old = first_format(ROBOTS["reversed_speed"])
    with pytest.warns(ProfileFormatWarning) as caught:
        profile = RobotProfile.from_dict(old, source="old.json")
    message = str(caught[0].message)
    assert "old.json was written before" in message
    assert "'imu_order' (loaded as 'accel_gyro')" in message and "'write_types' (loaded as [0, 1])" in message
    assert (profile.imu_order, profile.write_types, profile.speed_sign) == ("accel_gyro", (0, 1), -1)
    # A key of the first format is still required, and names itself.
    with pytest.raises(ProfileError, match="missing key 'imu_gyro_scale'"):
        RobotProfile.from_dict({k: v for k, v in old.items() if k != "imu_gyro_scale"})
    # Saved again, the file is of the current format and loads without a warning.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert RobotProfile.from_dict(profile.to_dict()) == profile


def test_scripts_take_the_shipped_profiles_by_name_and_anything_else_as_a_file(tmp_path):
    assert named_profile("stock") is DEFAULT_PROFILE and named_profile("rich") is RICH_PROFILE
    path = RICH_PROFILE.save(tmp_path / "mine.json")
    assert named_profile(str(path)).to_dict() == RICH_PROFILE.to_dict()
    with pytest.raises(ProfileError, match="not found"):
        named_profile(str(tmp_path / "stock"))

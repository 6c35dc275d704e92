"""Feedback sources (stream, polled, auto), observation sets, and the errors at reset."""

import copy
import time
import warnings

import gymnasium as gym
import numpy as np
import pytest
from fakes import Script
from robots import BARE_FRAMES, NO_STREAM, PARTIAL_STREAM, REORDERED_OTHER_ADDRESS, ROBOTS

import xgo_gym  # noqa: F401
from xgo_gym.errors import FeedbackError, FeedbackFallbackWarning, FeedbackRateWarning, WriteTypeWarning
from xgo_gym.link.base import Link
from xgo_gym.link.serial_link import SerialLink
from xgo_gym.link.sim_link import SimLink
from xgo_gym.protocol.feedback import DOCUMENTED_FIELDS
from xgo_gym.protocol.profile import RobotProfile
from xgo_gym.rider import Rider
from xgo_gym.sim.virtual_rider import VirtualRider


class DeadLink(Link):
    """A port with nothing behind it: writes vanish, reads wait out their timeout (simulated)."""

    def __init__(self) -> None:
        self.now = 0.0
        self._open = True

    def write(self, frame: bytes) -> None:
        pass

    def read(self, timeout: float) -> bytes:
        self.now += max(timeout, 0.0)
        return b""

    def clock(self) -> float:
        return self.now

    def close(self) -> None:
        self._open = False

    @property
    def is_open(self) -> bool:
        return self._open


class MisbaudedLink(DeadLink):
    """A port whose robot talks at another baud rate: every read brings bytes, none a valid frame
    (what a UART makes of a line at the wrong speed)."""

    def __init__(self, seed: int = 0) -> None:
        super().__init__()
        self.rng = np.random.default_rng(seed)

    def read(self, timeout: float) -> bytes:
        self.now += 0.01
        return bytes(self.rng.integers(0, 256, 12, dtype=np.uint8).tobytes().replace(b"\x55", b"\x54"))


def rider_for(board_profile, client_profile=None, firmware="stock", **link_options):
    profile = RobotProfile.from_dict(board_profile) if board_profile else None
    board = VirtualRider(seed=0, profile=profile, firmware=firmware)
    client = RobotProfile.from_dict(client_profile) if client_profile else board.profile
    return board, Rider(SimLink(board, **link_options), profile=client)


@pytest.mark.parametrize("obeyed, sent_first", [([1], [0, 1]), ([0], [1, 0])])
def test_a_robot_deaf_to_one_write_type_is_spoken_to_in_the_other(obeyed, sent_first):
    # Unprobed: the client's profile assumes both TYPEs and sends the other one first.
    board_profile = {**copy.deepcopy(ROBOTS["invented"]), "write_types": obeyed}
    board, rider = rider_for(board_profile, {**ROBOTS["invented"], "write_types": sent_first})
    with pytest.warns(
        WriteTypeWarning, match=f"written as TYPE 0x0{obeyed[0]}, not 0x0{sent_first[0]}"
    ) as caught:
        start = rider.start_feedback("auto")
    assert f'"write_types": [{obeyed[0]}] in the robot profile' in str(caught[0].message)
    assert start.source == "stream" and rider.write_type == obeyed[0]
    ignored = board.counters.frames_ignored
    rider.set_speed(0.5)
    rider.wait(0.2)
    assert board.speed_setpoint == pytest.approx(0.5, abs=0.02) and board.counters.frames_ignored == ignored
    rider.stop()
    rider.wait(0.05)
    assert board.speed_setpoint == 0.0


def test_a_stream_framed_otherwise_than_the_profile_says_is_named_as_such():
    board, rider = rider_for(BARE_FRAMES, ROBOTS["invented"])
    with pytest.raises(
        FeedbackError, match=r"bytes arrived that form no frame the profile expects \(TYPE 0x12"
    ):
        rider.start_feedback("stream")
    board, rider = rider_for(BARE_FRAMES, ROBOTS["invented"])
    with pytest.warns(
        FeedbackFallbackWarning, match=r"framed otherwise \(bare frames, say\): run `xgo-gym probe"
    ):
        assert rider.start_feedback("auto").source == "polled"
    # With the robot's own profile, its bare frames are its feedback.
    board, rider = rider_for(BARE_FRAMES)
    assert rider.start_feedback("stream").source == "stream" and rider.next_feedback() is not None


def test_a_robot_that_obeys_both_write_types_keeps_the_profiles_first():
    board, rider = rider_for(None)
    with warnings.catch_warnings():
        warnings.simplefilter("error", WriteTypeWarning)
        assert rider.start_feedback("stream").source == "stream"
    assert rider.write_type == 0 and board.counters.frames_ignored == 0
    assert rider.obeys_write_type(0) and rider.obeys_write_type(1)
    deaf = rider_for({**copy.deepcopy(ROBOTS["invented"]), "write_types": [1]}, ROBOTS["invented"])[1]
    deaf.use_write_type(1)
    deaf.start_feedback("stream")
    assert not deaf.obeys_write_type(0) and deaf.obeys_write_type(1)
    assert deaf.counters.feedback_frames > 0 and deaf.next_feedback() is not None


def test_a_partial_stream_is_completed_by_polling_the_registers_that_hold_the_rest():
    board, rider = rider_for(PARTIAL_STREAM)
    start = rider.start_feedback("stream")
    assert start.source == "stream" and start.completed_by == ("status", "imu")
    reads = rider.counters.reads
    feedback = rider.next_feedback()
    assert rider.counters.reads == reads + 2  # status, then the IMU: not adjacent
    for name in DOCUMENTED_FIELDS:
        assert np.isfinite(getattr(feedback, name)), name
    assert feedback.status == 1 and abs(feedback.gyro_z) < 0.2
    assert np.isnan(feedback.odometer)  # neither streamed nor held by a register


def test_polled_feedback_arrives_every_20_ms_in_two_spanning_reads():
    # The LQR firmware's regular 4 ms tick: the quantization the bound allows (a stock tick is 4-8 ms).
    board, rider = rider_for(NO_STREAM, firmware="lqr", wire_time=True)
    assert rider.start_feedback("polled").source == "polled"
    times, reads = [], rider.counters.reads
    for _ in range(50):
        feedback = rider.next_feedback()
        assert feedback is not None
        times.append(rider.latest_feedback_time)
    assert rider.span_reads is True
    assert rider.counters.reads - reads == 2 * 50
    assert np.diff(times) == pytest.approx(0.02, abs=0.0041)  # one board tick of quantization
    assert np.isnan(feedback.left_leg) and np.isfinite(feedback.pitch)
    # The bytes of each poll are kept, and decode to the same values.
    decoded = rider.profile.decode_feedback(rider.latest_feedback_bytes)
    assert decoded.pitch == feedback.pitch and decoded.gyro_z == feedback.gyro_z


def _streaming_at(rate_hz: float) -> dict:
    profile = copy.deepcopy(ROBOTS["invented"])
    profile["stream"]["rate_hz"] = rate_hz
    return profile


@pytest.mark.parametrize("rate_hz", [100.0, 200.0, 60.0])
def test_a_faster_stream_is_paced_to_a_packet_every_20_ms(rate_hz):
    # The LQR firmware: a frame at every 4 ms tick if the rate asks for it (a stock tick takes 4-8 ms).
    board, rider = rider_for(_streaming_at(rate_hz), firmware="lqr", wire_time=True)
    frames = []
    rider.frame_listener = lambda frame, t: frames.append(t)
    assert rider.start_feedback("stream").source == "stream"
    times = []
    for _ in range(100):
        assert rider.next_feedback() is not None
        times.append(rider.latest_feedback_time)
    steps = np.diff(times)
    # A step every 20 ms on average, each within a board tick (4 ms) of it but for a stream whose
    # frames are further apart than the pacing's 5 ms tolerance (60 Hz: 16.7 ms).
    assert np.mean(steps) == pytest.approx(0.02, abs=0.0005)
    if rate_hz >= 100:
        assert steps == pytest.approx(0.02, abs=0.0041)
    # The frames in between were received (and passed over), and each step got the newest one.
    assert len(frames) == pytest.approx(rate_hz * (times[-1] - frames[0]), abs=2)
    assert set(times) <= set(frames)


def test_pacing_starts_again_when_the_clock_is_set_back():
    board, rider = rider_for(_streaming_at(100.0))
    rider.start_feedback("stream")
    for _ in range(50):
        rider.next_feedback()
    board.reset()  # simulated time starts again at 0, the stream stays on
    board.feedback_enabled = True
    assert rider.next_feedback() is not None and rider.latest_feedback_time < 0.02
    times = [rider.latest_feedback_time]
    for _ in range(10):
        assert rider.next_feedback() is not None
        times.append(rider.latest_feedback_time)
    assert np.diff(times) == pytest.approx(0.02, abs=0.0041)


def test_a_slower_stream_warns_that_steps_take_longer():
    board, rider = rider_for(_streaming_at(25.0))
    with pytest.warns(FeedbackRateWarning, match="streams 25 frames per second"):
        rider.start_feedback("stream")
    times = [rider.latest_feedback_time]
    for _ in range(20):
        assert rider.next_feedback() is not None
        times.append(rider.latest_feedback_time)
    assert np.diff(times) == pytest.approx(0.04, abs=1e-9)  # every frame is a step's


def test_a_poll_that_times_out_keeps_the_bytes_of_the_packet_still_current():
    """A missed poll leaves latest_feedback as it was, and latest_feedback_bytes with it (they were
    once the failed poll's partial replies, which decode to NaN)."""
    board, rider = rider_for(NO_STREAM)
    rider.start_feedback("polled")
    kept = rider.next_feedback()
    rider.link = DeadLink()  # the line goes quiet
    assert rider.next_feedback() is None
    assert rider.latest_feedback is kept
    decoded = rider.profile.decode_feedback(rider.latest_feedback_bytes)
    assert decoded.pitch == kept.pitch and decoded.gyro_z == kept.gyro_z


def test_a_board_that_answers_only_single_registers_is_polled_register_by_register(board_factory):
    floats = {0x62 + i: np.float32(v).tobytes() for i, v in enumerate((1.0, 2.0, 3.0))}
    registers = {0x01: bytes([77]), 0x02: bytes([1]), **floats, 0x65: np.zeros(6, np.float32).tobytes()}
    board = board_factory(Script(registers=registers))
    with Rider(SerialLink(board.device), profile=NO_STREAM) as rider:
        rider.start_feedback("polled")
        feedback = rider.next_feedback(timeout=1.0)
        assert rider.span_reads is False
        assert feedback.battery == 77 and feedback.yaw == pytest.approx(np.radians(3.0))


def test_auto_takes_the_stream_when_it_matches_the_profile():
    _, rider = rider_for(ROBOTS["int16_big_endian"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert rider.start_feedback("auto").source == "stream"


def test_auto_falls_back_to_polling_and_says_what_arrived():
    _, rider = rider_for(REORDERED_OTHER_ADDRESS, client_profile=ROBOTS["invented"])
    with pytest.warns(FeedbackFallbackWarning, match=r"TYPE 0x15 ADDR 0x80 LEN 66 at 5\d/s.*xgo-gym probe"):
        start = rider.start_feedback("auto")
    assert start.source == "polled"
    assert rider.next_feedback() is not None


@pytest.mark.parametrize(
    "board, link, message",
    [
        (None, DeadLink, "no reply to a read|no bytes at all"),
        (REORDERED_OTHER_ADDRESS, None, r"match no layout.*TYPE 0x15 ADDR 0x80.*run `xgo-gym probe"),
        (NO_STREAM, None, "replies to reads but sends no stream.*feedback='polled'"),
    ],
)
def test_stream_errors_tell_the_three_failures_apart(board, link, message):
    if link is DeadLink:
        rider = Rider(DeadLink())
    else:
        _, rider = rider_for(board, client_profile=ROBOTS["invented"])
    started = time.monotonic()
    with pytest.raises(FeedbackError, match=message):
        rider.start_feedback("stream")
    assert time.monotonic() - started < 1.0


@pytest.mark.parametrize("feedback", ["stream", "polled", "auto"])
def test_bytes_that_form_no_frame_point_at_the_baud_rate(feedback):
    rider = Rider(MisbaudedLink())
    started = time.monotonic()
    with pytest.raises(
        FeedbackError, match="not one valid frame among them: the line probably runs at another baud"
    ):
        rider.start_feedback(feedback)
    assert time.monotonic() - started < 1.0


def test_a_dead_port_is_a_clear_error_in_every_mode():
    for source in ("stream", "polled", "auto"):
        with pytest.raises(FeedbackError, match="no bytes at all"):
            Rider(DeadLink()).start_feedback(source)


# ---------------------------------------------------------------- observation sets in the env


def test_an_observation_the_source_cannot_provide_is_an_error_at_make():
    # The stock robot's legs are in its stream alone; polled, no set fits it (0x65 has no gyroscope).
    with pytest.raises(FeedbackError, match=r"'left_leg'.*feedback source 'polled'.*no observation set fits"):
        gym.make("XGO/RiderBalance-v1", feedback="polled")
    with pytest.raises(FeedbackError, match=r"'left_wheel_speed'.*feedback source 'stream'"):
        gym.make(
            "XGO/RiderBalance-v1", robot_profile=PARTIAL_STREAM, feedback="stream", observation_set="stream"
        )


def test_an_auto_source_is_checked_at_reset():
    env = gym.make("XGO/RiderBalance-v1", robot_profile=NO_STREAM, feedback="auto")
    with pytest.raises(
        FeedbackError, match=r"'left_leg'.*feedback source 'polled'.*use observation_set='documented'"
    ):
        env.reset(seed=0)


@pytest.mark.parametrize("feedback", ["polled", "auto"])
def test_the_documented_set_runs_on_a_robot_without_a_stream(feedback):
    env = gym.make(
        "XGO/RiderBalance-v1", robot_profile=NO_STREAM, feedback=feedback, observation_set="documented"
    )
    obs, info = env.reset(seed=0)
    assert obs.shape == (13,) and info["feedback_source"] == "polled"
    for _ in range(100):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert env.observation_space.contains(obs) and np.isfinite(reward) and not info["stale"]
        assert not terminated
    # Rewards that need the odometer use the simulator's truth when the robot has none.
    assert np.isfinite(info["odometer"]) and np.isfinite(info["reward_drift"])


# Robots that stream every field at the rich stream's 50 Hz sample the same instants as it does.
ALIKE = [
    n
    for n, p in ROBOTS.items()
    if p["stream"] and n not in ("partial_stream", "stock") and p["stream"].get("rate_hz", 50.0) == 50.0
]


@pytest.mark.parametrize("name", ALIKE)
def test_the_same_seeded_episode_is_observed_alike_through_every_profile(name):
    def episode(profile):
        env = gym.make(
            "XGO/RiderBalance-v1", robot_profile=profile, randomize=False, observation_set="stream"
        )
        observations = [env.reset(seed=3)[0]]
        for i in range(60):
            action = np.array([0.5 if i < 30 else -0.5, 0.3, 0.0], dtype=np.float32)
            observations.append(env.step(action)[0])
        return np.array(observations), env.unwrapped.observation_structure

    reference, structure = episode(ROBOTS["invented"])
    other, _ = episode(ROBOTS[name])
    for group, part in structure.items():
        # Within the coarsest wire step of the test profiles (0.01 units or 0.01 deg).
        assert other[:, part] == pytest.approx(reference[:, part], abs=0.011), group

"""Faults on the link, bad input, soak and fuzzing: the project keeps working and says what happened."""

import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, rule

from xgo_gym.errors import LinkDisconnectedError, XgoError
from xgo_gym.link import SerialLink
from xgo_gym.link.faults import FaultInjector, FaultProfile, FaultyLink
from xgo_gym.link.sim_link import SimLink
from xgo_gym.link.soak import soak
from xgo_gym.protocol.profile import RICH_PROFILE
from xgo_gym.protocol.registers import DEG
from xgo_gym.rider import Rider
from xgo_gym.sim.virtual_rider import VirtualRider

ROOT = Path(__file__).resolve().parents[1]

DATA = bytes(range(256)) * 40


def test_no_faults_is_the_identity():
    injector = FaultInjector(FaultProfile())
    assert injector.apply(DATA) == DATA
    assert injector.counters.bytes_out == len(DATA)


def test_each_fault_is_counted_exactly():
    drops = FaultInjector(FaultProfile(drop=0.1, seed=1))
    out = drops.apply(DATA)
    assert len(out) == len(DATA) - drops.counters.dropped and drops.counters.dropped > 0
    flips = FaultInjector(FaultProfile(flip=0.05, seed=2))
    out, touched = flips.apply_with_map(DATA)
    differ = np.frombuffer(out, np.uint8) != np.frombuffer(DATA, np.uint8)
    assert differ.sum() == flips.counters.flipped == touched.sum()
    dupes = FaultInjector(FaultProfile(duplicate=0.05, seed=3))
    assert len(dupes.apply(DATA)) == len(DATA) + dupes.counters.duplicated
    bursts = FaultInjector(FaultProfile(burst=0.01, burst_length=(4, 4), seed=4))
    assert len(bursts.apply(DATA)) == len(DATA) + 4 * bursts.counters.bursts


def test_faults_are_reproducible_from_the_seed():
    profile = FaultProfile(drop=0.01, flip=0.01, duplicate=0.01, burst=0.001, seed=7)
    assert FaultInjector(profile).apply(DATA) == FaultInjector(profile).apply(DATA)


@pytest.mark.parametrize("bad", [{"drop": 1.5}, {"flip": -0.1}, {"burst_length": (0, 3)}, {"gremlins": 0.1}])
def test_invalid_fault_profiles_are_refused(bad):
    with pytest.raises((ValueError, TypeError)):
        FaultProfile.from_dict(bad)


def test_faulty_link_disconnects_and_delays():
    board = VirtualRider("flat", seed=0)
    link = FaultyLink(SimLink(board), FaultProfile(disconnect_after=0.5))
    rider = Rider(link)
    rider.set_feedback(True)
    assert rider.next_feedback() is not None
    with pytest.raises(LinkDisconnectedError, match="cut"):
        for _ in range(100):
            rider.next_feedback()
    assert not link.is_open
    delayed = FaultyLink(SimLink(VirtualRider("flat", seed=0)), FaultProfile(delay=1.0, delay_time=0.1))
    rider = Rider(delayed)
    rider.set_feedback(True)
    assert rider.next_feedback(timeout=0.05) is None  # held back
    assert rider.next_feedback(timeout=0.2) is not None
    assert delayed.counters()["receive"]["delays"] >= 1


def test_env_keeps_stepping_with_one_percent_of_bytes_corrupted():
    # The rich framed stream, whose checksum turns corrupted frames into stale steps; the nominal
    # robot, which neutral set-points keep upright (a randomized one they need not: seed 0's
    # tips over after 7 s, corrupted bytes or not).
    env = gym.make(
        "XGO/RiderVelocity-v1",
        faults={"flip": 0.01, "seed": 1},
        robot_profile=RICH_PROFILE,
        observation_set="stream",
        randomize=False,
    )
    env.reset(seed=0)
    stale = 0
    for _ in range(500):
        obs, _, terminated, truncated, info = env.step(np.zeros(3, dtype=np.float32))
        assert env.observation_space.contains(obs)
        if info["stale"]:
            stale += 1
            assert info["link"]["bad_checksum"] > 0 and info["faults"]["receive"]["flipped"] > 0
        assert not terminated and not truncated
    assert 0 < stale < 250


def test_missing_packets_end_the_episode_with_a_reason_and_neutral_setpoints():
    env = gym.make("XGO/RiderBalance-v1", faults={"seed": 1}, max_missing_packets=5, randomize=False)
    env.reset(seed=0)
    for _ in range(10):
        env.step(np.array([1.0, 0.0, 0.0], dtype=np.float32))
    backend = env.unwrapped.backend
    backend.faulty_link.receive_faults = FaultInjector(FaultProfile(drop=1.0))  # the line goes deaf
    for step in range(20):  # noqa: B007 - the last value is checked below
        _, _, terminated, truncated, info = env.step(np.array([1.0, 0.0, 0.0], dtype=np.float32))
        if truncated:
            break
    assert truncated and not terminated and step == 5
    assert "no feedback for 6 consecutive steps" in info["end_reason"]
    assert backend.board.speed_setpoint == 0.0


def test_disconnect_mid_episode_is_a_clear_error_after_a_stop_attempt():
    env = gym.make("XGO/RiderBalance-v1", faults={"disconnect_after": 0.5})
    env.reset(seed=0)
    with pytest.raises(LinkDisconnectedError, match="failed mid-episode.*neutral set-points were attempted"):
        for _ in range(100):
            env.step(np.zeros(3, dtype=np.float32))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"faults": {"drop": 2}}, "invalid fault profile"),
        ({"backend": "serial", "port": "x", "faults": {"drop": 0.1}}, "simulation only"),
    ],
)
def test_bad_fault_arguments(kwargs, message):
    from xgo_gym.envs.rider_env import RiderEnv

    with pytest.raises(XgoError, match=message):
        RiderEnv(**kwargs)


def test_soak_of_twenty_thousand_frames_of_the_rich_framed_stream():
    faults = FaultProfile(drop=0.002, flip=0.002, duplicate=0.001, burst=0.0005, seed=5)
    figures = soak(20_000, faults, robot=RICH_PROFILE)
    assert figures["ok"], figures["checks"]
    assert figures["untouched_recovered"] == figures["frames_untouched"] > 12_000
    # Measured on this seed: 15 corrupted frames through the checksum, 6 of them caught as implausible.
    assert figures["spurious_frames"] <= 30 and figures["spurious_caught_by_plausibility"] >= 3
    assert figures["sent_frames_rejected_by_plausibility"] == 0


def test_soak_of_twenty_thousand_frames_of_the_stock_stream_without_a_checksum():
    faults = FaultProfile(drop=0.002, flip=0.002, duplicate=0.001, burst=0.0005, seed=5)
    figures = soak(20_000, faults)
    assert figures["stream"].startswith("bare frames of 45 bytes")
    checks = {name: passed for name, passed in figures["checks"].items() if "plausibility" not in name}
    assert all(checks.values()), checks
    # Measured on this seed, at twice the default fault rates: of 4394 frames hit, 1436 pass the
    # framing (there is no checksum), 201 of them caught as implausible, 491 of the rest further from
    # the sent frame than a sensor's resolution; two sent frames rejected (after two plausible
    # corrupted ones in a row). The aim, 1 in 10^3 through, is far from met: see soak.md.
    hit, through = figures["frames_hit"], figures["spurious_frames"]
    assert 0.25 < through / hit < 0.4 and figures["spurious_caught_by_plausibility"] >= 100
    assert figures["spurious_accepted_harmful"] < 0.2 * hit
    assert figures["sent_frames_rejected_by_plausibility"] <= 4


def test_the_plausibility_check_rejects_impossible_feedback_but_follows_real_steps():
    from xgo_gym.protocol.feedback import FEEDBACK_FIELDS, ODOMETRY_FIELDS, Feedback
    from xgo_gym.protocol.plausibility import PlausibilityCheck

    check = PlausibilityCheck(frozenset(FEEDBACK_FIELDS) - set(ODOMETRY_FIELDS))

    def packet(**changes):
        values = dict(battery=90, status=1, left_leg=0.5, right_leg=0.5, left_wheel_speed=0, right_wheel_speed=0,
                      roll=0.0, pitch=0.0, yaw=3.1, accel_x=0, accel_y=0, accel_z=9.8, gyro_x=0, gyro_y=0,
                      gyro_z=0, odometer=0.5)  # fmt: skip
        values.update(changes)
        return Feedback(**values)

    assert check.accept(packet(), 0.00)
    assert not check.accept(packet(pitch=float("nan")), 0.02)
    assert not check.accept(packet(pitch=4.0), 0.04)  # beyond pi
    assert not check.accept(packet(battery=-1.0), 0.06)  # not a byte
    assert not check.accept(packet(gyro_z=1e25), 0.08)  # a flipped exponent bit
    assert check.accept(packet(yaw=-3.1), 0.10)  # +pi and -pi are neighbours
    assert not check.accept(packet(yaw=-3.1, pitch=0.9), 0.12)  # 0.9 rad in 20 ms: faster than any gyro
    assert check.accept(packet(yaw=-3.1, pitch=0.05), 0.14)  # the lone outlier did not move the baseline
    # A genuine step (set-origin zeroes yaw and odometer): rejected once, then followed.
    assert not check.accept(packet(yaw=0.0, odometer=0.0), 0.16)
    assert check.accept(packet(yaw=0.0, odometer=0.0), 0.18)
    # An undocumented status is a robot's, not garbage; the battery moves a percent at a time, and
    # any other step of it is taken only once a second packet confirms it.
    assert check.accept(packet(yaw=0.0, odometer=0.0, status=7, battery=89), 0.20)
    assert not check.accept(packet(yaw=0.0, odometer=0.0, status=7, battery=255), 0.22)
    assert check.accept(packet(yaw=0.0, odometer=0.0, status=7, battery=255), 0.24)
    # The battery register's initial 0xFF is a robot's too: a stream may start with it.
    assert PlausibilityCheck(frozenset({"battery"})).accept(Feedback(battery=255), 0.0)
    # A plausible packet that the next one does not continue from, where the one before it does,
    # was the odd one out: the next is taken (the baseline goes back two packets, no further).
    assert check.accept(packet(yaw=0.0, pitch=0.5, odometer=0.0, status=7, battery=255), 0.26)
    assert check.accept(packet(yaw=0.0, pitch=0.0, odometer=0.0, status=7, battery=255), 0.28)
    # Fields the source does not deliver are not checked.
    assert PlausibilityCheck(frozenset({"pitch"})).accept(Feedback(pitch=0.1), 0.0)


def test_the_client_drops_an_implausible_frame_that_passed_the_checksum():
    from xgo_gym.protocol.feedback import DEFAULT_LAYOUT, FEEDBACK_FIELDS

    board = VirtualRider(seed=0)
    rider = Rider(SimLink(board))
    rider.set_feedback(True)
    good = rider.next_feedback()
    values = list(board.feedback_values())
    values[FEEDBACK_FIELDS.index("pitch")] = 40.0  # well-formed, checksummed, impossible
    board.output += DEFAULT_LAYOUT.encode_frame(tuple(values))
    rider.poll()
    assert rider.counters.implausible_feedback == 1 and rider.latest_feedback is good
    assert rider.next_feedback() is not None and rider.counters.implausible_feedback == 1


@pytest.mark.slow
@pytest.mark.parametrize(("target", "runs"), [("fuzz_parser.py", 20_000), ("fuzz_board.py", 1_000)])
def test_bounded_fuzz_runs(target, runs):
    pytest.importorskip("atheris")
    result = subprocess.run(
        [sys.executable, str(ROOT / "fuzz" / target), f"-runs={runs}", "-seed=1"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert f"Done {runs} runs" in result.stderr


def test_busy_and_vanished_ports_are_clear_errors(board_factory):
    board = board_factory()
    with SerialLink(board.device):
        with pytest.raises(XgoError, match="busy"):
            Rider.open(board.device)


class ClientAgainstBoard(RuleBasedStateMachine):
    """Random sequences of client calls against the virtual board: nothing raises, reads agree."""

    def __init__(self):
        super().__init__()
        self.board = VirtualRider("flat", seed=0, sensor_noise=None)
        self.rider = Rider(SimLink(self.board))
        self.speed = 0.0

    @rule(speed=st.floats(-0.5, 0.5))
    def set_speed(self, speed):
        self.rider.set_speed(speed)
        self.speed = speed

    @rule(rate=st.floats(-1.0, 1.0))
    def set_yaw_rate(self, rate):
        self.rider.set_yaw_rate(rate)

    @rule(height=st.floats(0.06, 0.12))
    def set_height(self, height):
        self.rider.set_height(height)

    @rule(
        index=st.integers(1, 4),
        color=st.tuples(st.integers(0, 255), st.integers(0, 255), st.integers(0, 255)),
    )
    def set_led(self, index, color):
        self.rider.set_led(index, color)

    @rule(on=st.booleans())
    def feedback(self, on):
        self.rider.set_feedback(on)

    @rule(seconds=st.floats(0.0, 0.3))
    def wait(self, seconds):
        self.board.run(seconds)

    @rule()
    def read_battery(self):
        assert 0 <= self.rider.read_battery() <= 100

    @rule()
    def read_attitude(self):
        roll, pitch, _ = self.rider.read_attitude()
        assert abs(roll) < 60 * DEG and abs(pitch) < 90 * DEG

    @rule()
    def stop(self):
        self.rider.stop()
        self.speed = 0.0

    @invariant()
    def board_holds_what_the_client_sent(self):
        # Within rounding (half a step) plus the firmware's deadband (one step) of one byte.
        assert abs(self.board.speed_setpoint - self.speed) <= 1.6 * (3.0 / 254)


ClientAgainstBoard.TestCase.settings = settings(max_examples=40, stateful_step_count=30, deadline=None)
TestClientAgainstBoard = ClientAgainstBoard.TestCase


def fake_run(folder: Path) -> Path:
    """A run folder whose model file is garbage."""
    import json

    folder.mkdir()
    (folder / "config.json").write_text(
        json.dumps({"args": {"algo": "ppo", "env_id": "XGO/RiderBalance-v1"}})
    )
    (folder / "final_model.zip").write_bytes(b"this is not a zip file")
    (folder / "normalization.json").write_text("{}")
    return folder


@pytest.mark.slow
@pytest.mark.parametrize("tool", ["evaluate.py", "export.py"])
def test_corrupt_model_files_are_clear_errors(tmp_path, tool):
    run = fake_run(tmp_path / "run")
    argv = ["--run", str(run)] if tool == "evaluate.py" else [str(run)]
    result = subprocess.run(
        [sys.executable, str(ROOT / "train" / tool), *argv], capture_output=True, text=True
    )
    assert result.returncode != 0
    assert "cannot load the model" in result.stderr and "Traceback" not in result.stderr


def test_a_port_vanishing_mid_hardware_run_is_reported_and_the_recording_kept(tmp_path):
    from test_hardware import hardware_run
    from test_serve import served_in_thread, wait_until

    from xgo_gym.hardware import load_recording

    with served_in_thread() as (device, board, pull_the_adapter):
        process = subprocess.Popen(
            hardware_run(device, tmp_path, 1, 5000),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        # Three set-point writes a step (and 7 to start): 27 steps, the episode under way.
        wait_until(lambda: board.counters.writes_applied > 90, deadline=30, what="27 steps of the episode")
        pull_the_adapter()
        out, err = process.communicate(timeout=60)
    assert process.returncode == 1
    assert "hardware evaluation stopped" in err and "Traceback" not in err
    data = load_recording(tmp_path / "episode_000.npz")
    assert len(data["observation"]) > 20 and data["metadata"]["end_reason"].startswith("error: ")

"""``xgo-gym probe`` against virtual Riders that differ from the default in every assumed way."""

import copy
import json
import math
import re
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from robots import ROBOTS
from test_feedback_sources import DeadLink, MisbaudedLink
from test_serve import served, served_in_thread

from xgo_gym import probe as probing
from xgo_gym.errors import ProbeError
from xgo_gym.hardware import load_recording
from xgo_gym.link.sim_link import SimLink
from xgo_gym.probe.readonly import find_bare_frames
from xgo_gym.protocol.profile import DEFAULT_PROFILE, RobotProfile
from xgo_gym.protocol.registers import REGISTERS, Access
from xgo_gym.rider import Rider
from xgo_gym.sim import DEFAULT_FIRMWARE, FIRMWARE_VERSIONS
from xgo_gym.sim.virtual_rider import VirtualRider

ROOT = Path(__file__).resolve().parents[1]
#: Fields a polled register checks (2 % in the issue) and those checked against the model (20 %).
REGISTER_CHECKED = {"battery", "status", "roll", "pitch", "yaw", "accel_x", "accel_y", "accel_z",
                    "gyro_x", "gyro_y", "gyro_z"}  # fmt: skip


def probe_command(port: str, *args: str) -> list[str]:
    return [sys.executable, "-m", "xgo_gym", "probe", "--port", port, *args]


def offsets(layout):
    position, out = 0, {}
    for field in layout.fields:
        out[field.name] = (position, field.type, field.scale)
        position += struct.calcsize(field.type)
    return out


def assert_recovered(probed: RobotProfile, true: RobotProfile) -> None:
    """The probed profile is the true one: every field, offset, type, byte order, sign and unit."""
    for key in ("speed_sign", "yaw_rate_sign", "imu_order", "write_types", "read_replies"):
        assert getattr(probed, key) == getattr(true, key), key
    # A robot whose 0x65 holds the attitude has no gyroscope scale to recover.
    scales = ("imu_accel_scale", "attitude_int16_scale") + (
        () if true.imu_order == "accel_attitude" else ("imu_gyro_scale",)
    )
    for key in scales:
        assert getattr(probed, key) == pytest.approx(getattr(true, key), rel=1e-9), key
    if true.stream is None:
        assert probed.stream is None
        return
    assert (probed.stream.frame_type, probed.stream.addr) == (true.stream.frame_type, true.stream.addr)
    assert probed.stream.byte_order == true.stream.byte_order
    # Exact in simulated time, and 100.0 for 100 over a pty in real time (3 runs, 2026-12-13).
    assert probed.stream.rate_hz == pytest.approx(true.stream.rate_hz, abs=0.2)
    assert probed.stream.payload_size == true.stream.payload_size
    got, want = offsets(probed.stream), offsets(true.stream)
    assert {n for n in got if not n.startswith("_")} == set(want)
    for name, (offset, kind, scale) in want.items():
        assert got[name][:2] == (offset, kind), name
        # Measured: every scale snaps to its exact round unit (the issue allows 2 % and 20 %).
        assert got[name][2] == pytest.approx(scale, rel=1e-9), name


def firmware_for(profile: RobotProfile) -> str:
    """The stock firmware for the stock robot's wire; the test robots' invented wires stand for
    other firmwares, run by the emulation's LQR (smooth, regular: the probe's own test bench)."""
    return "stock" if profile.stream == DEFAULT_PROFILE.stream else "lqr"


def probe_in_process(profile: RobotProfile, seed: int = 0) -> tuple[dict, VirtualRider]:
    board = VirtualRider(seed=seed, profile=profile, firmware=firmware_for(profile))
    rider = Rider(SimLink(board, wire_time=True))  # the client starts from the default profile
    return probing.probe(rider, move=True), board


@pytest.mark.slow
@pytest.mark.parametrize("name", list(ROBOTS))
def test_probe_recovers_every_robot_profile(name):
    true = RobotProfile.from_dict(ROBOTS[name])
    report, board = probe_in_process(true)
    assert_recovered(report["profile"], true)
    evidence = report["evidence"]
    for key in (
        "speed_sign",
        "yaw_rate_sign",
        "imu_order",
        "imu_accel_scale",
        "imu_gyro_scale",
        "read_replies",
    ):
        if key == "imu_gyro_scale" and true.imu_order == "accel_attitude":
            assert evidence[key]["confidence"] == "unsettled" and "no gyroscope" in evidence[key]["evidence"]
            continue
        assert evidence[key]["confidence"] == "high", (key, evidence[key])
    if true.stream is not None:
        fields = evidence["stream"]["fields"]
        completed = {n for n, f in fields.items() if f["evidence"].startswith("not told apart")}
        # The stock firmware's forward acceleration chatters with its wheel commands at each tick:
        # the stream and the polls disagree on it, and the shipped layout places it.
        assert completed == ({"accel_x"} if name == "stock" else set())
        assert evidence["stream"]["unexplained_bytes"] == []
        assert evidence["stream"]["confidence"] == ("low" if completed else "high")
        # Each IMU field stands out from every candidate elsewhere in the frame (the same bytes read
        # as another type do not count as a rival).
        for axis in (
            {"accel_x", "accel_y", "accel_z", "gyro_x", "gyro_y", "gyro_z"} & set(fields)
        ) - completed:
            text = fields[axis]["evidence"]
            margin = float(re.search(r"leaves ([0-9.]+|inf)x", text).group(1))
            # The stock robot's accel y leaves its rival 2.0x the error (seed 0), its x 2.7x.
            assert margin > (1.5 if name == "stock" else 2.0), (axis, text)
    # The robot was left standing and neutral.
    assert board.status == 1
    assert all(board.memory[a] == b"\x80" for a in (0x30, 0x32, 0x35, 0x36))
    assert "matches the profile" in probing.format_report(report) or name != "stock"


def test_the_read_only_probe_moves_nothing_and_reports_the_stream():
    board = VirtualRider(seed=0, profile=RobotProfile.from_dict(ROBOTS["reordered_other_address"]))
    rider = Rider(SimLink(board, wire_time=True))
    report = probing.probe(rider, move=False)
    ro = report["read_only"]
    assert "profile" not in report
    assert board.memory[0x30] == b"\x80" and abs(board.physics.data.qvel[0]) < 0.05
    assert ro["firmware"] == FIRMWARE_VERSIONS[DEFAULT_FIRMWARE] and ro["span_reads"] is True
    (stream,) = ro["stream"]["groups"]
    assert (stream["type"], stream["addr"], stream["len"]) == ("0x15", "0x80", 66)
    assert stream["frames_per_s"] == pytest.approx(50, abs=1) and not stream["matches_profile"]
    assert 0 < ro["read_latency_ms"]["p50"] <= ro["read_latency_ms"]["p99"] < 20
    readable = [r for r in REGISTERS if r.access is Access.READ]
    assert len(ro["registers"]) == len(readable) == 11 and all(  # 0x0B, the stock odometry, too
        v is not None for v in ro["registers"].values()
    )


def test_probe_where_nothing_answers_is_a_clear_error_within_a_second():
    started = time.monotonic()
    with pytest.raises(ProbeError, match="nothing answers.*port, the power switch and the baud"):
        probing.probe(Rider(DeadLink()), move=True)
    assert time.monotonic() - started < 1.0


def test_a_streamless_robot_deaf_to_the_documented_write_type_is_found_out_by_its_turn():
    true = RobotProfile.from_dict({**copy.deepcopy(ROBOTS["no_stream"]), "write_types": [1]})
    report, board = probe_in_process(true)
    assert_recovered(report["profile"], true)
    evidence = report["evidence"]["write_types"]
    assert (
        evidence["confidence"] == "high"
        and "only when written as TYPE 0x01, not 0x00" in evidence["evidence"]
    )
    assert "writes: unknown (not tested: no stream to switch off and on)" in probing.format_report(report)
    assert all(board.memory[a] == b"\x80" for a in (0x30, 0x32, 0x35, 0x36))


class _NoVersionLink(SimLink):
    """A robot that answers every read but one of its firmware version (0x07)."""

    def write(self, frame):
        if (frame[3], frame[4]) != (0x02, 0x07):
            super().write(frame)


def test_a_robot_that_does_not_say_its_firmware_is_probed_all_the_same():
    board = VirtualRider(seed=0)
    report = probing.probe(Rider(_NoVersionLink(board, wire_time=True)), move=True)
    assert report["read_only"]["firmware"] is None and "interrupted" not in report
    assert_recovered(report["profile"], board.profile)
    assert probing.format_report(report).startswith("firmware unreadable (0x07 does not answer), battery")


class _EchoingLink(SimLink):
    """A line that brings back every byte the host sends, before the board's (a half-duplex
    adapter's loopback)."""

    def __init__(self, board, **options):
        super().__init__(board, **options)
        self.echo = b""

    def write(self, frame):
        super().write(frame)
        self.echo += bytes(frame)

    def read(self, timeout):
        echo, self.echo = self.echo, b""
        return echo + super().read(timeout)


@pytest.mark.slow
def test_a_line_that_echoes_the_hosts_frames_is_probed_and_streams_all_the_same():
    invented = RobotProfile.from_dict(ROBOTS["invented"])  # a framed stream
    board = VirtualRider(seed=0, profile=invented, firmware=firmware_for(invented))
    rider = Rider(_EchoingLink(board, wire_time=True))
    report = probing.probe(rider, move=True)
    assert_recovered(report["profile"], board.profile)
    echoed = [g for g in report["read_only"]["stream"]["groups"] if g["echo"]]
    assert echoed and all(g["type"] == "0x00" for g in echoed)
    assert report["read_only"]["stream"]["stream"]["type"] == "0x12"
    assert "the line echoes what it sends" in probing.format_report(report)
    rider = Rider(rider.link, profile=report["profile"])
    assert rider.start_feedback("auto").source == "stream"
    times = [rider.next_feedback() and board.time for _ in range(10)]
    assert np.allclose(np.diff(times), 0.02, atol=1e-6)


class _InterruptingLink(SimLink):
    """A link whose host is interrupted (Ctrl-C) once the robot has been moving for ``after`` s."""

    def __init__(self, board, after):
        super().__init__(board)
        self.after, self.moving_since = after, None

    def write(self, frame):
        super().write(frame)
        if frame[4] == 0x32 and frame[5] != 0x80 and self.moving_since is None:
            self.moving_since = self.board.time
        if self.moving_since is not None and self.board.time - self.moving_since > self.after:
            self.after = math.inf
            raise KeyboardInterrupt


def test_probe_interrupted_mid_motion_sends_neutral_and_keeps_a_partial_report():
    board = VirtualRider(seed=0)
    report = probing.probe(Rider(_InterruptingLink(board, after=0.5)), move=True)
    assert "Ctrl-C" in report["interrupted"] and "profile" not in report
    assert report["read_only"]["firmware"] == FIRMWARE_VERSIONS[DEFAULT_FIRMWARE]
    assert all(board.memory[a] == b"\x80" for a in (0x30, 0x32, 0x35, 0x36))
    assert board.yaw_rate_setpoint == 0.0


class _PushingLink(SimLink):
    """Knocks the robot over half a second into the probe's motions."""

    def read(self, timeout):
        if self.board.time > 4.0 and not getattr(self, "pushed", False):
            self.pushed = True
            self.board.physics.push(3.0)
        return super().read(timeout)


def test_a_robot_that_falls_during_the_probe_stops_it_with_a_clear_message():
    board = VirtualRider(seed=0)
    report = probing.probe(Rider(_PushingLink(board)), move=True)
    assert "fell during the probe" in report["interrupted"] and "profile" not in report
    assert all(board.memory[a] == b"\x80" for a in (0x30, 0x32, 0x35, 0x36))


def test_a_stock_robot_on_its_face_stops_the_probe_by_its_tilt():
    # Its status still says balancing (the stock tilt check wants the roll beyond 60 deg too).
    board = VirtualRider(seed=0, firmware="stock")
    report = probing.probe(Rider(_PushingLink(board)), move=True)
    assert "fell during the probe (tilted" in report["interrupted"] and "profile" not in report
    assert all(board.memory[a] == b"\x80" for a in (0x30, 0x32, 0x35, 0x36))


@pytest.mark.realtime
@pytest.mark.slow
def test_probe_command_over_a_pty_writes_the_robot_profile(tmp_path):
    true = RobotProfile.from_dict(ROBOTS["int16_big_endian"])
    served_profile = true.save(tmp_path / "true.json")
    # An invented wire stands for another firmware: served on the LQR, as in process (firmware_for).
    with served("--profile", str(served_profile), "--firmware", firmware_for(true)) as (device, _):
        out = tmp_path / "robot.json"
        result = subprocess.run(
            probe_command(device, "--move", "--yes", "--out", str(out)),
            capture_output=True,
            text=True,
            timeout=120,
        )
    assert result.returncode == 0, result.stderr
    # Over a real-time pty the stream and the polls sample the IMU at instants the host's timing
    # moves, so a mostly-noise field (accel_y) is explained only in part; it rates medium when no
    # candidate elsewhere in the frame comes near it (8 runs, 6 of them on a loaded machine,
    # 2026-12-13: all rated high, accel_y's margin 3.3-25x).
    assert re.search(r"^stream layout \[(high|medium)\]", result.stdout, re.M), result.stdout
    assert "speed_sign: 1 [high]" in result.stdout
    assert_recovered(RobotProfile.load(out), true)
    report = json.loads((tmp_path / "robot.probe.json").read_text())
    assert report["read_only"]["stream"]["stream"]["len"] == 40


def test_a_probe_of_a_robot_at_another_baud_rate_says_so():
    with pytest.raises(ProbeError, match="nothing answers on this port.*another baud rate"):
        probing.probe(Rider(MisbaudedLink()), move=False)


def test_the_probe_finds_the_baud_rate_the_robot_answers_at():
    opened, riders = [], []

    def open_rider(rate):
        opened.append(rate)
        link = SimLink(VirtualRider(seed=0)) if rate == 460800 else MisbaudedLink()
        riders.append(Rider(link))
        return riders[-1]

    found = probing.find_baudrate(open_rider)
    assert opened == list(probing.COMMON_BAUDRATES[:3]) and found is riders[-1]
    assert [r.link.is_open for r in riders] == [False, False, True]  # the others were closed again
    with pytest.raises(
        ProbeError, match=r"at 115200, 230400, .* 9600 baud \(at 115200: .* another baud rate"
    ):
        probing.find_baudrate(lambda rate: Rider(MisbaudedLink()))


@pytest.mark.slow
def test_probe_command_on_a_silent_port_says_so(tmp_path):
    import os
    import pty

    master, slave = pty.openpty()
    try:
        started = time.monotonic()
        result = subprocess.run(
            probe_command(os.ttyname(slave), "--out", str(tmp_path / "r.json")),
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        os.close(master)
        os.close(slave)
    assert result.returncode == 1
    assert "nothing answers on this port" in result.stderr and "Traceback" not in result.stderr
    assert time.monotonic() - started < 15  # most of it is the interpreter's start


# ---------------------------------------------------------------- hardware evaluation with a probed profile


@pytest.mark.slow
@pytest.mark.parametrize("name", list(ROBOTS))
def test_hardware_evaluation_runs_on_each_served_robot_with_its_probed_profile(name, tmp_path):
    true = RobotProfile.from_dict(ROBOTS[name])
    report, _ = probe_in_process(true, seed=1)
    probed = report["profile"].save(tmp_path / "probed.json")
    served_profile = true.save(tmp_path / "true.json")
    documented = set(true.provided_fields("stream")) != set(DEFAULT_PROFILE.provided_fields("stream"))
    with served("--profile", str(served_profile)) as (device, _):
        command = [
            sys.executable, str(ROOT / "train" / "evaluate.py"), "--backend", "serial", "--port", device,
            "--yes", "--episodes", "1", "--steps", "25", "--out", str(tmp_path / "rec"),
            "--robot-profile", str(probed), "--feedback", "auto",
            "--baud", "230400",  # a pty carries bytes at any setting: this checks that it reaches the port
        ]  # fmt: skip
        if name == "stock":  # no gyroscope, no wheel speeds: what the host computes from its stream
            command += ["--observation-set", "stock"]
        elif documented:
            command += ["--observation-set", "documented"]
        result = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    recording = load_recording(tmp_path / "rec" / "episode_000.npz")
    meta = recording["metadata"]
    assert meta["baudrate"] == 230400
    assert meta["feedback_source"] == ("polled" if true.stream is None else "stream")
    assert meta["robot_profile"]["stream"] == (
        None if true.stream is None else report["profile"].stream.to_dict()
    )
    # What the probed profile decoded is what the true profile decodes from the same bytes.
    fields = ("pitch", "roll", "gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z")
    if name == "stock":
        fields = ("pitch", "roll", "accel_x", "accel_y", "accel_z", "left_leg", "right_leg")
    for observation, raw in zip(recording["observation"], recording["raw_frames"]):
        if not raw:
            continue
        truth = true.decode_feedback(raw)
        np.testing.assert_allclose(
            observation[: len(fields)], [getattr(truth, f) for f in fields], rtol=1e-6, atol=1e-6
        )


@pytest.mark.slow
def test_an_unprobed_hardware_evaluation_of_a_robot_that_takes_only_type_0x01_writes(tmp_path):
    """The shipped profile (which sends 0x00) against a served robot deaf to it: the client finds
    the other TYPE at the first reset, and from then on the robot takes every write."""
    true = RobotProfile.from_dict({**ROBOTS["stock"], "write_types": [1]})
    with served_in_thread(profile=true) as (device, board, _):
        command = [
            sys.executable, str(ROOT / "train" / "evaluate.py"), "--backend", "serial", "--port", device,
            "--yes", "--episodes", "1", "--steps", "25", "--out", str(tmp_path / "rec"),
        ]  # fmt: skip
        result = subprocess.run(command, capture_output=True, text=True, timeout=120)
        ignored, applied = board.counters.frames_ignored, board.counters.writes_applied
    assert result.returncode == 0, result.stdout + result.stderr
    # Ignored (4 measured): the reset's stop (two writes), set-origin and first 0x08 = 1.
    assert ignored <= 5 and applied >= 3 * 25
    assert "WriteTypeWarning: the robot started its stream only when 0x08 = 1 was written as TYPE 0x01" in (
        result.stderr
    )
    meta = load_recording(tmp_path / "rec" / "episode_000.npz")["metadata"]
    assert meta["feedback_source"] == "stream" and meta["steps"] == 25 and meta["write_type"] == 1


@pytest.mark.slow
def test_a_whole_episode_on_a_stream_less_robot_with_its_probed_profile(tmp_path):
    """The serial env with feedback="auto" and the probed profile: a whole 1000-step episode (20 s
    in real time) against the served robot, every step fresh, decoded as the true profile would."""
    import gymnasium as gym

    true = RobotProfile.from_dict(ROBOTS["no_stream"])
    report, _ = probe_in_process(true, seed=2)
    served_profile = true.save(tmp_path / "true.json")
    with served("--profile", str(served_profile)) as (device, _):
        env = gym.make(
            "XGO/RiderBalanceSerial-v1",
            port=device,
            robot_profile=report["profile"],
            feedback="auto",
            observation_set="documented",
        )
        obs, info = env.reset(seed=0)
        rider = env.unwrapped.rider
        steps = stale = 0
        while True:
            obs, _, terminated, truncated, info = env.step(np.zeros(3, dtype=np.float32))
            steps += 1
            stale += info["stale"]
            truth = true.decode_feedback(rider.latest_feedback_bytes)
            assert obs[0] == pytest.approx(truth.pitch, abs=1e-6) and obs[1] == pytest.approx(
                truth.roll, abs=1e-6
            )
            if terminated or truncated:
                break
        env.close()
    assert env.unwrapped.feedback_source == "polled"
    assert steps == 1000 and not terminated and info["end_reason"] == "time limit"
    assert stale <= 10  # measured 0 here; a loaded machine may miss a deadline now and then


def test_the_size_of_bare_frames_is_found_among_noise_and_nothing_in_noise_alone():
    rng = np.random.default_rng(0)
    frame = b"\x55\x00" + bytes(range(1, 41)) + b"\x00\xaa"  # the Mini2 dog's 45-byte size, less one
    stream = rng.bytes(7) + frame * 20 + rng.bytes(5)
    assert find_bare_frames(stream) == 40
    assert find_bare_frames(frame * 3) is None  # too few to call it a stream
    assert find_bare_frames(rng.bytes(5000)) is None

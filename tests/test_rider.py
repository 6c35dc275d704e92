"""The Rider client against a scripted fake board on a pty."""

import struct
import time

import pytest
from fakes import Script

from xgo_gym.errors import ProtocolError, ReadTimeoutError, RegisterError
from xgo_gym.link import SerialLink
from xgo_gym.protocol.feedback import Feedback
from xgo_gym.protocol.frames import FrameType, encode_read_reply
from xgo_gym.protocol.profile import RICH_PROFILE
from xgo_gym.protocol.registers import DEG
from xgo_gym.rider import Rider

REGISTERS = {
    0x01: bytes([83]),
    0x02: bytes([1]),
    0x07: b"R-1.2.3\x00\x00\x00",
    0x62: struct.pack("<f", 1.5),
    0x63: struct.pack("<f", -2.0),
    0x64: struct.pack("<f", 90.0),
    0x65: struct.pack("<6f", 0.1, 0.2, 9.8, 1.0, 2.0, 3.0),
}


def make_rider(board, **kwargs) -> Rider:
    # A short margin keeps the timeout tests quick; a pty answers in well under 20 ms. The scripted
    # board streams the rich layout and answers spanning reads.
    kwargs.setdefault("profile", RICH_PROFILE)
    return Rider(SerialLink(board.device, response_margin=0.05), **kwargs)


@pytest.fixture
def board(board_factory):
    return board_factory(Script(registers=dict(REGISTERS)))


def test_reads_decode_in_si_units(board):
    with make_rider(board) as rider:
        assert rider.read_firmware() == "R-1.2.3"
        assert rider.read_battery() == 83
        assert rider.read_status() == 1
        roll, pitch, yaw = rider.read_attitude()
        assert (roll, pitch, yaw) == pytest.approx((1.5 * DEG, -2.0 * DEG, 90.0 * DEG))
        imu = rider.read_imu()
        assert imu[:3] == pytest.approx((0.1, 0.2, 9.8))
        assert imu[3:] == pytest.approx((1.0 * DEG, 2.0 * DEG, 3.0 * DEG))
    assert board.read_requests[:3] == [(0x07, 10), (0x01, 1), (0x02, 1)]


def test_creating_a_client_sends_nothing(board):
    rider = make_rider(board)
    time.sleep(0.05)
    assert board.writes == [] and board.read_requests == []
    rider.close()


def test_lost_reply_is_retried(board_factory):
    board = board_factory(Script(registers=dict(REGISTERS), drop_replies=1))
    with make_rider(board, read_retries=2) as rider:
        assert rider.read_battery() == 83
        assert rider.counters.read_retries == 1
    assert board.read_requests[:2] == [(0x01, 1), (0x01, 1)]


def test_silent_board_raises_a_timeout_not_a_zero(board_factory):
    board = board_factory(Script(registers={}))
    with make_rider(board, read_retries=1) as rider:
        with pytest.raises(ReadTimeoutError, match=r"0x01 after 2 attempts"):
            rider.read_battery()
        assert rider.counters.read_failures == 1


@pytest.mark.parametrize(
    "foreign",
    [
        encode_read_reply(0x02, b"\x00"),  # reply to another address
        encode_read_reply(0x01, b"\x00\x00"),  # right address, wrong length
        bytes([0x55, 0x00, 0x09, 0x12, 0x01, 0x00, 0x00, 0x00, 0xAA]),  # bad checksum
        bytes(range(40)),  # line noise
    ],
)
def test_reply_checks_type_addr_and_length(board_factory, foreign):
    board = board_factory(Script(registers=dict(REGISTERS), foreign_frame_before_reply=foreign))
    with make_rider(board, read_retries=0) as rider:
        assert rider.read_battery() == 83


def test_exit_sends_neutral_speed_and_yaw_rate(board):
    with make_rider(board) as rider:
        rider.set_speed(0.5)
        rider.set_yaw_rate(-1.0)
    board.wait_for_writes(4)
    assert board.written(0x30) == [bytes([0x80 + 42]), b"\x80"]  # 0.5 m/s is 42 steps of 3/254
    assert board.written(0x32)[-1] == b"\x80"


def test_exit_sends_neutral_also_on_an_exception(board):
    with pytest.raises(RuntimeError, match="policy crashed"):
        with make_rider(board) as rider:
            rider.set_speed(1.0)
            raise RuntimeError("policy crashed")
    board.wait_for_writes(3)
    assert board.written(0x30)[-1] == b"\x80"
    assert board.written(0x32)[-1] == b"\x80"


def test_exit_after_an_unplug_does_not_mask_the_error(board):
    with pytest.raises(ReadTimeoutError):
        with make_rider(board, read_retries=0):
            board.unplug()
            raise ReadTimeoutError("the original failure")


def test_setpoints_encode_with_rounding(board):
    with make_rider(board) as rider:
        rider.set_speed(0.0)
        rider.set_height(0.120)
        rider.set_roll(-17 * DEG)
        rider.set_yaw_rate(90 * DEG)
        rider.write("speed", 0.75)
    board.wait_for_writes(7)
    assert board.written(0x30)[:2] == [b"\x80", bytes([0x80 + round(0.75 / (3 / 254))])]
    assert board.written(0x35) == [b"\xff"]
    assert board.written(0x36) == [b"\x01"]
    assert board.written(0x32)[0] == bytes([0x80 + round(90 / (720 / 254))])


def test_out_of_range_setpoint_sends_nothing(board):
    with make_rider(board) as rider:
        with pytest.raises(ProtocolError, match="safety cap"):
            rider.set_speed(2.0)
        with pytest.raises(ProtocolError, match="outside"):
            rider.set_height(0.2)
    board.wait_for_writes(2)
    assert board.written(0x30) == [b"\x80"]  # only the neutral of the exit


def test_write_type_0x01_is_available(board):
    with make_rider(board, write_type=FrameType.WRITE_ALT) as rider:
        rider.set_feedback(True)
    board.wait_for_writes(3)
    assert board.writes[0] == (0x01, 0x08, b"\x01")


def test_commands_reach_their_registers(board):
    with make_rider(board) as rider:
        rider.action(3)
        rider.default_posture()
        rider.set_led(4, (1, 2, 3))
        rider.set_origin()
        rider.set_heading_hold(False)
        rider.set_roll_balance(True)
        rider.set_periodic_roll(100)
        rider.set_periodic_height(0)
        rider.set_performance_mode(0)
    board.wait_for_writes(11)
    assert board.written(0x3E) == [b"\x03", b"\xff"]
    assert board.written(0x6C) == [b"\x01\x02\x03"]
    assert board.written(0x06) == [b"\x01"]
    assert board.written(0x0A) == [b"\x00"]
    assert board.written(0x61) == [b"\x01"]
    assert board.written(0x39) == [bytes([100])]
    assert board.written(0x82) == [b"\x00"]
    assert board.written(0x03) == [b"\x00"]


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda r: r.set_led(0, (1, 1, 1)), "LED index"),
        (lambda r: r.set_led(5, (1, 1, 1)), "LED index"),
        (lambda r: r.action(9), "one of"),
        (lambda r: r.write("calibration", True), "dedicated method"),
        (lambda r: r.write("firmware_update", 1), "dedicated method"),
        (lambda r: r.write("bluetooth_name", "abc"), "dedicated method"),
        (lambda r: r.write("battery", 5), "read-only"),
        (lambda r: r.read("speed"), "write-only"),
        (lambda r: r.set_bluetooth_name("no spaces"), "letters and digits"),
        (lambda r: r.set_bluetooth_name("A" * 21), "1..20"),
        (lambda r: r.calibrate("yes"), "True"),
        (lambda r: r.enter_firmware_update(), "confirm=True"),
    ],
)
def test_invalid_or_dangerous_calls_are_refused_and_send_nothing(board, call, message):
    with make_rider(board) as rider:
        with pytest.raises((RegisterError, ProtocolError), match=message):
            call(rider)
        assert rider.counters.writes == 0


def test_explicit_calls_write_their_registers(board_factory):
    board = board_factory(Script(ack_firmware_update=True))
    with make_rider(board) as rider:
        rider.calibrate(True)
        rider.calibrate(False)
        rider.set_bluetooth_name("Rider7")
        rider.enter_firmware_update(confirm=True, timeout=1.0)
    board.wait_for_writes(6)
    assert board.written(0x04) == [b"\x01", b"\x00"]
    assert board.written(0x13) == [b"Rider7"]
    assert board.written(0x05) == [b"\x01"]


def test_feedback_stream_is_decoded_and_survives_reads(board_factory):
    streamed = Feedback(
        battery=64,
        status=1,
        pitch=2.0 * DEG,
        odometer=0.5,
        left_leg=0.0,
        right_leg=0.0,
        left_wheel_speed=0.0,
        right_wheel_speed=0.0,
        roll=0.0,
        yaw=0.0,
        accel_x=0.0,
        accel_y=0.0,
        accel_z=9.8,
        gyro_x=0.0,
        gyro_y=0.0,
        gyro_z=0.0,
    )
    board = board_factory(Script(registers=dict(REGISTERS), stream_feedback=streamed))
    with make_rider(board) as rider:
        feedback = rider.next_feedback(timeout=1.0)
        assert feedback is not None
        assert feedback.battery == 64 and feedback.pitch == pytest.approx(2.0 * DEG)
        # Reads interleave with the stream: nothing is flushed, both keep arriving.
        before = rider.counters.feedback_frames
        for _ in range(5):
            assert rider.read_battery() == 83
        time.sleep(0.05)
        assert rider.next_feedback(timeout=1.0) is not None
        assert rider.counters.feedback_frames > before


def test_next_feedback_without_a_stream_returns_none(board):
    with make_rider(board) as rider:
        assert rider.next_feedback(timeout=0.05) is None


def test_polled_feedback_reads_documented_registers(board):
    with make_rider(board) as rider:
        fb = rider.read_feedback_polled()
    assert fb.battery == 83 and fb.status == 1
    assert fb.yaw == pytest.approx(90 * DEG)
    assert fb.accel_z == pytest.approx(9.8)
    assert [addr for addr, _ in board.read_requests] == [0x01, 0x02, 0x62, 0x63, 0x64, 0x65]


def test_safety_caps_below_the_protocol_limits(board):
    with make_rider(board) as rider:
        with pytest.raises(ProtocolError, match="safety cap of 1"):
            rider.set_speed(1.2)
        with pytest.raises(ProtocolError, match="safety cap"):
            rider.set_yaw_rate(-4.0)
        with pytest.raises(ProtocolError, match="safety cap"):
            rider.write("speed", 1.2)  # a generic write is capped too
        rider.set_speed(1.0)  # at the cap is fine
    with make_rider(board, speed_limit=1.5) as rider:
        rider.set_speed(1.5)
    with pytest.raises(ProtocolError, match="within the protocol"):
        make_rider(board, speed_limit=2.0)

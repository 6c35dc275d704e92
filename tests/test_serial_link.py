"""SerialLink over real termios (a pty) and pyserial URLs."""

import socket
import time

import pytest

from xgo_gym.errors import (
    LinkClosedError,
    LinkDisconnectedError,
    LinkError,
    PortBusyError,
    PortNotFoundError,
)
from xgo_gym.link import SerialLink
from xgo_gym.protocol.frames import encode_write

FRAME = encode_write(0x30, b"\x80")


def test_loop_url_carries_frames_back():
    with SerialLink("loop://") as link:
        link.write(FRAME)
        assert link.read(timeout=0.5) == FRAME
        assert link.read(timeout=0.01) == b""


def test_pty_carries_bytes_both_ways(board_factory):
    board = board_factory()
    with SerialLink(board.device) as link:
        link.write(FRAME)
        board.wait_for_writes(1)
        assert board.writes == [(0x00, 0x30, b"\x80")]


def test_port_is_opened_exclusively(board_factory):
    board = board_factory()
    with SerialLink(board.device):
        with pytest.raises(PortBusyError, match="busy"):
            SerialLink(board.device)
    SerialLink(board.device).close()  # free again once closed


def test_missing_port_is_a_clear_error():
    with pytest.raises(PortNotFoundError, match="/dev/ttyXGO_NOPE does not exist"):
        SerialLink("/dev/ttyXGO_NOPE")


@pytest.mark.parametrize("port", ["", None, 5])
def test_port_must_be_a_string(port):
    with pytest.raises(LinkError, match="port must be"):
        SerialLink(port)


def test_refused_socket_url_is_a_link_error():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        free_port = probe.getsockname()[1]
    with pytest.raises(LinkError, match="cannot open"):
        SerialLink(f"socket://127.0.0.1:{free_port}")


def test_unplugged_port_raises_disconnected_and_releases_it(board_factory):
    board = board_factory()
    link = SerialLink(board.device)
    board.unplug()
    with pytest.raises(LinkDisconnectedError, match="failed while reading"):
        link.read(timeout=0.5)
    assert not link.is_open
    link.close()
    link.close()


def test_close_is_idempotent_and_later_use_is_a_clear_error():
    link = SerialLink("loop://")
    link.close()
    link.close()
    assert not link.is_open
    with pytest.raises(LinkClosedError, match="closed"):
        link.write(FRAME)
    with pytest.raises(LinkClosedError):
        link.read(0.0)


def test_frames_are_spaced_by_the_minimum_gap():
    # A lower bound, enforced by sleeping: a slow machine can only make it longer.
    link = SerialLink("loop://", min_frame_gap=0.005)
    started = time.monotonic()
    for _ in range(6):
        link.write(FRAME)
    elapsed = time.monotonic() - started
    link.close()
    assert elapsed >= 5 * (0.005 + len(FRAME) * link.byte_time)


def test_reply_timeout_follows_the_baud_rate():
    fast = SerialLink("loop://", baudrate=115200, response_margin=0.0)
    slow = SerialLink("loop://", baudrate=9600, response_margin=0.0)
    assert fast.reply_timeout(9, 12) == pytest.approx(21 * 10 / 115200)
    assert slow.reply_timeout(9, 12) == pytest.approx(21 * 10 / 9600)
    fast.close()
    slow.close()

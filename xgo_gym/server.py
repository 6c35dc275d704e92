"""Serve the virtual Rider on a pseudo-terminal, in real time, for any serial client.

``xgo-gym serve`` prints the pty's device path on the first line of standard output, then runs the
emulation paced to the wall clock until SIGINT or SIGTERM. Anything that talks to a real Rider over
a serial port can talk to it: this project's client, the vendor's ``xgolib``, a terminal program.
"""

from __future__ import annotations

import os
import pty
import select
import signal
import sys
import termios
import time
import tty
from typing import TextIO

from xgo_gym import rendering
from xgo_gym.errors import XgoError
from xgo_gym.link.base import BITS_PER_BYTE, DEFAULT_BAUDRATE
from xgo_gym.protocol.profile import RobotProfile, resolve_profile
from xgo_gym.protocol.registers import HEIGHT_RANGE
from xgo_gym.sim import SERVED_FIRMWARE
from xgo_gym.sim.virtual_rider import TICKS_PER_FEEDBACK, VirtualRider


class PtyServer:
    """A virtual Rider behind the master side of a pty.

    Args:
        board: the emulation to serve.
        baudrate: output is paced to this line speed (a pty itself has none).
    """

    def __init__(self, board: VirtualRider, baudrate: int = DEFAULT_BAUDRATE) -> None:
        if isinstance(baudrate, bool) or not isinstance(baudrate, int) or baudrate <= 0:
            raise XgoError(f"baud rate must be a positive integer, got {baudrate!r}")
        self.board = board
        self.baudrate = baudrate
        self.master, self.slave = pty.openpty()
        # Raw mode on both sides: the line discipline must not rewrite 0x0D, 0x11 or 0x13.
        tty.setraw(self.master)
        tty.setraw(self.slave)
        attributes = termios.tcgetattr(self.slave)
        attributes[3] &= ~termios.ECHO
        termios.tcsetattr(self.slave, termios.TCSANOW, attributes)
        # The server keeps the slave open, so that clients may close and reopen it freely.
        self.device = os.ttyname(self.slave)
        self._pending = bytearray()
        self._stopping = False

    def stop(self, *_signal_args) -> None:
        """Ask :meth:`run` to return after the current tick."""
        self._stopping = True

    def run(self, viewer=None, duration: float | None = None, telemetry=None) -> None:
        """Run in real time until :meth:`stop` (or for ``duration`` wall seconds); ``telemetry``
        (a :class:`~xgo_gym.telemetry.Telemetry`) gets the board's state every 20 ms."""
        board = self.board
        tick = board.tick_time
        bytes_per_tick = max(1, int(self.baudrate / BITS_PER_BYTE * tick))
        started = time.monotonic()
        sim_started = board.time
        next_sync = ticks = 0
        while not self._stopping:
            now = time.monotonic()
            if duration is not None and now - started >= duration:
                break
            due = started + (board.time - sim_started) + tick
            wait = max(0.0, due - now)
            ready, _, _ = select.select([self.master], [], [], wait)
            if ready:
                try:
                    data = os.read(self.master, 4096)
                except OSError:
                    data = b""
                if data:
                    board.receive(data)
                continue
            board.tick()
            ticks += 1
            if telemetry is not None and ticks % TICKS_PER_FEEDBACK == 0:
                log_board(telemetry, board)
            self._pending += board.take_output()
            if self._pending:
                chunk = bytes(self._pending[:bytes_per_tick])
                try:
                    written = os.write(self.master, chunk)
                except OSError:
                    written = len(chunk)  # nobody is listening: the bytes are lost, as on a wire
                del self._pending[:written]
            if viewer is not None:
                next_sync += 1
                if next_sync % 5 == 0:
                    if not viewer.is_running():
                        break
                    viewer.sync()

    def close(self) -> None:
        """Release the pty."""
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass


def log_board(telemetry, board: VirtualRider) -> None:
    """The board's feedback, the set-points it tracks, its counters and the robot's pose."""
    low, high = HEIGHT_RANGE
    height = low + board.height_setpoint * (high - low)
    setpoints = (board.speed_setpoint, board.yaw_rate_setpoint, height)
    telemetry.log_step(board.time, board.feedback(), setpoints, None, board.counters.as_dict())
    telemetry.log_pose(board.time, board.physics.position(), board.physics.quaternion())


def serve(
    scene: str = "flat",
    seed: int = 0,
    baudrate: int = DEFAULT_BAUDRATE,
    viewer: bool = False,
    out: TextIO = sys.stdout,
    profile: RobotProfile | str | None = None,
    parameters: dict[str, float] | None = None,
    calibration: str | None = None,
    rerun: str | None = None,
    rerun_spawn: bool = False,
    upright_wait: float = 0.0,
    firmware: str | None = None,
) -> int:
    """Run ``xgo-gym serve``: print the device path, serve until SIGINT or SIGTERM.

    ``profile`` makes the served robot speak another robot's wire format (stream layout, signs,
    IMU units): a profile file, as ``xgo-gym probe`` writes them. ``calibration`` (a ``fit.json``)
    gives it a fitted robot's physics (and, without ``profile``, that robot's wire format);
    ``parameters`` (``--set``: names and units of the task files' ``[randomization]``) set
    single values on top -- a robot whose physics a fit does not know. ``rerun`` (a ``.rrd``
    path) and ``rerun_spawn`` record the board's telemetry (:mod:`xgo_gym.telemetry`).
    ``upright_wait`` (s) powers the board on as the stock firmware does: in mode 253, waiting for
    an upright start, that long before it balances. ``firmware`` is the emulated firmware
    (:class:`~xgo_gym.sim.virtual_rider.VirtualRider`'s; by default the calibration's, else :data:`~xgo_gym.sim.SERVED_FIRMWARE`).
    """
    from xgo_gym.calibration.fit_file import load_calibration
    from xgo_gym.sim.parameters import apply_parameters, check_parameters

    fitted = load_calibration(calibration)
    if profile is None and fitted is not None:
        profile = fitted.robot_profile
    values = {**(fitted.values if fitted else {}), **check_parameters(parameters or {}, "--set")}
    firmware = firmware or (fitted.firmware if fitted else SERVED_FIRMWARE)
    board = VirtualRider(scene, seed, profile=resolve_profile(profile), firmware=firmware)
    apply_parameters(board, values, noise_seed=seed)
    board.reset()
    if upright_wait > 0:
        board.wait_upright(upright_wait)
    server = PtyServer(board, baudrate)
    signal.signal(signal.SIGINT, server.stop)
    signal.signal(signal.SIGTERM, server.stop)
    window = telemetry = None
    try:
        if rerun or rerun_spawn:
            from xgo_gym.telemetry import Telemetry

            telemetry = Telemetry(rerun, spawn=rerun_spawn, application="xgo_gym serve")
        if viewer:
            window = rendering.viewer(board.physics.model, board.physics.data)
        # The path only once the board is about to answer: a client that opens the port as soon as
        # it reads it (a test, a script) must not send into a board still starting its recorder.
        print(server.device, file=out, flush=True)
        server.run(viewer=window, telemetry=telemetry)
    finally:
        if window is not None:
            window.close()
        if telemetry is not None:
            telemetry.close()
        server.close()
    return 0

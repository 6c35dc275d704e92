"""A link over a serial port, through pyserial's ``serial_for_url``.

Anything pyserial can open works: ``/dev/ttyAMA0`` (the robot's own Raspberry Pi), ``/dev/ttyUSB0``
(a USB-TTL adapter), ``socket://host:port``, ``loop://``, and ``spy://PORT?file=log.txt`` to
hex-dump the traffic of any of them.
"""

from __future__ import annotations

import errno
import threading
import time

import serial

from xgo_gym.errors import (
    LinkClosedError,
    LinkDisconnectedError,
    LinkError,
    PortBusyError,
    PortNotFoundError,
)
from xgo_gym.link.base import DEFAULT_BAUDRATE, Link

#: The vendor asks for at least 1 ms between commands "to prevent packet loss".
MIN_FRAME_GAP = 1e-3
#: Margin beyond line time for a reply: firmware work plus two FTDI-style 16 ms latency timers.
SERIAL_RESPONSE_MARGIN = 0.05

_NOT_FOUND = {errno.ENOENT, errno.ENODEV, errno.ENXIO}
_BUSY = {errno.EBUSY, errno.EAGAIN, errno.EWOULDBLOCK}


class SerialLink(Link):
    """A serial port at 115200 8N1, opened exclusively.

    Args:
        port: a device path or any pyserial URL.
        baudrate: line speed; the board's default is 115200.
        min_frame_gap: seconds of idle line between the end of one frame and the next.
        response_margin: seconds allowed beyond line time for a reply.

    Raises:
        PortNotFoundError: the device does not exist.
        PortBusyError: another process holds the port.
        LinkError: any other failure to open it.
    """

    def __init__(
        self,
        port: str,
        baudrate: int = DEFAULT_BAUDRATE,
        *,
        min_frame_gap: float = MIN_FRAME_GAP,
        response_margin: float = SERIAL_RESPONSE_MARGIN,
    ) -> None:
        if not isinstance(port, str) or not port:
            raise LinkError(f"port must be a device path or a pyserial URL, got {port!r}")
        self.port = port
        self.baudrate = int(baudrate)
        self.min_frame_gap = float(min_frame_gap)
        self.response_margin = float(response_margin)
        self._next_write_at = 0.0
        self._timeout: float | None = None
        # Frames are written whole even when a watchdog thread writes beside the control loop.
        self._write_lock = threading.Lock()
        try:
            serial_port = serial.serial_for_url(
                port,
                baudrate=self.baudrate,
                bytesize=serial.EIGHTBITS,
                parity=serial.PARITY_NONE,
                stopbits=serial.STOPBITS_ONE,
                timeout=0,
                exclusive=True,
                do_not_open=True,
            )
            serial_port.open()
        except (serial.SerialException, OSError, ValueError) as exc:
            raise _open_error(port, exc) from exc
        self._serial: serial.SerialBase | None = serial_port
        self._timeout = 0

    @property
    def is_open(self) -> bool:
        return self._serial is not None and self._serial.is_open

    def clock(self) -> float:
        return time.monotonic()

    def _port(self) -> serial.SerialBase:
        if self._serial is None:
            raise LinkClosedError(f"serial link {self.port} is closed")
        return self._serial

    def write(self, frame: bytes) -> None:
        with self._write_lock:
            self._write(frame)

    def _write(self, frame: bytes) -> None:
        port = self._port()
        now = time.monotonic()
        wait = self._next_write_at - now
        if wait > 0:
            time.sleep(wait)
        try:
            port.write(frame)
        except (serial.SerialException, OSError) as exc:
            self._fail()
            raise LinkDisconnectedError(f"serial port {self.port} failed while writing: {exc}") from exc
        started = max(now, self._next_write_at)
        self._next_write_at = started + len(frame) * self.byte_time + self.min_frame_gap

    def read(self, timeout: float) -> bytes:
        port = self._port()
        timeout = max(0.0, float(timeout))
        try:
            # Setting pyserial's timeout reconfigures the port: only do it when it changes.
            if self._timeout != timeout:
                port.timeout = timeout
                self._timeout = timeout
            first = port.read(1)
            if not first:
                return b""
            waiting = port.in_waiting
            return first + port.read(waiting) if waiting else first
        except (serial.SerialException, OSError) as exc:
            self._fail()
            raise LinkDisconnectedError(f"serial port {self.port} failed while reading: {exc}") from exc

    def _fail(self) -> None:
        # The port is unusable after an I/O error (USB adapter unplugged, pty closed): release it
        # so that a later open of the same device is not blocked by our lock.
        serial_port, self._serial = self._serial, None
        if serial_port is not None:
            try:
                serial_port.close()
            except Exception:  # noqa: BLE001 - the port is already broken; closing is best effort
                pass

    def close(self) -> None:
        self._fail()

    def __repr__(self) -> str:
        state = "open" if self.is_open else "closed"
        return f"SerialLink({self.port!r}, baudrate={self.baudrate}, {state})"


def _open_error(port: str, exc: Exception) -> LinkError:
    code = getattr(exc, "errno", None)
    text = str(exc)
    if code in _NOT_FOUND or "No such file" in text:
        return PortNotFoundError(f"serial port {port} does not exist ({text})")
    if code in _BUSY or "exclusively lock" in text or "busy" in text.lower():
        return PortBusyError(f"serial port {port} is busy: another program holds it ({text})")
    if code == errno.EACCES:
        return LinkError(
            f"no permission to open serial port {port} (is the user in the 'dialout' group?): {text}"
        )
    return LinkError(f"cannot open serial port {port}: {text}")

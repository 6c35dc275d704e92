"""The robot's named set-points, commands and readings in SI units, with the client's safety caps;
calibration, firmware update and the Bluetooth name only through their own validated calls."""

from __future__ import annotations

from xgo_gym.checks import is_real_number
from xgo_gym.errors import (
    ProtocolError,
    ReadTimeoutError,
    RegisterError,
)
from xgo_gym.protocol.codecs import NEUTRAL_BYTE
from xgo_gym.protocol.registers import (
    BY_NAME,
    DEFAULT_POSTURE,
    FIRMWARE_UPDATE_ACK,
    LED_ADDRESSES,
)

_NEUTRAL = bytes((NEUTRAL_BYTE,))


class NamedRegisters:
    """Set-points, commands and readings by name. Part of :class:`~xgo_gym.rider.Rider`."""

    def _set_point(self, name: str, value: float) -> None:
        codec = self.registers[name].codec
        if not is_real_number(value):  # True would be 1.0 m/s, "0.2" a TypeError deep in the codec
            raise ProtocolError(f"{name} set-point must be a real number, got {value!r}")
        limit = self.limits.get(name)
        if limit is not None and abs(value) > limit:  # NaN falls through to the codec's own error
            raise ProtocolError(
                f"{name} set-point {value:g} {codec.unit} is beyond the client's safety cap of {limit:g} "
                f"{codec.unit} (Rider({name}_limit=...) raises it, up to {codec.maximum:g})"
            )
        self.link.write(self._setpoint_frames[name][codec.to_byte(value)])
        self.counters.writes += 1

    def set_speed(self, speed: float) -> None:
        """Forward speed set-point in m/s (-1.5..1.5, forward positive)."""
        self._set_point("speed", speed)

    def set_yaw_rate(self, yaw_rate: float) -> None:
        """Yaw-rate set-point in rad/s (-2*pi..2*pi, left/counter-clockwise positive)."""
        self._set_point("yaw_rate", yaw_rate)

    def set_height(self, height: float) -> None:
        """Body height set-point in m (0.060..0.120, the vendor's nominal scale)."""
        self._set_point("height", height)

    def set_roll(self, roll: float) -> None:
        """Body roll set-point in rad (-17..17 deg)."""
        self._set_point("roll", roll)

    def stop(self) -> None:
        """Neutral speed and yaw rate: the robot stands still, balancing."""
        self.write_raw(BY_NAME["speed"].address, _NEUTRAL)
        self.write_raw(BY_NAME["yaw_rate"].address, _NEUTRAL)

    def action(self, action_id: int) -> None:
        """Run a built-in action: 1-6, or 255 for the default posture."""
        self._write(BY_NAME["action"], action_id)

    def default_posture(self) -> None:
        """Action 255: the default posture; also stands a fallen robot up."""
        self.action(DEFAULT_POSTURE)

    def set_led(self, index: int, color: tuple[int, int, int]) -> None:
        """Colour of LED ``index`` (1-4) as (r, g, b) in 0..255; (0, 0, 0) is off."""
        if isinstance(index, bool) or index not in (1, 2, 3, 4):
            raise RegisterError(f"LED index must be 1, 2, 3 or 4, got {index!r}")
        self._write(self.register(LED_ADDRESSES[index - 1]), color)

    def set_origin(self) -> None:
        """Make the current heading 0 and zero the odometer."""
        self._write(BY_NAME["set_origin"], 1)
        self.plausibility.reset()  # yaw and odometer step to zero: not a corruption

    def set_heading_hold(self, enabled: bool) -> None:
        """Switch the firmware's heading-hold loop (on at power-up)."""
        self._write(BY_NAME["heading_hold"], enabled)

    def set_roll_balance(self, enabled: bool) -> None:
        """Switch the self-stabilizing roll mode (legs keep the body level)."""
        self._write(BY_NAME["roll_balance"], enabled)

    def set_periodic_roll(self, level: int) -> None:
        """Rock the body about x: 0 stops, 1-255 slowest to fastest."""
        self._write(BY_NAME["periodic_roll"], level)

    def set_periodic_height(self, level: int) -> None:
        """Bob the body up and down: 0 stops, 1-255 slowest to fastest."""
        self._write(BY_NAME["periodic_height"], level)

    def set_feedback(self, enabled: bool) -> None:
        """Switch the board's automatic 50 Hz feedback stream."""
        self._write(BY_NAME["feedback"], enabled)

    def set_performance_mode(self, mode: int) -> None:
        """0 normal control, 1 or 2 cycle through the built-in motions."""
        self._write(BY_NAME["performance_mode"], mode)

    def calibrate(self, start: bool) -> None:
        """Enter (``True``) or leave and store (``False``) servo calibration mode.

        While calibrating, the leg servos' zero positions are set by hand; leaving stores them.
        """
        if start not in (True, False):
            raise RegisterError(f"calibrate() takes True (enter) or False (exit), got {start!r}")
        self._write(BY_NAME["calibration"], start)

    def set_bluetooth_name(self, name: str) -> None:
        """Rename the robot's Bluetooth device (1-20 English letters and digits)."""
        self._write(BY_NAME["bluetooth_name"], name)

    def enter_firmware_update(self, *, confirm: bool = False, timeout: float = 10.0) -> None:
        """Put the board into firmware-update mode and wait for its acknowledgement.

        After this the board expects a firmware binary at 350000 baud; streaming one is outside
        this project. Requires ``confirm=True`` because a board left in this mode does not balance.
        """
        if confirm is not True:
            raise RegisterError("enter_firmware_update() needs confirm=True: the robot stops balancing")
        self._write(BY_NAME["firmware_update"], 1)
        deadline = self.link.clock() + timeout
        while True:
            remaining = deadline - self.link.clock()
            if remaining <= 0:
                raise ReadTimeoutError(f"no firmware-update acknowledgement within {timeout:g} s")
            for frame in self._receive(remaining):
                if frame.payload[:1] == bytes((FIRMWARE_UPDATE_ACK,)):
                    return

    def read_battery(self) -> int:
        """Battery level in percent."""
        return self.read("battery")

    def read_status(self) -> int:
        """Working status byte (see :class:`~xgo_gym.protocol.registers.RiderStatus`)."""
        return self.read("status")

    def read_firmware(self) -> str:
        """Firmware version string, e.g. ``'R-1.2.3'``."""
        return self.read("firmware")

    def read_attitude(self) -> tuple[float, float, float]:
        """Roll, pitch and yaw in rad (three float reads)."""
        return (self.read("roll_angle"), self.read("pitch_angle"), self.read("yaw_angle"))

    def read_imu(self) -> tuple[float, ...]:
        """Accelerometer xyz (m/s^2) then gyroscope xyz (rad/s)."""
        return self.read("imu")

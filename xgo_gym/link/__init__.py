"""Links: the byte pipes between the client and a driver board, real or virtual."""

from xgo_gym.link.base import DEFAULT_BAUDRATE, Link
from xgo_gym.link.serial_link import SerialLink

__all__ = ["DEFAULT_BAUDRATE", "Link", "SerialLink"]

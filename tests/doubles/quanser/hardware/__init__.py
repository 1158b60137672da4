"""``quanser.hardware`` of the double: what the SDK's package exports and rl_hil uses."""

from quanser.hardware.enumerations import BufferOverflowMode, Clock, DigitalState, StringProperty
from quanser.hardware.hil import HIL, HILError

MAX_STRING_LENGTH = 256

__all__ = ["HIL", "HILError", "BufferOverflowMode", "Clock", "DigitalState", "StringProperty", "MAX_STRING_LENGTH"]

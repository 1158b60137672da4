"""Exceptions of the hardware abstraction layer.

HalError
├── NotOpenError        a method that needs an open device was called on a closed one
├── DeviceTimeoutError  no (valid) sample arrived within the read timeout
├── DeviceFaultError    the device reports a fault (amplifier fault, watchdog trip, bus-off)
└── ProtocolError       a frame is malformed, corrupted or unexpected
    └── EncodeError     a value cannot be put on the wire (out of range, not finite)
"""

from __future__ import annotations

# The base and the protocol's errors are the wire codec's (the board raises them too); re-exported
# so that the HAL's whole tree is importable from here.
from rl_hil.wire.errors import EncodeError, HalError, ProtocolError  # noqa: F401


class NotOpenError(HalError):
    """The device is not open."""


class DeviceTimeoutError(HalError, TimeoutError):
    """No valid sample within the timeout."""


class DeviceFaultError(HalError):
    """The device reports a fault; ``flags`` names which."""

    def __init__(self, message: str, flags: tuple[str, ...] = ()):
        super().__init__(message)
        self.flags = flags

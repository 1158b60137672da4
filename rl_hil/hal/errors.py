"""Exceptions of the hardware abstraction layer.

HalError
├── NotOpenError        a method that needs an open device was called on a closed one
├── DeviceTimeoutError  no (valid) sample arrived within the read timeout
├── DeviceFaultError    the device reports a fault (amplifier fault, watchdog trip, bus-off)
└── ProtocolError       a frame is malformed, corrupted or unexpected
    └── EncodeError     a value cannot be put on the wire (out of range, not finite)
"""

from __future__ import annotations


class HalError(Exception):
    """Base of every error the HAL raises."""


class NotOpenError(HalError):
    """The device is not open."""


class DeviceTimeoutError(HalError, TimeoutError):
    """No valid sample within the timeout."""


class DeviceFaultError(HalError):
    """The device reports a fault; ``flags`` names which."""

    def __init__(self, message: str, flags: tuple[str, ...] = ()):
        super().__init__(message)
        self.flags = flags


class ProtocolError(HalError):
    """A frame is malformed, corrupted or unexpected."""


class EncodeError(ProtocolError, ValueError):
    """A value cannot be encoded (out of range or not finite)."""

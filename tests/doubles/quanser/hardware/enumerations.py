"""``quanser.hardware.enumerations`` of the double: the values of the SDK's enumerations the
backend uses (from the SDK's ``enumerations.py``)."""

from __future__ import annotations

import enum


class Clock(enum.IntEnum):
    SYSTEM_CLOCK_4 = -4
    SYSTEM_CLOCK_3 = -3
    SYSTEM_CLOCK_2 = -2
    SYSTEM_CLOCK_1 = -1
    HARDWARE_CLOCK_0 = 0
    HARDWARE_CLOCK_1 = 1
    HARDWARE_CLOCK_2 = 2


class DigitalState(enum.IntEnum):
    """A digital output's state on watchdog expiry (a C enum: 4 bytes, ``np.int32`` buffers)."""

    LOW = 0
    HIGH = 1
    TRISTATE = 2
    NO_CHANGE = 3


class BufferOverflowMode(enum.IntEnum):
    ERROR_ON_OVERFLOW = 0
    OVERWRITE_ON_OVERFLOW = 1
    DISCARD_ON_OVERFLOW = 2
    WAIT_ON_OVERFLOW = 3
    SYNCHRONIZED = 4


class StringProperty(enum.IntEnum):
    MANUFACTURER = 0
    PRODUCT_NAME = 1
    MODEL_NAME = 2
    SERIAL_NUMBER = 3

"""Errors of the wire protocol, shared by the host HAL and the emulated board.

HalError                the base of every error at the QUBE interface (:mod:`rl_hil.hal.errors` adds the host's)
└── ProtocolError       a frame is malformed, corrupted or unexpected
    └── EncodeError     a value cannot be put on the wire (out of range, not finite)
"""

from __future__ import annotations


class HalError(Exception):
    """Base of every error the HAL (and the wire codec under it) raises."""


class ProtocolError(HalError):
    """A frame is malformed, corrupted or unexpected."""


class EncodeError(ProtocolError, ValueError):
    """A value cannot be encoded (out of range or not finite)."""

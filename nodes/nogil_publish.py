"""Publish a message without holding Python's GIL while the middleware sends it.

rclpy's ``Publisher.publish`` (Jazzy, rclpy 7) calls ``rcl_publish`` with the GIL held (checked in
its extension: no ``PyEval_SaveThread`` around that call). When Fast DDS blocks inside a publish —
a participant joining the domain: discovery and the shared-memory port check, which sleeps 333 ms
when one of the port's listeners is busy — every Python thread of the process waits with it,
whichever thread published. The plant node's device thread, which must write the board within its
50 ms watchdog, would then stall although it never publishes itself.

:func:`publish` serializes the message (rclpy's own serializer, the GIL held for microseconds) and
hands the bytes to ``rcl_publish_serialized_message`` through ctypes, which releases the GIL for
the call. Subscribers receive the same CDR bytes as from ``Publisher.publish``. The publisher's
handle is held for the call, as rclpy does, so it cannot be destroyed under it.
"""

from __future__ import annotations

import ctypes
from typing import Any

from rclpy.publisher import Publisher
from rclpy.serialization import serialize_message


class _Allocator(ctypes.Structure):
    """rcutils_allocator_t: never used by a publish (the buffer is ours), so left all NULL."""

    _fields_ = [(name, ctypes.c_void_p) for name in ("allocate", "deallocate", "reallocate", "zero_allocate", "state")]


class _SerializedMessage(ctypes.Structure):
    """rcl_serialized_message_t (rcutils_uint8_array_t)."""

    _fields_ = [
        ("buffer", ctypes.c_char_p),
        ("buffer_length", ctypes.c_size_t),
        ("buffer_capacity", ctypes.c_size_t),
        ("allocator", _Allocator),
    ]


# Loaded by rclpy already: CDLL finds the same library by its soname. A CDLL function releases
# the GIL for the duration of the call.
_rcl = ctypes.CDLL("librcl.so")
_rcl_publish_serialized = _rcl.rcl_publish_serialized_message
_rcl_publish_serialized.argtypes = [ctypes.c_void_p, ctypes.POINTER(_SerializedMessage), ctypes.c_void_p]
_rcl_publish_serialized.restype = ctypes.c_int32
_rcutils = ctypes.CDLL("librcutils.so")
_RCL_RET_OK = 0


def publish(publisher: Publisher, msg: Any) -> None:
    """``publisher.publish(msg)``, with the GIL released while the middleware sends. Raises
    TypeError for a message of another type, RuntimeError when rcl refuses the publish."""
    if not isinstance(msg, publisher.msg_type):
        raise TypeError(f"expected {publisher.msg_type.__name__}, got {type(msg).__name__}")
    data = serialize_message(msg)
    serialized = _SerializedMessage(data, len(data), len(data), _Allocator())
    handle = publisher.handle
    with handle:  # the publisher cannot be destroyed during the call
        ret = _rcl_publish_serialized(handle.pointer, ctypes.byref(serialized), None)
    if ret != _RCL_RET_OK:
        _rcutils.rcutils_reset_error()
        raise RuntimeError(f"rcl_publish_serialized_message failed on {publisher.topic_name} (rcl_ret_t {ret})")

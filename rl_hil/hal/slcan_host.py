"""The host side of slcan: python-can's ``slcan`` interface with a reader that takes whole chunks.

python-can's ``slcanBus._read`` (4.x) reads the serial port one byte at a time, each byte a pyserial
``read(1)`` (a ``select`` and an ``os.read``), and waits out the port's own timeout (1 ms) when the
port is empty. A 1 kHz sample line is about 22 bytes, so that is some 50,000 system calls a second
in the control loop's thread; measured here it was the largest single cost between the board's
sample and the HAL having it (p50 0.34 ms, p99 1.0 ms over a pseudo-terminal at 1 kHz).

:class:`ChunkedSlcanBus` changes only how bytes come off the port: it waits on the port's file
descriptor with ``poll`` for the caller's timeout and reads everything that is there in one
``os.read``, keeps the bytes after the first complete line for the next call, and hands python-can's
own parser one line at a time, terminator included, as the byte reader does. Sending, the
open/close/bitrate commands and the line parser are python-can's. Ports whose pyserial object has no
file descriptor fall back to python-can's reader (pyserial's ``spy://`` wrapper does have one, and
its read logging is bypassed).

Lines are ended by ``\r`` (frames, OK) or ``\a`` (error), as Lawicel defines them. Deliberate
differences from python-can's reader, so that bad bytes from the adapter are counted rather than
taken for a dead port, ignored, or let through:

- a byte that is not UTF-8 raises ``UnicodeDecodeError`` (python-can's raises ``CanOperationError``,
  which the HAL treats as the adapter gone);
- a run of more than :data:`MAX_PENDING_BYTES` without a terminator (a wrong baud rate, noise) is
  dropped with a ``ValueError`` instead of growing without bound;
- every line is checked before python-can parses it (:func:`is_frame_or_reply`), and one that is
  neither a classic CAN frame (:func:`rl_hil.wire.slcan.parse_line`) nor an adapter reply raises
  ``ValueError``. python-can's parser reads frames by position and trusts the rest: ``"t12\r"``
  raised ``IndexError`` (out of the HAL's receive, a crash), trailing garbage was ignored, and a
  line with an unknown first letter came back as nothing, uncounted. CAN FD lines are refused here
  too (the board sends classic frames only).

The HAL counts each of these as one rejected frame.
"""

from __future__ import annotations

import io
import math
import os
import re
import select
import time
from typing import Any

import can
from can.interfaces.slcan import slcanBus

from rl_hil.wire.slcan import Frame, parse_line

MAX_PENDING_BYTES = 4096
"""Bytes kept without a line terminator before they are dropped as garbage (longest valid line: 30)."""

_TERMINATORS = (ord("\r"), ord("\a"))
_READ_CHUNK = 65536
_FRAME_LETTERS = frozenset("tTrR")
# Lawicel replies to the host's commands: OK (empty), transmit acks, version, serial number, flags.
_ADAPTER_REPLY = re.compile(r"(?:[zZ]|[Vv][0-9A-Fa-f]{4}|N[0-9A-Za-z]{4}|F[0-9A-Fa-f]{2})?")


def is_frame_or_reply(line: str) -> bool:
    """Whether ``line`` (terminator included) is a well-formed classic CAN frame or an adapter reply."""
    body = line[:-1]
    if not body.isascii():
        return False
    if body[:1] in _FRAME_LETTERS:
        return isinstance(parse_line(body.encode("ascii")), Frame)
    return _ADAPTER_REPLY.fullmatch(body) is not None


SLCAN_BUS_KWARGS: dict[str, Any] = {"bitrate": 1_000_000, "sleep_after_open": 0, "timeout": 0.001}
"""python-can ``slcan`` Bus options for a pty: ``sleep_after_open=0`` skips the 2 s sleep python-can
makes for real adapters to boot; the serial ``timeout`` (s) bounds how far ``bus.recv(timeout)`` can
overshoot with python-can's own reader, which reads byte by byte and checks its deadline only between
reads (the HAL's :class:`rl_hil.hal.slcan_host.ChunkedSlcanBus` waits on the port with the caller's
timeout and does not use it)."""


class ChunkedSlcanBus(slcanBus):
    """python-can's slcan bus reading its port in chunks; same constructor and behaviour otherwise."""

    def __init__(self, channel: str, **kwargs) -> None:
        super().__init__(channel, **kwargs)
        try:
            self._fd: int | None = int(self.serialPortOrig.fileno())
        except (AttributeError, io.UnsupportedOperation, OSError, ValueError):
            self._fd = None
        self._poller = select.poll()
        if self._fd is not None:
            self._poller.register(self._fd, select.POLLIN)

    def shutdown(self) -> None:
        # Never read the descriptor after the port is closed: the number may be reused by then.
        self._fd = None
        super().shutdown()

    def has_buffered_line(self) -> bool:
        """A complete line already read off the port (here, or queued by python-can while it waited
        for a command's answer): a receive returns it without touching the port."""
        return bool(self._queue.qsize()) or self._first_terminator() >= 0

    def has_pending_input(self) -> bool:
        """Whether a receive with timeout 0 could return something: a buffered line, or bytes
        waiting on the port (which may complete no line)."""
        if self.has_buffered_line():
            return True
        try:
            return bool(self.serialPortOrig.in_waiting)
        except (OSError, ValueError, AttributeError) as error:
            raise can.CanOperationError(f"Could not read from serial device: {error}") from error

    def _first_terminator(self) -> int:
        buffer = self._buffer
        positions = [i for i in (buffer.find(t) for t in _TERMINATORS) if i >= 0]
        return min(positions) if positions else -1

    def _pop_line(self) -> str | None:
        end = self._first_terminator()
        if end < 0:
            if len(self._buffer) > MAX_PENDING_BYTES:
                dropped = len(self._buffer)
                self._buffer.clear()
                raise ValueError(f"{dropped} bytes from the adapter without a line terminator; dropped")
            return None
        line = bytes(self._buffer[: end + 1])
        del self._buffer[: end + 1]
        # ASCII as python-can decodes it (bytearray.decode); a garbled byte raises UnicodeDecodeError,
        # which the HAL counts as a rejected frame.
        return line.decode()

    def _read(self, timeout: float | None) -> str | None:
        line = self._read_line(timeout)
        if line is not None and not is_frame_or_reply(line):
            raise ValueError(f"malformed line from the adapter: {line[:40]!r}")
        return line

    def _read_line(self, timeout: float | None) -> str | None:
        if self._fd is None:
            if not self.serialPortOrig.is_open:
                raise can.CanOperationError("Could not read from serial device: the port is closed")
            return super()._read(timeout)
        line = self._pop_line()
        if line is not None:
            return line
        deadline = None if timeout is None else time.monotonic() + max(0.0, timeout)
        # Bounded: each pass either returns or waits in poll; a port that keeps delivering
        # partial lines still ends at the deadline (or after this many chunks without one).
        for _ in range(100_000):
            if self._fd is None:
                raise can.CanOperationError("Could not read from serial device: the port is closed")
            # poll counts whole milliseconds: round up, or a sub-millisecond wait would spin.
            wait_ms = None if deadline is None else math.ceil(max(0.0, deadline - time.monotonic()) * 1e3)
            try:
                readable = bool(self._poller.poll(wait_ms))
                chunk = os.read(self._fd, _READ_CHUNK) if readable else b""
            except BlockingIOError:  # readable, then taken by another reader: nothing this time
                readable, chunk = False, b""
            except (OSError, ValueError) as error:
                raise can.CanOperationError(f"Could not read from serial device: {error}") from error
            if readable and not chunk:
                raise can.CanOperationError("Could not read from serial device: the port was closed")
            if chunk:
                self._buffer.extend(chunk)
                line = self._pop_line()
                if line is not None:
                    return line
            if deadline is not None and time.monotonic() >= deadline:
                return None
        return None

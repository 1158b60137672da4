"""rl_hil.hal.slcan_host.ChunkedSlcanBus: python-can's slcan bus with a chunked reader, on a raw pty.

The far end here is the bare pty master, so the tests decide exactly which bytes arrive in which
write: several lines in one chunk, a line cut across chunks, garbage, a closed port.
"""

from __future__ import annotations

import os
import time
import tty

import can
import pytest

from rl_hil.hal.slcan import SLCAN_BUS_KWARGS, encode_frame
from rl_hil.hal.slcan_host import MAX_PENDING_BYTES, ChunkedSlcanBus


@pytest.fixture
def raw_pty():
    master, slave = os.openpty()
    tty.setraw(master)
    path = os.ttyname(slave)
    bus = ChunkedSlcanBus(channel=path, **SLCAN_BUS_KWARGS)
    _drain(master)  # the open sequence python-can wrote ("C", "S8", "O", ...)
    try:
        yield master, bus
    finally:
        try:
            bus.shutdown()  # writes "C": fails once a test has closed the far end
        except can.CanError:
            pass
        for fd in (master, slave):
            try:
                os.close(fd)
            except OSError:
                pass


def _drain(fd: int) -> bytes:
    os.set_blocking(fd, False)
    data = b""
    for _ in range(100):
        try:
            chunk = os.read(fd, 4096)
        except BlockingIOError:
            break
        if not chunk:
            break
        data += chunk
    os.set_blocking(fd, True)
    return data


def _frames(bus: can.BusABC, count: int, timeout: float = 1.0) -> list[can.Message]:
    out: list[can.Message] = []
    deadline = time.monotonic() + timeout
    for _ in range(10 * count + 10):
        if len(out) == count or time.monotonic() > deadline:
            break
        message = bus.recv(timeout=max(0.0, deadline - time.monotonic()))
        if message is not None:
            out.append(message)
    return out


def test_several_lines_in_one_chunk_come_out_one_by_one_in_order(raw_pty) -> None:
    master, bus = raw_pty
    chunk = encode_frame(0x123, b"\x01\x02") + b"\r" + encode_frame(0x7FF, b"") + encode_frame(0x10, bytes(range(8)))
    os.write(master, chunk)
    first = _frames(bus, 1)
    assert [(m.arbitration_id, bytes(m.data)) for m in first] == [(0x123, b"\x01\x02")]
    assert bus.has_pending_line()  # the rest is buffered, a receive with timeout 0 returns it
    rest = _frames(bus, 2)
    assert [(m.arbitration_id, bytes(m.data)) for m in rest] == [(0x7FF, b""), (0x10, bytes(range(8)))]
    assert not bus.has_pending_line()


def test_a_line_cut_across_chunks_is_returned_once_complete(raw_pty) -> None:
    master, bus = raw_pty
    line = encode_frame(0x101, b"\xaa\xbb\xcc")
    os.write(master, line[:5])
    assert bus.recv(timeout=0.02) is None  # half a line: nothing yet, and no error
    assert not bus.has_pending_line()
    os.write(master, line[5:])
    (message,) = _frames(bus, 1)
    assert (message.arbitration_id, bytes(message.data)) == (0x101, b"\xaa\xbb\xcc")


def test_receive_honours_its_timeout_on_an_empty_port(raw_pty) -> None:
    _, bus = raw_pty
    t0 = time.monotonic()
    assert bus.recv(timeout=0.05) is None
    assert 0.04 <= time.monotonic() - t0 < 0.5
    t0 = time.monotonic()
    assert bus.recv(timeout=0.0) is None
    assert time.monotonic() - t0 < 0.01  # python-can's own reader waits its port timeout here


def test_garbage_without_terminator_is_dropped_and_reported(raw_pty) -> None:
    master, bus = raw_pty
    os.write(master, b"x" * (MAX_PENDING_BYTES + 1))
    with pytest.raises(ValueError, match="without a line terminator"):
        for _ in range(100):
            bus.recv(timeout=0.01)
    os.write(master, encode_frame(0x42, b"\x01"))
    (message,) = _frames(bus, 1)
    assert message.arbitration_id == 0x42  # the bus reads on after the garbage


def test_a_closed_port_is_an_operation_error(raw_pty) -> None:
    master, bus = raw_pty
    os.close(master)
    with pytest.raises(can.CanOperationError):
        for _ in range(100):
            bus.recv(timeout=0.01)


def test_sending_is_python_cans(raw_pty) -> None:
    master, bus = raw_pty
    bus.send(can.Message(arbitration_id=0x100, data=b"\x01\x02", is_extended_id=False))
    assert _drain(master) == b"t1002" + b"0102" + b"\r"

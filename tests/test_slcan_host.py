"""rl_hil.hal.slcan_host.ChunkedSlcanBus: python-can's slcan bus with a chunked reader, on a raw pty.

The far end here is the bare pty master, so the tests decide which bytes go out in which write:
several lines in one chunk, a line cut across chunks, garbage, a closed port. A pty hands data over
through a kernel worker, so every check that bytes have arrived waits for them (bounded).
"""

from __future__ import annotations

import os
import select
import time
import tty

import can
import pytest
from conftest import wait_until

from rl_hil.hal.can_backend import CanDevice
from rl_hil.hal.device import create_device
from rl_hil.hal.slcan_host import MAX_PENDING_BYTES, SLCAN_BUS_KWARGS, ChunkedSlcanBus
from rl_hil.wire import protocol
from rl_hil.wire.protocol import EncoderState, Heartbeat, StatusState
from rl_hil.wire.slcan import encode_frame


def _read_until(fd: int, expected: bytes, timeout_s: float = 1.0) -> bytes:
    """Bytes from ``fd`` until they end with ``expected`` or ``timeout_s`` passes."""
    data = b""
    deadline = time.monotonic() + timeout_s
    for _ in range(1000):
        left = deadline - time.monotonic()
        if data.endswith(expected) or left <= 0:
            break
        readable, _, _ = select.select([fd], [], [], left)
        if readable:
            data += os.read(fd, 4096)
    return data


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    tty.setraw(master)
    yield master, os.ttyname(slave)
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


@pytest.fixture
def raw_pty(pty_pair):
    master, path = pty_pair
    bus = ChunkedSlcanBus(channel=path, **SLCAN_BUS_KWARGS)
    # python-can's open sequence ends with "O\r" (open the channel): wait for all of it.
    assert _read_until(master, b"O\r").endswith(b"O\r")
    yield master, bus
    try:
        bus.shutdown()  # writes "C": fails once a test has closed the far end
    except can.CanError:
        bus.serialPortOrig.close()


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
    assert wait_until(lambda: bus.has_pending_input(), poll_s=0.001)
    first = _frames(bus, 1)
    assert [(m.arbitration_id, bytes(m.data)) for m in first] == [(0x123, b"\x01\x02")]
    if bus.has_buffered_line():  # the whole chunk came in one read: the rest waits here, not on the port
        assert bus.has_pending_input()
    rest = _frames(bus, 2)
    assert [(m.arbitration_id, bytes(m.data)) for m in rest] == [(0x7FF, b""), (0x10, bytes(range(8)))]
    assert not bus.has_buffered_line()


def test_a_line_cut_across_chunks_is_returned_once_complete(raw_pty) -> None:
    master, bus = raw_pty
    line = encode_frame(0x101, b"\xaa\xbb\xcc")
    os.write(master, line[:5])
    assert bus.recv(timeout=0.05) is None  # half a line: nothing yet, and no error
    assert not bus.has_buffered_line()
    os.write(master, line[5:])
    (message,) = _frames(bus, 1)
    assert (message.arbitration_id, bytes(message.data)) == (0x101, b"\xaa\xbb\xcc")


def test_the_bell_ends_a_line_too(raw_pty) -> None:
    master, bus = raw_pty
    os.write(master, b"\a" + encode_frame(0x55, b"\x09"))  # an error reply, then a frame
    (message,) = _frames(bus, 1)
    assert (message.arbitration_id, bytes(message.data)) == (0x55, b"\x09")


def test_replies_python_can_waits_for_keep_the_frames_around_them(raw_pty) -> None:
    master, bus = raw_pty
    # Frames arrive before and after the version reply; get_version queues what is not its reply.
    os.write(master, encode_frame(0x11, b"\x01") + b"V1013\r" + encode_frame(0x22, b"\x02"))
    assert bus.get_version(timeout=1.0) == (10, 13)
    assert [m.arbitration_id for m in _frames(bus, 2)] == [0x11, 0x22]


def test_flush_drops_buffered_lines(raw_pty) -> None:
    master, bus = raw_pty
    os.write(master, encode_frame(0x11, b"") + encode_frame(0x22, b""))
    time.sleep(0.05)  # both lines on the port, so the first receive reads them in one chunk
    assert [m.arbitration_id for m in _frames(bus, 1)] == [0x11]
    assert bus.has_buffered_line()  # 0x22 waits in the bus's buffer
    bus.flush()
    assert not bus.has_buffered_line()
    assert bus.recv(timeout=0.05) is None  # 0x22 is gone


def test_receive_honours_its_timeout_on_an_empty_port(raw_pty) -> None:
    _, bus = raw_pty
    t0 = time.monotonic()
    assert bus.recv(timeout=0.05) is None
    assert 0.04 <= time.monotonic() - t0 < 0.5
    t0 = time.monotonic()
    assert bus.recv(timeout=0.0) is None
    assert time.monotonic() - t0 < 0.05


def test_garbage_without_terminator_is_dropped_and_reported(raw_pty) -> None:
    master, bus = raw_pty
    os.write(master, b"x" * (MAX_PENDING_BYTES + 1))
    with pytest.raises(ValueError, match="without a line terminator"):
        for _ in range(100):
            bus.recv(timeout=0.01)
    os.write(master, encode_frame(0x42, b"\x01"))
    (message,) = _frames(bus, 1)
    assert message.arbitration_id == 0x42  # the bus reads on after the garbage


def test_a_closed_far_end_is_an_operation_error(raw_pty) -> None:
    master, bus = raw_pty
    os.close(master)
    with pytest.raises(can.CanOperationError):
        for _ in range(100):
            bus.recv(timeout=0.01)


def test_no_read_after_shutdown(raw_pty) -> None:
    _, bus = raw_pty
    bus.shutdown()
    with pytest.raises(can.CanOperationError, match="closed"):
        bus.recv(timeout=0.01)


def test_sending_is_python_cans(raw_pty) -> None:
    master, bus = raw_pty
    bus.send(can.Message(arbitration_id=0x100, data=b"\x01\x02", is_extended_id=False))
    assert _read_until(master, b"\r") == b"t10020102\r"


def test_device_poll_takes_a_sample_behind_an_adapter_reply_in_one_chunk(pty_pair) -> None:
    master, path = pty_pair
    bus = {"interface": "slcan", "channel": path, "options": SLCAN_BUS_KWARGS}
    device = create_device({"backend": "can", "can": bus})
    assert isinstance(device, CanDevice)
    with device:
        assert isinstance(device.bus, ChunkedSlcanBus)
        _read_until(master, b"O\r")
        status = StatusState(1_000, 0.0, False, False, False, False, 0, 1)
        chunk = (
            b"\r"  # an adapter reply first: no frame, and the sample behind it must not wait
            + encode_frame(*protocol.encode(Heartbeat(1, 0, 0, 1)))
            + encode_frame(*protocol.encode(EncoderState(12, -3, 1)))
            + encode_frame(*protocol.encode(status))
        )
        os.write(master, chunk)
        assert wait_until(lambda: device.bus.has_pending_input(), poll_s=0.001)
        sample = None
        for _ in range(200):  # bounded: the pty may hand the chunk over in pieces
            sample = device.poll()
            if sample is not None:
                break
            time.sleep(0.002)
        assert sample is not None and (sample.arm_counts, sample.pendulum_counts) == (12, -3)
        t0 = time.monotonic()
        assert device.poll() is None
        assert time.monotonic() - t0 < 0.05  # poll never waits for a sample
        assert device.counters.timeouts == 0


@pytest.mark.parametrize(
    "line",
    [b"t12\r", b"T1234567\r", b"hello\r", b"t2018" + b"00" * 8 + b"XY\r", b"t-1210\r", b"d1238" + b"00" * 8 + b"\r"],
)
def test_a_malformed_line_is_a_value_error_and_the_bus_reads_on(raw_pty, line) -> None:
    # python-can's parser raised IndexError on the first two (a crash of the HAL's receive), let the
    # trailing garbage and the minus sign through, and returned nothing, uncounted, for "hello".
    master, bus = raw_pty
    os.write(master, line + encode_frame(0x42, b"\x01"))
    with pytest.raises(ValueError, match="malformed line"):
        for _ in range(100):
            bus.recv(timeout=0.01)
    (message,) = _frames(bus, 1)
    assert message.arbitration_id == 0x42


@pytest.mark.parametrize("reply", [b"\r", b"\a", b"z\r", b"Z\r", b"V1013\r", b"NQUBE\r", b"F00\r"])
def test_adapter_replies_are_no_frames_and_no_errors(raw_pty, reply) -> None:
    master, bus = raw_pty
    os.write(master, reply + encode_frame(0x42, b"\x01"))
    (message,) = _frames(bus, 1)
    assert message.arbitration_id == 0x42


def test_device_counts_a_malformed_line_as_rejected_and_reads_on(pty_pair) -> None:
    master, path = pty_pair
    device = create_device({"backend": "can", "can": {"interface": "slcan", "channel": path, "options": SLCAN_BUS_KWARGS}})
    with device:
        _read_until(master, b"O\r")
        status = StatusState(1_000, 0.0, False, False, False, False, 0, 1)
        os.write(
            master,
            b"t12\r"
            + encode_frame(*protocol.encode(EncoderState(12, -3, 1)))
            + encode_frame(*protocol.encode(status)),
        )
        sample = None
        for _ in range(200):  # bounded: the pty may hand the chunk over in pieces
            sample = device.poll()
            if sample is not None:
                break
            time.sleep(0.002)
        assert sample is not None and sample.arm_counts == 12
        assert device.counters.rejected == 1 and "malformed line" in device.counters.last_error

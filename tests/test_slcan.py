"""slcan codec, parser and the pty adapter against python-can's own slcan interface."""

from __future__ import annotations

import os
import select
import threading
import time

import can
import pytest
from conftest import wait_until
from hypothesis import given, settings
from hypothesis import strategies as st

from rl_hil.board.slcan_pty import SlcanPtyAdapter
from rl_hil.hal.slcan_host import SLCAN_BUS_KWARGS
from rl_hil.wire.slcan import (
    EXTENDED_ID_MAX,
    STANDARD_ID_MAX,
    AdapterCommand,
    Frame,
    SlcanParser,
    encode,
    encode_frame,
)


@st.composite
def frames(draw: st.DrawFn) -> Frame:
    extended = draw(st.booleans())
    arbitration_id = draw(st.integers(0, EXTENDED_ID_MAX if extended else STANDARD_ID_MAX))
    if draw(st.booleans()):
        return Frame(arbitration_id, b"", extended, remote=True, dlc=draw(st.integers(0, 8)))
    return Frame(arbitration_id, draw(st.binary(max_size=8)), extended)


# -- codec -------------------------------------------------------------------------------------------


def test_encode_frame_wire_format() -> None:
    assert encode_frame(0x123, b"\x01\xab") == b"t123201AB\r"
    assert encode_frame(0x1ABCDEF, b"", extended=True) == b"T01ABCDEF0\r"
    assert encode(Frame(0x7FF, remote=True, dlc=8)) == b"r7FF8\r"
    assert encode(Frame(0x10, b"\x00"), timestamp_ms=60_001) == b"t010100" + b"0001\r"


@pytest.mark.parametrize(
    ("arbitration_id", "data", "extended"),
    [(0x800, b"", False), (-1, b"", False), (0x2000_0000, b"", True), (1, bytes(9), False)],
)
def test_encode_frame_rejects_invalid(arbitration_id: int, data: bytes, extended: bool) -> None:
    with pytest.raises(ValueError):
        encode_frame(arbitration_id, data, extended)


@settings(max_examples=300, deadline=None)
@given(frame=frames(), timestamp=st.none() | st.integers(0, 59_999))
def test_codec_round_trip(frame: Frame, timestamp: int | None) -> None:
    parser = SlcanParser()
    (event,) = parser.feed(encode(frame, timestamp))
    assert event == frame
    assert isinstance(event, Frame) and event.timestamp_ms == timestamp
    assert parser.malformed == 0


@settings(max_examples=200, deadline=None)
@given(
    items=st.lists(
        frames() | st.sampled_from(["O", "C", "S8", "s031C", "V", "v", "N", "F", "Z1", "M00000000", "mFFFFFFFF"]),
        min_size=1,
        max_size=12,
    ),
    terminators=st.lists(st.sampled_from([b"\r", b"\n", b"\r\n"]), min_size=12, max_size=12),
    cuts=st.lists(st.integers(0, 400), max_size=10),
)
def test_parser_is_independent_of_chunking(items: list, terminators: list[bytes], cuts: list[int]) -> None:
    stream = b"".join(
        (encode(item)[:-1] if isinstance(item, Frame) else item.encode()) + end
        for item, end in zip(items, terminators, strict=False)
    )
    expected = [item if isinstance(item, Frame) else AdapterCommand(item) for item in items]
    parser = SlcanParser()
    events = []
    bounds = [0, *sorted(min(c, len(stream)) for c in cuts), len(stream)]
    for start, end in zip(bounds, bounds[1:], strict=False):
        events += parser.feed(stream[start:end])
    assert events == expected
    assert parser.malformed == 0


@pytest.mark.parametrize(
    "line",
    [
        b"t12",  # truncated header
        b"t1233AABB",  # dlc 3, two bytes
        b"t12390011223344556677",  # dlc 9
        b"t8000",  # 11-bit id out of range
        b"T200000000",  # 29-bit id out of range
        b"t12G0",  # not hex
        b"t1231AA" + b"12",  # 2 extra digits: neither data nor timestamp
        b"S9",
        b"Ofoo",
        b"E",
        b"d1230",  # CAN FD is not emulated
        b"\xff\xfe",
    ],
)
def test_malformed_lines_are_counted_and_skipped(line: bytes) -> None:
    parser = SlcanParser()
    events = parser.feed(b"t1230\r" + line + b"\rO\r")
    assert events == [Frame(0x123), AdapterCommand("O")]
    assert parser.malformed == 1


def test_overlong_garbage_does_not_grow_the_buffer() -> None:
    parser = SlcanParser()
    for _ in range(100):
        assert parser.feed(b"x" * 1000) == []
    assert parser.malformed == 1
    assert parser.feed(b"junk\rt1230\r") == [Frame(0x123)]
    assert parser.malformed == 1


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200))
def test_parser_never_raises(noise: bytes) -> None:
    parser = SlcanParser()
    parser.feed(noise)
    assert parser.feed(b"\rt1230\r")[-1] == Frame(0x123)


# -- adapter on the raw pty ----------------------------------------------------------------------------


def _host_exchange(fd: int, request: bytes, reply_len: int, timeout: float = 1.0) -> bytes:
    os.write(fd, request)
    got = b""
    deadline = time.monotonic() + timeout
    while len(got) < reply_len and time.monotonic() < deadline:
        try:
            got += os.read(fd, 1024)
        except BlockingIOError:
            time.sleep(0.001)
    return got


@pytest.fixture()
def adapter_and_raw_host():
    with SlcanPtyAdapter() as adapter:
        fd = os.open(adapter.port_path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        stop = threading.Event()

        def serve() -> None:
            while not stop.is_set():
                adapter.recv(timeout=0.05)

        thread = threading.Thread(target=serve, daemon=True)
        thread.start()
        try:
            yield adapter, fd
        finally:
            stop.set()
            thread.join(timeout=1.0)
            os.close(fd)


@pytest.mark.parametrize(
    ("request_", "reply"),
    [
        (b"V\r", b"V1013\r"),
        (b"v\r", b"v1013\r"),
        (b"N\r", b"NQUBE\r"),
        (b"F\r", b"\a"),  # status needs an open channel
        (b"C\r", b"\a"),  # already closed
        (b"S6\r", b"\r"),
        (b"s031C\r", b"\r"),
        (b"Z0\r", b"\r"),
        (b"M00000000\r", b"\r"),
        (b"Y2\r", b"\a"),
        (b"E\r", b"\a"),
        (b"t1230\r", b"\a"),  # frame while closed
        (b"O\rF\rS6\rO\r", b"\rF00\r\a\a"),  # open; status; no bitrate change or reopen while open
    ],
)
def test_adapter_replies_like_the_firmware(adapter_and_raw_host, request_: bytes, reply: bytes) -> None:
    adapter, fd = adapter_and_raw_host
    assert _host_exchange(fd, request_, len(reply)) == reply


def test_adapter_state_follows_commands(adapter_and_raw_host) -> None:
    adapter, fd = adapter_and_raw_host
    assert _host_exchange(fd, b"S8\rL\r", 2) == b"\r\r"
    assert adapter.bitrate_bps == 1_000_000 and adapter.is_open and adapter.listen_only
    assert _host_exchange(fd, b"t1230\r", 1) == b"\a"
    assert adapter.frames_rejected == 1 and adapter.frames_in == 0
    assert _host_exchange(fd, b"C\rZ1\rO\r", 3) == b"\r\r\r"
    assert adapter.is_open and not adapter.listen_only
    assert adapter.send(0x42, b"\x01")
    line = _host_exchange(fd, b"", 11)
    assert line.startswith(b"t0421") and len(line) == len(b"t042101TTTT\r")


def test_send_while_closed_is_dropped_and_unread_frames_flushed_on_close(adapter_and_raw_host) -> None:
    adapter, fd = adapter_and_raw_host
    assert not adapter.send(0x10, b"")
    assert adapter.dropped_closed == 1
    assert _host_exchange(fd, b"O\r", 1) == b"\r"
    for _ in range(5):
        assert adapter.send(0x20, b"\x01")
    assert wait_until(lambda: bool(select.select([fd], [], [], 0)[0]))
    # The host closes without reading them and reopens: it sees only the two acks and the new frame.
    os.write(fd, b"C\r")
    assert wait_until(lambda: not adapter.is_open)
    assert _host_exchange(fd, b"O\r", 2) == b"\r\r"
    assert adapter.send(0x10, b"")
    assert _host_exchange(fd, b"", 6) == b"t0100\r"


def test_full_pty_drops_frames_whole_and_never_blocks(adapter_and_raw_host) -> None:
    adapter, fd = adapter_and_raw_host
    assert _host_exchange(fd, b"O\r", 1) == b"\r"
    n = 3000  # ~66 kB: several times what a pty holds
    t0 = time.monotonic()
    sent = [i for i in range(n) if adapter.send(0x100, i.to_bytes(4, "little"))]
    assert time.monotonic() - t0 < 1.0
    assert adapter.dropped_tx > 0 and adapter.dropped_tx + len(sent) == n == adapter.frames_out + adapter.dropped_tx
    # Everything that was accepted arrives whole and in order (the torn tail is finished by recv's thread).
    parser = SlcanParser()
    received: list[int] = []
    deadline = time.monotonic() + 2.0
    while len(received) < len(sent) and time.monotonic() < deadline:
        try:
            chunk = os.read(fd, 65536)
        except BlockingIOError:
            time.sleep(0.001)
            continue
        received += [int.from_bytes(e.data, "little") for e in parser.feed(chunk) if isinstance(e, Frame)]
    assert received == sent
    assert parser.malformed == 0


def test_close_is_idempotent_and_wakes_recv() -> None:
    adapter = SlcanPtyAdapter()
    result: list[object] = ["pending"]
    thread = threading.Thread(target=lambda: result.__setitem__(0, adapter.recv(timeout=None)), daemon=True)
    thread.start()
    time.sleep(0.05)
    adapter.close()
    thread.join(timeout=1.0)
    assert not thread.is_alive() and result == [None]
    adapter.close()
    with pytest.raises(RuntimeError):
        adapter.send(1, b"")


# -- end to end with python-can --------------------------------------------------------------------------


@pytest.fixture()
def served_adapter():
    """An adapter whose recv runs in a thread, collecting frames from the host."""
    with SlcanPtyAdapter() as adapter:
        received: list[Frame] = []
        stop = threading.Event()

        def serve() -> None:
            while not stop.is_set():
                frame = adapter.recv(timeout=0.05)
                if frame is not None:
                    received.append(frame)

        thread = threading.Thread(target=serve, daemon=True)
        thread.start()
        try:
            yield adapter, received
        finally:
            stop.set()
            thread.join(timeout=1.0)


def _open_bus(adapter: SlcanPtyAdapter) -> can.BusABC:
    bus = can.Bus(interface="slcan", channel=adapter.port_path, **SLCAN_BUS_KWARGS)
    deadline = time.monotonic() + 1.0
    while not adapter.is_open and time.monotonic() < deadline:
        time.sleep(0.001)
    assert adapter.is_open
    return bus


def _recv_data_frame(bus: can.BusABC, timeout: float = 1.0) -> can.Message | None:
    """The next frame, skipping the empty 'messages' python-can makes of the adapter's acks."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = bus.recv(timeout=max(deadline - time.monotonic(), 0.0))
        if msg is not None:
            return msg
    return None


def test_python_can_bus_talks_to_adapter(served_adapter) -> None:
    adapter, received = served_adapter
    bus = _open_bus(adapter)
    try:
        assert adapter.bitrate_bps == 1_000_000
        assert bus.get_version(timeout=1.0) == (10, 13)
        assert bus.get_serial_number(timeout=1.0) == "QUBE"
        sent = [
            can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False),
            can.Message(arbitration_id=0x1ABCDEF0, data=bytes(range(8)), is_extended_id=True),
            can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False),
            can.Message(arbitration_id=0x55, is_extended_id=False, is_remote_frame=True, dlc=4),
        ]
        for msg in sent:
            bus.send(msg)
        assert wait_until(lambda: len(received) == len(sent))
        assert received == [
            Frame(0x123, b"\x01\x02\x03"),
            Frame(0x1ABCDEF0, bytes(range(8)), extended=True),
            Frame(0x7FF),
            Frame(0x55, remote=True, dlc=4),
        ]

        assert adapter.send(0x321, b"\xde\xad\xbe\xef")
        assert adapter.send(0x1000, b"\x00", extended=True)
        first, second = _recv_data_frame(bus), _recv_data_frame(bus)
        assert first is not None and second is not None
        assert (first.arbitration_id, bytes(first.data), first.is_extended_id) == (0x321, b"\xde\xad\xbe\xef", False)
        assert (second.arbitration_id, bytes(second.data), second.is_extended_id) == (0x1000, b"\x00", True)
    finally:
        bus.shutdown()
    assert wait_until(lambda: not adapter.is_open)
    assert adapter.malformed == 0


def test_burst_of_200_frames_arrives_in_order(served_adapter) -> None:
    adapter, received = served_adapter
    bus = _open_bus(adapter)
    try:
        for i in range(200):
            assert adapter.send(0x200, i.to_bytes(2, "little"))
        got = []
        for _ in range(200):
            msg = _recv_data_frame(bus)
            assert msg is not None
            got.append(int.from_bytes(msg.data, "little"))
        assert got == list(range(200))

        for i in range(200):
            bus.send(can.Message(arbitration_id=0x300, data=i.to_bytes(2, "little"), is_extended_id=False))
        assert wait_until(lambda: len(received) == 200, timeout_s=2.0)
        assert [int.from_bytes(f.data, "little") for f in received] == list(range(200))
    finally:
        bus.shutdown()


def test_bus_shutdown_and_reopen_against_same_adapter(served_adapter) -> None:
    adapter, received = served_adapter
    path = adapter.port_path
    for session in range(3):
        bus = _open_bus(adapter)
        try:
            bus.send(can.Message(arbitration_id=0x10 + session, data=b"", is_extended_id=False))
            assert wait_until(lambda n=session: len(received) == n + 1)
            assert adapter.send(0x400, bytes([session]))
            msg = _recv_data_frame(bus)
            assert msg is not None and bytes(msg.data) == bytes([session])
        finally:
            bus.shutdown()
        assert wait_until(lambda: not adapter.is_open)
        # While no host listens, the device's frames are dropped, not queued for the next session.
        assert not adapter.send(0x400, b"\xff")
    assert adapter.port_path == path
    assert [f.arbitration_id for f in received] == [0x10, 0x11, 0x12]
    assert adapter.dropped_closed == 3


def test_send_frames_writes_them_in_one_go_in_order(adapter_and_raw_host) -> None:
    adapter, fd = adapter_and_raw_host
    frames = [Frame(0x201, bytes(range(8))), Frame(0x202, b"\x01\x02"), Frame(0x300, b"")]
    assert adapter.send_frames(frames) == 0 and adapter.dropped_closed == 3  # channel not open yet
    assert _host_exchange(fd, b"O\r", 1) == b"\r"
    assert adapter.send_frames([]) == 0
    assert adapter.send_frames(frames) == 3 and adapter.frames_out == 3
    expected = b"".join(encode(f) for f in frames)
    assert _host_exchange(fd, b"", len(expected)) == expected

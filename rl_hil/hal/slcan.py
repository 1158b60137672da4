"""The slcan (Lawicel) serial-line CAN protocol: a pure codec and the device side of a pseudo-terminal.

Without a CAN kernel driver (no ``vcan`` here), the host and the virtual QUBE talk the way a host talks
to a USB-CAN adapter: python-can's ``slcan`` interface opens a serial port, and the other end plays the
adapter's firmware. :class:`SlcanPtyAdapter` is that other end, on a pseudo-terminal::

    adapter = SlcanPtyAdapter()                        # device side, pty master
    bus = can.Bus(interface="slcan", channel=adapter.port_path, bitrate=1_000_000, sleep_after_open=0)

Wire format (Lawicel CANUSB / CAN232 manual; python-can ``can/interfaces/slcan.py``), one ASCII line per
frame or command, ended by ``\\r`` (``\\n`` accepted too), hex digits upper case on output:

=====================  ==========================================  ==============================
line                   meaning                                     adapter reply
=====================  ==========================================  ==============================
``tIIILDD..``          standard data frame: 3 hex id, dlc 0-8,     nothing (``z\\r`` if
                       ``2*dlc`` hex data                           ``ack_transmit``)
``TIIIIIIIILDD..``     extended data frame: 8 hex id (29 bit)      nothing (``Z\\r`` if asked)
``rIIIL`` ``RIIIIIIIIL``  remote (RTR) frames, dlc and no data        as above
``O`` / ``L``          open channel / open listen-only             ``\\r``; ``\\a`` if already open
``C``                  close channel                               ``\\r``; ``\\a`` if closed
``S0``..``S8``         bitrate 10k,20k,50k,100k,125k,250k,500k,     ``\\r`` when closed, else ``\\a``
                       800k,1M bit/s
``sxxyy``              SJA1000 BTR0/BTR1 bit timing                ``\\r`` when closed, else ``\\a``
``V`` / ``v``          hardware+software / software version        ``V1013\\r`` / ``v1013\\r``
``N``                  serial number                               ``NQUBE\\r``
``F``                  status flags (open only)                    ``F00\\r`` (no errors)
``Z0`` / ``Z1``        timestamps off / on (closed only)           ``\\r``
``Mxxxxxxxx``          acceptance code / mask (closed only)        ``\\r``; stored, not applied
``mxxxxxxxx``
``Y2``, ``Y5``         CAN FD data bitrate (python-can, CANable)   ``\\a``: CAN FD is not emulated
anything else          malformed: counted, skipped                 ``\\a``
=====================  ==========================================  ==============================

With timestamps on (``Z1``), frames to the host carry 4 more hex digits, milliseconds modulo 60000.
Lawicel defines no ``E`` command; it is treated as malformed. Empty lines (python-can writes one when
no CAN FD data bitrate is set, and ``\\r\\n`` makes one) are ignored without a reply.

Not modelled: bus errors, arbitration, acceptance filtering, the ``X``/``W``/``U``/``Q``/``P``/``A``
commands, CAN FD frames (``d``/``D``/``b``/``B``, counted as malformed).
"""

from __future__ import annotations

import os
import re
import select
import statistics
import termios
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

STANDARD_ID_MAX = 0x7FF
EXTENDED_ID_MAX = 0x1FFF_FFFF
MAX_DLC = 8
TIMESTAMP_PERIOD_MS = 60_000
"""Lawicel timestamps count milliseconds and wrap at 60000 (0xEA60)."""

OK = b"\r"
ERROR = b"\a"

BITRATES_BPS = {
    "S0": 10_000,
    "S1": 20_000,
    "S2": 50_000,
    "S3": 100_000,
    "S4": 125_000,
    "S5": 250_000,
    "S6": 500_000,
    "S7": 800_000,
    "S8": 1_000_000,
}
"""Lawicel bitrate commands. python-can maps 750 kbit/s to ``S7``; the Lawicel manual says 800 kbit/s."""

# Longest valid line: "T" + 8 id + 1 dlc + 16 data + 4 timestamp = 30 characters.
_MAX_LINE = 64
_LINE_END = re.compile(rb"[\r\n]")
_FRAME = {
    ord("t"): (re.compile(rb"t([0-9A-Fa-f]{3})([0-8])([0-9A-Fa-f]*)"), False, False),
    ord("T"): (re.compile(rb"T([0-9A-Fa-f]{8})([0-8])([0-9A-Fa-f]*)"), True, False),
    ord("r"): (re.compile(rb"r([0-9A-Fa-f]{3})([0-8])([0-9A-Fa-f]*)"), False, True),
    ord("R"): (re.compile(rb"R([0-9A-Fa-f]{8})([0-8])([0-9A-Fa-f]*)"), True, True),
}
_COMMAND = re.compile(rb"[OLCVvNF]|S[0-8]|s[0-9A-Fa-f]{4}|Z[01]|[Mm][0-9A-Fa-f]{8}|Y[0-9]")


@dataclass(frozen=True, slots=True)
class Frame:
    """One classic CAN frame. ``dlc`` defaults to ``len(data)``; a remote frame has a dlc and no data.

    ``timestamp_ms`` is the adapter's timestamp (``Z1`` mode) when the line carried one, else None.
    Invalid ids, lengths or dlc raise ``ValueError``.
    """

    arbitration_id: int
    data: bytes = b""
    extended: bool = False
    remote: bool = False
    dlc: int | None = None
    timestamp_ms: int | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        id_max = EXTENDED_ID_MAX if self.extended else STANDARD_ID_MAX
        if not 0 <= self.arbitration_id <= id_max:
            kind = "extended" if self.extended else "standard"
            raise ValueError(f"{kind} CAN id must be in 0..{id_max:#x}, got {self.arbitration_id:#x}")
        if len(self.data) > MAX_DLC:
            raise ValueError(f"classic CAN carries at most {MAX_DLC} data bytes, got {len(self.data)}")
        if self.remote and self.data:
            raise ValueError("a remote frame carries no data; give its length as dlc")
        if self.dlc is None:
            object.__setattr__(self, "dlc", len(self.data))
        elif not 0 <= self.dlc <= MAX_DLC or (not self.remote and self.dlc != len(self.data)):
            raise ValueError(f"dlc {self.dlc} does not fit {len(self.data)} data bytes (remote={self.remote})")


@dataclass(frozen=True, slots=True)
class AdapterCommand:
    """A command line the host sent to the adapter, without its terminator, e.g. ``"O"`` or ``"S8"``."""

    text: str


Event = Frame | AdapterCommand


def encode(frame: Frame, timestamp_ms: int | None = None) -> bytes:
    """The slcan line for ``frame``, terminator included; ``timestamp_ms`` appends a ``Z1`` timestamp."""
    letter = ("R" if frame.extended else "r") if frame.remote else ("T" if frame.extended else "t")
    id_width = 8 if frame.extended else 3
    line = f"{letter}{frame.arbitration_id:0{id_width}X}{frame.dlc}{frame.data.hex().upper()}"
    if timestamp_ms is not None:
        line += f"{timestamp_ms % TIMESTAMP_PERIOD_MS:04X}"
    return line.encode("ascii") + OK


def encode_frame(arbitration_id: int, data: bytes, extended: bool = False) -> bytes:
    """The slcan line of a data frame: ``tIIILDD..\\r`` (standard) or ``TIIIIIIIILDD..\\r`` (extended).

    Raises ``ValueError`` for an id outside 11 / 29 bits or more than 8 data bytes.
    """
    return encode(Frame(arbitration_id, bytes(data), extended))


def parse_line(line: bytes) -> Event | None:
    """The event of one complete line (without its terminator), or None if it is malformed."""
    spec = _FRAME.get(line[0])
    if spec is not None:
        pattern, extended, remote = spec
        match = pattern.fullmatch(line)
        if match is None:
            return None
        dlc = int(match[2])
        payload = match[3]
        n_data_hex = 0 if remote else 2 * dlc
        if len(payload) not in (n_data_hex, n_data_hex + 4):
            return None
        timestamp = int(payload[n_data_hex:], 16) if len(payload) > n_data_hex else None
        arbitration_id = int(match[1], 16)
        if arbitration_id > (EXTENDED_ID_MAX if extended else STANDARD_ID_MAX):
            return None
        data = bytes.fromhex(payload[:n_data_hex].decode("ascii"))
        return Frame(arbitration_id, data, extended, remote, dlc, timestamp)
    if _COMMAND.fullmatch(line):
        return AdapterCommand(line.decode("ascii"))
    return None


class SlcanParser:
    """Incremental slcan parser: bytes in any chunking, complete events out, in order.

    Lines end at ``\\r`` or ``\\n``. A malformed line (unknown letter, bad hex, wrong length, id out of
    range, or longer than any valid line) adds one to ``malformed`` and is skipped; ``feed`` never
    raises. Empty lines are ignored.
    """

    def __init__(self) -> None:
        self._partial = bytearray()
        self._overlong = False
        self.malformed = 0

    def feed(self, chunk: bytes) -> list[Event]:
        events: list[Event] = []
        start = 0
        for end_match in _LINE_END.finditer(chunk):
            end = end_match.start()
            if self._partial:
                self._partial += chunk[start:end]
                line = bytes(self._partial)
                self._partial.clear()
            else:
                line = chunk[start:end]
            start = end + 1
            if self._overlong:
                self._overlong = False
                continue
            if not line:
                continue
            event = parse_line(line) if len(line) <= _MAX_LINE else None
            if event is None:
                self.malformed += 1
            else:
                events.append(event)
        if not self._overlong:
            self._partial += chunk[start:]
            if len(self._partial) > _MAX_LINE:
                # Garbage without terminators must not grow the buffer: count it once, drop to the next end.
                self.malformed += 1
                self._overlong = True
                self._partial.clear()
        return events


class SlcanPtyAdapter:
    """The USB-CAN adapter's firmware, emulated on the master side of a pseudo-terminal.

    The host opens :attr:`port_path` with python-can's ``slcan`` interface. The adapter keeps its own
    descriptor on the slave, so the pty outlives host disconnects and reconnects.

    - :meth:`recv` reads the host's bytes, answers adapter commands at once with the replies python-can
      expects, and returns only frames. The host's ``O`` takes effect inside :meth:`recv`, so a device
      must call it (``recv(0)`` each tick is enough) for the channel to open.
    - :meth:`send` writes a frame to the host without ever blocking: while the channel is closed the
      frame is dropped (``dropped_closed``), as a real adapter does; when the pty buffer is full because
      the host does not read, the frame is dropped (``dropped_tx``). A frame the kernel took only in part
      is finished before any later byte, so the host never sees a torn line.
    - On ``C`` whatever the host has not read yet (frames, and replies it did not wait for) is flushed
      before ``C`` is acknowledged, as closing a real port drops its unread input, so a host that
      reconnects sees no stale frames from its last session.

    ``send`` may be called from any thread; ``recv`` from one reader thread at a time. ``close`` wakes a
    blocked ``recv`` (which then returns None) and is idempotent.
    """

    VERSION = "1013"
    """Reply digits for ``V``/``v``: python-can reads hardware version 10, software version 13."""

    def __init__(self, serial_number: str = "QUBE", ack_transmit: bool = False) -> None:
        """``serial_number``: 4 ASCII letters/digits answered to ``N``. ``ack_transmit``: answer each
        frame from the host with ``z``/``Z`` as the Lawicel CANUSB does (python-can ignores it)."""
        if not (len(serial_number) == 4 and serial_number.isascii() and serial_number.isalnum()):
            raise ValueError(f"serial_number must be 4 ASCII letters or digits, got {serial_number!r}")
        self._serial_number = serial_number.encode("ascii")
        self._ack_transmit = ack_transmit
        self._master_fd, self._slave_fd = os.openpty()
        # Raw: no echo, no CR/LF translation, no line buffering on the host's side of the pty.
        tty.setraw(self._slave_fd, termios.TCSANOW)
        os.set_blocking(self._master_fd, False)
        self._wake_r, self._wake_w = os.pipe()
        self.port_path = os.ttyname(self._slave_fd)

        self._parser = SlcanParser()
        self._frames: deque[Frame] = deque()
        self._tx_lock = threading.Lock()
        self._rx_lock = threading.Lock()
        self._tx_pending = bytearray()
        self._closed = False
        self._is_open = False
        self._listen_only = False
        self._timestamps = False
        self._epoch = time.monotonic()
        self.bitrate_bps: int | None = None
        """Bitrate the host set with ``S0``..``S8``; None before that or after ``s`` (BTR timing)."""
        self.btr: str | None = None
        self.acceptance_code = "00000000"
        self.acceptance_mask = "FFFFFFFF"
        self.frames_in = 0
        self.frames_out = 0
        self.frames_rejected = 0
        """Frames the host sent while the channel was closed or listen-only (answered with ``\\a``)."""
        self.dropped_tx = 0
        self.dropped_closed = 0

    # -- state -------------------------------------------------------------------------------------

    @property
    def is_open(self) -> bool:
        """True between the host's ``O`` (or ``L``) and its ``C``."""
        return self._is_open

    @property
    def listen_only(self) -> bool:
        return self._listen_only

    @property
    def malformed(self) -> int:
        return self._parser.malformed

    @property
    def closed(self) -> bool:
        return self._closed

    # -- device API --------------------------------------------------------------------------------

    def send(self, arbitration_id: int, data: bytes, extended: bool = False) -> bool:
        """Send a data frame to the host; True if written, False if dropped. Never blocks."""
        return self.send_frame(Frame(arbitration_id, bytes(data), extended))

    def send_frame(self, frame: Frame) -> bool:
        """Send any :class:`Frame` (remote frames too); True if written, False if dropped."""
        return self.send_frames([frame]) == 1

    def send_frames(self, frames: list[Frame]) -> int:
        """Send several frames in one write, as an adapter's firmware hands the host every frame it
        has in one USB transfer; returns how many were written. As for :meth:`send_frame`, a full
        pty drops them (counted in ``dropped_tx``), and a write the pty takes only in part queues
        the rest, so no line is ever cut."""
        if not frames:
            return 0
        timestamp_ms = int((time.monotonic() - self._epoch) * 1000.0) if self._timestamps else None
        lines = [encode(frame, timestamp_ms) for frame in frames]
        with self._tx_lock:
            self._check_not_closed()
            if not self._is_open:
                self.dropped_closed += len(frames)
                return 0
            if self._write_locked(b"".join(lines), droppable=True):
                self.frames_out += len(frames)
                return len(frames)
            self.dropped_tx += len(frames)
            return 0

    def recv(self, timeout: float | None = None) -> Frame | None:
        """The next frame from the host, or None after ``timeout`` seconds (None: wait until a frame
        arrives or the adapter is closed). Adapter commands met on the way are answered here."""
        deadline = None if timeout is None else time.monotonic() + max(timeout, 0.0)
        with self._rx_lock:
            self._check_not_closed()
            while True:
                if self._frames:
                    return self._frames.popleft()
                wait = None if deadline is None else max(deadline - time.monotonic(), 0.0)
                with self._tx_lock:
                    self._flush_pending_locked()
                    want_write = [self._master_fd] if self._tx_pending else []
                readable, _, _ = select.select([self._master_fd, self._wake_r], want_write, [], wait)
                if self._closed:
                    return None
                if self._master_fd in readable:
                    self._read_and_handle()
                    continue
                if deadline is not None and time.monotonic() >= deadline:
                    return None

    def close(self) -> None:
        """Release the pty; a blocked :meth:`recv` returns None. Safe to call more than once."""
        if self._closed:
            return
        self._closed = True
        os.write(self._wake_w, b"x")
        with self._rx_lock, self._tx_lock:
            for fd in (self._master_fd, self._slave_fd, self._wake_r, self._wake_w):
                os.close(fd)

    def __enter__(self) -> SlcanPtyAdapter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __del__(self) -> None:
        if not getattr(self, "_closed", True):
            self.close()

    # -- internals ---------------------------------------------------------------------------------

    def _check_not_closed(self) -> None:
        if self._closed:
            raise RuntimeError("SlcanPtyAdapter is closed")

    def _read_and_handle(self) -> None:
        try:
            chunk = os.read(self._master_fd, 4096)
        except (BlockingIOError, InterruptedError):
            return
        malformed_before = self._parser.malformed
        for event in self._parser.feed(chunk):
            if isinstance(event, Frame):
                self._on_frame(event)
            else:
                self._on_command(event.text)
        # Lawicel answers every bad line with BELL; the parser has already skipped them.
        for _ in range(self._parser.malformed - malformed_before):
            self._reply(ERROR)

    def _on_frame(self, frame: Frame) -> None:
        if not self._is_open or self._listen_only:
            self.frames_rejected += 1
            self._reply(ERROR)
            return
        self.frames_in += 1
        self._frames.append(frame)
        if self._ack_transmit:
            self._reply(b"Z\r" if frame.extended else b"z\r")

    def _on_command(self, text: str) -> None:
        letter = text[0]
        if letter in "OL":
            if self._is_open:
                self._reply(ERROR)
                return
            with self._tx_lock:
                self._is_open = True
                self._listen_only = letter == "L"
                self._write_locked(OK, droppable=False)
        elif letter == "C":
            if not self._is_open:
                self._reply(ERROR)
                return
            with self._tx_lock:
                # python-can closes the port right after "C"; frames it left unread would otherwise greet
                # the next session. A real port drops unread input on close; we drop it here. A torn
                # frame's tail goes too, since its head was just flushed.
                termios.tcflush(self._slave_fd, termios.TCIFLUSH)
                self._tx_pending.clear()
                self._is_open = False
                self._listen_only = False
                self._write_locked(OK, droppable=False)
        elif letter in "SsZMm":
            if self._is_open:
                self._reply(ERROR)
                return
            if letter == "S":
                self.bitrate_bps, self.btr = BITRATES_BPS[text], None
            elif letter == "s":
                self.bitrate_bps, self.btr = None, text[1:].upper()
            elif letter == "Z":
                self._timestamps = text == "Z1"
            elif letter == "M":
                self.acceptance_code = text[1:].upper()
            else:
                self.acceptance_mask = text[1:].upper()
            self._reply(OK)
        elif letter in "Vv":
            self._reply(f"{letter}{self.VERSION}\r".encode("ascii"))
        elif letter == "N":
            self._reply(b"N" + self._serial_number + OK)
        elif letter == "F":
            self._reply(b"F00\r" if self._is_open else ERROR)
        else:  # "Y": CAN FD data bitrate
            self._reply(ERROR)

    def _reply(self, data: bytes) -> None:
        with self._tx_lock:
            self._write_locked(data, droppable=False)

    def _write_locked(self, data: bytes, droppable: bool) -> bool:
        """Write ``data`` after any pending tail. A droppable frame is refused (False) rather than queued
        when the pty is full; a reply is queued (bounded) because the host waits for it."""
        self._flush_pending_locked()
        if self._tx_pending:
            if droppable or len(self._tx_pending) > _MAX_LINE * 16:
                return False
            self._tx_pending += data
            return True
        try:
            written = os.write(self._master_fd, data)
        except BlockingIOError:
            if droppable:
                return False
            written = 0
        if written < len(data):
            self._tx_pending += data[written:]
        return True

    def _flush_pending_locked(self) -> None:
        if not self._tx_pending:
            return
        try:
            written = os.write(self._master_fd, self._tx_pending)
        except BlockingIOError:
            return
        del self._tx_pending[:written]


# -- latency check ---------------------------------------------------------------------------------

SLCAN_BUS_KWARGS: dict[str, Any] = {"bitrate": 1_000_000, "sleep_after_open": 0, "timeout": 0.001}
"""python-can ``slcan`` Bus options for a pty: ``sleep_after_open=0`` skips the 2 s sleep python-can
makes for real adapters to boot; the serial ``timeout`` (s) bounds how far ``bus.recv(timeout)`` can
overshoot with python-can's own reader, which reads byte by byte and checks its deadline only between
reads (the HAL's :class:`rl_hil.hal.slcan_host.ChunkedSlcanBus` waits on the port with the caller's
timeout and does not use it)."""


def measure_round_trip(duration_s: float = 2.0, rate_hz: float = 1000.0) -> dict[str, float]:
    """Host → adapter → host latency through python-can's slcan Bus and this adapter, in microseconds.

    The host sends at ``rate_hz`` for ``duration_s`` (at most 10 s) a frame carrying its send time; an
    echo thread on the adapter records the one-way time and sends the frame back stamped with its own
    send time. Returns p50/p99/max of the round trip and of each direction, plus counts of lost frames.
    Both ends run in this process (threads sharing one GIL), so this is a pessimistic figure.
    """
    import can  # python-can is a dependency of rl_hil; imported here so the codec needs nothing else

    duration_s = min(duration_s, 10.0)
    n_frames = max(1, int(duration_s * rate_hz))
    period = 1.0 / rate_hz
    host_to_device_ns: list[int] = []
    with SlcanPtyAdapter() as adapter:
        stop = threading.Event()

        def echo() -> None:
            while not stop.is_set():
                frame = adapter.recv(timeout=0.05)
                if frame is None:
                    continue
                now = time.perf_counter_ns()
                host_to_device_ns.append(now - int.from_bytes(frame.data, "little"))
                adapter.send(0x101, time.perf_counter_ns().to_bytes(8, "little"))

        echo_thread = threading.Thread(target=echo, name="slcan-echo", daemon=True)
        echo_thread.start()
        bus = can.Bus(interface="slcan", channel=adapter.port_path, **SLCAN_BUS_KWARGS)
        round_trip_ns: list[int] = []
        device_to_host_ns: list[int] = []
        lost = 0
        try:
            # Let the adapter answer the open sequence, and drain its acks, before timing anything.
            end_open = time.monotonic() + 1.0
            while not adapter.is_open and time.monotonic() < end_open:
                time.sleep(0.001)
            while bus.recv(timeout=0.01) is not None:
                pass
            next_tick = time.perf_counter()
            for _ in range(n_frames):
                t0 = time.perf_counter_ns()
                bus.send(can.Message(arbitration_id=0x100, data=t0.to_bytes(8, "little"), is_extended_id=False))
                reply = bus.recv(timeout=0.1)
                t1 = time.perf_counter_ns()
                if reply is None:
                    lost += 1
                else:
                    round_trip_ns.append(t1 - t0)
                    device_to_host_ns.append(t1 - int.from_bytes(reply.data, "little"))
                next_tick += period
                pause = next_tick - time.perf_counter()
                if pause > 0:
                    time.sleep(pause)
        finally:
            bus.shutdown()
            stop.set()
            echo_thread.join(timeout=1.0)

    result: dict[str, float] = {"frames": float(n_frames), "lost": float(lost)}
    for name, samples in (
        ("round_trip", round_trip_ns),
        ("host_to_device", host_to_device_ns),
        ("device_to_host", device_to_host_ns),
    ):
        if not samples:
            continue
        us = sorted(s / 1000.0 for s in samples)
        result[f"{name}_p50_us"] = statistics.median(us)
        result[f"{name}_p99_us"] = us[min(len(us) - 1, int(0.99 * len(us)))]
        result[f"{name}_max_us"] = us[-1]
    return result


if __name__ == "__main__":
    for key, value in measure_round_trip().items():
        print(f"{key:>24}: {value:10.1f}")

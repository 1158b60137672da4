"""The USB-CAN adapter's firmware on the master side of a pseudo-terminal: how the emulated QUBE board
reaches the host without a CAN kernel driver. The wire format is :mod:`rl_hil.wire.slcan`.

    adapter = SlcanPtyAdapter()                        # device side, pty master
    bus = can.Bus(interface="slcan", channel=adapter.port_path, bitrate=1_000_000, sleep_after_open=0)
"""

from __future__ import annotations

import os
import select
import termios
import threading
import time
import tty
from collections import deque
from types import TracebackType

from rl_hil.wire.slcan import BITRATES_BPS, ERROR, MAX_LINE, OK, Frame, SlcanParser, encode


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
            if droppable or len(self._tx_pending) > MAX_LINE * 16:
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

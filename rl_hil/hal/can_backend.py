"""``can`` backend: the board behind any python-can interface.

``virtual`` (one process), ``slcan`` (a USB–CAN adapter, or the virtual QUBE on a pseudo-terminal),
``socketcan``, ``pcan``, … — whatever python-can supports, chosen by ``CanConfig.interface``. The
bus is opened in ``open`` and shut down in ``close`` (after the 0 V command). ``read`` drains every
frame already queued (so the velocity estimate sees every sample) and returns the newest sample,
waiting for one only when none is queued.
"""

from __future__ import annotations

import time

import can

from rl_hil.hal.device import Device, DeviceConfig
from rl_hil.hal.errors import DeviceFaultError, HalError
from rl_hil.hal.sample import DeviceSample
from rl_hil.hal.slcan_host import ChunkedSlcanBus


class CanDevice(Device):
    def __init__(self, config: DeviceConfig):
        super().__init__(config)
        self.bus: can.BusABC | None = None

    def _open_backend(self) -> None:
        c = self.config.can
        kwargs = {"bitrate": c.bitrate, **c.options}
        try:
            if c.interface == "slcan":
                # python-can's slcan with a chunked reader (rl_hil.hal.slcan_host: why).
                self.bus = ChunkedSlcanBus(channel=c.channel, **kwargs)
            else:
                self.bus = can.Bus(interface=c.interface, channel=c.channel, **kwargs)
        except (can.CanError, OSError, ValueError) as error:
            raise HalError(f"cannot open CAN interface {c.interface!r} channel {c.channel!r}: {error}") from error
        port = getattr(self.bus, "serialPortOrig", None)
        if port is not None:
            # python-can's slcan drains the serial port (tcdrain) after every frame, which blocks
            # until the far end has read it; a write already sits in the kernel's buffer, so the
            # drain only adds the reader's scheduling to the control loop (see _more_queued too).
            port.flush = lambda: None

    def _close_backend(self) -> None:
        if self.bus is not None:
            try:
                self.bus.shutdown()
            finally:
                self.bus = None

    def _send(self, arbitration_id: int, data: bytes) -> None:
        assert self.bus is not None
        # Over slcan, a non-blocking write (timeout 0): with a timeout, pyserial checks the clock
        # *after* a complete os.write and raises "Write timeout" if this thread was preempted for
        # longer than the timeout in between (seen here on a loaded machine: the plant node faulted
        # on a command that had gone out). A full adapter buffer then loses the frame, which the
        # board's watchdog covers, instead of blocking the control loop.
        timeout = 0.0 if getattr(self.bus, "serialPortOrig", None) is not None else 0.01
        try:
            self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False), timeout=timeout)
        except can.CanError as error:
            raise DeviceFaultError(f"CAN transmit failed (bus-off or adapter gone): {error}", ("bus_off",)) from error

    def _more_queued(self) -> bool:
        """Whether a non-blocking receive could return something.

        A receive on slcan waits at least the serial port's own timeout (1 ms) even with
        ``timeout=0`` when python-can's own reader is used: measured, it doubled the sample latency.
        Ask the bus instead (a line already buffered, or bytes on the port); other interfaces honour
        ``timeout=0``.
        """
        if isinstance(self.bus, ChunkedSlcanBus):
            return self.bus.has_pending_input()
        port = getattr(self.bus, "serialPortOrig", None)
        if port is None:
            return True
        queue = getattr(self.bus, "_queue", None)
        return bool(port.in_waiting) or bool(queue is not None and queue.qsize())

    def _discard_backlog(self) -> None:
        # Samples queue up on the adapter while nobody reads (e.g. between a node's configure and
        # its activate). Over slcan, parsing seconds of them takes longer than the board's 50 ms
        # watchdog, which then trips again between enable's edge and its confirmation (measured:
        # 4 s of 100 Hz samples took 0.26 s to parse, and enable failed every time). Drained first.
        if self._more_queued():
            self._receive(time.monotonic() + 0.02)

    def _receive(self, deadline: float) -> DeviceSample | None:
        return self._take(deadline, wait=True)

    def _receive_queued(self) -> DeviceSample | None:
        return self._take(time.monotonic(), wait=False)

    def _line_buffered(self) -> bool:
        """A complete line already read off an slcan port (a receive returns it without waiting)."""
        return isinstance(self.bus, ChunkedSlcanBus) and self.bus.has_buffered_line()

    def _take(self, deadline: float, wait: bool) -> DeviceSample | None:
        """Feed every frame until the queue is empty and return the newest sample, waiting until
        ``deadline`` (time.monotonic) for the first one if ``wait``; None if none completed."""
        assert self.bus is not None
        newest = None
        # Bounded: every pass takes a frame off the bus or returns; a board sends a few frames per ms.
        for _ in range(1_000_000):
            try:
                if newest is not None and not self._more_queued():
                    return newest
                remaining = deadline - time.monotonic() if wait and newest is None else 0.0
                if remaining < 0.0:
                    return None
                message = self.bus.recv(timeout=remaining)
                if message is None and remaining == 0.0 and not self._line_buffered():
                    return newest
            except can.CanError as error:
                raise DeviceFaultError(f"CAN receive failed: {error}", ("bus_off",)) from error
            except (ValueError, UnicodeDecodeError) as error:
                # python-can's slcan parser raises on a garbled line; count it like a bad frame.
                self.counters.rejected += 1
                self.counters.last_error = f"unparseable frame from the adapter: {error}"
                continue
            if message is None:
                # The deadline, or a line that is no frame (an adapter reply): lines already read
                # off the port behind it are taken now (above), not a period later.
                continue
            if message.is_error_frame or message.is_remote_frame or message.is_extended_id:
                self.counters.rejected += 1
                self.counters.last_error = "an error, remote or extended frame from the adapter (the board sends none)"
                continue
            sample = self._feed(message.arbitration_id, bytes(message.data), self._clock())
            if sample is not None:
                newest = sample
        return newest

"""The plant's device loop, without ROS: read a sample, tell the gate, hand the sample to a publisher,
write 0 V if the gate says so, serve the commands the gate decides (ros2_control's shape: the node
in ``nodes/plant_node.py`` only wires this to topics, as a controller manager wires a hardware
interface).

Two threads, made by :meth:`PlantLoop.start`:

- ``plant-device`` (SCHED_FIFO :data:`DEVICE_THREAD_PRIORITY` where permitted): ``read()`` →
  ``CommandGate.on_sample`` → put the sample in a one-slot mailbox → 0 V if ``should_zero`` →
  serve commands until the next sample is due. It alone meets the board's 50 ms watchdog, so it
  never waits on anything but the device, the gate's lock and the device lock.
- ``plant-publish`` (:data:`PUBLISHER_THREAD_PRIORITY`, just below): takes the newest sample from
  the mailbox and calls ``publish_sample(sample)``. A new participant on the ROS domain can block a
  Fast DDS publish for tens to hundreds of ms (discovery, the shared-memory port check); that now
  delays only this thread, while the device thread goes on reading and writing. A sample the
  publisher had not taken when the next one came is replaced (newest wins: an old sample is worth
  nothing to the policy) and counted in ``samples_overwritten``.

The callbacks never run on the device thread but for ``on_fault``: ``publish_sample(sample)`` on
the publisher thread; ``on_fault(error, where)`` once, after the device is at 0 V with the
amplifier off, on the thread that met the fault (device, publisher or the caller of :meth:`fail`).

Commands (:meth:`command`, from the node's command thread): the gate decides under the loop's
lock; the decided voltage (0 V for a rejected command) is written at once. The HAL device is not
thread-safe, so one thread at a time uses it: over slcan the device thread waits for the next
sample in ``select()`` on the serial port and a wake pipe, holding the device lock only while it
reads a sample whose bytes have arrived and while it writes; the command thread writes itself when
the lock is free, else hands the voltage over (the device thread writes it right after its read).
Other transports (sim, python-can virtual bus) have no descriptor to wait on: the device thread
alone uses the device, waits on a condition for commands until most of the period has passed, then
blocks in ``read()``; a lock held across that read would delay every command to the next sample.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
from collections.abc import Callable
from typing import Any

from rl_hil.data.loop_topics import stamp_ns_from_seconds
from rl_hil.hal.device import Device
from rl_hil.hal.errors import DeviceTimeoutError, HalError, ProtocolError
from rl_hil.hal.sample import DeviceSample, StatusFlags
from rl_hil.loop.command_log import CommandLog
from rl_hil.loop.realtime import request_realtime
from rl_hil.safety.command_gate import CommandGate

DEVICE_THREAD_PRIORITY = 20
"""SCHED_FIFO priority of the device thread (above the virtual board's 10: the host must answer)."""
PUBLISHER_THREAD_PRIORITY = 19
"""SCHED_FIFO priority of the publisher thread: just below the device thread, so a sample goes out
before the executor (16) or the policy (15) run, but never ahead of a read or a write."""
COMMAND_WAIT_FRACTION = 0.75
"""On a device that paces itself, serve commands for this fraction of a period after a sample,
then block in ``read()`` for the next one (a command arriving later is written right after it)."""
SELECT_WAIT_PERIODS = 1.5
"""A device thread waiting for the next sample's bytes gives up after this many periods from the
last sample and calls read(), which then waits up to read_timeout_s (frames already parsed into
python-can's own buffer, should there be any, are picked up there)."""
MAILBOX_WAIT_S = 0.1
"""Longest wait of the publisher thread for a sample before it looks at the stop flag again."""

class LatestMailbox:
    """One slot between two threads: :meth:`put` never blocks and replaces an item not yet taken
    (counted in ``overwritten``); :meth:`take` waits for an item. Newest wins."""

    def __init__(self) -> None:
        self._cond = threading.Condition(threading.Lock())
        self._item: Any = None
        self.overwritten = 0

    def put(self, item: Any) -> None:
        with self._cond:
            if self._item is not None:
                self.overwritten += 1
            self._item = item
            self._cond.notify()

    def take(self, timeout_s: float) -> Any:
        """The item (the slot is emptied), or None after ``timeout_s`` or after :meth:`wake`."""
        with self._cond:
            if self._item is None:
                self._cond.wait(timeout=timeout_s)
            item, self._item = self._item, None
        return item

    def wake(self) -> None:
        """Make a waiting :meth:`take` return now (with None if the slot is empty)."""
        with self._cond:
            self._cond.notify_all()

    def clear(self) -> None:
        with self._cond:
            self._item = None


def transport_fd(device: Device) -> int | None:
    """The file descriptor the device's frames arrive on, when select() can wait on it (slcan: its
    serial port), else None (the in-process sim, python-can's virtual bus)."""
    bus = getattr(device, "bus", None)
    if bus is None or getattr(bus, "serialPortOrig", None) is None:
        return None
    try:
        return int(bus.fileno())
    except (NotImplementedError, OSError, ValueError, TypeError):
        return None


def catch_up(device: Device, timeout_s: float) -> DeviceSample:
    """Read until the newest sample is fresh (bounded by ``timeout_s``); returns it.

    Between configure and activate nobody reads: the adapter's buffer fills with old samples
    (at 1 kHz the pty holds ~1 s of them, and the board drops the rest). Parsing that backlog
    over python-can's slcan takes hundreds of ms, longer than the board's 50 ms watchdog, so
    ``enable`` doing it (it drains only 20 ms) saw the watchdog trip again or its own write time
    out (measured: one activation in four failed at 1 kHz). Done before enable, with the amplifier
    off; over slcan the backlog is dropped, not parsed.
    """
    bus = getattr(device, "bus", None)
    if bus is not None and getattr(bus, "serialPortOrig", None) is not None:
        # slcan: drop the queued bytes instead of parsing them. Parsing a second of 1 kHz samples
        # keeps this (SCHED_FIFO) thread busy for most of a second, and the kernel's real-time
        # throttling then stalls every real-time thread on the machine (seen: "RT throttling
        # activated", then write timeouts and late samples). A frame cut in half by the flush is
        # rejected (counted) by the HAL's parser.
        try:
            bus.flush()
        except Exception as error:  # noqa: BLE001 - python-can wraps serial errors variously
            raise HalError(f"cannot drop the adapter's queued frames: {error}") from error
    deadline = time.monotonic() + timeout_s
    for _ in range(10_000):  # bounded: each pass parses what is queued, or waits one read timeout
        try:
            return device.read()  # parses everything queued; raises while the newest sample is stale
        except (DeviceTimeoutError, ProtocolError):
            if time.monotonic() > deadline:
                raise
    raise DeviceTimeoutError(f"no fresh sample within {timeout_s} s")


class PlantLoop:
    """The device loop of one opened device; see the module docstring.

    ``period_s``: the control period [s]. ``simulated_clock``: the device returns a sample at once
    (the ``sim`` backend), so the loop paces itself on the wall clock; a real or virtual board
    paces itself (``read()`` blocks until its next sample). ``publish_sample(sample)``: sends one
    sample (publisher thread). ``on_fault(error, where)``: the loop stopped on ``error`` with the
    device at 0 V (see the module docstring). ``log_error(text)``: a failure that is not a fault
    (0 V could not be written on a stop path). ``on_step(step, last)``: the first time each startup
    step happens after :meth:`start` (``last``: the first write).
    """

    def __init__(
        self,
        device: Device,
        gate: CommandGate,
        period_s: float,
        publish_sample: Callable[[DeviceSample], None],
        on_fault: Callable[[BaseException, str], None],
        *,
        simulated_clock: bool = False,
        command_log: CommandLog | None = None,
        log_error: Callable[[str], None] | None = None,
        on_step: Callable[[str, bool], None] | None = None,
        device_priority: int = DEVICE_THREAD_PRIORITY,
        publisher_priority: int = PUBLISHER_THREAD_PRIORITY,
    ) -> None:
        self.device, self.gate, self.period_s = device, gate, period_s
        self.simulated_clock = simulated_clock
        self.command_log = command_log
        """Every write of the device thread (None: not recorded)."""
        self._publish_sample, self._on_fault = publish_sample, on_fault
        self._log_error, self._on_step = log_error, on_step
        self._device_priority, self._publisher_priority = device_priority, publisher_priority
        self.samples_read = 0
        self.samples_published = 0
        """``publish_sample`` calls that returned."""
        self.commands_written = 0
        self.zeros_written = 0
        self.board_flags = StatusFlags()
        """Status bits of the newest sample (or of the sample a fault came with)."""
        self.realtime = False
        """Whether the device thread got SCHED_FIFO."""
        self.publisher_realtime = False
        self._cond = threading.Condition()
        """Guards the gate and ``_pending``; :meth:`command` waits on it for the device thread."""
        self._pending: tuple[float, int, int] | None = None
        """(volts, stamp ns of the answered sample or -1, CommandLog kind) decided for the device thread."""
        self._mailbox = LatestMailbox()
        # Wakes the device thread out of select() when a command is decided (see _serve_until_readable).
        # Kept open until close(): a command callback may still write to it while the loop stops,
        # and a closed (or reused) descriptor must never be written (hence the lock and flag).
        self._wake_r, self._wake_w = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
        self._wake_lock = threading.Lock()
        self._closed = False
        self._device_lock = threading.Lock()
        """Held by whichever thread touches the device, when ``_direct_writes``."""
        self._direct_writes = False
        """True while the device thread waits in select() (slcan): :meth:`command` then writes the
        decided voltage itself when the device is free."""
        self._stop = threading.Event()
        self._running = False
        self._faulted = False
        self._threads: list[threading.Thread] = []

    @property
    def samples_overwritten(self) -> int:
        """Samples replaced in the mailbox before the publisher thread took them (never published)."""
        return self._mailbox.overwritten

    @property
    def running(self) -> bool:
        return self._running

    # -- start and stop -----------------------------------------------------------------------
    def start(self) -> None:
        """Start the device and publisher threads (the device enabled, the gate reset by the caller)."""
        if self._threads:
            raise RuntimeError("the plant loop is running already")
        with self._cond:  # the command thread may be deciding one right now
            self._pending = None
        self._mailbox.clear()
        self._stop.clear()
        self._faulted = False
        self._running = True
        self._threads = [
            threading.Thread(target=self._device_loop, name="plant-device", daemon=True),
            threading.Thread(target=self._publish_loop, name="plant-publish", daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    def stop(self, timeout_s: float) -> bool:
        """Stop both threads (each join bounded by ``timeout_s``); False if one is still running.
        The device is left as it is: the caller commands 0 V (:meth:`make_safe`)."""
        self._running = False
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        self._mailbox.wake()
        self._wake()
        threads, self._threads = self._threads, []
        stopped = True
        for thread in threads:
            if thread is not threading.current_thread():
                thread.join(timeout=timeout_s)
                stopped = stopped and not thread.is_alive()
        return stopped

    def close(self) -> None:
        """Release the wake pipe (after :meth:`stop`, once no command can come any more)."""
        with self._wake_lock:
            if self._closed:
                return
            self._closed = True
            os.close(self._wake_r)
            os.close(self._wake_w)

    def make_safe(self) -> None:
        """0 V, amplifier off. Never raises: the board's watchdog is the backstop if this fails."""
        device = self.device
        if not device.is_open:
            return
        self._direct_writes = False
        # A command callback writing at this moment holds the lock for tens of µs; never wait longer.
        locked = self._device_lock.acquire(timeout=0.05)
        try:
            # Each on its own: a 0 V write that fails must not keep the amplifier from going off.
            for step in (lambda: device.write_voltage(0.0), device.disable):
                try:
                    step()
                except Exception as error:  # noqa: BLE001 - the caller is already on an error or stop path
                    if self._log_error is not None:
                        self._log_error(f"could not command 0 V / amplifier off: {error}; the board's watchdog will")
        finally:
            if locked:
                self._device_lock.release()

    def fail(self, error: BaseException, where: str) -> None:
        """Stop on a fault met outside the loop (e.g. the command thread's wait failed): 0 V,
        amplifier off, then ``on_fault(error, where)``, as for a fault inside it."""
        self._fault(error, where)

    def arm(self) -> tuple[bool, str]:
        """``CommandGate.arm`` under the loop's lock: (ok, message)."""
        with self._cond:
            return self.gate.arm()

    # -- commands (command thread) ------------------------------------------------------------
    def command(self, stamp_ns: int, volts: float, sender_cutoff: bool = False) -> None:
        """A command answering the sample stamped ``stamp_ns`` [ns] with ``volts`` [V]: the gate
        decides; the decided voltage is written here when the device is free (slcan: the device
        thread waits in select()), else handed to the device thread."""
        with self._cond:
            decision = self.gate.on_command(stamp_ns, volts, sender_cutoff=sender_cutoff)
        self._decided(decision.volts, stamp_ns, CommandLog.ACCEPTED if decision.accepted else CommandLog.REJECTED)

    def command_malformed(self) -> None:
        """A command that could not be read: the gate counts it (and takes the motor to 0 V)."""
        with self._cond:
            decision = self.gate.on_malformed()
        self._decided(decision.volts, -1, CommandLog.ACCEPTED if decision.accepted else CommandLog.REJECTED)

    def _decided(self, volts: float, stamp_ns: int, kind: int) -> None:
        pending = (volts, stamp_ns, kind)
        # The device is free (the device thread is waiting in select()): write now, from this
        # thread. A hand-off costs the device thread's wake-up and the GIL: measured (when this ran
        # on the executor) 0.4 ms p50 from decision to write at 1 kHz; written here, 0.1 ms p50
        # (the serial write itself) at 500 Hz.
        if self._direct_writes and self._device_lock.acquire(blocking=False):
            written, error = False, None
            try:
                device = self.device
                if self._running and device.is_open:
                    with self._cond:
                        self._pending = None  # superseded: never put an older decision after this one
                    written = True
                    try:
                        self._apply(device, pending)
                    except Exception as caught:  # noqa: BLE001 - a transport fault here is the loop's fault
                        error = caught
            finally:
                self._device_lock.release()
            if error is not None:
                self._fault(error, "command write")  # 0 V, amplifier off, on_fault
            if written:
                return
        with self._cond:
            self._pending = pending
            self._cond.notify_all()
        self._wake()

    def _wake(self) -> None:
        with self._wake_lock:
            if self._closed:
                return
            try:
                os.write(self._wake_w, b"x")
            except (BlockingIOError, OSError):
                pass  # the pipe is full: the device thread has a wake-up waiting already

    # -- the threads --------------------------------------------------------------------------
    def _device_loop(self) -> None:
        """Device thread: read → gate → hand to the publisher → 0 V if told → serve commands."""
        device, gate, period = self.device, self.gate, self.period_s
        paced_here = self.simulated_clock
        # This thread alone meets the board's 50 ms watchdog; on a loaded machine (training on both
        # cores) normal scheduling let it stall 54 ms and the watchdog tripped. SCHED_FIFO where
        # permitted: the loop blocks on the transport between samples, so it leaves the core to others.
        self.realtime = request_realtime(self._device_priority)
        log = self.command_log
        mailbox = self._mailbox
        readable_fd = None if paced_here else transport_fd(device)
        # select() path: the device lock is held while this thread uses the device, released while
        # it waits; the command callback may write in between. Otherwise this thread alone writes.
        lock = self._device_lock if readable_fd is not None else contextlib.nullcontext()
        self._direct_writes = readable_fd is not None
        next_tick = time.monotonic()
        self._step("device thread running")
        polled: DeviceSample | None = None  # a sample _serve_until_readable already took off the port
        try:
            while not self._stop.is_set():
                with lock:
                    sample = polled if polled is not None else device.read()
                    polled = None
                    self._write_pending(device)  # a command decided while read() waited: apply it now
                self.samples_read += 1
                self._step("first sample read")
                stamp_ns = stamp_ns_from_seconds(sample.device_time_s)  # the stamp joint_states carries
                with self._cond:
                    gate.on_sample(stamp_ns)
                    zero = gate.should_zero()
                # Never publish here: a DDS publish can block for tens of ms when a participant
                # joins the domain, and this thread must feed the board's 50 ms watchdog.
                mailbox.put(sample)
                self.board_flags = sample.flags
                if zero:
                    with lock:
                        device.write_voltage(0.0)
                        self.zeros_written += 1
                        self._step("first write (the gate's 0 V)", last=True)
                        if log is not None:
                            log.append(CommandLog.ZERO, stamp_ns, device.counters.commands_sent,
                                       device.command_counter, time.monotonic_ns())  # fmt: skip
                if readable_fd is not None:
                    deadline = sample.host_time_s + SELECT_WAIT_PERIODS * period
                    polled = self._serve_until_readable(device, readable_fd, deadline)
                    continue
                if paced_here:
                    next_tick += period
                    if next_tick < time.monotonic() - period:
                        next_tick = time.monotonic()  # fell behind (machine stalled): restart the grid
                    deadline = next_tick
                else:
                    deadline = sample.host_time_s + COMMAND_WAIT_FRACTION * period
                self._serve_commands(device, deadline)
        except Exception as error:  # noqa: BLE001 - any fault ends at 0 V, reported, never a crash
            self._fault(error, "device loop")
        finally:
            self._direct_writes = False

    def _publish_loop(self) -> None:
        """Publisher thread: the newest sample out through ``publish_sample``, until stopped."""
        self.publisher_realtime = request_realtime(self._publisher_priority)
        take, publish = self._mailbox.take, self._publish_sample
        try:
            while not self._stop.is_set():
                sample = take(MAILBOX_WAIT_S)
                if sample is None or self._stop.is_set():
                    continue
                publish(sample)
                self.samples_published += 1
        except Exception as error:  # noqa: BLE001 - the policy gets no samples any more: a fault
            if not self._stop.is_set():  # stopping (the context may be shutting down): not a fault
                self._fault(error, "joint_states publish")

    def _fault(self, error: BaseException, where: str) -> None:
        """0 V and amplifier off first, then ``on_fault`` (once per start)."""
        self._stop.set()  # the other threads leave their loops
        self._direct_writes = False
        self._running = False  # before the 0 V: a command thread must not write after it
        self.make_safe()
        sample = getattr(error, "sample", None)
        if sample is not None:
            self.board_flags = sample.flags
        with self._cond:
            first, self._faulted = not self._faulted, True
        if first:
            self._on_fault(error, where)

    def _write_pending(self, device: Device) -> None:
        with self._cond:
            pending, self._pending = self._pending, None
        if pending is not None:
            self._apply(device, pending)

    def _apply(self, device: Device, pending: tuple[float, int, int]) -> None:
        """Write one decided command (the caller is the one thread using the device now)."""
        volts, stamp_ns, kind = pending
        device.write_voltage(volts)
        self.commands_written += 1
        self._step("first write (a command)", last=True)
        log = self.command_log
        if log is not None:
            log.append(kind, stamp_ns, device.counters.commands_sent, device.command_counter, time.monotonic_ns())

    def _step(self, step: str, last: bool = False) -> None:
        if self._on_step is not None:
            self._on_step(step, last)

    def _serve_commands(self, device: Device, deadline: float) -> None:
        """Write each decided command as it comes until ``deadline`` (time.monotonic) or stop."""
        for _ in range(10_000):  # bounded: each pass waits for a command or ends at the deadline
            with self._cond:
                remaining = deadline - time.monotonic()
                if self._pending is None and remaining > 0.0 and not self._stop.is_set():
                    self._cond.wait(timeout=remaining)
            self._write_pending(device)
            if time.monotonic() >= deadline or self._stop.is_set():
                return

    def _serve_until_readable(self, device: Device, fd: int, deadline: float) -> DeviceSample | None:
        """Write each decided command at once until the transport brings the next sample.

        One select() on the transport and the wake pipe: a command is written the moment the
        gate decides it, and the next sample is taken the moment its frames arrive. (Waiting on
        the condition until a fixed fraction of the period, then blocking in read(), held a command
        that came after that point until the next sample was parsed: measured at 1 kHz, 0.45 ms p50
        from decision to write.) Bytes that complete no sample — the board's heartbeat (every
        100 ms), an adapter reply, a sample's first frame — are taken with ``device.poll()`` and the
        wait goes on; returning to a blocking read() on them held the lock until the next sample and
        made that period's command late (measured at 500 Hz: 2 % of commands, every 100 ms). Returns
        the sample polled, or None at ``deadline`` (time.monotonic) or on stop, so read() reports a
        silent board with its own timeout.
        """
        wake = self._wake_r
        for _ in range(10_000):  # bounded: each pass ends on a command, a frame, or the deadline
            if self._stop.is_set():
                return None
            remaining = deadline - time.monotonic()
            if remaining <= 0.0:
                return None
            try:
                ready, _, _ = select.select([fd, wake], [], [], remaining)
            except InterruptedError:
                continue
            if wake in ready:
                try:
                    os.read(wake, 4096)
                except BlockingIOError:
                    pass
            with self._device_lock:
                self._write_pending(device)
                sample = device.poll() if fd in ready else None
            if sample is not None:
                return sample
        return None

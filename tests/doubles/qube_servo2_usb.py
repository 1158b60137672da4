"""A virtual QUBE-Servo 2 USB behind the HIL SDK double (``tests/doubles/quanser``), as a process.

    python tests/doubles/qube_servo2_usb.py --socket /tmp/qube.sock --ready-file /tmp/qube.ready \\
        [--config device.yaml] [--stats-json device.json] [--log-commands] [--realtime-priority 40]

It is the board the SDK double opens (``QUANSER_DOUBLE_SOCKET`` = ``--socket``): the virtual QUBE's
physics (:class:`rl_hil.board.virtual_qube.VirtualQube`, paced by the virtual board's own real-time
runner, ``rl_hil_sim_bridge.runner``) behind the QUBE-Servo 2's HIL channels:

========================  ==========================================================================
encoder inputs 0, 1       arm, pendulum [counts, 2048 a revolution]; 0 where ``set_encoder_counts``
                          set them (the virtual QUBE's own counts: θ counter-clockwise positive, the
                          pendulum counted from hanging)
analog input 0            motor current [A]
digital inputs 0, 1, 2    amplifier fault, stall detected, stall error: the virtual board's stall
                          (voltage and no motion: it turned the amplifier off) raises 1 and 2; a test
                          raises any of them with ``set_input``
other input 14000         arm tachometer [counts/s], the difference of consecutive samples
analog output 0           motor voltage [V]; the amplifier takes ±15 V, the physics ±12 V (the
                          virtual board's limit): a larger write is recorded as written
digital output 0          amplifier enable
other outputs 11000–2     LED red, green, blue [0..1], recorded
========================  ==========================================================================

**Reader task.** ``task_create_reader`` on those channels; ``task_start`` on a hardware clock at the
board's sample rate (``state_rate_hz`` of ``--config``; the double refuses another); each sample the
board takes goes into the task's buffer (``samples_in_buffer``; by default an overflow makes the next
read fail, as the SDK's ERROR_ON_OVERFLOW); ``task_read`` blocks until the samples it asks for are
there.

**Watchdog** (the SDK's semantics). ``watchdog_set_analog/digital_expiration_state`` set what the
outputs become on expiry; ``watchdog_start(timeout)`` starts it; ``watchdog_reload()`` restarts its
timeout and returns False once it has expired. Only reloads feed it (writes do not). When ``timeout``
of the board's running time passes without one, the outputs take their expiration states at once,
and every write fails (HILError) until ``watchdog_clear()``; ``watchdog_stop()`` stops it without
clearing an expiry. The board's own stalls (a late wake-up of this process on a loaded machine) are
not counted against the host, as the virtual board's watchdog does not count them
(:mod:`rl_hil.board.watchdog`). The process outlives its host: a host killed with SIGKILL leaves the
outputs as they were, and the watchdog takes them to its expiration states.

**One host at a time**: ``open`` while another process has the board open fails (HILError); the
board is free again when its host closes it or its connection drops.

**Tests** connect with ``control()`` (below) to read the board's state (``state``), raise a digital
input (``set_input``) or take its record. At exit (SIGTERM/SIGINT) ``--stats-json`` gets the virtual
board's record in ``rl-hil-virtual-qube``'s format (``device.json``: every applied command, every
change of the amplifier) with this board's HIL record under ``hil``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Client, Listener
from pathlib import Path
from typing import Any

import yaml

from rl_hil.board.virtual_qube import VirtualQube, VirtualQubeConfig
from rl_hil.board.watchdog import BoardWatchdog, Verdict
from rl_hil.config.checks import from_mapping
from rl_hil.wire import protocol
from rl_hil_sim_bridge.main import stats_payload
from rl_hil_sim_bridge.runner import RealTimeRunner, prepare_process, request_realtime

sys.path.insert(0, str(Path(__file__).resolve().parent))
from quanser.hardware import hil as sdk  # noqa: E402 - the double's codes and authkey

CARD_TYPE = "qube_servo2_usb"
ENCODER_CHANNELS = (0, 1)
ANALOG_INPUTS = (0,)
ANALOG_OUTPUTS = (0,)
DIGITAL_INPUTS = (0, 1, 2)
DIGITAL_INPUT_NAMES = {"amplifier_fault": 0, "stall_detected": 1, "stall_error": 2}
DIGITAL_OUTPUTS = (0,)
OTHER_INPUTS = (14000,)
LED_CHANNELS = (11000, 11001, 11002)
AMPLIFIER_LIMIT_V = 15.0
NO_HOST_WATCHDOG_S = 1e9
"""The virtual board's own command watchdog, off: on this board the HIL watchdog is the one."""


class BoardError(Exception):
    """A call the board refuses: becomes HILError(code) in the caller."""

    def __init__(self, code: int):
        super().__init__(code)
        self.code = code


@dataclass
class ReaderTask:
    buffer_size: int
    channels: tuple[list[int], list[int], list[int], list[int]]
    mode: int = 0  # BufferOverflowMode.ERROR_ON_OVERFLOW
    running: bool = False
    remaining: int = -1
    """Samples still to take (-1: until stopped)."""
    samples: deque = field(default_factory=deque)
    overflowed: bool = False
    parked: list = field(default_factory=list)
    """(connection, samples wanted) of reads waiting for samples."""


class Board:
    """The QUBE-Servo 2's HIL side over a :class:`VirtualQube`. Every method runs on the runner's
    thread (the one that integrates the physics): no locks."""

    def __init__(self, qube: VirtualQube, clock: Any) -> None:
        self.qube = qube
        self.clock = clock
        """Device time now [s] (the runner's clock)."""
        self.session: int | None = None
        self.session_connection: Any = None
        self._sessions = 0
        self.analog_out = 0.0
        self.digital_out = False
        self.led = [0.0, 0.0, 0.0]
        self.offsets = [0, 0]
        self.forced_inputs: dict[int, bool] = {}
        per_count = 2.0 * math.pi / protocol.COUNTS_PER_REV
        self.latest: tuple[int, int, float, bool] = (
            math.floor(qube.state[0] / per_count),
            math.floor((qube.state[1] - math.pi) / per_count),
            0.0,
            False,
        )
        """(arm counts, pendulum counts, current [A], stall) of the newest sample (before the first:
        the start state's, so that encoders zeroed before it are zeroed where the rig is)."""
        self._previous_arm = self.latest[0]
        self._encoders: protocol.EncoderState | None = None
        self.tach = 0.0
        self.tasks: dict[int, ReaderTask] = {}
        self._task_ids = 0
        self.expiration_analog: dict[int, float] = {}
        self.expiration_digital: dict[int, int] = {}
        self.watchdog: BoardWatchdog | None = None
        self.watchdog_expired = False
        self.pending: deque[tuple[int, bytes]] = deque()
        """Commands for the virtual QUBE (what the outputs now say), taken by the link."""
        self._counter = 0
        self.record: dict[str, Any] = {
            "writes": [],  # (device time s, analog out V, amplifier enable)
            "leds": [],  # (device time s, [r, g, b])
            "watchdog": [],  # (device time s, event)
            "sessions": [],  # (device time s, event, session)
            "max_abs_voltage_written_v": 0.0,
            "reloads": 0,
            "refused_writes": 0,
        }
        self.last_reload_s: float | None = None
        self.expired_at_s: float | None = None
        self.before_expiry: tuple[float, bool] = (0.0, False)
        """The outputs when the watchdog expired: what a clear restores."""

    # -- outputs -> the virtual QUBE -----------------------------------------------------------
    def _apply(self) -> None:
        self._counter = (self._counter + 1) & 0xFF or 1
        volts = max(-protocol.VOLTAGE_LIMIT_V, min(protocol.VOLTAGE_LIMIT_V, self.analog_out))
        self.pending.append(protocol.encode(protocol.Command(volts, self.digital_out, self._counter)))
        self.record["writes"].append((self.clock(), self.analog_out, self.digital_out))

    def check_watchdog(self) -> None:
        """Expire the watchdog when the host has been silent for its timeout (of running time)."""
        if self.watchdog is None or self.watchdog_expired:
            return
        now = self.clock()
        if self.watchdog.check(now) is Verdict.EXPIRED:
            self.watchdog_expired = True
            self.expired_at_s = now
            self.before_expiry = (self.analog_out, self.digital_out)
            self.record["watchdog"].append((now, "expired"))
            for channel, volts in self.expiration_analog.items():
                if channel == 0:
                    self.analog_out = volts
            for channel, state in self.expiration_digital.items():
                if channel == 0 and state in (0, 1):
                    self.digital_out = bool(state)
            self.qube.switch_off_cause = "watchdog"  # device.json names the cause, as the virtual board's
            self._apply()

    def stalled(self, start_s: float, end_s: float) -> None:
        if self.watchdog is not None:
            self.watchdog.board_stalled(start_s, end_s)

    # -- samples <- the virtual QUBE -----------------------------------------------------------
    def take_frames(self, frames: list[tuple[int, bytes]]) -> None:
        for arbitration_id, data in frames:
            message = protocol.decode(arbitration_id, data)
            if isinstance(message, protocol.EncoderState):
                self._encoders = message
            elif isinstance(message, protocol.StatusState) and self._encoders is not None:
                if self._encoders.sequence == message.sequence:
                    self._sample(self._encoders, message)

    def _sample(self, encoders: protocol.EncoderState, status: protocol.StatusState) -> None:
        self.latest = (encoders.arm_counts, encoders.pendulum_counts, status.current_a, status.stall)
        self.tach = (encoders.arm_counts - self._previous_arm) * self.qube.config.state_rate_hz
        self._previous_arm = encoders.arm_counts
        for task in self.tasks.values():
            if not task.running:
                continue
            if len(task.samples) >= task.buffer_size:
                if task.mode == 1:  # OVERWRITE_ON_OVERFLOW
                    task.samples.popleft()
                elif task.mode == 2:  # DISCARD_ON_OVERFLOW
                    continue
                else:
                    task.overflowed = True
                    continue
            task.samples.append(self._values(task.channels))
            if task.remaining > 0:
                task.remaining -= 1
                task.running = task.remaining > 0
            self._serve(task)

    def _values(self, channels: tuple[list[int], list[int], list[int], list[int]]) -> tuple[list, list, list, list]:
        analog, encoders, digital, other = channels
        return (self._analog(analog), self._encoder(encoders), self._digital(digital), self._other(other))

    def _analog(self, channels: list[int]) -> list[float]:
        self._check(channels, ANALOG_INPUTS)
        return [self.latest[2] for _ in channels]

    def _encoder(self, channels: list[int]) -> list[int]:
        self._check(channels, ENCODER_CHANNELS)
        return [self.latest[c] - self.offsets[c] for c in channels]

    def _digital(self, channels: list[int]) -> list[int]:
        self._check(channels, DIGITAL_INPUTS)
        stall = self.latest[3]
        own = {0: False, 1: stall, 2: stall}
        return [int(self.forced_inputs.get(c, False) or own[c]) for c in channels]

    def _other(self, channels: list[int]) -> list[float]:
        self._check(channels, OTHER_INPUTS)
        return [self.tach for _ in channels]

    @staticmethod
    def _check(channels: list[int], valid: tuple[int, ...]) -> None:
        if any(c not in valid for c in channels):
            raise BoardError(sdk.INVALID_CHANNEL)

    def _serve(self, task: ReaderTask) -> None:
        still = []
        for conn, wanted in task.parked:
            if len(task.samples) >= wanted or not task.running:
                self._reply(conn, ("ok", self._take(task, wanted)))
            else:
                still.append((conn, wanted))
        task.parked = still

    @staticmethod
    def _take(task: ReaderTask, wanted: int) -> tuple[int, list[list]]:
        taken = [task.samples.popleft() for _ in range(min(wanted, len(task.samples)))]
        groups: list[list] = [[], [], [], []]
        for sample in taken:
            for group, values in zip(groups, sample):
                group.extend(values)
        return len(taken), groups

    @staticmethod
    def _reply(conn: Any, message: tuple[str, Any]) -> None:
        try:
            conn.send(message)
        except OSError:
            pass  # the host is gone: its session ends when its connection's reader sees it

    # -- requests ------------------------------------------------------------------------------
    def handle(self, conn: Any, session: int | None, method: str, args: tuple) -> None:
        """Answer one request (or park it: a task read waiting for samples)."""
        try:
            if method in CONTROL_METHODS:
                result = getattr(self, "control_" + method)(*args)
            elif method == "open":
                result = self._open(conn, *args)
            elif method == "session_lost":
                self._end_session(args[0], "lost")
                return
            else:
                if session is None or session != self.session:
                    raise BoardError(sdk.CARD_NOT_OPEN)
                handler = getattr(self, "hil_" + method, None)
                if handler is None:
                    raise BoardError(sdk.NOT_SUPPORTED)
                result = handler(conn, *args)
                if result is PARKED:
                    return
        except BoardError as error:
            self._reply(conn, ("error", error.code))
            return
        except (TypeError, ValueError, IndexError, KeyError):
            self._reply(conn, ("error", sdk.INVALID_ARGUMENT))
            return
        self._reply(conn, ("ok", result))

    def _open(self, conn: Any, card_type: str, identifier: str) -> int:
        if card_type != CARD_TYPE or identifier != "0":
            raise BoardError(sdk.BOARD_NOT_FOUND)
        if self.session is not None:
            raise BoardError(sdk.BOARD_IN_USE)
        self._sessions += 1
        self.session, self.session_connection = self._sessions, conn
        self.record["sessions"].append((self.clock(), "open", self.session))
        return self.session

    def _end_session(self, session: int, how: str) -> None:
        if session != self.session:
            return
        self.record["sessions"].append((self.clock(), how, session))
        for task in self.tasks.values():
            task.running = False
            self._serve(task)
        self.tasks.clear()
        self.session = self.session_connection = None

    def hil_close(self, conn: Any) -> None:
        self._end_session(self.session, "close")  # type: ignore[arg-type]

    def _writable(self) -> None:
        if self.watchdog_expired:
            self.record["refused_writes"] += 1
            raise BoardError(sdk.WATCHDOG_EXPIRED)

    def _write(self, analog: list[int], volts: list[float], digital: list[int], states: list[int],
               other: list[int], values: list[float]) -> None:  # fmt: skip
        """Every write of the outputs: checked, then the motor's and the amplifier's as one command
        to the virtual QUBE (when either was written), the LED recorded."""
        self._check(analog, ANALOG_OUTPUTS), self._check(digital, DIGITAL_OUTPUTS), self._check(other, LED_CHANNELS)
        self._writable()
        if not all(math.isfinite(v) for v in volts):
            raise BoardError(sdk.INVALID_ARGUMENT)
        for v in volts:
            self.record["max_abs_voltage_written_v"] = max(self.record["max_abs_voltage_written_v"], abs(v))
            self.analog_out = max(-AMPLIFIER_LIMIT_V, min(AMPLIFIER_LIMIT_V, v))
        if states:
            self.digital_out = bool(states[0])
        for channel, value in zip(other, values):
            self.led[channel - LED_CHANNELS[0]] = min(1.0, max(0.0, value))
        if other:
            self.record["leds"].append((self.clock(), list(self.led)))
        if analog or digital:
            self._apply()

    def hil_write_analog(self, conn: Any, channels: list[int], values: list[float]) -> None:
        self._write(channels, values, [], [], [], [])

    def hil_write_digital(self, conn: Any, channels: list[int], values: list[int]) -> None:
        self._write([], [], channels, values, [], [])

    def hil_write_other(self, conn: Any, channels: list[int], values: list[float]) -> None:
        self._write([], [], [], [], channels, values)

    def hil_write(self, conn: Any, groups: tuple) -> None:
        """The combined write: analog, PWM (none on the QUBE), digital, other, as one call."""
        (analog, volts), (pwm, _), (digital, states), (other, values) = groups
        if pwm:
            raise BoardError(sdk.INVALID_CHANNEL)
        self._write(analog, volts, digital, states, other, values)

    def hil_read_encoder(self, conn: Any, channels: list[int]) -> list[int]:
        return self._encoder(channels)

    def hil_read_analog(self, conn: Any, channels: list[int]) -> list[float]:
        return self._analog(channels)

    def hil_read_digital(self, conn: Any, channels: list[int]) -> list[int]:
        return self._digital(channels)

    def hil_read_other(self, conn: Any, channels: list[int]) -> list[float]:
        return self._other(channels)

    def hil_set_encoder_counts(self, conn: Any, channels: list[int], values: list[int]) -> None:
        self._check(channels, ENCODER_CHANNELS)
        for channel, value in zip(channels, values):
            self.offsets[channel] = self.latest[channel] - value

    def hil_set_digital_directions(self, conn: Any, inputs: list[int], outputs: list[int]) -> None:
        # The QUBE's digital lines have fixed directions: inputs 0-2, output 0; asking for those is fine.
        self._check(inputs, DIGITAL_INPUTS)
        self._check(outputs, DIGITAL_OUTPUTS)

    def hil_get_string_property(self, conn: Any, code: int) -> str:
        return {0: "Quanser Inc.", 1: "QUBE-Servo 2", 2: "QUBE-Servo 2 USB", 3: "DOUBLE-0001"}.get(code, "")

    def hil_task_create_reader(self, conn: Any, buffer_size: int, channels: tuple) -> int:
        analog, encoders, digital, other = (list(c) for c in channels)
        self._check(analog, ANALOG_INPUTS), self._check(encoders, ENCODER_CHANNELS)
        self._check(digital, DIGITAL_INPUTS), self._check(other, OTHER_INPUTS)
        if buffer_size < 1:
            raise BoardError(sdk.INVALID_ARGUMENT)
        self._task_ids += 1
        self.tasks[self._task_ids] = ReaderTask(buffer_size, (analog, encoders, digital, other))
        return self._task_ids

    def _task(self, task: int) -> ReaderTask:
        if task not in self.tasks:
            raise BoardError(sdk.INVALID_TASK)
        return self.tasks[task]

    def hil_task_set_buffer_overflow_mode(self, conn: Any, task: int, mode: int) -> None:
        if mode not in (0, 1, 2):
            raise BoardError(sdk.NOT_SUPPORTED)  # WAIT and SYNCHRONIZED are for simulated cards only
        self._task(task).mode = mode

    def hil_task_start(self, conn: Any, task: int, clock: int, frequency: float, samples: int) -> None:
        reader = self._task(task)
        if clock < 0:
            raise BoardError(sdk.NOT_SUPPORTED)  # the double has hardware clocks only
        if abs(frequency - self.qube.config.state_rate_hz) > 1e-9:
            raise BoardError(sdk.INVALID_ARGUMENT)  # the double samples at its configured rate only
        if samples == 0 or samples < -1:
            raise BoardError(sdk.INVALID_ARGUMENT)
        reader.running, reader.remaining = True, samples

    def hil_task_read(self, conn: Any, task: int, wanted: int) -> Any:
        reader = self._task(task)
        self.check_watchdog()
        if self.watchdog_expired:
            # The stricter reading of the SDK's "prevents further access to the hardware": reads too.
            raise BoardError(sdk.WATCHDOG_EXPIRED)
        if reader.overflowed:
            raise BoardError(sdk.BUFFER_OVERFLOW)
        if wanted < 1 or wanted > reader.buffer_size:
            raise BoardError(sdk.INVALID_ARGUMENT)
        if len(reader.samples) >= wanted or not reader.running:
            return self._take(reader, wanted)
        reader.parked.append((conn, wanted))
        return PARKED

    def hil_task_stop(self, conn: Any, task: int) -> None:
        reader = self._task(task)
        reader.running = False
        self._serve(reader)

    def hil_task_delete(self, conn: Any, task: int) -> None:
        self.hil_task_stop(conn, task)
        del self.tasks[task]

    def hil_watchdog_set_analog_expiration_state(self, conn: Any, channels: list[int], values: list[float]) -> None:
        self._check(channels, ANALOG_OUTPUTS)
        self.expiration_analog.update(zip(channels, values))

    def hil_watchdog_set_digital_expiration_state(self, conn: Any, channels: list[int], states: list[int]) -> None:
        self._check(channels, DIGITAL_OUTPUTS)
        if any(s not in (0, 1, 2, 3) for s in states):
            raise BoardError(sdk.INVALID_ARGUMENT)
        self.expiration_digital.update(zip(channels, states))

    def hil_watchdog_start(self, conn: Any, timeout: float) -> None:
        if not (math.isfinite(timeout) and timeout > 0):
            raise BoardError(sdk.INVALID_ARGUMENT)
        self.watchdog = BoardWatchdog(timeout)
        now = self.clock()
        self.watchdog.command(now)
        self.last_reload_s = now
        self.record["watchdog"].append((now, f"started {timeout:g} s"))

    def hil_watchdog_reload(self, conn: Any) -> bool:
        self.check_watchdog()
        if self.watchdog is None:
            return True
        if self.watchdog_expired:
            return False
        now = self.clock()
        self.watchdog.command(now)
        self.last_reload_s = now
        self.record["reloads"] += 1
        return True

    def hil_watchdog_is_expired(self, conn: Any) -> bool:
        self.check_watchdog()
        return self.watchdog_expired

    def hil_watchdog_clear(self, conn: Any) -> None:
        if self.watchdog_expired:
            self.record["watchdog"].append((self.clock(), "cleared"))
            # The SDK: clear "restores the hardware to its state prior to the watchdog timer
            # expiring, if possible". The double can, so it does: a host must write 0 V at once.
            self.analog_out, self.digital_out = self.before_expiry
            self._apply()
        self.watchdog_expired = False
        self.watchdog = None  # cleared means stopped too: watchdog_start runs it again

    def hil_watchdog_stop(self, conn: Any) -> None:
        if self.watchdog is not None and not self.watchdog_expired:
            self.record["watchdog"].append((self.clock(), "stopped"))
            self.watchdog = None

    # -- what tests may ask ----------------------------------------------------------------------
    def control_state(self) -> dict[str, Any]:
        qube = self.qube
        return {
            "time_s": self.clock(),
            "session_open": self.session is not None,
            "analog_out_v": self.analog_out,
            "amplifier_enable": self.digital_out,
            "amplifier_on": qube.amplifier_on,
            "applied_voltage_v": qube.applied_voltage_v if qube.amplifier_on else 0.0,
            "watchdog_running": self.watchdog is not None and not self.watchdog_expired,
            "watchdog_expired": self.watchdog_expired,
            "watchdog_timeout_s": None if self.watchdog is None else self.watchdog.timeout_s,
            "last_reload_s": self.last_reload_s,
            "expired_at_s": self.expired_at_s,
            "led": list(self.led),
            "state": list(qube.state),
            "max_abs_voltage_written_v": self.record["max_abs_voltage_written_v"],
            "writes": len(self.record["writes"]),
        }

    def control_set_input(self, name: str, value: bool) -> None:
        self.forced_inputs[DIGITAL_INPUT_NAMES[name]] = bool(value)
        self.record["watchdog"].append((self.clock(), f"input {name} {'raised' if value else 'lowered'}"))

    def control_record(self) -> dict[str, Any]:
        return self.record


CONTROL_METHODS = {"state", "set_input", "record"}
PARKED = object()


class BoardLink:
    """The runner's frame link (``rl_hil_sim_bridge.links.FrameLink``): the board's requests come
    in as commands for the virtual QUBE, its samples go out into the reader tasks."""

    def __init__(self, board: Board, requests: queue.Queue) -> None:
        self.board = board
        self.requests = requests

    def send(self, arbitration_id: int, data: bytes) -> bool:
        self.board.take_frames([(arbitration_id, data)])
        return True

    def send_all(self, frames: list[tuple[int, bytes]]) -> int:
        self.board.take_frames(frames)
        return len(frames)

    def recv(self, timeout: float) -> tuple[int, bytes] | None:
        board = self.board
        # Checked when the runner starts to wait: a stall of this process has been reported by then.
        board.check_watchdog()
        end = time.monotonic() + max(0.0, timeout)
        for _ in range(10_000):  # bounded; the timeout ends it first
            if board.pending:
                return board.pending.popleft()
            remaining = end - time.monotonic()
            try:
                item = self.requests.get(timeout=remaining) if remaining > 0 else self.requests.get_nowait()
            except queue.Empty:
                return None
            board.handle(*item)
        return None

    def close(self) -> None:
        pass


class RigQube(VirtualQube):
    """The virtual QUBE whose own stalls also excuse the HIL watchdog, and whose record names an
    amplifier the HIL watchdog switched off (cause ``watchdog``, as the virtual board's own)."""

    board: Board | None = None
    switch_off_cause: str | None = None

    def board_stalled(self, start_s: float, end_s: float) -> None:
        super().board_stalled(start_s, end_s)
        if self.board is not None:
            self.board.stalled(start_s, end_s)

    def receive(self, arbitration_id: int, data: bytes, now_s: float) -> bool:
        try:
            return super().receive(arbitration_id, data, now_s)
        finally:
            self.switch_off_cause = None  # it names this command's switch-off only

    def _log_amplifier(self, now_s: float, cause: str) -> None:
        if cause == "disable" and self.switch_off_cause is not None:
            cause, self.switch_off_cause = self.switch_off_cause, None
        super()._log_amplifier(now_s, cause)


def serve_connections(listener: Listener, requests: queue.Queue, stop: threading.Event, priority: int = 0) -> None:
    """Accept hosts and tests; one reader thread per connection puts its requests in the queue.
    These threads are the board's USB side: they run at the board's real-time ``priority`` too,
    or a loaded machine's other real-time threads (nodes, boards of other tests) starve them."""
    request_realtime(priority)

    def read(conn: Any) -> None:
        request_realtime(priority)
        session = None
        try:
            while not stop.is_set():
                method, args = conn.recv()
                if method == "attach":
                    session = args[0]
                    conn.send(("ok", None))
                    continue
                if method == "open":
                    reply: queue.Queue = queue.Queue()
                    requests.put((_Capture(conn, reply), None, method, args))
                    status, value = reply.get()
                    conn.send((status, value))
                    if status == "ok":
                        session = value
                    continue
                requests.put((conn, session, method, args))
        except (EOFError, OSError):
            if session is not None:
                requests.put((conn, None, "session_lost", (session,)))

    while not stop.is_set():
        try:
            conn = listener.accept()
        except OSError:
            return
        threading.Thread(target=read, args=(conn,), daemon=True).start()


class _Capture:
    """Stands in for a connection to catch the reply to ``open`` (the session is the reader's)."""

    def __init__(self, conn: Any, reply: queue.Queue) -> None:
        self.conn, self.reply = conn, reply

    def send(self, message: tuple[str, Any]) -> None:
        self.reply.put(message)


def control(socket_path: str | Path) -> Any:
    """A test's handle on the board: ``control(path).call("state")`` etc."""
    return _Control(str(socket_path))


class BoardProcess:
    """This board as a process for a test: started at once (bounded wait for its socket), stopped
    with :meth:`stop` (SIGTERM: it writes ``stats_json``). The socket lives in a short /tmp path
    (a Unix socket's path is limited to 107 bytes)."""

    def __init__(
        self,
        config: dict[str, Any] | None = None,
        stats_json: Path | None = None,
        log_commands: bool = True,
        realtime_priority: int = 0,
        timeout_s: float = 10.0,
    ) -> None:
        import subprocess
        import tempfile

        self.directory = Path(tempfile.mkdtemp(prefix="qube_servo2_usb_"))
        self.socket = self.directory / "board.sock"
        ready = self.directory / "ready"
        config_path = self.directory / "device.yaml"
        config_path.write_text(yaml.safe_dump({"state_rate_hz": 100.0, **(config or {})}))
        self.stats_json = stats_json
        argv = [sys.executable, __file__, "--socket", str(self.socket), "--ready-file", str(ready),
                "--config", str(config_path), "--realtime-priority", str(realtime_priority)]  # fmt: skip
        if stats_json is not None:
            argv += ["--stats-json", str(stats_json)]
        if log_commands:
            argv.append("--log-commands")
        self.log = (self.directory / "board.log").open("wb")
        self.process = subprocess.Popen(argv, stdout=self.log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + timeout_s
        while not ready.exists():
            if self.process.poll() is not None or time.monotonic() > deadline:
                self.process.kill()
                raise RuntimeError(
                    f"the virtual QUBE-Servo 2 did not start: {(self.directory / 'board.log').read_text()}"
                )
            time.sleep(0.01)
        self.control = control(self.socket)

    def state(self) -> dict[str, Any]:
        return self.control.call("state")

    def set_input(self, name: str, value: bool) -> None:
        self.control.call("set_input", name, value)

    def stop(self) -> dict[str, Any] | None:
        """Stop the board (once); its ``stats_json`` record, if it writes one."""
        if self.process.poll() is None:
            self.control.close()
            self.process.terminate()
            try:
                self.process.wait(10.0)
            except Exception:  # noqa: BLE001 - a board that does not stop is killed
                self.process.kill()
                self.process.wait()
        self.log.close()
        if self.stats_json is not None and self.stats_json.exists():
            return json.loads(self.stats_json.read_text())
        return None


class _Control:
    def __init__(self, path: str) -> None:
        self.conn = Client(path, family="AF_UNIX", authkey=sdk.AUTHKEY)

    def call(self, method: str, *args: Any) -> Any:
        self.conn.send((method, args))
        status, value = self.conn.recv()
        if status != "ok":
            raise RuntimeError(f"board refused {method}: {value}")
        return value

    def close(self) -> None:
        self.conn.close()


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--socket", type=Path, required=True, help="Unix socket the SDK double connects to")
    parser.add_argument("--ready-file", type=Path, help="written once the socket accepts connections")
    parser.add_argument("--config", type=Path, help="YAML of VirtualQubeConfig fields (the board's physics)")
    parser.add_argument("--stats-json", type=Path, help="the board's record, written at exit")
    parser.add_argument("--log-commands", action="store_true", help="record every applied command")
    parser.add_argument("--realtime-priority", type=int, default=0, help="SCHED_FIFO priority (0: normal)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    values = yaml.safe_load(args.config.read_text()) if args.config else {}
    config = from_mapping(VirtualQubeConfig, {**(values or {}), "watchdog_timeout_s": NO_HOST_WATCHDOG_S})
    qube = RigQube(config)
    qube.log_commands = args.log_commands
    requests: queue.Queue = queue.Queue()
    runner_box: list[RealTimeRunner] = []
    board = Board(qube, lambda: time.monotonic() - runner_box[0].stats.start_monotonic_s)
    qube.board = board
    runner = RealTimeRunner(qube, BoardLink(board, requests))
    runner_box.append(runner)
    runner.stats.start_monotonic_s = time.monotonic()  # until run() sets it: requests may come first
    if args.socket.exists():
        args.socket.unlink()
    listener = Listener(str(args.socket), family="AF_UNIX", authkey=sdk.AUTHKEY)
    stop = threading.Event()
    serving = threading.Thread(
        target=serve_connections, args=(listener, requests, stop, args.realtime_priority), daemon=True
    )
    serving.start()
    signal.signal(signal.SIGTERM, lambda *_: runner.stop.set())
    signal.signal(signal.SIGINT, lambda *_: runner.stop.set())
    prepare_process()
    realtime = request_realtime(args.realtime_priority)
    if args.ready_file:
        tmp = args.ready_file.with_suffix(".tmp")
        tmp.write_text(str(args.socket) + "\n")
        os.replace(tmp, args.ready_file)
    try:
        stats = runner.run()
    finally:
        stop.set()
        listener.close()
    if args.stats_json:
        payload = stats_payload(stats, qube, realtime, args.log_commands, {})
        payload["hil"] = {**board.record, "state": board.control_state()}
        args.stats_json.parent.mkdir(parents=True, exist_ok=True)
        args.stats_json.write_text(json.dumps(payload))
    return 0


if __name__ == "__main__":
    sys.exit(main())

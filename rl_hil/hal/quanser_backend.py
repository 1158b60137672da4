"""``quanser`` backend: a QUBE-Servo 2 (or 3) on USB through Quanser's HIL SDK for Python.

    with create_device({"backend": "quanser", "quanser": {"board_type": "qube_servo2_usb"}}) as dev:
        dev.enable(); sample = dev.read(); dev.write_voltage(1.0)

The SDK (``quanser.hardware``, installed with Quanser's SDK or QUARC; not on PyPI) is imported when
the device opens, so every other backend works without it and this one fails with one line naming
it. The board is used as Quanser's QUBE examples use it (``qube_servo2_usb_*_example.py``):

=====================  ===========================================================================
encoder inputs 0, 1    arm, pendulum [counts; 2048 a revolution]
analog output 0        motor voltage [V] (the amplifier takes ±15 V; the HAL never writes more
                       than ``DeviceConfig.voltage_limit_v``, at most 12 V)
digital output 0       amplifier enable
digital inputs 0–2     amplifier fault, stall detected, stall error
analog input 0         motor current [A]
other outputs 11000–2  the LED's red, green and blue [0..1]
=====================  ===========================================================================

**Same samples as the virtual board.** Each sample the board takes is turned into the wire
protocol's two state frames and fed to the HAL's one sample assembler, as the other backends' are:
the same units, the same sign conventions (θ counter-clockwise seen from above, α = 0 upright), the
same velocity estimate, the same checks and counters. The zero is taken at open: encoders are set to
0 there, so the arm's position at open is θ = 0 and the pendulum must hang at rest (α = π), as the
virtual board's power-up position is (``rl_hil.hal.sample``). ``rl-hil check-board`` shows the
counts and angles so a user can confirm signs and zero, and flips a sign with
``QuanserConfig.arm_encoder_sign`` / ``pendulum_encoder_sign`` / ``motor_voltage_sign``.

**The board's clock.** A reader task on the board's hardware clock 0 takes the samples at the
control rate (``QuanserConfig.sample_rate_hz``), and ``read`` takes them off it as Quanser's QUBE
control example does: ``task_read`` of one sample blocks until the board has taken it, so the board
paces the loop, and a sample's time is its number over the rate — the board's time, not the host's.
Samples the board took while the host was busy are read too (the newest is returned, as the CAN
backend drains its bus): the next one is due when the host clock, mapped onto the board's by the
lower envelope of their offsets, has passed its time. The task buffers ``reader_buffer_s`` of
samples; a pause in reading longer than most of that (a node configured but not yet active)
restarts the task, numbering on from the board time now, so the gap is counted lost and no
overflow error follows. Every call is made on the thread that reads and writes (the plant loop's
device thread), as in Quanser's examples: the SDK is never called from two threads at once.

**Flags.** Digital input 0 is ``amplifier_fault``; inputs 1 and 2 (stall detected: the voltage is
above 5 V and the motor does not turn; stall error: that for about 3 s, when the amplifier turns
itself off) are ``stall``. Both are faults: ``read`` raises and the plant node takes the motor to
0 V, and the backend itself ignores enabling commands (and stops feeding the watchdog) until the
explicit re-enable, as the virtual board does after a stall. ``amplifier_on`` is what the backend
wrote to the enable output and the board did not undo (an expired watchdog undoes it).

**The board's own watchdog.** On an enabling command the backend starts the HIL watchdog (timeout
``board_watchdog_timeout_s``, 50 ms as the virtual board's), with 0 V and the amplifier off as its
expiration states, and reloads it before every command it applies; a disabling command writes 0 V
with the amplifier off (one call) and stops it (the virtual board's watchdog, too, watches only an
amplifier that is on). When the host stops — the plant node killed, the machine frozen — the board
takes its outputs to those states by itself. An expired watchdog protects the outputs (and perhaps
the reads); the backend reports ``watchdog_tripped`` (a fault) and turns the amplifier on again
only after the explicit re-enable :meth:`Device.enable` makes: a disabling command clears the
watchdog and writes 0 V with the amplifier off in the next call (a clear may restore the outputs
from before the expiry), then an enabling one. Any refused call disarms the same way, and an
enabling command while disarmed writes nothing and feeds nothing: what the board still holds, its
watchdog cuts off. A board found expired at open (its last host died) is cleared the same way; the
new session's enable is its explicit re-enable. A watchdog still running at close (its 0 V failed)
is left running. One lock keeps the SDK to one thread at a time: the device thread's reads and
writes, and a fault's 0 V from another thread.

**The LED** shows the loop's state: blue idle (open, amplifier off), amber armed (amplifier on,
0 V: waiting for commands), green running (a non-zero voltage within the last 0.25 s), red fault
(a fault flag, an expired watchdog or a failed enable; until the next enable).

"""

from __future__ import annotations

import importlib
import math
import threading
import time
from typing import Any

import numpy as np

from rl_hil.hal.device import Device, DeviceConfig, QuanserConfig
from rl_hil.hal.errors import DeviceFaultError, HalError
from rl_hil.hal.host_protocol import MAX_CLOCK_SKEW
from rl_hil.hal.sample import DeviceSample
from rl_hil.wire import protocol

SDK_MODULE = "quanser.hardware"
SDK_MISSING = (
    "backend quanser needs Quanser's HIL SDK for Python (module quanser.hardware), which is not installed: "
    "install the Quanser SDK and its Python package (docs/hardware.md, 'Connecting a real QUBE')"
)

ENCODERS = np.array([0, 1], dtype=np.uint32)
MOTOR = np.array([0], dtype=np.uint32)
AMPLIFIER = np.array([0], dtype=np.uint32)
FAULT_INPUTS = np.array([0, 1, 2], dtype=np.uint32)
CURRENT = np.array([0], dtype=np.uint32)
LED = np.array([11000, 11001, 11002], dtype=np.uint32)

LED_COLOURS = {
    "idle": (0.0, 0.0, 1.0),
    "armed": (1.0, 0.5, 0.0),
    "running": (0.0, 1.0, 0.0),
    "fault": (1.0, 0.0, 0.0),
    "off": (0.0, 0.0, 0.0),
}
RUNNING_HOLD_S = 0.25
"""The LED stays green this long after the last non-zero voltage (a policy's 0 V now and then is
still running)."""
MAX_RESTART_GAP_S = 4.0
"""The longest gap a task restart puts into the board's time (well inside the wire's 8.4 s)."""
OVERFLOW_MARGIN = 0.8
"""A pause in reading longer than this share of the board's buffer restarts its task (before it
overflows: an overflow is an error)."""
DUE_MARGIN_PERIODS = 0.25
"""A sample counts as taken a quarter period after its time on the host clock (USB and scheduling)."""
CURRENT_LIMIT_A = 2.047
"""The wire's current range (the QUBE-Servo 2 draws at most about 1.5 A at 12 V stalled)."""


def load_sdk() -> Any:
    """``quanser.hardware``, or HalError with the one line that names what to install."""
    try:
        return importlib.import_module(SDK_MODULE)
    except ImportError:
        raise HalError(SDK_MISSING) from None


def _message(error: Exception) -> str:
    """The SDK's text of a HILError (its ``str`` is empty), with the code."""
    get = getattr(error, "get_error_message", None)
    text = get() if callable(get) else str(error)
    return f"{text} (HIL error {getattr(error, 'error_code', '?')})"


class QuanserDevice(Device):
    def __init__(self, config: DeviceConfig):
        super().__init__(config)
        self.quanser: QuanserConfig = config.quanser
        self.sdk: Any = None
        self.card: Any = None
        self._task: Any = None
        self._queue_limit = max(2, int(round(config.quanser.reader_buffer_s * config.quanser.sample_rate_hz)))
        """Samples the board's task buffers (``reader_buffer_s``)."""
        self._buffer_s = self._queue_limit / config.quanser.sample_rate_hz
        self._buffers = (np.zeros(1, dtype=np.float64), np.zeros(2, dtype=np.int32), np.zeros(3, dtype=np.int8))
        """The reader task's buffers: current [A], encoder counts, fault inputs."""
        self._samples_read = 0
        self._offset_s = math.inf
        """Lower envelope of (host arrival − board time) of the samples [s]: when the next is due."""
        self._last_arrival_s = 0.0
        self._applied_counter = 0
        self._last_nonzero_s = -1.0
        self._reset_session()
        self.board_inputs: dict[str, bool] = {"amplifier_fault": False, "stall_detected": False, "stall_error": False}
        """The fault inputs of the newest sample (``rl-hil check-board`` prints them)."""
        self.serial_number = ""
        self.expired_at_open = False
        """The board's watchdog had expired when it was opened (a host before this one stopped)."""
        self._lock = threading.RLock()
        """One thread at a time on the SDK: the device thread's reads and writes, and a fault's
        0 V from another thread (the plant loop's make_safe) wait for each other."""

    def _reset_session(self) -> None:
        """What a session knows of the board's outputs and watchdog: nothing on, armed, no trip."""
        self._amplifier_on = self._tripped = self._watchdog_running = self._fault_seen = False
        self._enable_armed = True
        self._led: str | None = None

    # -- open and close ---------------------------------------------------------------------
    def _open_backend(self) -> None:
        sdk = self.sdk = load_sdk()
        q = self.quanser
        try:
            card = sdk.HIL()
            card.open(q.board_type, q.board_identifier)
        except sdk.HILError as error:
            raise HalError(f"cannot open the {q.board_type} board {q.board_identifier!r}: {_message(error)}") from None
        self.card = card
        try:
            self._prepare(card)
        except Exception as error:  # noqa: BLE001 - whatever the SDK raised, the board is released
            self._release()
            raise HalError(f"the {q.board_type} board refused its set-up: {_message(error)}") from None

    def _prepare(self, card: Any) -> None:
        sdk = self.sdk
        self._reset_session()  # a device opened again (a node cleaned up, configured anew) starts afresh
        # A host before this one died: the board sits at its expiration states. Cleared with 0 V and
        # the amplifier off at once (a clear may restore the outputs from before the expiry); this
        # session's enable is the explicit re-enable, so nothing is flagged against it.
        self.expired_at_open = bool(card.watchdog_is_expired())
        if self.expired_at_open:
            self._clear_expired()
        card.watchdog_stop()
        try:
            # The amplifier enable as an output, as Quanser's QUBE write example sets it (its control
            # example does without: a board with fixed directions refuses, and that is fine).
            card.set_digital_directions(None, 0, AMPLIFIER, 1)
        except sdk.HILError:
            pass
        self._write_outputs(0.0, False)
        # The zero: θ = 0 where the arm is now, the pendulum hanging at rest (α = π).
        card.set_encoder_counts(ENCODERS, 2, np.zeros(2, dtype=np.int32))
        try:
            card.watchdog_set_analog_expiration_state(MOTOR, 1, np.zeros(1, dtype=np.float64))
        except sdk.HILError:
            pass  # boards that cannot set an analog expiration state still turn the amplifier off
        card.watchdog_set_digital_expiration_state(AMPLIFIER, 1, np.array([sdk.DigitalState.LOW], dtype=np.int32))
        try:
            self.serial_number = card.get_string_property(sdk.StringProperty.SERIAL_NUMBER, sdk.MAX_STRING_LENGTH)
        except (sdk.HILError, AttributeError):
            self.serial_number = ""
        self._create_task()
        self._samples_read, self._offset_s = 0, math.inf
        self._show("idle")

    def _close_backend(self) -> None:
        # Device.close has sent 0 V with the amplifier off (twice) before this.
        with self._lock:
            self._close_card()

    def _close_card(self) -> None:
        if self.card is None:
            return
        sdk = self.sdk
        try:
            self._show("off")
            if self._task is not None:
                self.card.task_stop(self._task)
                self.card.task_delete(self._task)
            # A watchdog still running here means close()'s 0 V commands failed: it is left running,
            # so the board cuts itself off.
        except sdk.HILError:
            pass
        self._release()

    def _release(self) -> None:
        try:
            self.card.close()
        except self.sdk.HILError:
            pass
        self.card, self._task = None, None
        self._watchdog_running = False

    # -- commands ---------------------------------------------------------------------------
    def _write_off(self) -> None:
        """0 V and the amplifier off in one call (Quanser's QUBE write example's ``write``)."""
        self.card.write(MOTOR, 1, None, 0, AMPLIFIER, 1, None, 0,
                        np.zeros(1, dtype=np.float64), None, np.zeros(1, dtype=np.int8), None)  # fmt: skip
        self._amplifier_on = False

    def _clear_expired(self) -> None:
        """Leave an expired watchdog's protection: clear it and write 0 V with the amplifier off at
        once (the SDK's clear "restores the hardware to its state prior to the watchdog timer
        expiring, if possible": the old voltage, for the one call until this write)."""
        self.card.watchdog_clear()
        self._write_off()

    def _write_outputs(self, volts: float, enable: bool) -> None:
        card, q = self.card, self.quanser
        if not enable:
            self._write_off()
            return
        if not self._amplifier_on:
            card.write_analog(MOTOR, 1, np.zeros(1, dtype=np.float64))
            card.write_digital(AMPLIFIER, 1, np.ones(1, dtype=np.int8))
            self._amplifier_on = True
        card.write_analog(MOTOR, 1, np.array([q.motor_voltage_sign * volts], dtype=np.float64))

    def _send(self, arbitration_id: int, data: bytes) -> None:
        """Apply one COMMAND (the HAL's own frame: voltage already clamped) to the board."""
        command = protocol.decode(arbitration_id, data)
        assert isinstance(command, protocol.Command)
        with self._lock:
            self._apply(command)
            self._applied_counter = command.counter
            if command.amplifier_enable and command.voltage_v != 0.0:
                self._last_nonzero_s = time.monotonic()
            self._update_led()

    def _apply(self, command: protocol.Command) -> None:
        card = self.card
        try:
            if not command.amplifier_enable:
                if self._watchdog_running:
                    if card.watchdog_is_expired():
                        self._expired()
                        self._clear_expired()  # the explicit re-enable's first half
                    else:
                        self._write_off()
                    # 0 V with the amplifier off guards itself; the watchdog restarts with the next
                    # enable (as the virtual board's watches only an amplifier that is on).
                    card.watchdog_stop()
                    self._watchdog_running = False
                else:
                    self._write_off()
                self._enable_armed = True
                return
            if not self._enable_armed:
                # Enabling without the disabling edge after a trip or a fault: nothing is written and
                # the watchdog is not fed, so whatever the board still holds, it cuts off.
                return
            if self._watchdog_running and not card.watchdog_reload():
                self._expired()
                return
            if not self._watchdog_running:
                card.watchdog_start(self.quanser.board_watchdog_timeout_s)
                self._watchdog_running = True
            was_on = self._amplifier_on
            self._write_outputs(command.voltage_v, True)
            if not was_on:
                self._tripped = self._fault_seen = False
        except Exception as error:  # noqa: BLE001 - HILError, or the SDK's own TypeError: a fault either way
            self._disarm()
            try:
                self._write_off()  # best effort; the unfed watchdog is the backstop
            except Exception:  # noqa: BLE001
                pass
            self._show("fault")
            raise DeviceFaultError(f"the board refused a command: {_message(error)}", ("hil_error",)) from None

    def _disarm(self) -> None:
        """A fault: enabling commands are ignored (and the watchdog no longer fed) until the explicit
        re-enable, a disabling command first."""
        self._amplifier_on = False
        self._enable_armed = False
        self._fault_seen = True

    def _expired(self) -> None:
        """The board's watchdog expired: it set 0 V with the amplifier off and protects its outputs."""
        self._tripped = True
        self._disarm()

    def _update_led(self) -> None:
        if self._fault_seen or self._tripped:
            state = "fault"
        elif not self._amplifier_on:
            state = "idle"
        elif time.monotonic() - self._last_nonzero_s < RUNNING_HOLD_S:
            state = "running"
        else:
            state = "armed"
        self._show(state)

    def _show(self, state: str) -> None:
        """The LED's colour for ``state`` (written on a change only; an LED that fails never faults the loop)."""
        if state == self._led or self.card is None:
            return
        try:
            self.card.write_other(LED, 3, np.array(LED_COLOURS[state], dtype=np.float64))
            self._led = state
        except self.sdk.HILError:
            pass

    # -- samples ----------------------------------------------------------------------------
    def _read_one(self) -> DeviceSample | None:
        """The next sample off the board's reader task (blocks until the board has taken it), fed to
        the assembler; the sample, or None when its frames made none (never, but for a rejected one)."""
        current, counts, inputs = self._buffers
        expected_immediate = self._next_due()
        started = time.monotonic()
        try:
            read = self.card.task_read(self._task, 1, current, counts, inputs, None)
        except Exception as error:  # noqa: BLE001 - HILError or the SDK's own: a fault either way
            self._disarm()
            self._show("fault")
            if self._watchdog_running and self._expired_now():
                # A board that protects more than its outputs once its watchdog expired.
                self._tripped = True
                raise DeviceFaultError(
                    "device reports watchdog_tripped: the board's watchdog expired", ("watchdog_tripped",)
                ) from None
            raise DeviceFaultError(f"the board's reader task failed: {_message(error)}", ("hil_error",)) from None
        if read <= 0:
            raise DeviceFaultError("the board's reader task stopped", ("hil_error",))
        arrived = time.monotonic()
        number = self._samples_read
        self._samples_read += 1
        board_s = number / self.quanser.sample_rate_hz
        if expected_immediate and arrived - started > 0.5 / self.quanser.sample_rate_hz:
            # A sample thought taken already made the read wait: the host clock runs ahead of the
            # board's by more than the envelope's drift allowance. This sample is fresh: re-base on it.
            self._offset_s = arrived - board_s
        # The envelope may rise as slowly as two clocks drift apart (the assembler's allowance).
        drift = MAX_CLOCK_SKEW * max(0.0, arrived - self._last_arrival_s) if math.isfinite(self._offset_s) else 0.0
        self._offset_s = min(self._offset_s + drift, arrived - board_s)
        self._last_arrival_s = arrived
        # What the host had done when the sample came: its flags and command echo.
        sample = (int(counts[0]), int(counts[1]), float(current[0]), bool(inputs[0]), bool(inputs[1]), bool(inputs[2]),
                  self._amplifier_on and not self._tripped, self._tripped, self._applied_counter)  # fmt: skip
        newest = None
        for arbitration_id, data in self._frames(number, sample):
            completed = self._feed(arbitration_id, data, arrived)
            if completed is not None:
                newest = completed
        return newest

    def _restart_task(self) -> None:
        """Nobody read for most of the board's buffer (a node configured but not yet active, for
        minutes maybe): the task would overflow, which is an error. Its samples are old anyway:
        start it again, numbering on from the board time the host clock says it is now, so the
        assembler sees the gap (counted lost, velocity invalid) and time never runs backwards."""
        sdk = self.sdk
        try:
            self.card.task_stop(self._task)
            self.card.task_delete(self._task)
            self._create_task()
        except sdk.HILError as error:
            raise DeviceFaultError(
                f"the board's reader task could not be restarted: {_message(error)}", ("hil_error",)
            ) from None
        # The jump is bounded: the wire's 24-bit time stamp tells order only within 8.4 s, and a
        # longer pause made every later sample look older than the last (stale). Board time is
        # ours to number; an idle pause counted shorter loses nothing.
        rate = self.quanser.sample_rate_hz
        now_number = math.ceil((time.monotonic() - self._offset_s) * rate)
        gap = max(0, now_number - self._samples_read)
        jump = min(gap, round(MAX_RESTART_GAP_S * rate))
        self._samples_read += jump
        self._offset_s = time.monotonic() - self._samples_read / rate
        if jump < gap:
            self._assembler.rebase_clock()  # the host−board offset moved by what was cut out

    def _create_task(self) -> None:
        sdk, q = self.sdk, self.quanser
        self._task = self.card.task_create_reader(self._queue_limit, CURRENT, 1, ENCODERS, 2, FAULT_INPUTS, 3, None, 0)
        # HIL.INFINITE: older releases of the SDK's Python package lack the name; the C API's value is -1.
        infinite = getattr(sdk.HIL, "INFINITE", -1)
        self.card.task_start(self._task, sdk.Clock.HARDWARE_CLOCK_0, q.sample_rate_hz, infinite)

    def _next_due(self) -> bool:
        """Whether the board has already taken the next sample (by the host clock): then a read
        takes it without waiting a period."""
        due_s = self._offset_s + self._samples_read / self.quanser.sample_rate_hz
        return time.monotonic() >= due_s + DUE_MARGIN_PERIODS / self.quanser.sample_rate_hz

    def _frames(self, number: int, sample: tuple[Any, ...]) -> list[tuple[int, bytes]]:
        """One board sample as the wire's two state frames (what every backend's samples are made of)."""
        q = self.quanser
        arm, pendulum, current, amplifier_fault, stall_detected, stall_error, amplifier_on, tripped, echo = sample
        self.board_inputs = {
            "amplifier_fault": amplifier_fault,
            "stall_detected": stall_detected,
            "stall_error": stall_error,
        }
        if amplifier_fault or stall_detected or stall_error:
            self._disarm()  # as the virtual board's stall: nothing moves before the explicit re-enable
        sequence = number & 0xFF
        limit = (1 << 23) - 1
        stamp_us = int(round(number * 1e6 / q.sample_rate_hz)) % protocol.TIMESTAMP_WRAP_US
        amps = max(-CURRENT_LIMIT_A, min(CURRENT_LIMIT_A, round(q.motor_voltage_sign * current, 3)))
        return [
            protocol.encode(
                protocol.EncoderState(
                    max(-limit, min(limit, q.arm_encoder_sign * arm)),
                    max(-limit, min(limit, q.pendulum_encoder_sign * pendulum)),
                    sequence,
                )
            ),
            protocol.encode(
                protocol.StatusState(
                    timestamp_us=stamp_us,
                    current_a=amps,
                    amplifier_on=amplifier_on,
                    amplifier_fault=amplifier_fault,
                    watchdog_tripped=tripped,
                    stall=stall_detected or stall_error,
                    last_command_counter=echo,
                    sequence=sequence,
                )
            ),
        ]

    def _take(self, wait: bool) -> DeviceSample | None:
        """Read the samples the board has taken since the last read (the newest is returned), and
        with ``wait`` the next one when none is due yet (a read blocks until the board takes it).
        A read thought immediate that waited re-bases the estimate (:meth:`_read_one`), which ends
        the loop: it never waits more than one period for a sample it did not need."""
        with self._lock:
            if self._samples_read and time.monotonic() - self._last_arrival_s > OVERFLOW_MARGIN * self._buffer_s:
                self._restart_task()
            newest = None
            for _ in range(self._queue_limit):  # bounded: the board buffers no more than this
                if not (self._next_due() or (wait and newest is None)):
                    break
                sample = self._read_one()
                newest = sample if sample is not None else newest
        if newest is not None and newest.flags.faults():
            self._show("fault")
        return newest

    def _receive(self, deadline: float) -> DeviceSample | None:
        # The board's task paces the read: it returns within a period (the deadline is longer).
        del deadline
        return self._take(wait=True)

    def _receive_queued(self) -> DeviceSample | None:
        return self._take(wait=False)

    def _discard_backlog(self) -> None:
        # Before an enable. A board whose watchdog expired may refuse task reads too: cleared here,
        # with 0 V and the amplifier off, so that the explicit re-enable can read at all.
        with self._lock:
            if self._watchdog_running and self._expired_now():
                self._tripped = True
                self._disarm()
                self._clear_expired()
                self.card.watchdog_stop()
                self._watchdog_running = False
        self._take(wait=False)  # fed, not dropped: the assembler's sequence and velocity stay continuous

    def _expired_now(self) -> bool:
        try:
            return bool(self.card.watchdog_is_expired())
        except Exception:  # noqa: BLE001 - a board that cannot say is treated as not expired here
            return False

    def enable(self) -> DeviceSample:
        try:
            return super().enable()
        except DeviceFaultError:
            self._fault_seen = True
            self._show("fault")
            raise

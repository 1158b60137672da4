"""The abstract QUBE device: public methods enforce, backends implement (python-can's BusABC shape).

    with create_device(DeviceConfig(backend="can", can=CanConfig(interface="virtual"))) as dev:
        dev.enable()
        sample = dev.read()            # DeviceSample, checked and fresh
        dev.write_voltage(3.0)          # clamped to ±voltage_limit_v, non-finite rejected

Lifecycle (ros2_control's hardware components): ``open`` connects (configure), ``enable`` turns the
amplifier on (activate), ``disable`` commands 0 V with the amplifier off (deactivate), ``close``
releases (cleanup). ``close`` is idempotent and always sends 0 V with the amplifier off first, on
every path out of a ``with`` block, including exceptions.

Backends subclass :class:`Device` and implement ``_open``, ``_close``, ``_send`` (one COMMAND
frame) and ``_receive`` (frames until one sample completes); they are registered by name in
:data:`BACKENDS` and loaded lazily, so a backend whose library is missing fails only when chosen.
"""

from __future__ import annotations

import importlib
import math
import numbers
import time
from abc import ABC, abstractmethod
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from rl_hil.config.checks import ConfigError, from_mapping, require_positive
from rl_hil.config.parameters import check_range, parameter
from rl_hil.hal.errors import DeviceFaultError, DeviceTimeoutError, NotOpenError, ProtocolError
from rl_hil.hal.host_protocol import CommandSequencer, LinkCounters, SampleAssembler
from rl_hil.hal.sample import DeviceSample
from rl_hil.wire import protocol

MAX_VOLTAGE_V = protocol.VOLTAGE_LIMIT_V
"""The QUBE amplifier's limit (the wire's range); no configuration may exceed it."""


def sends_over_ip(interface: str) -> bool:
    """Whether python-can's backend of that name moves frames over IP (its multicast UDP bus):
    looked up in python-can's own registry, so any alias of that backend is caught too."""
    import can

    module = can.interfaces.BACKENDS.get(interface, ("",))[0]
    return module.rsplit(".", 1)[-1].startswith("udp")


def check_can_interface(interface: object, owner: str = "CanConfig.interface") -> None:
    """Refuse interfaces that would put frames off this host (the IP multicast bus)."""
    if not isinstance(interface, str) or not interface:
        raise ConfigError(f"{owner} must be a python-can interface name, got {interface!r}")
    if sends_over_ip(interface):
        raise ConfigError(f"{owner} {interface!r} sends frames off this host over IP; use virtual or slcan")


@dataclass(frozen=True)
class CanConfig:
    """python-can bus arguments: ``interface`` (virtual, slcan, socketcan, pcan, …), ``channel``."""

    interface: str = "virtual"
    channel: str = "rl_hil"
    bitrate: int = 1_000_000
    options: dict[str, Any] = field(default_factory=dict)
    """Extra keyword arguments for ``can.Bus`` (e.g. ``sleep_after_open`` for slcan)."""

    def __post_init__(self) -> None:
        check_can_interface(self.interface)
        require_positive(self, "bitrate")


QUANSER_BOARD_TYPES = ("qube_servo2_usb", "qube_servo3_usb")


@dataclass(frozen=True)
class QuanserConfig:
    """A QUBE on Quanser's HIL SDK (backend ``quanser``, :mod:`rl_hil.hal.quanser_backend`)."""

    board_type: str = parameter(
        "qube_servo2_usb", "backend quanser: the HIL board type of the QUBE", choices=QUANSER_BOARD_TYPES
    )
    board_identifier: str = parameter("0", "backend quanser: which board of that type (0: the first found)")
    board_watchdog_timeout_s: float = parameter(
        0.05,
        "backend quanser: the board's own watchdog: no command for this long and it sets 0 V, amplifier off",
        unit="s",
        low=0.005,
        high=1.0,
    )
    sample_rate_hz: float = 100.0
    """The reader task's rate on the board's clock [Hz]: the control rate (the plant node sets it from
    its ``control_rate_hz``)."""
    reader_buffer_s: float = parameter(
        1.0,
        "backend quanser: samples the board buffers while the host is late; more is an overflow fault",
        unit="s",
        low=0.05,
        high=10.0,
    )
    arm_encoder_sign: int = parameter(
        1,
        "backend quanser: +1 if encoder 0 counts up as the arm turns counter-clockwise seen from above, else -1",
        low=-1,
        high=1,
    )
    pendulum_encoder_sign: int = parameter(
        1, "backend quanser: +1 if encoder 1 counts up as the pendulum turns the way θ does, else -1", low=-1, high=1
    )
    motor_voltage_sign: int = parameter(
        1,
        "backend quanser: +1 if a positive voltage turns the arm counter-clockwise seen from above, else -1",
        low=-1,
        high=1,
    )

    def __post_init__(self) -> None:
        check_range(self)
        require_positive(self, "sample_rate_hz")
        for name in ("arm_encoder_sign", "pendulum_encoder_sign", "motor_voltage_sign"):
            if getattr(self, name) not in (1, -1):
                raise ConfigError(f"QuanserConfig.{name} must be 1 or -1, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class DeviceConfig:
    backend: str = "sim"
    """Registered backend name: ``sim`` (in-process virtual QUBE, simulated clock), ``can`` or ``quanser``."""
    voltage_limit_v: float = MAX_VOLTAGE_V
    """|V| is clamped to this before any backend sees it (≤ the wire protocol's ``VOLTAGE_LIMIT_V``)."""
    read_timeout_s: float = parameter(
        0.05, "HAL read timeout: no sample for this long is a fault", unit="s", low=0.001, high=1.0
    )
    max_sample_age_s: float = parameter(
        0.05,
        "read refuses a sample whose transport age (DeviceSample.age_s) exceeds this",
        unit="s",
        low=0.001,
        high=1.0,
    )
    velocity_window_s: float = 0.01
    raise_on_fault: bool = True
    """``read`` raises DeviceFaultError (with the sample attached) when the board reports a fault."""
    enable_timeout_s: float = 0.5
    """``enable`` waits this long for the board to confirm the amplifier is on."""
    can: CanConfig = field(default_factory=CanConfig)
    sim: dict[str, Any] = field(default_factory=dict)
    """VirtualQubeConfig fields for the ``sim`` backend."""
    quanser: QuanserConfig = field(default_factory=QuanserConfig)

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ConfigError(f"DeviceConfig.backend {self.backend!r} is not registered; known: {sorted(BACKENDS)}")
        check_range(self)
        require_positive(self, "voltage_limit_v", "velocity_window_s", "enable_timeout_s")
        if self.voltage_limit_v > MAX_VOLTAGE_V:
            raise ConfigError(f"DeviceConfig.voltage_limit_v must be <= {MAX_VOLTAGE_V}, got {self.voltage_limit_v}")
        if not isinstance(self.can, CanConfig):
            raise ConfigError("DeviceConfig.can must be a CanConfig")
        if not isinstance(self.quanser, QuanserConfig):
            raise ConfigError("DeviceConfig.quanser must be a QuanserConfig")


class Device(ABC):
    """A QUBE board behind some transport. Use as a context manager."""

    def __init__(self, config: DeviceConfig):
        self.config = config
        self.counters = LinkCounters()
        self._assembler = SampleAssembler(velocity_window_s=config.velocity_window_s, counters=self.counters)
        self._sequencer = CommandSequencer()
        self._open = False
        self._enabled = False
        self._last_voltage = 0.0
        self._sent: deque[tuple[int, int, float]] = deque(maxlen=256)
        """(command number since open, wire counter, host time sent) of the latest commands."""
        self._acknowledged = 0
        self.last_sample: DeviceSample | None = None

    # -- public API: checks here, once, for every backend ---------------------------------------
    @property
    def is_open(self) -> bool:
        return self._open

    @property
    def command_counter(self) -> int:
        """Rolling counter (8 bit) of the last COMMAND sent; the board echoes the one it applied."""
        return self._sequencer.counter

    @property
    def amplifier_enabled(self) -> bool:
        """What the host asked for; the board's own view is ``sample.flags.amplifier_on``."""
        return self._enabled

    def open(self) -> Device:
        if not self._open:
            self._assembler.reset()
            self._sent.clear()
            self._acknowledged = 0
            self._open_backend()
            self._open = True
        return self

    def close(self) -> None:
        """Send 0 V with the amplifier off, then release the transport. Safe to call twice."""
        if not self._open:
            return
        try:
            self._enabled = False
            # Twice: one lost frame must not leave the last voltage on until the watchdog trips.
            self._command(0.0)
            self._command(0.0)
        except Exception:  # noqa: BLE001 - closing must finish; the device watchdog is the backstop
            pass
        finally:
            self._open = False
            self._close_backend()

    def __enter__(self) -> Device:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def enable(self) -> DeviceSample:
        """Turn the amplifier on at 0 V and wait until the board confirms it; returns that sample.

        Sends the explicit edge the board needs after a trip (a disabling command, then enabling
        ones, which also keep its watchdog fed while waiting). Raises DeviceFaultError if the board
        does not report the amplifier on within ``enable_timeout_s``; the host then stays disabled.
        """
        self._require_open()
        self._discard_backlog()
        self._enabled = False
        self._command(0.0)
        self._enabled = True
        deadline = self._clock() + self.config.enable_timeout_s
        last_flags = None
        first_enabling = self.counters.commands_sent + 1
        for _ in range(10_000):  # bounded; the deadline ends it first
            self._command(0.0)
            sample = self._receive(time.monotonic() + min(self.config.read_timeout_s, 0.02))
            if sample is not None:
                last_flags = sample.flags
                if sample.flags.amplifier_on and self._echo_number(sample) >= first_enabling:
                    self.last_sample = sample
                    return sample
            if self._clock() > deadline:
                break
        self._enabled = False
        self._command(0.0)
        raise DeviceFaultError(
            f"board did not turn the amplifier on within {self.config.enable_timeout_s:.2f} s "
            f"(last status {last_flags})",
            ("enable_failed",),
        )

    def disable(self) -> None:
        """0 V and amplifier off."""
        self._require_open()
        self._enabled = False
        self._command(0.0)

    def write_voltage(self, volts: float) -> float:
        """Command ``volts`` (clamped to ±voltage_limit_v); returns what was sent. Raises ValueError
        for a non-finite value, sending nothing."""
        self._require_open()
        if isinstance(volts, bool) or not isinstance(volts, numbers.Real):
            raise ValueError(f"voltage must be a real number of volts, got {volts!r}")
        v = float(volts)
        if not math.isfinite(v):
            raise ValueError(f"voltage must be finite, got {volts!r}")
        limit = self.config.voltage_limit_v
        v = min(max(v, -limit), limit)
        self._command(v)
        return v

    def read(self, timeout: float | None = None) -> DeviceSample:
        """The newest sample not returned before. Never a stale or unchecked one: raises
        ProtocolError when frames arrived but every one failed its checks, DeviceTimeoutError when
        nothing valid arrived within ``timeout`` (default ``read_timeout_s``) or the newest sample is
        older than ``max_sample_age_s``, DeviceFaultError when the board reports a fault and
        ``raise_on_fault`` is set (the sample is attached as ``error.sample``)."""
        self._require_open()
        c = self.counters
        wait = self.config.read_timeout_s if timeout is None else timeout
        if isinstance(wait, bool) or not isinstance(wait, numbers.Real) or not 0.0 <= wait < math.inf:
            raise ValueError(f"read timeout must be a finite number of seconds >= 0, got {timeout!r}")
        rejected_before = c.rejected
        sample = self._receive(time.monotonic() + wait)
        if sample is None:
            c.timeouts += 1
            if c.rejected > rejected_before:
                raise ProtocolError(
                    f"{c.rejected - rejected_before} frames rejected and no valid sample within "
                    f"{wait * 1e3:.1f} ms; last: {c.last_error}"
                )
            raise DeviceTimeoutError(f"no sample within {wait * 1e3:.1f} ms")
        return self._accept(sample)

    def poll(self) -> DeviceSample | None:
        """Take the frames already queued, without waiting: the newest sample they complete, checked
        as :meth:`read` checks it (and raising as it does for a late or faulted one), or None when
        they complete none (a heartbeat, an adapter reply, the first frame of a sample).

        For a loop that waits on the transport itself (``select`` on an slcan port) and must not block
        in :meth:`read` when the bytes that woke it were no sample. Backends without a transport
        queue (the in-process sim) have nothing queued and return None.
        """
        self._require_open()
        sample = self._receive_queued()
        return None if sample is None else self._accept(sample)

    def _receive_queued(self) -> DeviceSample | None:
        """The newest sample completed by frames already queued, without waiting (override)."""
        return None

    def _accept(self, sample: DeviceSample) -> DeviceSample:
        """read()'s checks of a received sample: its age, the command echo, the board's faults."""
        c = self.counters
        limit = self.config.max_sample_age_s
        if sample.age_s > limit:
            c.late += 1
            raise DeviceTimeoutError(f"newest sample is {sample.age_s * 1e3:.1f} ms late (limit {limit * 1e3:.1f} ms)")
        unreflected = self._unreflected_for(sample)
        if unreflected > limit:
            # A delay present from the first frame is invisible to age_s; the echo is not fooled.
            c.late += 1
            raise DeviceTimeoutError(
                f"newest sample reflects no command sent in the last {unreflected * 1e3:.1f} ms "
                f"(limit {limit * 1e3:.1f} ms): the link delays frames or loses commands"
            )
        self.last_sample = sample
        faults = sample.flags.faults()
        if faults and self.config.raise_on_fault:
            error = DeviceFaultError(f"device reports {', '.join(faults)}", faults)
            error.sample = sample  # type: ignore[attr-defined]
            raise error
        return sample

    # -- shared plumbing ------------------------------------------------------------------------
    def _clock(self) -> float:
        """The host clock samples and commands are timed on (backends on a simulated clock override)."""
        return time.monotonic()

    def _echo_number(self, sample: DeviceSample) -> int:
        """Command number (since open) the board last applied, from its 8-bit echo; 0 if none of ours."""
        for number, counter, _ in reversed(self._sent):
            if counter == sample.last_command_counter:
                return number
        return 0

    def _unreflected_for(self, sample: DeviceSample) -> float:
        """How long ago the oldest command newer than the board's echo was sent [s] (0 if none).

        Also counts commands that no returned sample ever echoed (``commands_unacknowledged``).
        """
        if not self._sent:
            return 0.0
        echoed = self._echo_number(sample)
        if echoed > self._acknowledged:
            self.counters.commands_unacknowledged += echoed - self._acknowledged - 1
            self._acknowledged = echoed
        for number, _, sent_at in self._sent:
            if number > echoed:
                return self._clock() - sent_at
        return 0.0

    def _require_open(self) -> None:
        if not self._open:
            raise NotOpenError(f"{type(self).__name__} is not open")

    def _command(self, volts: float) -> None:
        arbitration_id, data = self._sequencer.frame(volts, self._enabled)
        self._send(arbitration_id, data)
        self.counters.commands_sent += 1
        self._sent.append((self.counters.commands_sent, self._sequencer.counter, self._clock()))
        self._last_voltage = volts

    def _discard_backlog(self) -> None:
        """Drop what queued up while nobody read (before enabling). Backends with a real transport
        override this; the in-process sim has no queue."""
        return None

    def _feed(self, arbitration_id: int, data: bytes, host_time_s: float) -> DeviceSample | None:
        return self._assembler.feed(arbitration_id, data, host_time_s)

    # -- backend hooks --------------------------------------------------------------------------
    @abstractmethod
    def _open_backend(self) -> None: ...

    @abstractmethod
    def _close_backend(self) -> None: ...

    @abstractmethod
    def _send(self, arbitration_id: int, data: bytes) -> None:
        """Put one frame on the wire (raise DeviceFaultError if the transport refuses, e.g. bus-off)."""

    @abstractmethod
    def _receive(self, deadline: float) -> DeviceSample | None:
        """Feed received frames to ``self._feed`` until it returns a sample or ``time.monotonic()``
        passes ``deadline``; return the sample or None."""


BACKENDS: dict[str, str] = {
    "sim": "rl_hil.hal.sim_backend:SimDevice",
    "can": "rl_hil.hal.can_backend:CanDevice",
    "quanser": "rl_hil.hal.quanser_backend:QuanserDevice",
}


def register_backend(name: str, target: str) -> None:
    """Register ``"module:Class"`` under ``name`` (a subclass of Device taking a DeviceConfig)."""
    BACKENDS[name] = target


def create_device(config: DeviceConfig | dict[str, Any] | None = None) -> Device:
    """Instantiate the configured backend (not yet open)."""
    cfg = from_mapping(DeviceConfig, config)
    module_name, _, class_name = BACKENDS[cfg.backend].partition(":")
    cls = getattr(importlib.import_module(module_name), class_name)
    return cls(cfg)

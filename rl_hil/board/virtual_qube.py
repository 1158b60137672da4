"""The virtual QUBE board: a plant from :mod:`rl_hil.plants` behind the wire protocol, behaving like
hardware. Pure: the caller passes the device clock in, so the same model runs in lockstep inside the
``sim`` backend and in real time in ``rl_hil_sim_bridge``.

What it models
| feature              | behaviour                                                                   |
| -------------------- | --------------------------------------------------------------------------- |
| physics              | RK4 at ``physics_rate_hz`` with the latched voltage held (ZOH)              |
| encoders             | floor(angle · N / 2π), N = 2048; pendulum zero hanging (power-up position)  |
| voltage              | 1 mV wire quantization, clamped to ±``voltage_limit_v``, 0 unless the amplifier is on |
| amplifier gate       | on only by an enabling command; any disabling command turns it off          |
| watchdog             | no valid command for ``watchdog_timeout_s`` of the board's running time: amplifier off, ``watchdog_tripped`` set (see "Own stalls") |
| re-enable            | after a trip only by an explicit edge: a disabling command, then an enabling one |
| stall                | ``stall_voltage_v`` or more applied for ``stall_time_s`` without the arm encoder moving: amplifier off, ``stall`` set (a stalled motor, or a stuck encoder) |
| command checks       | checksum, length, id, rolling counter: repeated and older commands rejected and counted |
| heartbeat            | uptime, overruns, rejected commands, every ``heartbeat_period_s``           |

Own stalls: the board runs on the host's machine, which can stop it (a busy core, a paused VM).
The real-time runner measures its own wake-up lateness and reports every wake-up more than one
physics period late with :meth:`VirtualQube.board_stalled`; the watchdog
(:class:`rl_hil.board.watchdog.BoardWatchdog`) then does not count that time against the host,
whose commands meanwhile wait in the transport. It trips only when the host was silent for the
timeout while the board was running; a stall extends the deadline by exactly its length. Checks the
plain rule would have failed but a stall excused are counted (``watchdog_checks_excused``). A dead
host is still cut off ``watchdog_timeout_s`` (+ one period) of running time after its last command.

Fault injection (``FaultConfig``): outgoing frames dropped or corrupted (one flipped bit) with a
probability, all outgoing frames delayed, the arm encoder stuck from a time on, bus-off from a time
on (nothing sent or received, so the host times out and the watchdog takes the motor to 0 V).

Real-style profile (``RealStyleConfig``, :func:`real_style`): the mismatches that hurt sim-trained
policies — the courseware parameter set instead of the tutorial's, Coulomb friction on the arm, a
voltage dead-zone, encoder noise, and a transport delay between a command's arrival and its effect.

The settings (:class:`VirtualQubeConfig`, its ``real_style:`` and ``faults:``) are declared once
below; their defaults and ranges are in docs/parameters.md, "Device configs".

What it does not model: electrical dynamics of the amplifier (current limit, PWM), encoder index
pulses, CAN arbitration and bit timing (frames are delivered whole by the transport), temperature.
The current signal spans the QUBE board's ±2.047 A; the tutorial's DC motor (R = 1 Ω) draws more at
high voltage and then reads as saturated (its speed loop observes speed only).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from rl_hil.board.watchdog import BoardWatchdog, Verdict
from rl_hil.config.checks import ConfigError, from_mapping
from rl_hil.config.parameters import check_range, mapping, parameter
from rl_hil.plants.actuator import FRICTION_SMOOTHING_RAD_S, coulomb_friction_volts, dead_zone
from rl_hil.plants.dc_motor import DCMotorParameters
from rl_hil.plants.dc_motor import continuous_model as motor_model
from rl_hil.plants.qube import PROFILES, QubeParameters, integrate, motor_current, parameters_from, profile
from rl_hil.wire import protocol
from rl_hil.wire.errors import ProtocolError

PLANTS = ("pendulum", "motor")


@dataclass(frozen=True)
class RealStyleConfig:
    """Mismatches between the simulation a policy trained on and a real rig (the YAML's ``real_style:``)."""

    enabled: bool = parameter(False, "apply the mismatches below (and the profile instead of the board's)")
    profile: str = parameter(
        "courseware",
        "QUBE parameter set of the 'real' pendulum plant, in place of the board's profile",
        choices=tuple(PROFILES),
    )
    coulomb_friction_nm: float = parameter(
        0.002, "arm Coulomb friction torque (rl_hil.plants.actuator.coulomb_friction_volts)", unit="N·m", low=0.0
    )
    dead_zone_v: float = parameter(
        0.3,
        "|V| below this does nothing; above it the voltage is reduced by it (rl_hil.plants.actuator.dead_zone)",
        unit="V",
        low=0.0,
    )
    encoder_noise_counts: float = parameter(
        0.5, "standard deviation of Gaussian noise on both encoder readings", unit="counts", low=0.0
    )
    transport_delay_s: float = parameter(
        0.02,
        "delay from a command's arrival to its effect on the plant: 1–3 control periods at 100 Hz",
        unit="s",
        low=0.0,
    )
    parameters: Mapping[str, Any] = mapping(
        "QubeParameters fields that replace the profile's: the rig's own values, so any rig is described without "
        "code ({motor_resistance_ohm: 26.0, pendulum_mass_kg: 0.028}; the plant of rl-hil identify's "
        "identification.json fits as it is); an unknown field is refused by name"
    )

    def __post_init__(self) -> None:
        check_range(self)
        if not isinstance(self.parameters, Mapping):
            raise ConfigError(
                f"RealStyleConfig.parameters must be a mapping of QubeParameters fields, got {self.parameters!r}"
            )
        if "profile" in self.parameters:
            raise ConfigError("RealStyleConfig.parameters: the base profile is real_style.profile, not a parameter")
        object.__setattr__(self, "parameters", dict(self.parameters))  # a copy: the caller's mapping may change
        try:
            self.plant_parameters  # noqa: B018 (a bad field fails when the config is read, not when the board starts)
        except ConfigError as error:
            raise ConfigError(f"RealStyleConfig.parameters: {error}") from None

    def __hash__(self) -> int:  # the parameters are a dict; the config stays hashable as it was
        return hash(tuple((f.name, getattr(self, f.name)) for f in fields(self) if f.name != "parameters")
                    + tuple(sorted(self.parameters.items())))  # fmt: skip

    @property
    def plant_parameters(self) -> QubeParameters:
        """The 'real' pendulum plant: ``profile`` with ``parameters`` on top."""
        return parameters_from({"profile": self.profile, **self.parameters})


@dataclass(frozen=True)
class FaultConfig:
    """Faults injected on the device side, all off by default (the YAML's ``faults:``); times are device time."""

    drop_probability: float = parameter(0.0, "each outgoing frame is lost with this probability", low=0.0, high=1.0)
    corrupt_probability: float = parameter(
        0.0, "each outgoing frame has one random bit flipped with this probability", low=0.0, high=1.0
    )
    delay_s: float = parameter(
        0.0, "every outgoing frame queued from delay_after_s on leaves this much later", unit="s", low=0.0
    )
    delay_after_s: float = parameter(
        0.0, "device time from which outgoing frames are delayed by delay_s", unit="s", low=0.0
    )
    stuck_encoder_after_s: float = parameter(
        math.inf,
        "from this device time on the arm encoder reading freezes; inf: never",
        unit="s",
        low=0.0,
        allow_inf=True,
    )
    bus_off_after_s: float = parameter(
        math.inf,
        "from this device time on the board neither sends nor receives; inf: never",
        unit="s",
        low=0.0,
        allow_inf=True,
    )
    command_drop_probability: float = parameter(
        0.0, "each incoming frame is lost before the board sees it with this probability", low=0.0, high=1.0
    )

    def __post_init__(self) -> None:
        check_range(self)


@dataclass(frozen=True)
class VirtualQubeConfig:
    """The board: its plant, rates, watchdog, limits and start (``real_style`` and ``faults`` nested)."""

    plant: str = parameter(
        "pendulum",
        "pendulum (QUBE rotary pendulum) or motor (the DC-motor speed loop; arm encoder = shaft)",
        choices=PLANTS,
    )
    profile: str = parameter(
        "tutorial",
        "QUBE parameter profile of the pendulum plant (an enabled real_style overrides it)",
        choices=tuple(PROFILES),
    )
    physics_rate_hz: float = parameter(
        1000.0, "RK4 steps per second, the latched voltage held", unit="Hz", low=0.0, low_open=True
    )
    state_rate_hz: float = parameter(
        1000.0, "samples sent per second; must divide physics_rate_hz", unit="Hz", low=0.0, low_open=True
    )
    heartbeat_period_s: float = parameter(
        0.1, "period of the heartbeat (uptime, overruns, rejected commands)", unit="s", low=0.0, low_open=True
    )
    watchdog_timeout_s: float = parameter(
        0.05,
        "no valid command for this long of the board's running time: amplifier off, watchdog_tripped set",
        unit="s",
        low=0.0,
        low_open=True,
    )
    voltage_limit_v: float = parameter(
        protocol.VOLTAGE_LIMIT_V,
        "applied voltage clamped to ±this (at most the wire protocol's)",
        unit="V",
        low=0.0,
        high=protocol.VOLTAGE_LIMIT_V,
    )
    stall_voltage_v: float = parameter(
        1.0, "at or above this applied voltage the arm encoder must move within stall_time_s", unit="V", low=0.0
    )
    stall_time_s: float = parameter(
        0.3,
        "stall_voltage_v or more this long without the arm encoder moving: amplifier off, stall set",
        unit="s",
        low=0.0,
        low_open=True,
    )
    initial_state: tuple[float, float, float, float] = parameter(
        (0.0, math.pi, 0.0, 0.0),
        "[θ, α, θ̇, α̇] at start, α = π hanging; the motor uses θ and θ̇ (the speed)",
        unit="rad, rad/s",
    )
    seed: int = parameter(0, "seed of the board's random numbers (faults, encoder noise)", low=0)
    real_style: RealStyleConfig = field(default_factory=RealStyleConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)

    def __post_init__(self) -> None:
        check_range(self)  # initial_state: a list becomes a tuple
        ratio = self.physics_rate_hz / self.state_rate_hz
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ConfigError(
                f"VirtualQubeConfig.state_rate_hz ({self.state_rate_hz}) must divide physics_rate_hz ({self.physics_rate_hz})"
            )
        if len(self.initial_state) != 4:
            raise ConfigError(f"VirtualQubeConfig.initial_state must be 4 finite numbers, got {self.initial_state!r}")
        for name, cls in (("real_style", RealStyleConfig), ("faults", FaultConfig)):
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"VirtualQubeConfig.{name} must be a {cls.__name__}")


def _rk4_linear(A: np.ndarray, B: np.ndarray, x: np.ndarray, u: float, dt: float) -> np.ndarray:
    """One RK4 step of dx/dt = A x + B u (the motor's continuous model; exact to O(dt⁵))."""
    k1 = A @ x + B * u
    k2 = A @ (x + 0.5 * dt * k1) + B * u
    k3 = A @ (x + 0.5 * dt * k2) + B * u
    k4 = A @ (x + dt * k3) + B * u
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def real_style(**overrides: Any) -> VirtualQubeConfig:
    """The real-style device: :class:`RealStyleConfig` enabled at its defaults (the courseware plant,
    friction, dead zone, encoder noise, a transport delay), ``overrides`` applied on top."""
    base = VirtualQubeConfig(real_style=RealStyleConfig(enabled=True))
    return from_mapping(VirtualQubeConfig, overrides, base)


@dataclass
class DeviceCounters:
    commands_valid: int = 0
    commands_rejected: int = 0
    """Malformed, repeated or reordered commands (never applied)."""
    samples_sent: int = 0
    frames_dropped: int = 0
    frames_corrupted: int = 0
    overruns: int = 0
    """Physics periods that started late by more than one period (set by the real-time runner)."""
    watchdog_trips: int = 0
    watchdog_checks_excused: int = 0
    """Watchdog checks (one a physics tick) past the timeout of plain time, not of running time:
    excused by the board's own stall."""
    stalls: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class VirtualQube:
    """The board. ``receive`` takes host frames, ``advance(now)`` runs physics up to ``now`` and
    returns the frames due by then. Times are device seconds, non-decreasing."""

    def __init__(self, config: VirtualQubeConfig | dict[str, Any] | None = None):
        self.config = cfg = from_mapping(VirtualQubeConfig, config)
        self.counters = DeviceCounters()
        self._rng = np.random.default_rng(cfg.seed)
        rs = cfg.real_style
        self.params = rs.plant_parameters if rs.enabled else profile(cfg.profile)
        self._k = self.params.constants()
        self._dt = 1.0 / cfg.physics_rate_hz
        self._steps_per_sample = round(cfg.physics_rate_hz / cfg.state_rate_hz)
        if cfg.plant == "motor":
            motor = DCMotorParameters()
            model = motor_model(motor)  # the continuous model; segments between events vary in length
            self._motor_A, self._motor_B = model.A, model.B[:, 0]
            # A friction torque τ is cancelled at steady state by the voltage τ·R/K.
            self._motor_volts_per_nm = motor.armature_resistance_ohm / motor.motor_constant
            speed0 = float(cfg.initial_state[2])
            self._motor_state = np.array([speed0, motor.steady_state_current_a(speed0)])
            self._motor_angle = float(cfg.initial_state[0])
        self.state: tuple[float, float, float, float] = tuple(float(x) for x in cfg.initial_state)  # type: ignore[assignment]
        self.time_s = 0.0
        self._step_count = 0
        """Grid ticks passed; ``time_s`` is the exact physics time (between ticks after a command)."""
        self.amplifier_on = False
        self.watchdog_tripped = False
        self.stall = False
        self._enable_armed = True
        self._latched_voltage = 0.0
        self._pending_voltages: deque[tuple[float, float]] = deque()
        self.applied_voltage_v = 0.0
        self._watchdog = BoardWatchdog(cfg.watchdog_timeout_s)
        self._command_check = protocol.CounterCheck()
        self.last_command_counter = 0
        self._sequence = 0
        self._heartbeat_counter = 0
        self._next_heartbeat_s = 0.0
        self._outbox: list[tuple[float, int, bytes]] = []
        self._stall_since: float | None = None
        self._stall_counts: int | None = None
        self._stuck_counts: int | None = None
        self.command_log: list[tuple[int, float, float]] = []
        """(counter, device time latched, voltage) of every valid command, when ``log_commands``. The
        voltage is the one latched, so 0 while the amplifier is off."""
        self.amplifier_log: list[tuple[float, bool, str]] = []
        """(device time [s], amplifier on after it, cause) of every change of the amplifier state, when
        ``log_commands``; cause is ``enable`` or ``disable`` (a command), ``watchdog`` or ``stall``.
        With :attr:`command_log` it gives the voltage applied at any time: a switch-off applies 0 V
        at once, whatever was latched."""
        self.log_commands = False

    # -- host → device --------------------------------------------------------------------------
    def receive(self, arbitration_id: int, data: bytes, now_s: float) -> bool:
        """Check and apply one frame from the host at device time ``now_s``; False if rejected
        (and counted). Physics is first integrated up to ``now_s`` with the old voltage, so a
        command acts from the instant it arrives, never earlier."""
        self._integrate_to(now_s)
        faults = self.config.faults
        if now_s >= faults.bus_off_after_s:
            return False
        if faults.command_drop_probability > 0.0 and self._rng.random() < faults.command_drop_probability:
            return False  # lost on the wire: the board never knew
        try:
            command = protocol.decode(arbitration_id, bytes(data))
        except ProtocolError:
            self.counters.commands_rejected += 1
            return False
        if not isinstance(command, protocol.Command):
            self.counters.commands_rejected += 1
            return False
        verdict = self._command_check.check(command.counter)
        if verdict in (protocol.Verdict.REPEATED, protocol.Verdict.STALE):
            if command.amplifier_enable:
                self.counters.commands_rejected += 1
                return False
            # A disabling command is always safe to obey, and it starts a new counter sequence:
            # a host that reconnects (its counter restarting at 1) is not locked out.
            self._command_check.reset()
            self._command_check.check(command.counter)
        self.counters.commands_valid += 1
        self._watchdog.command(now_s)
        self.last_command_counter = command.counter
        if not command.amplifier_enable:
            if self.amplifier_on:
                self._log_amplifier(now_s, "disable")
            self._amplifier_off()
            self._enable_armed = True
        elif not self.amplifier_on and self._enable_armed:
            self.amplifier_on = True
            self._log_amplifier(now_s, "enable")
            self.watchdog_tripped = False
            self.stall = False
            self._stall_since = None
        limit = self.config.voltage_limit_v
        volts = min(max(command.voltage_v, -limit), limit)
        rs = self.config.real_style
        if rs.enabled:
            volts = dead_zone(float(volts), rs.dead_zone_v)
        if not self.amplifier_on:
            volts = 0.0  # a gated amplifier latches nothing that could act later
        effect_s = now_s + (rs.transport_delay_s if rs.enabled else 0.0)
        if effect_s > now_s:
            self._pending_voltages.append((effect_s, volts))
        else:
            self._latched_voltage = volts
        if self.log_commands:
            self.command_log.append((command.counter, effect_s, volts))
        return True

    def _log_amplifier(self, now_s: float, cause: str) -> None:
        """Record a change of the amplifier state (made just before or after this call)."""
        if self.log_commands:
            self.amplifier_log.append((now_s, cause == "enable", cause))

    def _amplifier_off(self) -> None:
        """Amplifier off and nothing latched or in flight, so a later enable starts from 0 V."""
        self.amplifier_on = False
        self._latched_voltage = 0.0
        self._pending_voltages.clear()

    def board_stalled(self, start_s: float, end_s: float) -> None:
        """The board itself was not running from ``start_s`` to ``end_s`` (device time [s]): its
        watchdog does not count that time against the host. Report a stall when waking from it,
        before advancing past ``start_s``."""
        self._watchdog.board_stalled(start_s, end_s)

    # -- time → physics and frames ---------------------------------------------------------------
    def advance(self, now_s: float) -> list[tuple[int, bytes]]:
        """Run physics up to ``now_s`` and return the frames due by then (in order)."""
        self._integrate_to(now_s)
        due = [(i, d) for t, i, d in self._outbox if t <= now_s + 1e-12]
        self._outbox = [item for item in self._outbox if item[0] > now_s + 1e-12]
        if now_s >= self.config.faults.bus_off_after_s:
            return []
        return due

    def _integrate_to(self, t_s: float) -> None:
        """Integrate in segments that end at grid ticks, at ``t_s`` and where a delayed voltage
        takes effect; grid ticks emit samples and heartbeats and run the watchdog."""
        while self.time_s < t_s - 1e-12:
            next_grid = (self._step_count + 1) * self._dt
            end = min(next_grid, t_s)
            if self._pending_voltages:
                end = min(end, max(self._pending_voltages[0][0], self.time_s))
            if end > self.time_s:
                self._physics_segment(end - self.time_s)
                self.time_s = end
            while self._pending_voltages and self._pending_voltages[0][0] <= self.time_s + 1e-12:
                self._latched_voltage = self._pending_voltages.popleft()[1]
            if self.time_s >= next_grid - 1e-12:
                self.time_s = next_grid
                self._step_count += 1
                self._on_tick()

    def _on_tick(self) -> None:
        cfg = self.config
        self._check_stall()
        if self._step_count % self._steps_per_sample == 0:
            self._emit_sample()
        if self.time_s >= self._next_heartbeat_s:
            self._emit_heartbeat()
            self._next_heartbeat_s += cfg.heartbeat_period_s
        # Watchdog for the period starting now: 0 V within timeout + one period of the last command
        # (of the board's running time: its own stalls are excused).
        if not self.amplifier_on:
            return
        verdict = self._watchdog.check(self.time_s)
        if verdict is Verdict.EXCUSED:
            self.counters.watchdog_checks_excused += 1
        elif verdict is Verdict.EXPIRED:
            self._log_amplifier(self.time_s, "watchdog")
            self._amplifier_off()
            self.watchdog_tripped = True
            self._enable_armed = False
            self.counters.watchdog_trips += 1

    def _physics_segment(self, dt: float) -> None:
        """Advance the plant by ``dt`` seconds with the latched voltage held."""
        volts = self._latched_voltage if self.amplifier_on else 0.0
        self.applied_voltage_v = volts
        rs = self.config.real_style
        friction = rs.enabled and rs.coulomb_friction_nm > 0.0
        if self.config.plant == "pendulum":
            if friction:
                # Friction torque as the equivalent voltage it cancels (torque = g_V·V − …).
                volts -= coulomb_friction_volts(float(self.state[2]), rs.coulomb_friction_nm, self._k.torque_per_volt)
            self.state = integrate(self.state, volts, dt, 1, self._k)
        else:
            if friction:
                smoothing = math.tanh(self._motor_state[0] / FRICTION_SMOOTHING_RAD_S)
                volts -= rs.coulomb_friction_nm * self._motor_volts_per_nm * smoothing
            speed_before = float(self._motor_state[0])
            self._motor_state = _rk4_linear(self._motor_A, self._motor_B, self._motor_state, volts, dt)
            self._motor_angle += 0.5 * (speed_before + float(self._motor_state[0])) * dt
            self.state = (self._motor_angle, math.pi, float(self._motor_state[0]), 0.0)

    def _counts_true(self) -> tuple[int, int]:
        """The encoders' noiseless readings of the state (:func:`rl_hil.wire.protocol.encoder_counts`)."""
        arm, pendulum = protocol.encoder_counts(self.state[0], self.state[1])
        return int(arm), int(pendulum)

    def _check_stall(self) -> None:
        cfg = self.config
        if not self.amplifier_on or abs(self.applied_voltage_v) < cfg.stall_voltage_v:
            self._stall_since = None
            return
        counts = self._read_arm_counts(noise=False)
        if self._stall_since is None or counts != self._stall_counts:
            self._stall_since, self._stall_counts = self.time_s, counts
        elif self.time_s - self._stall_since >= cfg.stall_time_s:
            self._log_amplifier(self.time_s, "stall")
            self.amplifier_on = False
            self.stall = True
            self._enable_armed = False
            self.counters.stalls += 1

    def _read_arm_counts(self, noise: bool) -> int:
        if self.time_s >= self.config.faults.stuck_encoder_after_s:
            if self._stuck_counts is None:
                self._stuck_counts = self._counts_true()[0]
            return self._stuck_counts
        counts = self._counts_true()[0]
        rs = self.config.real_style
        if noise and rs.enabled and rs.encoder_noise_counts > 0.0:
            counts += int(round(self._rng.normal(0.0, rs.encoder_noise_counts)))
        return counts

    def _emit_sample(self) -> None:
        rs = self.config.real_style
        arm = self._read_arm_counts(noise=True)
        pendulum = self._counts_true()[1]
        if rs.enabled and rs.encoder_noise_counts > 0.0:
            pendulum += int(round(self._rng.normal(0.0, rs.encoder_noise_counts)))
        limit = (1 << 23) - 1
        arm = max(-limit, min(limit, arm))
        pendulum = max(-limit, min(limit, pendulum))
        self._sequence = (self._sequence + 1) & 0xFF
        status = protocol.StatusState(
            timestamp_us=int(round(self.time_s * 1e6)) % protocol.TIMESTAMP_WRAP_US,
            current_a=max(-2.047, min(2.047, round(self._current(), 3))),
            amplifier_on=self.amplifier_on,
            amplifier_fault=False,
            watchdog_tripped=self.watchdog_tripped,
            stall=self.stall,
            last_command_counter=self.last_command_counter,
            sequence=self._sequence,
        )
        self._queue(protocol.EncoderState(arm, pendulum, self._sequence))
        self._queue(status)
        self.counters.samples_sent += 1

    def _current(self) -> float:
        if self.config.plant == "motor":
            return float(self._motor_state[1])
        return motor_current(self.applied_voltage_v, self.state[2], self.params)

    def _emit_heartbeat(self) -> None:
        c = self.counters
        self._heartbeat_counter = (self._heartbeat_counter + 1) & 0xFF
        self._queue(
            protocol.Heartbeat(
                uptime_ms=int(self.time_s * 1000) & 0xFFFFFFFF,
                overruns=min(c.overruns, 255),
                rx_rejected=min(c.commands_rejected, 255),
                counter=self._heartbeat_counter,
            )
        )

    def _queue(self, message: protocol.Message) -> None:
        faults = self.config.faults
        arbitration_id, data = protocol.encode(message)
        if faults.drop_probability > 0.0 and self._rng.random() < faults.drop_probability:
            self.counters.frames_dropped += 1
            return
        if faults.corrupt_probability > 0.0 and self._rng.random() < faults.corrupt_probability:
            bit = int(self._rng.integers(len(data) * 8))
            data = bytearray(data)
            data[bit // 8] ^= 1 << (bit % 8)
            data = bytes(data)
            self.counters.frames_corrupted += 1
        delay = faults.delay_s if self.time_s >= faults.delay_after_s else 0.0
        self._outbox.append((self.time_s + delay, arbitration_id, data))

"""The virtual QUBE board on an explicit clock: amplifier gate, watchdog, command checks, encoders,
heartbeat, the real-style mismatches, the DC-motor plant and configuration errors."""

from __future__ import annotations

import math

import pytest

from rl_hil.board.virtual_qube import VirtualQube, VirtualQubeConfig, real_style
from rl_hil.config.checks import ConfigError
from rl_hil.plants.dc_motor import DCMotorParameters
from rl_hil.plants.qube import COURSEWARE
from rl_hil.wire import protocol
from rl_hil.wire.protocol import Command, EncoderState, Heartbeat, StatusState

RAD_PER_COUNT = 2.0 * math.pi / protocol.COUNTS_PER_REV
DT = 1e-3  # default physics period [s]


class Host:
    """Sends commands with a correctly rolling counter, like the HAL's CommandSequencer."""

    def __init__(self, qube: VirtualQube):
        self.qube = qube
        self.counter = 0

    def send(self, volts: float, enable: bool, now_s: float) -> bool:
        self.counter = (self.counter + 1) & 0xFF
        return self.qube.receive(*protocol.encode(Command(volts, enable, self.counter)), now_s)


def decoded(frames: list[tuple[int, bytes]]) -> list[protocol.Message]:
    return [protocol.decode(arbitration_id, data) for arbitration_id, data in frames]


def of_type(messages: list[protocol.Message], cls: type) -> list:
    return [m for m in messages if isinstance(m, cls)]


def run_commanded(qube: VirtualQube, volts: float, until_s: float, period_s: float = 0.01) -> list[protocol.Message]:
    """Enable and command ``volts`` every ``period_s`` up to ``until_s``; the frames sent, decoded."""
    host = Host(qube)
    messages: list[protocol.Message] = []
    steps = round(until_s / period_s)
    for k in range(steps):
        host.send(volts, True, k * period_s)
        messages += decoded(qube.advance((k + 1) * period_s))
    return messages


# --- amplifier gate and watchdog ---------------------------------------------------------------


def test_no_voltage_reaches_the_plant_before_an_enabling_command() -> None:
    qube = VirtualQube()
    host = Host(qube)
    qube.advance(0.01)
    assert qube.applied_voltage_v == 0.0 and not qube.amplifier_on
    assert host.send(5.0, False, 0.01)  # a valid command, but amplifier off: the voltage is ignored
    for k in range(2, 6):
        qube.advance(k * 0.01)
        assert qube.applied_voltage_v == 0.0
        host.send(5.0, False, k * 0.01)
    assert abs(qube.state[2]) < 1e-9  # the arm never moved (sin(math.pi) ≠ 0 leaves ~1e-16 rad/s)
    host.send(5.0, True, 0.06)
    qube.advance(0.062)
    assert qube.amplifier_on and qube.applied_voltage_v == 5.0


def test_a_disabling_command_cuts_the_voltage() -> None:
    qube = VirtualQube()
    host = Host(qube)
    host.send(4.0, True, 0.0)
    qube.advance(0.01)
    assert qube.applied_voltage_v == 4.0
    host.send(4.0, False, 0.01)
    qube.advance(0.011)
    assert not qube.amplifier_on and qube.applied_voltage_v == 0.0
    assert not qube.watchdog_tripped  # a commanded stop is not a fault


def test_watchdog_cuts_the_voltage_one_physics_period_after_the_timeout() -> None:
    qube = VirtualQube()
    cfg = qube.config
    host = Host(qube)
    last_command_s = 0.1
    for k in range(11):  # 3 V every 10 ms, the last at 0.1 s
        host.send(3.0, True, k * 0.01)
        qube.advance(k * 0.01)
    cutoff_s = last_command_s + cfg.watchdog_timeout_s + 1.0 / cfg.physics_rate_hz
    for n in range(101, 400):
        now_s = n * DT
        qube.advance(now_s)
        if now_s > cutoff_s + 1e-9:
            assert qube.applied_voltage_v == 0.0 and not qube.amplifier_on, now_s
        elif now_s < last_command_s + cfg.watchdog_timeout_s - 1e-9:
            assert qube.applied_voltage_v == 3.0, now_s
    assert qube.watchdog_tripped
    assert qube.counters.watchdog_trips == 1


def stalled_with_commands_waiting(report_stall: bool) -> VirtualQube:
    """3 V every 10 ms up to 0.1 s; then the board stops running for 66 ms (0.1005–0.1665 s) while
    the host goes on sending; it reads the six waiting commands when it wakes, and runs on fed."""
    qube = VirtualQube()
    qube.log_commands = True
    host = Host(qube)
    for k in range(11):
        host.send(3.0, True, k * 0.01)
        qube.advance(k * 0.01 + 0.0005)
    woke_s = 0.1665
    if report_stall:
        qube.board_stalled(0.1005, woke_s)
    for _ in range(6):  # sent at 0.11 … 0.16, waiting in the transport
        host.send(3.0, True, woke_s)
    for k in range(17, 30):
        qube.advance(k * 0.01)
        host.send(3.0, True, k * 0.01)
    return qube


def test_the_boards_own_stall_does_not_trip_its_watchdog() -> None:
    qube = stalled_with_commands_waiting(report_stall=True)
    assert qube.amplifier_on and not qube.watchdog_tripped and qube.counters.watchdog_trips == 0
    assert qube.applied_voltage_v == 3.0
    # Past 50 ms of plain time from 0.1505 to the wake-up at 0.1665: 16 checks excused.
    assert qube.counters.watchdog_checks_excused == 16
    # The same stall, not reported, is counted against the host (what the board did before).
    unreported = stalled_with_commands_waiting(report_stall=False)
    assert unreported.counters.watchdog_trips == 1 and unreported.counters.watchdog_checks_excused == 0


def test_a_dead_host_is_cut_off_after_the_timeout_of_the_boards_running_time() -> None:
    qube = VirtualQube()
    qube.log_commands = True
    host = Host(qube)
    for k in range(11):  # the last command at 0.1 s, then the host is dead
        host.send(3.0, True, k * 0.01)
        qube.advance(k * 0.01)
    qube.advance(0.12)
    qube.board_stalled(0.12, 0.15)  # the board itself did not run for 30 ms
    qube.advance(0.4)
    trips = [t for t, on, cause in qube.amplifier_log if cause == "watchdog"]
    assert trips == [pytest.approx(0.1 + 0.05 + DT + 0.03)]  # timeout + one period of running time
    assert not qube.amplifier_on and qube.applied_voltage_v == 0.0
    assert qube.counters.watchdog_checks_excused == 30


def test_after_a_watchdog_trip_only_a_disable_enable_edge_turns_the_amplifier_back_on() -> None:
    qube = VirtualQube()
    host = Host(qube)
    host.send(3.0, True, 0.0)
    qube.advance(0.2)
    assert qube.watchdog_tripped and not qube.amplifier_on
    for k in range(5):  # enabling commands keep arriving: not enough
        t = 0.2 + k * 0.01
        host.send(3.0, True, t)
        qube.advance(t + 0.005)
        assert not qube.amplifier_on and qube.applied_voltage_v == 0.0
    assert qube.counters.watchdog_trips == 1  # the commands fed the watchdog, but it had nothing to trip
    host.send(0.0, False, 0.25)
    qube.advance(0.255)
    assert not qube.amplifier_on
    host.send(3.0, True, 0.26)
    qube.advance(0.265)
    assert qube.amplifier_on and qube.applied_voltage_v == 3.0
    assert not qube.watchdog_tripped


def test_amplifier_log_records_every_change_with_its_device_time_and_cause() -> None:
    qube = VirtualQube()
    qube.log_commands = True
    host = Host(qube)
    host.send(3.0, True, 0.0)  # on
    host.send(3.0, True, 0.01)  # no change: not logged
    qube.advance(0.2)  # watchdog: the last command at 0.01 s, trip on the first tick after 0.06 s
    host.send(0.0, False, 0.2)  # the amplifier is already off: not a change
    host.send(2.0, True, 0.21)  # on again (the disable armed it)
    host.send(0.0, False, 0.22)  # off by command
    assert qube.amplifier_log == [
        (0.0, True, "enable"),
        (pytest.approx(0.061), False, "watchdog"),
        (0.21, True, "enable"),
        (0.22, False, "disable"),
    ]
    assert [volts for _, _, volts in qube.command_log] == [3.0, 3.0, 0.0, 2.0, 0.0]


# --- command checks ----------------------------------------------------------------------------


def test_repeated_and_older_commands_are_rejected_counted_and_never_applied() -> None:
    qube = VirtualQube()
    assert qube.receive(*protocol.encode(Command(2.0, True, 10)), 0.0)
    qube.advance(0.005)
    assert qube.applied_voltage_v == 2.0
    assert not qube.receive(*protocol.encode(Command(6.0, True, 10)), 0.005)  # repeated counter
    assert not qube.receive(*protocol.encode(Command(7.0, True, 9)), 0.006)  # older counter
    assert not qube.receive(*protocol.encode(Command(8.0, True, 200)), 0.007)  # older, across the wrap
    qube.advance(0.02)
    assert qube.applied_voltage_v == 2.0
    assert qube.counters.commands_rejected == 3
    assert qube.counters.commands_valid == 1
    assert qube.last_command_counter == 10


def test_rejected_commands_do_not_feed_the_watchdog() -> None:
    qube = VirtualQube()
    arbitration_id, data = protocol.encode(Command(2.0, True, 1))
    qube.receive(arbitration_id, data, 0.0)
    for k in range(1, 20):  # the same frame replayed every 10 ms
        qube.advance(k * 0.01)
        assert not qube.receive(arbitration_id, data, k * 0.01)
    assert qube.watchdog_tripped and qube.applied_voltage_v == 0.0


@pytest.mark.parametrize("bit", [0, 7, 13, 16, 25, 39])
def test_a_corrupted_command_is_rejected(bit: int) -> None:
    qube = VirtualQube()
    arbitration_id, data = protocol.encode(Command(5.0, True, 1))
    corrupted = bytearray(data)
    corrupted[bit // 8] ^= 1 << (bit % 8)
    assert not qube.receive(arbitration_id, bytes(corrupted), 0.0)
    qube.advance(0.01)
    assert qube.counters.commands_rejected == 1
    assert not qube.amplifier_on and qube.applied_voltage_v == 0.0


def test_frames_that_are_not_commands_are_rejected() -> None:
    qube = VirtualQube()
    assert not qube.receive(*protocol.encode(EncoderState(0, 0, 1)), 0.0)
    assert not qube.receive(protocol.COMMAND_ID, b"\x00\x00", 0.0)  # wrong length
    assert qube.counters.commands_rejected == 2


@pytest.mark.parametrize("volts, applied", [(9.0, 6.0), (-9.0, -6.0), (5.5, 5.5)])
def test_voltage_is_clamped_to_the_device_limit(volts: float, applied: float) -> None:
    qube = VirtualQube({"voltage_limit_v": 6.0})
    qube.receive(*protocol.encode(Command(volts, True, 1)), 0.0)
    qube.advance(0.002)
    assert qube.applied_voltage_v == applied


# --- state frames ------------------------------------------------------------------------------


def test_state_frames_carry_floor_counts_of_the_model_state() -> None:
    qube = VirtualQube({"initial_state": (-0.2, math.pi + 0.4, 1.5, -3.0)})
    host = Host(qube)
    checked = 0
    for n in range(1, 301):
        if n % 10 == 1:
            host.send(2.5, True, (n - 1) * DT)
        messages = decoded(qube.advance(n * DT))
        encoders = of_type(messages, EncoderState)
        statuses = of_type(messages, StatusState)
        assert len(encoders) == len(statuses) == 1
        (enc,), (status,) = encoders, statuses
        theta, alpha = qube.state[0], qube.state[1]
        assert enc.arm_counts == math.floor(theta * protocol.COUNTS_PER_REV / (2 * math.pi))
        assert enc.pendulum_counts == math.floor((alpha - math.pi) * protocol.COUNTS_PER_REV / (2 * math.pi))
        assert status.sequence == enc.sequence == n % 256
        assert status.timestamp_us == round(n * DT * 1e6)
        assert status.amplifier_on and not status.watchdog_tripped
        assert status.last_command_counter == host.counter
        checked += 1
    assert checked == 300


def test_hanging_pendulum_at_rest_reads_zero_counts() -> None:
    qube = VirtualQube()
    encoders = of_type(decoded(qube.advance(0.5)), EncoderState)
    assert len(encoders) == 500
    assert {(e.arm_counts, e.pendulum_counts) for e in encoders} == {(0, 0)}


def test_state_rate_below_physics_rate_sends_fewer_samples() -> None:
    qube = VirtualQube({"state_rate_hz": 100.0})
    messages = decoded(qube.advance(1.0))
    stamps = [s.timestamp_us for s in of_type(messages, StatusState)]
    assert stamps == [10_000 * k for k in range(1, 101)]


# --- heartbeat ---------------------------------------------------------------------------------


def test_heartbeat_every_period_carries_overruns_and_rejected_commands() -> None:
    qube = VirtualQube()
    period_ms = qube.config.heartbeat_period_s * 1e3
    heartbeats = of_type(decoded(qube.advance(0.5)), Heartbeat)
    uptimes = [h.uptime_ms for h in heartbeats]
    assert len(heartbeats) >= 5
    assert all(abs((b - a) - period_ms) <= 1 for a, b in zip(uptimes, uptimes[1:]))
    assert [h.counter for h in heartbeats] == list(range(1, len(heartbeats) + 1))
    assert all(h.overruns == 0 and h.rx_rejected == 0 for h in heartbeats)

    bad = bytearray(protocol.encode(Command(1.0, True, 1))[1])
    bad[0] ^= 1
    for _ in range(3):
        qube.receive(protocol.COMMAND_ID, bytes(bad), 0.5)
    qube.counters.overruns = 2  # the real-time runner sets this
    (beat,) = of_type(decoded(qube.advance(0.6)), Heartbeat)
    assert (beat.overruns, beat.rx_rejected) == (2, 3)

    qube.counters.overruns = 1000
    for _ in range(300):
        qube.receive(protocol.COMMAND_ID, bytes(bad), 0.6)
    (beat,) = of_type(decoded(qube.advance(0.7)), Heartbeat)
    assert (beat.overruns, beat.rx_rejected) == (255, 255)  # saturating


# --- real-style profile ------------------------------------------------------------------------


def test_real_style_uses_the_courseware_profile_and_its_mismatches() -> None:
    cfg = real_style()
    assert cfg.real_style.enabled
    assert VirtualQube(cfg).params == COURSEWARE
    assert VirtualQube().params != COURSEWARE
    assert real_style(seed=3).seed == 3 and real_style(seed=3).real_style.enabled


def test_real_style_dead_zone() -> None:
    qube = VirtualQube(real_style(real_style={"encoder_noise_counts": 0.0}))
    host = Host(qube)
    host.send(0.2, True, 0.0)
    qube.advance(0.04)
    assert qube.amplifier_on and qube.applied_voltage_v == 0.0
    assert abs(qube.state[2]) < 1e-9
    host.send(2.0, True, 0.04)
    qube.advance(0.07)
    assert qube.applied_voltage_v == pytest.approx(1.7)
    host.send(-2.0, True, 0.07)
    qube.advance(0.1)
    assert qube.applied_voltage_v == pytest.approx(-1.7)


def test_real_style_transport_delay_takes_effect_20_ms_later_not_before() -> None:
    qube = VirtualQube(real_style(real_style={"dead_zone_v": 0.0}))
    delay_s = qube.config.real_style.transport_delay_s
    assert delay_s == pytest.approx(0.02)
    Host(qube).send(2.0, True, 0.0)
    for n in range(1, 41):
        qube.advance(n * DT)
        if n * DT <= delay_s + 1e-9:
            assert qube.applied_voltage_v == 0.0, n
        else:
            assert qube.applied_voltage_v == 2.0, n


def test_real_style_encoder_noise_on_a_resting_plant() -> None:
    qube = VirtualQube(real_style())
    encoders = of_type(decoded(qube.advance(0.3)), EncoderState)
    arm = [e.arm_counts for e in encoders]
    pendulum = [e.pendulum_counts for e in encoders]
    assert abs(qube.state[0]) < 1e-9  # the plant rests (amplifier off)
    assert len(set(arm)) > 1 and len(set(pendulum)) > 1
    assert max(map(abs, arm)) <= 3 and max(map(abs, pendulum)) <= 3


def test_real_style_noise_is_reproducible_from_the_seed() -> None:
    def counts(seed: int) -> list[int]:
        return [e.arm_counts for e in of_type(decoded(VirtualQube(real_style(seed=seed)).advance(0.1)), EncoderState)]

    assert counts(1) == counts(1)
    assert counts(1) != counts(2)


def test_real_style_coulomb_friction_slows_the_arm() -> None:
    with_friction = VirtualQube(real_style())
    without = VirtualQube(real_style(real_style={"coulomb_friction_nm": 0.0}))
    for qube in (with_friction, without):
        run_commanded(qube, 1.0, 0.5)
    assert 0.0 < with_friction.state[2] < 0.8 * without.state[2]
    assert with_friction.state[0] < without.state[0]


# --- DC-motor plant ----------------------------------------------------------------------------


def motor_speed_from_encoder(messages: list[protocol.Message], t0_s: float, t1_s: float) -> float:
    counts = {}
    for enc, status in zip(of_type(messages, EncoderState), of_type(messages, StatusState)):
        assert enc.sequence == status.sequence
        counts[status.timestamp_us] = enc.arm_counts
    c0, c1 = counts[round(t0_s * 1e6)], counts[round(t1_s * 1e6)]
    return (c1 - c0) * RAD_PER_COUNT / (t1_s - t0_s)


def test_motor_plant_at_12_v_settles_at_the_tutorial_speed() -> None:
    qube = VirtualQube({"plant": "motor", "state_rate_hz": 100.0})
    messages = run_commanded(qube, 12.0, 5.0)
    speed = motor_speed_from_encoder(messages, 4.0, 5.0)
    assert speed == pytest.approx(1.199, rel=5e-3)
    assert qube.state[2] == pytest.approx(1.199, rel=1e-3)
    statuses = of_type(messages, StatusState)
    assert not any(s.stall or s.watchdog_tripped for s in statuses)
    assert all(e.pendulum_counts == 0 for e in of_type(messages, EncoderState))
    # The steady-state current b·ω/K ≈ 12 A exceeds the wire's ±2.047 A: the report saturates.
    assert statuses[-1].current_a == pytest.approx(2.047)


def test_motor_plant_reports_the_steady_state_current() -> None:
    motor = DCMotorParameters()
    volts = 2.0
    speed_ss = (
        motor.motor_constant
        * volts
        / (motor.viscous_friction_nms * motor.armature_resistance_ohm + motor.motor_constant**2)
    )
    current_ss = motor.viscous_friction_nms * speed_ss / motor.motor_constant  # ≈ 2.0 A, inside the wire range
    qube = VirtualQube({"plant": "motor", "state_rate_hz": 100.0})
    messages = run_commanded(qube, volts, 5.0)
    assert of_type(messages, StatusState)[-1].current_a == pytest.approx(current_ss, abs=2e-3)
    assert qube.state[2] == pytest.approx(speed_ss, rel=1e-3)


# --- configuration -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "overrides, names",
    [
        ({"state_rate_hz": 300.0}, "VirtualQubeConfig.state_rate_hz"),
        ({"state_rate_hz": 2000.0}, "VirtualQubeConfig.state_rate_hz"),
        ({"faults": {"drop_probability": 1.5}}, "FaultConfig.drop_probability"),
        ({"faults": {"corrupt_probability": -0.1}}, "FaultConfig.corrupt_probability"),
        ({"faults": {"delay_s": -0.1}}, "FaultConfig.delay_s"),
        ({"faults": {"delay_after_s": -1.0}}, "FaultConfig.delay_after_s"),
        ({"faults": {"stuck_encoder_after_s": -1.0}}, "FaultConfig.stuck_encoder_after_s"),
        ({"faults": {"bus_off_after_s": float("nan")}}, "FaultConfig.bus_off_after_s"),
        ({"watchdog_timeout_s": -0.05}, "VirtualQubeConfig.watchdog_timeout_s"),
        ({"heartbeat_period_s": 0.0}, "VirtualQubeConfig.heartbeat_period_s"),
        ({"stall_time_s": -1.0}, "VirtualQubeConfig.stall_time_s"),
        ({"voltage_limit_v": 13.0}, "VirtualQubeConfig.voltage_limit_v"),
        ({"real_style": {"transport_delay_s": -0.02}}, "RealStyleConfig.transport_delay_s"),
        ({"real_style": {"dead_zone_v": -0.3}}, "RealStyleConfig.dead_zone_v"),
        ({"plant": "turbine"}, "VirtualQubeConfig.plant"),
        ({"initial_state": (0.0, math.pi)}, "VirtualQubeConfig.initial_state"),
        ({"watchdog": 0.05}, "watchdog"),
        ({"profile": "lab"}, "VirtualQubeConfig.profile"),
        ({"real_style": {"profile": "lab"}}, "RealStyleConfig.profile"),
    ],
)
def test_bad_configuration_raises_config_error_naming_the_field(overrides: dict, names: str) -> None:
    with pytest.raises(ConfigError, match=names.replace(".", r"\.")):
        VirtualQube(overrides)


@pytest.mark.parametrize("overrides", [{"profile": "lab"}, {"real_style": {"profile": "lab"}}])
def test_unknown_profile_is_a_config_error_listing_the_known_ones(overrides: dict) -> None:
    with pytest.raises(ConfigError, match="courseware"):
        VirtualQube(overrides)


def test_config_accepts_a_dataclass_or_a_mapping() -> None:
    cfg = VirtualQubeConfig(plant="motor", state_rate_hz=500.0)
    assert VirtualQube(cfg).config is cfg
    assert VirtualQube({"plant": "motor", "state_rate_hz": 500.0}).config == cfg


class _StallingLink:
    """A FrameLink that holds the runner up ``stall_s`` once, at its ``stall_at``-th wait."""

    def __init__(self, stall_at: int, stall_s: float):
        self.waits, self.stall_at, self.stall_s = 0, stall_at, stall_s
        self.writes: list[list[tuple[int, bytes]]] = []

    def send(self, arbitration_id: int, data: bytes) -> bool:
        return bool(self.send_all([(arbitration_id, data)]))

    def send_all(self, frames: list[tuple[int, bytes]]) -> int:
        self.writes.append(list(frames))
        return len(frames)

    def recv(self, timeout: float):
        import time

        self.waits += 1
        time.sleep(self.stall_s if self.waits == self.stall_at else max(timeout, 0.0))
        return None

    def close(self) -> None:
        pass


def test_runner_records_each_overrun_tick_and_sends_the_samples_due_in_it_together() -> None:
    """A stall of the board's loop is logged (due time, lateness) so a benchmark can tell the
    board's lost periods from the host's; the samples due during it go out in one write."""
    from rl_hil_sim_bridge.runner import RealTimeRunner, RunStats

    qube = VirtualQube(VirtualQubeConfig(physics_rate_hz=1000.0, state_rate_hz=500.0))
    link = _StallingLink(stall_at=20, stall_s=0.0075)
    stats = RealTimeRunner(qube, link).run(duration_s=0.06)
    assert stats.overruns >= 5 and stats.overrun_ticks, stats.summary()  # 7.5 ms held, 1 ms steps
    due_s, late_s = max(stats.overrun_ticks, key=lambda tick: tick[1])
    assert late_s >= 0.005 and 0.0 < due_s < 0.06
    encoders_per_write = [len(of_type(decoded(frames), EncoderState)) for frames in link.writes]
    assert max(encoders_per_write) >= 2  # the samples due in the stall left together
    capped = RunStats()
    for k in range(RunStats.MAX_OVERRUN_TICKS + 5):
        capped.note_overrun(k * 1e-3, 2e-3, 2)
    assert len(capped.overrun_ticks) == RunStats.MAX_OVERRUN_TICKS  # the record is capped,
    assert capped.overruns == 2 * (RunStats.MAX_OVERRUN_TICKS + 5)  # the count is not


class _HostLink(_StallingLink):
    """A host on the link that sends 3 V every 10 ms until ``dead_after_s`` (then it is dead), while
    the runner is held up ``stall_s`` at its ``stall_at``-th wait: the commands of that time wait
    in the link, as they wait in the pty, and are read when the board runs again."""

    def __init__(self, stall_at: int, stall_s: float, dead_after_s: float = math.inf):
        super().__init__(stall_at, stall_s)
        self.dead_after_s, self.sent = dead_after_s, 0
        self.start_s: float | None = None

    def recv(self, timeout: float):
        import time

        if self.start_s is None:
            self.start_s = time.monotonic()
        self.waits += 1
        if self.waits == self.stall_at:
            time.sleep(self.stall_s)
        due_s = self.start_s + self.sent * 0.01
        if due_s - self.start_s > self.dead_after_s:
            time.sleep(max(timeout, 0.0))
            return None
        wait_s = due_s - time.monotonic()
        if wait_s > timeout:
            time.sleep(max(timeout, 0.0))
            return None
        time.sleep(max(wait_s, 0.0))
        self.sent += 1
        return protocol.encode(Command(3.0, True, self.sent & 0xFF))


def test_runner_tells_the_watchdog_of_its_own_stall_and_the_waiting_commands_feed_it() -> None:
    """Held up 80 ms (past the 50 ms watchdog) while the host kept sending: no trip."""
    from rl_hil_sim_bridge.runner import RealTimeRunner, board_stalls

    qube = VirtualQube()
    runner = RealTimeRunner(qube, _HostLink(stall_at=100, stall_s=0.08))
    stats = runner.run(duration_s=0.3)
    assert qube.counters.watchdog_trips == 0 and qube.amplifier_on, board_stalls(stats, qube)
    stalls = board_stalls(stats, qube)
    # Measured from the tick's due time, which the 80 ms sleep began up to a period before.
    assert stalls["longest_stall_ms"] >= 79.0 and stalls["late_ticks"] >= 1
    assert stalls["watchdog_checks_excused"] >= 1
    assert stalls["late_p50_ms"] <= stalls["late_p99_ms"] <= stalls["longest_stall_ms"] + 1e-3
    assert 0.0 < stalls["late_fraction"] <= 1.0 and stalls["stalled_s"] >= 0.079


def test_runner_cuts_a_dead_host_off_after_the_timeout_of_running_time() -> None:
    from rl_hil_sim_bridge.runner import RealTimeRunner

    qube = VirtualQube()
    qube.log_commands = True
    runner = RealTimeRunner(qube, _HostLink(stall_at=10**9, stall_s=0.0, dead_after_s=0.1))
    stats = runner.run(duration_s=0.3)
    last_command_s = qube.command_log[-1][1]
    trips = [t for t, on, cause in qube.amplifier_log if cause == "watchdog"]
    assert len(trips) == 1 and not qube.amplifier_on
    # However loaded the machine: 50 ms (+ one 1 ms period) of the time the board was running.
    running_s = trips[0] - last_command_s - stats.own_stall_s(last_command_s, trips[0])
    assert 0.05 < running_s <= 0.05 + DT + 1e-9, (trips[0] - last_command_s, stats.overrun_ticks)

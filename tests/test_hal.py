"""The HAL on the simulated clock and on python-can's virtual bus: lifecycle, voltage checks, what
``read`` returns, fault injection (each fault reported, never a stale or wrong sample), the device
watchdog seen through the HAL, and the host side of the wire protocol."""

from __future__ import annotations

import math
import uuid
from collections.abc import Iterator
from typing import Any

import can
import pytest

from rl_hil.board.virtual_qube import VirtualQube
from rl_hil.config.checks import ConfigError
from rl_hil.hal import device as device_module
from rl_hil.hal.can_backend import CanDevice
from rl_hil.hal.device import BACKENDS, CanConfig, DeviceConfig, create_device, register_backend
from rl_hil.hal.errors import DeviceFaultError, DeviceTimeoutError, HalError, NotOpenError, ProtocolError
from rl_hil.hal.host_protocol import LinkCounters, SampleAssembler
from rl_hil.hal.sample import DeviceSample
from rl_hil.hal.sim_backend import SimDevice
from rl_hil.wire import protocol
from rl_hil.wire.protocol import Command, EncoderState, Heartbeat, StatusState

RAD_PER_COUNT = 2.0 * math.pi / protocol.COUNTS_PER_REV
SWINGING = (0.0, math.pi + 0.6, 2.0, 0.0)
"""Arm turning at 2 rad/s, pendulum released 0.6 rad from hanging: counts change every sample."""


def sim(sim_options: dict[str, Any] | None = None, **config: Any) -> SimDevice:
    dev = create_device({"backend": "sim", "sim": sim_options or {}, **config})
    assert isinstance(dev, SimDevice)
    return dev


def reads(dev: SimDevice, count: int) -> Iterator[DeviceSample | HalError]:
    """``count`` reads; each yields the sample or the HAL error it raised."""
    for _ in range(count):
        try:
            yield dev.read()
        except HalError as error:
            yield error


def reference_samples(initial_state: tuple[float, ...], until_s: float) -> dict[int, tuple[int, int, float]]:
    """(arm counts, pendulum counts, current) by device time [µs] of an unfaulted, uncommanded board."""
    board = VirtualQube({"initial_state": initial_state})
    messages = [protocol.decode(i, d) for i, d in board.advance(until_s)]
    encoders = [m for m in messages if isinstance(m, EncoderState)]
    statuses = [m for m in messages if isinstance(m, StatusState)]
    return {s.timestamp_us: (e.arm_counts, e.pendulum_counts, s.current_a) for e, s in zip(encoders, statuses)}


def assert_matches_reference(sample: DeviceSample, reference: dict[int, tuple[int, int, float]]) -> None:
    arm, pendulum, current = reference[round(sample.device_time_s * 1e6)]
    assert (sample.arm_counts, sample.pendulum_counts) == (arm, pendulum)
    assert sample.motor_current_a == current
    assert sample.arm_angle_rad == pytest.approx(arm * RAD_PER_COUNT)
    assert sample.pendulum_angle_rad == pytest.approx(math.pi + pendulum * RAD_PER_COUNT)


# --- lifecycle ---------------------------------------------------------------------------------


def test_methods_need_an_open_device() -> None:
    dev = sim()
    for call in (dev.read, dev.enable, dev.disable, lambda: dev.write_voltage(1.0)):
        with pytest.raises(NotOpenError):
            call()
    assert not dev.is_open


def test_open_twice_is_fine_and_close_is_idempotent() -> None:
    dev = sim()
    assert dev.open() is dev
    board = dev.device
    dev.read()
    assert dev.open() is dev and dev.device is board  # not reopened
    dev.close()
    dev.close()
    assert not dev.is_open
    with pytest.raises(NotOpenError):
        dev.read()


def assert_board_safe(dev: SimDevice) -> None:
    board = dev.device
    assert board is not None
    board.advance(dev.clock_s + 0.001)  # one physics step with whatever the board latched last
    assert not board.amplifier_on
    assert board.applied_voltage_v == 0.0


def test_close_leaves_the_board_at_0_v_with_the_amplifier_off() -> None:
    dev = sim()
    dev.open()
    dev.enable()
    dev.write_voltage(5.0)
    dev.read()
    assert dev.device.applied_voltage_v == 5.0
    dev.write_voltage(5.0)
    dev.close()
    assert_board_safe(dev)


def test_with_block_left_by_an_exception_leaves_the_board_safe() -> None:
    dev = sim()
    with pytest.raises(RuntimeError, match="policy crashed"), dev:
        dev.enable()
        dev.write_voltage(-4.0)
        dev.read()
        assert dev.device.applied_voltage_v == -4.0
        dev.write_voltage(-4.0)
        raise RuntimeError("policy crashed")
    assert not dev.is_open
    assert_board_safe(dev)


# --- voltage and configuration -----------------------------------------------------------------


@pytest.mark.parametrize("volts, sent", [(9.0, 5.0), (-9.0, -5.0), (2.5, 2.5), (5.0, 5.0)])
def test_write_voltage_clamps_to_the_configured_limit(volts: float, sent: float) -> None:
    with sim(voltage_limit_v=5.0) as dev:
        dev.device.log_commands = True
        dev.enable()
        assert dev.write_voltage(volts) == sent
        assert dev.device.command_log[-1][2] == sent


@pytest.mark.parametrize("volts", [math.nan, math.inf, -math.inf])
def test_non_finite_voltage_raises_and_sends_nothing(volts: float) -> None:
    with sim() as dev:
        dev.device.log_commands = True
        dev.enable()
        sent, logged = dev.counters.commands_sent, len(dev.device.command_log)
        with pytest.raises(ValueError, match="finite"):
            dev.write_voltage(volts)
        assert dev.counters.commands_sent == sent
        assert len(dev.device.command_log) == logged


def test_device_config_rejects_a_voltage_limit_above_12_v() -> None:
    with pytest.raises(ConfigError, match="voltage_limit_v"):
        DeviceConfig(voltage_limit_v=12.5)
    with pytest.raises(ConfigError, match="voltage_limit_v"):
        create_device({"voltage_limit_v": 24})


def test_device_config_rejects_an_unknown_backend_naming_the_known_ones() -> None:
    with pytest.raises(ConfigError, match=r"DeviceConfig\.backend") as info:
        DeviceConfig(backend="quarc")
    assert "'sim'" in str(info.value) and "'can'" in str(info.value)


def test_can_config_refuses_the_ip_multicast_interface() -> None:
    # Named through python-can's registry so this file never spells the interface out.
    off_host = next(name for name, (module, _) in can.interfaces.BACKENDS.items() if "udp" in module)
    with pytest.raises(ConfigError, match="off this host"):
        CanConfig(interface=off_host)
    with pytest.raises(ConfigError, match="off this host"):
        create_device({"backend": "can", "can": {"interface": off_host}})
    assert CanConfig(interface="virtual").interface == "virtual"


def test_create_device_accepts_a_mapping() -> None:
    dev = create_device({"backend": "sim", "voltage_limit_v": 3.0, "sim": {"step_s": 0.002}})
    assert isinstance(dev, SimDevice)
    assert dev.config.voltage_limit_v == 3.0 and dev.step_s == 0.002
    assert isinstance(create_device({"backend": "can", "can": {"channel": "x"}}), CanDevice)
    with pytest.raises(ConfigError, match="voltage_limt_v"):
        create_device({"voltage_limt_v": 3.0})


def test_register_backend_adds_a_name(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(device_module, "BACKENDS", dict(BACKENDS))
    register_backend("sim_again", "rl_hil.hal.sim_backend:SimDevice")
    assert "sim_again" in device_module.BACKENDS
    assert isinstance(create_device({"backend": "sim_again"}), SimDevice)


# --- what read returns -------------------------------------------------------------------------


def test_read_returns_fresh_samples_in_rad_with_the_pendulum_hanging_at_pi() -> None:
    with sim() as dev:
        samples = [dev.read() for _ in range(20)]
    first = samples[0]
    assert first.arm_angle_rad == pytest.approx(0.0, abs=RAD_PER_COUNT)
    assert first.pendulum_angle_rad == pytest.approx(math.pi, abs=RAD_PER_COUNT)
    assert first.state == (
        first.arm_angle_rad,
        first.pendulum_angle_rad,
        first.arm_velocity_rad_s,
        first.pendulum_velocity_rad_s,
    )
    sequences = [s.sequence for s in samples]
    times = [s.device_time_s for s in samples]
    assert all(b > a for a, b in zip(sequences, sequences[1:]))
    assert all(b > a for a, b in zip(times, times[1:]))
    assert times[-1] == pytest.approx(20 * 0.01)
    assert all(s.age_s == pytest.approx(0.0, abs=1e-9) for s in samples)
    assert not any(s.flags.faults() for s in samples)


def test_velocity_estimate_matches_the_true_rates_within_quantization() -> None:
    window_s = 0.01
    with sim({"initial_state": (0.0, math.pi + 0.5, 0.0, 0.0)}, velocity_window_s=window_s) as dev:
        errors, true_rates = [], []
        for _ in range(100):
            sample = dev.read()
            theta_dot, alpha_dot = dev.device.state[2], dev.device.state[3]
            errors.append((sample.arm_velocity_rad_s - theta_dot, sample.pendulum_velocity_rad_s - alpha_dot))
            true_rates.append((theta_dot, alpha_dot))
    # A windowed difference is off by < 1 count per window, plus the half-window lag times the
    # largest acceleration (the estimate is centred W/2 back; the window may be one sample longer).
    for axis in (0, 1):
        rates = [r[axis] for r in true_rates]
        max_accel = max(abs(b - a) for a, b in zip(rates, rates[1:])) / dev.step_s
        bound = RAD_PER_COUNT / window_s + max_accel * 0.011 / 2
        assert max(abs(e[axis]) for e in errors[1:]) <= bound
    assert max(abs(r[1]) for r in true_rates) > 5.0  # the pendulum did swing
    rms = math.sqrt(sum(e[1] ** 2 for e in errors[1:]) / len(errors[1:]))
    assert rms < RAD_PER_COUNT / window_s


# --- sample age --------------------------------------------------------------------------------


def test_delayed_frames_are_refused_as_late() -> None:
    faults = {"delay_s": 0.2, "delay_after_s": 1.0}
    with sim({"faults": faults}) as dev:
        before = list(reads(dev, 100))  # up to 1.0 s: frames queued before delay_after_s are on time
        after = list(reads(dev, 50))  # 1.01 s .. 1.5 s
    assert all(isinstance(r, DeviceSample) for r in before)
    assert all(isinstance(r, DeviceTimeoutError) for r in after)
    late = [r for r in after if "late" in str(r)]
    assert len(late) >= 25  # from 1.2 s on, frames arrive but 200 ms old
    assert dev.counters.late == len(late)


# --- fault injection ---------------------------------------------------------------------------


def test_all_frames_dropped_is_a_timeout() -> None:
    with sim({"faults": {"drop_probability": 1.0}}) as dev:
        with pytest.raises(DeviceTimeoutError):
            dev.read()
        assert dev.counters.timeouts == 1


def test_dropped_frames_never_produce_a_mixed_or_wrong_sample() -> None:
    reference = reference_samples(SWINGING, 2.1)
    with sim({"initial_state": SWINGING, "faults": {"drop_probability": 0.3}}) as dev:
        results = list(reads(dev, 200))
    samples = [r for r in results if isinstance(r, DeviceSample)]
    assert len(samples) > 150
    assert all(isinstance(r, DeviceTimeoutError) for r in results if not isinstance(r, DeviceSample))
    first = samples[0]
    for sample in samples:
        assert_matches_reference(sample, reference)
        # Both halves belong to the same sample: its number and its clock agree.
        assert sample.sequence - first.sequence == round((sample.device_time_s - first.device_time_s) * 1e3)
    assert dev.counters.lost > 0 and dev.counters.unpaired > 0


def test_all_frames_corrupted_is_a_protocol_error() -> None:
    with sim({"faults": {"corrupt_probability": 1.0}}) as dev:
        with pytest.raises(ProtocolError, match="rejected"):
            dev.read()
        assert dev.counters.rejected > 0


def test_corrupted_frames_are_rejected_and_every_returned_sample_is_right() -> None:
    reference = reference_samples(SWINGING, 2.1)
    with sim({"initial_state": SWINGING, "faults": {"corrupt_probability": 0.2}}) as dev:
        results = list(reads(dev, 200))
    samples = [r for r in results if isinstance(r, DeviceSample)]
    assert len(samples) > 150
    for sample in samples:
        assert_matches_reference(sample, reference)
    assert dev.counters.rejected > 0
    assert dev.device.counters.frames_corrupted == dev.counters.rejected


def run_stuck_encoder(raise_on_fault: bool) -> tuple[SimDevice, list[DeviceSample | HalError]]:
    dev = sim({"faults": {"stuck_encoder_after_s": 0.3}}, raise_on_fault=raise_on_fault)
    results: list[DeviceSample | HalError] = []
    with dev:
        dev.enable()
        for _ in range(150):  # 1.5 s
            dev.write_voltage(6.0)
            results.extend(reads(dev, 1))
    return dev, results


def test_stuck_encoder_under_voltage_is_reported_as_a_stall() -> None:
    dev, results = run_stuck_encoder(raise_on_fault=True)
    cfg = dev.device.config
    errors = [(k, r) for k, r in enumerate(results) if isinstance(r, HalError)]
    assert errors
    k, error = errors[0]
    assert isinstance(error, DeviceFaultError) and "stall" in error.flags
    assert error.sample.flags.stall  # type: ignore[attr-defined]
    stall_time_s = (k + 1) * dev.step_s
    assert 0.3 + cfg.stall_time_s - 0.01 <= stall_time_s <= 0.3 + cfg.stall_time_s + 0.05
    assert all(isinstance(r, DeviceSample) and not r.flags.faults() for r in results[:k])
    assert not dev.device.amplifier_on and dev.device.counters.stalls == 1


def test_stall_without_raise_on_fault_is_in_the_sample_flags() -> None:
    dev, results = run_stuck_encoder(raise_on_fault=False)
    assert all(isinstance(r, DeviceSample) for r in results)
    stalled = [r for r in results if r.flags.stall]  # type: ignore[union-attr]
    assert stalled and not stalled[-1].flags.amplifier_on  # type: ignore[union-attr]
    assert stalled[0].device_time_s <= 0.3 + dev.device.config.stall_time_s + 0.05  # type: ignore[union-attr]


def test_bus_off_times_out_and_the_board_watchdog_takes_the_motor_to_0_v() -> None:
    bus_off_s = 0.5
    with sim({"faults": {"bus_off_after_s": bus_off_s}}) as dev:
        board = dev.device
        dev.enable()
        last_ok_s = 0.0
        with pytest.raises(DeviceTimeoutError):
            for _ in range(100):
                dev.write_voltage(2.0)  # from bus-off on the board no longer hears it
                dev.read()
                last_ok_s = dev.clock_s
                assert board.applied_voltage_v == 2.0
        assert bus_off_s - 0.01 - 1e-9 <= last_ok_s < bus_off_s <= dev.clock_s + 1e-9
        board.advance(bus_off_s + board.config.watchdog_timeout_s + 1.0 / board.config.physics_rate_hz + 1e-9)
        assert board.watchdog_tripped and not board.amplifier_on
        assert board.applied_voltage_v == 0.0
        with pytest.raises(DeviceTimeoutError):
            dev.read()


# --- the board's watchdog through the HAL ------------------------------------------------------


def test_watchdog_trip_is_reported_and_only_enable_recovers() -> None:
    with sim(raise_on_fault=False) as dev:
        board = dev.device
        dev.enable()
        for _ in range(50):
            dev.write_voltage(5.0)
            sample = dev.read()
            assert sample.flags.amplifier_on
        tripped = None
        for _ in range(20):  # the host stops writing
            sample = dev.read()
            if sample.flags.watchdog_tripped:
                tripped = sample
                break
        assert tripped is not None and not tripped.flags.amplifier_on
        assert "watchdog_tripped" in tripped.flags.faults()
        assert not board.amplifier_on and board.applied_voltage_v == 0.0

        assert dev.amplifier_enabled  # the host still thinks it is enabled: writing is not enough
        for _ in range(5):
            dev.write_voltage(5.0)
            sample = dev.read()
            assert not sample.flags.amplifier_on and board.applied_voltage_v == 0.0

        dev.enable()
        dev.write_voltage(5.0)
        sample = dev.read()
        assert sample.flags.amplifier_on and not sample.flags.watchdog_tripped
        assert board.applied_voltage_v == 5.0


def test_watchdog_trip_raises_by_default() -> None:
    with sim() as dev:
        dev.enable()
        with pytest.raises(DeviceFaultError) as info:
            for _ in range(20):
                dev.read()
        assert info.value.flags == ("watchdog_tripped",)
        assert info.value.sample.flags.watchdog_tripped  # type: ignore[attr-defined]


# --- host protocol (SampleAssembler) -----------------------------------------------------------


def pair(sequence: int, timestamp_us: int, arm: int = 0, pendulum: int = 0) -> list[tuple[int, bytes]]:
    status = StatusState(timestamp_us, 0.0, True, False, False, False, 0, sequence & 0xFF)
    return [protocol.encode(EncoderState(arm, pendulum, sequence & 0xFF)), protocol.encode(status)]


def feed_pair(assembler: SampleAssembler, frames: list[tuple[int, bytes]], host_s: float = 0.0) -> DeviceSample | None:
    results = [assembler.feed(i, d, host_s) for i, d in frames]
    assert results[0] is None  # half a sample is never returned
    return results[1]


def test_duplicated_and_reordered_samples_are_stale_and_never_returned() -> None:
    assembler = SampleAssembler()
    c = assembler.counters
    first = feed_pair(assembler, pair(10, 10_000, arm=1))
    second = feed_pair(assembler, pair(11, 11_000, arm=2))
    assert first is not None and second is not None and second.arm_counts == 2
    assert feed_pair(assembler, pair(11, 11_000, arm=2)) is None  # duplicated
    assert feed_pair(assembler, pair(9, 9_000, arm=0)) is None  # reordered, older
    assert c.stale == 2 and c.samples == 2
    third = feed_pair(assembler, pair(12, 12_000, arm=3))
    assert third is not None and third.sequence == second.sequence + 1


def test_a_sequence_gap_counts_lost_samples() -> None:
    assembler = SampleAssembler()
    feed_pair(assembler, pair(1, 1_000))
    sample = feed_pair(assembler, pair(5, 5_000))
    assert sample is not None and sample.sequence == 5
    assert assembler.counters.lost == 3


def test_a_half_without_its_partner_is_unpaired() -> None:
    assembler = SampleAssembler()
    encoders_1, _ = pair(1, 1_000)
    assert assembler.feed(*encoders_1, 0.0) is None
    sample = feed_pair(assembler, pair(2, 2_000, arm=7))
    assert sample is not None and sample.arm_counts == 7
    assert assembler.counters.unpaired == 1


def test_an_orphaned_status_half_is_counted_unpaired() -> None:
    assembler = SampleAssembler()
    _, status_1 = pair(1, 1_000)  # the encoders frame of sample 1 was lost
    assert assembler.feed(*status_1, 0.0) is None
    sample = feed_pair(assembler, pair(2, 2_000, arm=7))
    assert sample is not None and sample.arm_counts == 7
    assert assembler.counters.unpaired == 1


@pytest.mark.parametrize("which", [0, 1])
def test_a_corrupted_frame_is_rejected(which: int) -> None:
    assembler = SampleAssembler()
    frames = pair(1, 1_000)
    arbitration_id, data = frames[which]
    frames[which] = (arbitration_id, bytes([data[0] ^ 0x04]) + data[1:])
    assert [assembler.feed(i, d, 0.0) for i, d in frames] == [None, None]
    assert assembler.counters.rejected == 1 and "checksum" in assembler.counters.last_error
    assert assembler.feed(0x7FF, b"\x00" * 8, 0.0) is None  # unknown id
    assert assembler.feed(*protocol.encode(Command(1.0, True, 1)), 0.0) is None  # a command from the bus
    assert assembler.counters.rejected == 3 and assembler.counters.samples == 0


def test_heartbeat_updates_the_device_counters() -> None:
    assembler = SampleAssembler()
    assert assembler.feed(*protocol.encode(Heartbeat(1234, 3, 7, 1)), 0.0) is None
    c = assembler.counters
    assert (c.heartbeats, c.device_overruns, c.device_rejected) == (1, 3, 7)
    assembler.feed(*protocol.encode(Heartbeat(1334, 4, 9, 2)), 0.1)
    assert (c.heartbeats, c.device_overruns, c.device_rejected) == (2, 4, 9)


def test_sequence_and_timestamp_unwrap_across_their_wraps() -> None:
    assembler = SampleAssembler()
    start_us = protocol.TIMESTAMP_WRAP_US - 300_000  # 0.3 s before the 16.78 s wrap
    samples = []
    for k in range(600):  # 600 samples at 1 kHz: the 8-bit sequence wraps twice, the clock once
        t_us = start_us + 1000 * k
        sample = feed_pair(assembler, pair(250 + k, t_us % protocol.TIMESTAMP_WRAP_US), host_s=t_us * 1e-6)
        assert sample is not None
        samples.append(sample)
    assert [s.sequence for s in samples] == list(range(250, 850))
    times = [s.device_time_s for s in samples]
    assert all(b - a == pytest.approx(1e-3) for a, b in zip(times, times[1:]))
    assert times[-1] == pytest.approx((start_us + 599_000) * 1e-6) and times[-1] > 16.78
    assert all(s.age_s == pytest.approx(0.0, abs=1e-9) for s in samples)
    assert assembler.counters.stale == assembler.counters.lost == 0


def test_sim_device_unwraps_past_the_device_clock_wrap() -> None:
    with sim({"state_rate_hz": 100.0}, velocity_window_s=0.02) as dev:
        samples = [dev.read() for _ in range(1700)]  # 17 s of device time
    assert [s.sequence for s in samples] == list(range(samples[0].sequence, samples[0].sequence + 1700))
    assert samples[-1].device_time_s == pytest.approx(17.0)
    assert all(b.device_time_s > a.device_time_s for a, b in zip(samples, samples[1:]))


# --- CanDevice over python-can's virtual bus ---------------------------------------------------


@pytest.fixture
def channel() -> str:
    return f"rl_hil_test_{uuid.uuid4().hex}"


@pytest.fixture
def peer(channel: str) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="virtual", channel=channel)
    yield bus
    bus.shutdown()


def can_device(channel: str, **config: Any) -> CanDevice:
    dev = create_device({"backend": "can", "can": {"interface": "virtual", "channel": channel}, **config})
    assert isinstance(dev, CanDevice)
    return dev


def received_commands(peer: can.BusABC) -> list[Command]:
    commands = []
    for _ in range(1000):
        message = peer.recv(timeout=0.0)
        if message is None:
            break
        decoded = protocol.decode(message.arbitration_id, bytes(message.data))
        assert isinstance(decoded, Command)
        commands.append(decoded)
    return commands


def send_frames(peer: can.BusABC, frames: list[tuple[int, bytes]]) -> None:
    for arbitration_id, data in frames:
        peer.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))


def test_can_device_sends_counted_commands_and_0_v_disabled_on_close(channel: str, peer: can.BusABC) -> None:
    with can_device(channel, voltage_limit_v=10.0, enable_timeout_s=0.05) as dev:
        # No board answers on this bus: enable sends the disable→enable edge, keeps the watchdog
        # fed while it waits, and gives up with a clear error, leaving the host disabled.
        with pytest.raises(DeviceFaultError, match="did not turn the amplifier on"):
            dev.enable()
        assert not dev.amplifier_enabled
        dev.write_voltage(1.5)
        dev.write_voltage(-11.0)
    received = received_commands(peer)
    commands = [(c.voltage_v, c.amplifier_enable) for c in received]
    enabling = commands.index((0.0, True))
    assert commands[:enabling] == [(0.0, False)]
    after = commands[enabling:]
    tries = after.index((0.0, False))
    assert tries >= 1 and set(after[:tries]) == {(0.0, True)}
    assert after[tries:] == [(0.0, False), (1.5, False), (-10.0, False), (0.0, False), (0.0, False)]
    counters = [c.counter for c in received]
    assert all((b - a) % 256 == 1 for a, b in zip(counters, counters[1:]))
    assert not dev.is_open and dev.bus is None


def test_can_device_reads_state_frames_from_the_bus(channel: str, peer: can.BusABC) -> None:
    with can_device(channel) as dev:
        send_frames(peer, pair(1, 1_000, arm=10, pendulum=-5))
        sample = dev.read(timeout=1.0)
        assert (sample.arm_counts, sample.pendulum_counts) == (10, -5)
        assert sample.pendulum_angle_rad == pytest.approx(math.pi - 5 * RAD_PER_COUNT)
        send_frames(peer, [protocol.encode(Heartbeat(100, 0, 2, 1))])
        for k in range(2, 6):
            send_frames(peer, pair(k, 1_000 * k, arm=10 + k))
        newest = dev.read(timeout=1.0)  # drains the queue, returns the newest
        assert newest.arm_counts == 15 and newest.sequence == 5
        assert dev.counters.samples == 5 and dev.counters.device_rejected == 2
        with pytest.raises(DeviceTimeoutError):
            dev.read(timeout=0.01)  # nothing new: never the old sample again


def test_can_device_counts_garbage_as_rejected(channel: str, peer: can.BusABC) -> None:
    with can_device(channel) as dev:
        send_frames(peer, [(protocol.STATE_ENCODERS_ID, bytes(8)), (protocol.STATE_STATUS_ID, b"\x01\x02")])
        with pytest.raises(ProtocolError):
            dev.read(timeout=0.05)
        assert dev.counters.rejected == 2
        peer.send(can.Message(arbitration_id=0x1FFFFFFF, data=bytes(8), is_extended_id=True))
        with pytest.raises(ProtocolError):
            dev.read(timeout=0.05)
        assert dev.counters.rejected == 3


def test_can_device_write_after_the_bus_is_gone_is_a_fault(channel: str) -> None:
    dev = can_device(channel)
    dev.open()
    assert dev.bus is not None
    dev.bus.shutdown()
    with pytest.raises(DeviceFaultError) as info:
        dev.write_voltage(1.0)
    assert "bus_off" in info.value.flags
    with pytest.raises(DeviceFaultError):
        dev.read(timeout=0.01)
    dev.close()  # still closes cleanly
    assert not dev.is_open


class RefusingBus:
    """A bus whose adapter has gone: every send and receive fails like a bus-off controller."""

    def __init__(self) -> None:
        self.shut_down = False

    def send(self, message: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("bus-off")

    def recv(self, timeout: float | None = None) -> can.Message | None:
        raise can.CanOperationError("bus-off")

    def shutdown(self) -> None:
        self.shut_down = True


def test_can_device_transmit_failure_is_a_fault_and_close_still_releases(channel: str) -> None:
    dev = can_device(channel)
    dev.open()
    real_bus = dev.bus
    refusing = RefusingBus()
    dev.bus = refusing  # type: ignore[assignment]
    with pytest.raises(DeviceFaultError, match="bus-off"):
        dev.write_voltage(2.0)
    with pytest.raises(DeviceFaultError):
        dev.enable()
    dev.close()
    assert refusing.shut_down and not dev.is_open
    real_bus.shutdown()


def test_can_device_open_failure_is_a_hal_error() -> None:
    dev = create_device({"backend": "can", "can": {"interface": "no_such_interface_xyz"}})
    with pytest.raises(HalError, match="cannot open CAN interface 'no_such_interface_xyz'"):
        dev.open()
    assert not dev.is_open


def test_link_counters_as_dict() -> None:
    counters = LinkCounters(rejected=2)
    assert counters.as_dict()["rejected"] == 2


def test_poll_takes_what_is_queued_without_waiting(channel: str, peer: can.BusABC) -> None:
    with can_device(channel) as dev:
        assert dev.poll() is None  # nothing queued: no wait, no timeout counted
        send_frames(peer, [protocol.encode(Heartbeat(100, 0, 0, 1))])
        assert dev.poll() is None  # a heartbeat completes no sample
        assert dev.counters.heartbeats == 1
        encoder, status = pair(1, 1_000, arm=7)
        send_frames(peer, [encoder])
        assert dev.poll() is None  # half a sample
        send_frames(peer, [status])
        sample = dev.poll()
        assert sample is not None and sample.arm_counts == 7
        assert dev.poll() is None  # never the same sample twice
        assert dev.counters.timeouts == 0


def test_poll_applies_reads_checks(channel: str, peer: can.BusABC) -> None:
    with can_device(channel) as dev:
        status = StatusState(1_000, 0.0, True, False, True, False, 0, 1)  # watchdog tripped
        send_frames(peer, [protocol.encode(EncoderState(0, 0, 1)), protocol.encode(status)])
        with pytest.raises(DeviceFaultError) as info:
            dev.poll()
        assert info.value.flags == ("watchdog_tripped",)


def test_poll_on_the_sim_backend_has_nothing_queued() -> None:
    with sim() as dev:
        assert dev.poll() is None
        assert dev.read() is not None

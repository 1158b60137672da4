"""Failure modes found in review: each one reported or survived, never a stale or wrong sample."""

from __future__ import annotations

import math

import pytest

from rl_hil.board.virtual_qube import VirtualQube, real_style
from rl_hil.hal.device import create_device
from rl_hil.hal.errors import DeviceFaultError, DeviceTimeoutError
from rl_hil.hal.host_protocol import CommandSequencer, SampleAssembler
from rl_hil.wire import protocol
from rl_hil.wire.protocol import EncoderState, StatusState


def frames(sequence: int, timestamp_us: int, arm: int = 0) -> list[tuple[int, bytes]]:
    status = StatusState(timestamp_us % protocol.TIMESTAMP_WRAP_US, 0.0, True, False, False, False, 0, sequence & 0xFF)
    return [protocol.encode(EncoderState(arm, 0, sequence & 0xFF)), protocol.encode(status)]


def feed(assembler: SampleAssembler, sample_frames: list[tuple[int, bytes]], host_s: float):
    result = None
    for arbitration_id, data in sample_frames:
        result = assembler.feed(arbitration_id, data, host_s)
    return result


def test_a_delay_present_from_the_first_frame_is_caught_by_the_command_echo():
    config = {"backend": "sim", "sim": {"faults": {"delay_s": 0.2}}, "read_timeout_s": 0.3}
    with create_device(config) as dev:
        dev.enable()  # confirmed once the delayed samples show the amplifier on
        with pytest.raises(DeviceTimeoutError, match="reflects no command"):
            for _ in range(50):  # bounded
                dev.write_voltage(1.0)
                dev.read()
        assert dev.counters.late >= 1


def test_reenabling_after_a_trip_does_not_replay_a_delayed_voltage():
    board = VirtualQube(real_style(initial_state=(0.0, math.pi, 0.0, 0.0)))
    host = CommandSequencer()
    t = 0.0
    board.receive(*host.frame(0.0, True), t)
    for _ in range(20):  # 8 V for 20 ms, then silence until the watchdog trips
        t += 0.001
        board.advance(t)
        board.receive(*host.frame(8.0, True), t)
    for _ in range(100):
        t += 0.001
        board.advance(t)
    assert board.watchdog_tripped and board.applied_voltage_v == 0.0
    board.receive(*host.frame(0.0, False), t)
    board.receive(*host.frame(0.0, True), t)
    assert board.amplifier_on
    for _ in range(40):  # longer than the 20 ms transport delay
        t += 0.001
        board.advance(t)
        assert board.applied_voltage_v == 0.0


def test_a_reconnecting_host_is_not_locked_out_by_the_old_counter():
    board = VirtualQube()
    old = CommandSequencer()
    for k in range(129):
        board.receive(*old.frame(0.0, True), 0.001 * k)
    assert board.last_command_counter == 129
    new = CommandSequencer()  # a new session starts again at counter 1
    assert board.receive(*new.frame(0.0, False), 0.2)  # disabling: always obeyed, restarts the sequence
    assert board.receive(*new.frame(0.0, True), 0.2)
    assert board.amplifier_on and board.counters.commands_rejected == 0
    repeated_enable = protocol.encode(protocol.Command(3.0, True, new.counter))
    assert not board.receive(*repeated_enable, 0.2)  # an enabling command still needs a fresh counter
    assert board.counters.commands_rejected == 1


def test_a_gap_longer_than_the_8_bit_sequence_is_not_taken_for_reordering():
    assembler = SampleAssembler()
    for k in range(1, 11):
        assert feed(assembler, frames(k, 1_000 * k), 0.001 * k) is not None
    gap = 140  # > 128: the 8-bit sequence alone would call the next samples older
    for k in range(10 + gap, 10 + gap + 20):
        sample = feed(assembler, frames(k, 1_000 * k), 0.001 * k)
        assert sample is not None and sample.sequence == k
    c = assembler.counters
    assert c.stale == 0 and c.lost == gap - 1 and c.samples == 30


def test_velocity_is_flagged_invalid_for_one_window_after_a_gap():
    assembler = SampleAssembler(velocity_window_s=0.01)
    valid = []
    arm = 0
    for k in range(1, 60):
        if 20 <= k < 40:
            continue  # 20 ms without samples
        arm += 3
        sample = feed(assembler, frames(k, 1_000 * k, arm=arm), 0.001 * k)
        valid.append((k, sample.velocity_valid))
    flags = dict(valid)
    assert flags[15] and not flags[40] and not flags[45] and flags[55]


def test_a_slow_board_clock_does_not_make_samples_look_late():
    """100 ppm slow over 2000 s (the HAL absorbs up to 500 ppm): age stays near zero."""
    assembler = SampleAssembler()
    ages = []
    for k in range(20_000):
        host_s = 0.1 * k
        device_us = round(host_s * (1.0 - 100e-6) * 1e6)
        sample = feed(assembler, frames(k, device_us), host_s)
        ages.append(sample.age_s)
    assert max(ages) < 0.005  # without the skew allowance it would reach 0.2 s


def test_lost_commands_are_counted_on_the_host():
    config = {"backend": "sim", "sim": {"faults": {"command_drop_probability": 0.3}}}
    with create_device(config) as dev:
        dev.enable()
        for _ in range(300):
            dev.write_voltage(0.5)
            dev.read()
        lost = dev.counters.commands_sent - dev.device.counters.commands_valid
        unacknowledged = dev.counters.commands_unacknowledged
    assert 0.2 * 300 < lost < 0.4 * 300
    # Unacknowledged = lost + the few superseded before the board sampled them (e.g. the disabling
    # command of enable(), followed by the enabling one before any sample), less the last few
    # commands that no sample has echoed yet.
    assert lost - 3 <= unacknowledged <= lost + 3


def test_a_stuck_encoder_under_moderate_voltage_is_reported_as_a_stall():
    config = {"backend": "sim", "sim": {"faults": {"stuck_encoder_after_s": 0.2}}}
    with create_device(config) as dev:
        dev.enable()
        with pytest.raises(DeviceFaultError) as caught:
            for _ in range(100):  # 1 s of simulated time at most
                dev.write_voltage(1.5)
                dev.read()
        assert "stall" in caught.value.flags
        # Reported within stall_time_s (0.3 s) of the freeze, plus a control period.
        assert caught.value.sample.device_time_s <= 0.2 + 0.3 + 0.02


def test_enable_after_seconds_of_unread_samples_over_slcan(tmp_path):
    """A host that opened the board and then read nothing for a while (a node between configure
    and activate) has seconds of samples queued on the adapter. enable() drains them before the
    enabling edge: parsing them over slcan takes longer than the board's 50 ms watchdog, which
    otherwise trips again before the board can confirm (regression: enable always failed)."""
    import subprocess
    import sys
    import time

    import yaml

    from rl_hil.hal.slcan_host import SLCAN_BUS_KWARGS

    config, port_file = tmp_path / "device.yaml", tmp_path / "qube.port"
    config.write_text(yaml.safe_dump({"state_rate_hz": 1000.0}))
    process = subprocess.Popen(
        [sys.executable, "-m", "rl_hil_sim_bridge.main", "--transport", "slcan", "--config", str(config),
         "--port-file", str(port_file), "--duration", "30"],
        stdout=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 20.0
        while not port_file.exists():
            assert process.poll() is None and time.monotonic() < deadline, "the virtual QUBE did not come up"
            time.sleep(0.05)
        bus = {"interface": "slcan", "channel": port_file.read_text().strip(), "options": SLCAN_BUS_KWARGS}
        with create_device({"backend": "can", "can": bus}) as dev:
            dev.read(timeout=2.0)
            time.sleep(3.0)  # ~3000 samples and their frames queue up unread
            sample = dev.enable()
            assert sample.flags.amplifier_on and not sample.flags.watchdog_tripped
            assert dev.write_voltage(1.0) == 1.0
    finally:
        process.terminate()
        process.wait(timeout=10.0)

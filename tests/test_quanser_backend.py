"""The ``quanser`` HAL backend against the HIL SDK double (tests/doubles): the virtual QUBE-Servo 2 USB
runs as a process of its own, the backend opens it through ``quanser.hardware`` as it would open a
rig. Units, zero and signs; the voltage limit; the board's own watchdog (expiry, protection, the
explicit re-enable); the fault inputs; the LED; the board's clock; and the one line without the SDK."""

from __future__ import annotations

import math
import sys
import time

import pytest

from rl_hil.hal.device import create_device
from rl_hil.hal.errors import DeviceFaultError, HalError
from rl_hil.hal.quanser_backend import LED_COLOURS, SDK_MISSING
from rl_hil_sim_bridge.runner import RunStats

RATE_HZ = 100.0
PERIOD_S = 1.0 / RATE_HZ


def device(**quanser):
    return create_device({"backend": "quanser", "quanser": {"sample_rate_hz": RATE_HZ, **quanser}})


def drive(dev, volts: float, seconds: float):
    """Command ``volts`` every sample for ``seconds``; the last sample."""
    sample = None
    for _ in range(round(seconds * RATE_HZ)):
        sample = dev.read()
        dev.write_voltage(volts)
    return sample


def test_without_the_sdk_the_backend_fails_with_one_line_naming_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "quanser.hardware", None)  # as if Quanser's SDK were not installed
    dev = device()  # made (and checked) without the SDK: only opening needs it
    with pytest.raises(HalError) as error:
        dev.open()
    assert str(error.value) == SDK_MISSING and "\n" not in SDK_MISSING and "quanser.hardware" in SDK_MISSING


def test_samples_have_the_virtual_boards_units_signs_and_a_zero_taken_at_open(quanser_board):
    board = quanser_board(config={"initial_state": [0.7, math.pi, 0.0, 0.0]})
    with device() as dev:
        first = dev.enable()
        # The zero is where the rig is at open: the arm there is θ = 0, the hanging pendulum α = π.
        assert first.arm_counts == 0 and first.arm_angle_rad == 0.0
        assert first.pendulum_angle_rad == pytest.approx(math.pi, abs=2 * math.pi / 2048)
        last = drive(dev, 3.0, 0.3)
        assert last.arm_angle_rad > 0.1 and last.arm_velocity_rad_s > 0  # +V turns θ counter-clockwise (positive)
        assert last.motor_current_a != 0.0
        # The board's θ moved by what the HAL reports (its own θ started at 0.7 rad).
        assert board.state()["state"][0] - 0.7 == pytest.approx(last.arm_angle_rad, abs=0.05)


def test_configured_signs_flip_encoders_and_voltage(quanser_board):
    board = quanser_board()
    with device(arm_encoder_sign=-1, motor_voltage_sign=-1) as dev:
        dev.enable()
        last = drive(dev, 3.0, 0.3)
        assert board.state()["analog_out_v"] == -3.0  # the rig's wiring, undone at the edge
        assert board.state()["state"][0] < -0.1  # the rig turned the other way ...
        assert last.arm_angle_rad > 0.1  # ... which the flipped encoder reports as +θ


def test_the_board_never_gets_more_than_the_projects_voltage_limit(quanser_board):
    board = quanser_board()
    with create_device({"backend": "quanser", "voltage_limit_v": 5.0, "quanser": {"sample_rate_hz": RATE_HZ}}) as dev:
        dev.enable()
        drive(dev, 40.0, 0.05)
        drive(dev, -40.0, 0.05)
    # the amplifier would take ±15 V; the HAL wrote ±5 V at most
    assert board.state()["max_abs_voltage_written_v"] == 5.0


def test_sample_times_are_the_boards_clock(quanser_board):
    quanser_board()
    with device() as dev:
        dev.enable()
        samples = []
        for i in range(30):
            samples.append(dev.read())
            dev.write_voltage(0.0)
            if i == 10:
                time.sleep(0.035)  # a slow host: the samples queue on the board, stamped by its clock
        times = [s.device_time_s for s in samples]
        steps = {round((b - a) / PERIOD_S) for a, b in zip(times, times[1:])}
        assert steps <= {1, 2, 3, 4, 5} and all(abs((t / PERIOD_S) - round(t / PERIOD_S)) < 1e-6 for t in times)
        assert dev.counters.lost == 0  # the queued samples were drained, none skipped


def test_a_silent_host_is_cut_off_by_the_boards_watchdog_and_reenabled_only_explicitly(quanser_board):
    board = quanser_board()
    with device(board_watchdog_timeout_s=0.05) as dev:
        dev.enable()
        drive(dev, 2.0, 0.2)
        state = board.state()
        assert state["watchdog_running"] and state["watchdog_timeout_s"] == 0.05 and state["amplifier_on"]
        time.sleep(0.2)  # the host stops: no command, no reload
        state = board.state()
        assert state["watchdog_expired"] and not state["amplifier_on"] and state["analog_out_v"] == 0.0
        assert state["expired_at_s"] - state["last_reload_s"] <= 0.05 + 0.02  # timeout + ticks of a loaded machine
        # The host comes back: its next command learns of the expiry, writes nothing, and reads fault.
        dev.write_voltage(2.0)
        with pytest.raises(DeviceFaultError, match="watchdog_tripped"):
            for _ in range(3):
                dev.read()
        assert not board.state()["amplifier_on"]
        dev.write_voltage(2.0)  # an enabling command without the explicit re-enable moves nothing
        assert not board.state()["amplifier_on"] and board.state()["watchdog_expired"]
        sample = dev.enable()  # the explicit re-enable: a disabling command clears it, then enable
        assert sample.flags.amplifier_on and not sample.flags.watchdog_tripped
        # A clear restores the outputs from before the expiry (the SDK's words; the double does it):
        # the backend's 0 V with the amplifier off follows in the very next call.
        record = board.control.call("record")
        cleared = next(t for t, event in record["watchdog"] if event == "cleared")
        restored, after = [w for w in record["writes"] if w[0] >= cleared][:2]
        assert list(restored[1:]) == [2.0, True] and list(after[1:]) == [0.0, False]
        assert after[0] - restored[0] < 0.005
        drive(dev, 1.0, 0.05)
        assert board.state()["amplifier_on"] and board.state()["applied_voltage_v"] == 1.0


@pytest.mark.parametrize(
    ("name", "flag"), [("amplifier_fault", "amplifier_fault"), ("stall_detected", "stall"), ("stall_error", "stall")]
)
def test_each_fault_input_is_a_fault_of_the_sample(quanser_board, name, flag):
    board = quanser_board()
    with device() as dev:
        dev.enable()
        drive(dev, 1.0, 0.05)
        board.set_input(name, True)
        with pytest.raises(DeviceFaultError, match=flag) as error:
            for _ in range(3):
                dev.read()
        assert getattr(error.value.sample.flags, flag)
        assert dev.board_inputs[name]
        assert board.state()["led"] == list(LED_COLOURS["fault"])


def test_the_led_shows_idle_armed_running_and_fault(quanser_board):
    board = quanser_board()
    with device() as dev:
        assert board.state()["led"] == list(LED_COLOURS["idle"])
        dev.enable()
        drive(dev, 0.0, 0.05)
        assert board.state()["led"] == list(LED_COLOURS["armed"])
        drive(dev, 1.0, 0.05)
        assert board.state()["led"] == list(LED_COLOURS["running"])
        dev.disable()
        assert board.state()["led"] == list(LED_COLOURS["idle"])
    assert board.state()["led"] == list(LED_COLOURS["off"])


def test_close_leaves_zero_volts_the_amplifier_off_and_the_board_free(quanser_board):
    board = quanser_board()
    with device() as dev:
        dev.enable()
        drive(dev, 4.0, 0.1)
    state = board.state()
    assert state["analog_out_v"] == 0.0 and not state["amplifier_enable"] and not state["amplifier_on"]
    assert not state["watchdog_running"] and not state["session_open"]
    with device() as again:  # free for the next host
        assert again.read().flags.amplifier_on is False


def test_a_board_open_elsewhere_is_a_clear_error(quanser_board):
    quanser_board()
    with device():
        with pytest.raises(HalError, match="cannot open the qube_servo2_usb board '0': The board is already open"):
            device().open()


def test_a_pause_longer_than_the_boards_buffer_restarts_its_task_with_the_gap_counted(quanser_board):
    """A node configured but not yet active reads nothing for minutes: the board's task is started
    again (no overflow error), its time goes on, the gap counts as lost; then the loop runs."""
    quanser_board()
    with device(reader_buffer_s=0.05) as dev:  # 5 samples at 100 Hz
        before = dev.read()
        time.sleep(0.2)  # 20 samples' time
        after = dev.read()
        assert after.age_s < 0.03  # a fresh sample, not one from before the pause
        assert after.device_time_s - before.device_time_s == pytest.approx(0.2, abs=0.03)  # the board's time went on
        assert 10 <= dev.counters.lost <= 25 and dev.counters.stale == 0
        dev.enable()
        assert drive(dev, 1.0, 0.1).flags.amplifier_on


HOST = """
import sys, time
from rl_hil.hal.device import create_device
dev = create_device({"backend": "quanser", "quanser": {"sample_rate_hz": 100.0}})
dev.open(); dev.enable()
print("driving", flush=True)
while True:
    dev.read(); dev.write_voltage(2.0)
"""


def test_a_host_killed_with_sigkill_is_cut_off_by_the_board_within_its_50_ms(quanser_board, tmp_path):
    """The plant's process killed (no close, no 0 V from it): the board's own watchdog (the default
    50 ms) takes the motor to 0 V with the amplifier off by itself, 50 ms of its running time after
    the last reload (plus at most a tick)."""
    import subprocess

    from rl_hil_nodes.run_description import BOARD_PRIORITY

    board = quanser_board(stats_json=tmp_path / "board.json", realtime_priority=BOARD_PRIORITY)
    import select

    host = subprocess.Popen([sys.executable, "-c", HOST], stdout=subprocess.PIPE, text=True)
    try:
        assert select.select([host.stdout], [], [], 30.0)[0], "the host did not start driving within 30 s"
        assert host.stdout.readline().strip() == "driving"
        time.sleep(0.3)
        assert board.state()["applied_voltage_v"] == 2.0
        host.kill()
        host.wait(5.0)
        time.sleep(0.2)
    finally:
        if host.poll() is None:
            host.kill()
    state = board.state()
    assert state["watchdog_expired"] and not state["amplifier_on"] and state["applied_voltage_v"] == 0.0
    assert state["analog_out_v"] == 0.0 and not state["amplifier_enable"]  # the expiration states
    assert not state["session_open"]  # the dead host's session ended: the board can be opened again
    record = board.stop()
    off_after = state["expired_at_s"] - state["last_reload_s"]
    # The board's own stalls in that time (its late ticks, from its record): not counted against the host.
    own = RunStats(overrun_ticks=record["overrun_ticks"]).own_stall_s(state["last_reload_s"], state["expired_at_s"])
    print(f"\nSIGKILL: the board's watchdog expired {off_after * 1e3:.1f} ms after the last reload, "
          f"{own * 1e3:.1f} ms of it the board's own stalls (timeout 50 ms)")  # fmt: skip
    assert 0.05 <= off_after - own <= 0.05 + 0.002  # 50 ms of running time, plus a 1 ms tick's jitter
    amplifier_off = [t for t, on, cause in record["amplifier_events"] if not on]
    assert amplifier_off and amplifier_off[-1] == pytest.approx(state["expired_at_s"], abs=0.002)
    assert record["amplifier_events"][-1][2] == "watchdog"


def test_a_restart_after_a_long_pause_keeps_the_boards_time_inside_the_wires_range(quanser_board, monkeypatch):
    """The wire's 24-bit time stamp orders samples within 8.4 s only: a restart puts at most
    MAX_RESTART_GAP_S into the board's time, so samples after any pause are fresh, not stale."""
    import rl_hil.hal.quanser_backend as backend

    monkeypatch.setattr(backend, "MAX_RESTART_GAP_S", 0.05)  # a pause "longer than the range", scaled down
    quanser_board()
    with device(reader_buffer_s=0.05) as dev:
        before = dev.read()
        time.sleep(0.3)
        after = dev.read()
        assert after.device_time_s - before.device_time_s == pytest.approx(0.06, abs=0.015)  # the gap, capped
        assert dev.counters.stale == 0
        dev.enable()
        assert drive(dev, 1.0, 0.1).flags.amplifier_on

"""Closed loop through the HAL in real time: LQR balance over the virtual bus (one process) and over
slcan on a pseudo-terminal to the virtual QUBE running as its own process; the device watchdog
measured on the device clock.

These run on the wall clock (30 s loops, as the acceptance asks), about 70 s in all.

Known and not yet understood: in the full suite (never when this file runs alone) the host loop
occasionally stops sending for longer than the board's 50 ms watchdog, while the board keeps time
and the stall monitor sees no scheduling stall. Each test here is therefore re-run once, with a
fresh board, by pytest-rerunfailures; the first failure stays in the report ("R" and "rerun").
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
import yaml

from rl_hil.board.virtual_qube import VirtualQube
from rl_hil.control.qube_baselines import QubeLQR
from rl_hil.hal.device import create_device
from rl_hil.hal.errors import DeviceTimeoutError, HalError
from rl_hil.hal.slcan_host import SLCAN_BUS_KWARGS
from rl_hil.plants.qube import TUTORIAL, wrap_angle
from rl_hil_sim_bridge.links import PythonCanLink
from rl_hil_sim_bridge.runner import RealTimeRunner, prepare_process

# Every test here runs the board in real time on the wall clock, in this process or beside it: out of
# `make test` (a loaded machine misses such deadlines), in `make test-realtime`.
pytestmark = [pytest.mark.flaky(reruns=1), pytest.mark.realtime]

BALANCE_SECONDS = 30.0


@pytest.fixture(autouse=True)
def realtime_process(stall_monitor):
    """Freeze the heap before any device thread starts. With the suite collected (and torch
    imported) one full garbage collection of pytest's heap took 136 ms here: longer than the
    board's 50 ms watchdog, and, run while a device thread is up, it holds the GIL that long.
    The stall monitor (conftest) tells a failure of the code from a machine that stopped running us."""
    prepare_process()


CONTROL_PERIOD_S = 0.01
START = (0.0, math.radians(5.0), 0.0, 0.0)


def balance(device_config: dict, seconds: float) -> dict:
    """Run the LQR at 100 Hz on the wall clock; return what happened (call prepare_process first)."""
    lqr = QubeLQR(TUTORIAL)
    max_alpha = max_theta = 0.0
    steps = 0
    with create_device(device_config) as dev:
        dev.read(timeout=2.0)
        dev.enable()
        start = time.monotonic()
        next_tick = start
        while time.monotonic() - start < seconds:
            sample = dev.read(timeout=0.1)
            dev.write_voltage(lqr.voltage(sample.state))
            steps += 1
            max_alpha = max(max_alpha, abs(wrap_angle(sample.pendulum_angle_rad)))
            max_theta = max(max_theta, abs(sample.arm_angle_rad))
            next_tick += CONTROL_PERIOD_S
            time.sleep(max(0.0, next_tick - time.monotonic()))
    counters = dev.counters.as_dict()  # after close, so the closing 0 V command is counted
    return {
        "steps": steps,
        "max_alpha_deg": math.degrees(max_alpha),
        "max_theta_deg": math.degrees(max_theta),
        **counters,
    }


def report(name: str, host: dict, device: dict) -> None:
    lost_commands = host["commands_sent"] - device["commands_valid"] - device["commands_rejected"]
    print(
        f"\n{name}: {host['steps']} control steps, max |alpha| {host['max_alpha_deg']:.2f} deg, "
        f"max |theta| {host['max_theta_deg']:.1f} deg\n"
        f"  host:   commands sent {host['commands_sent']}, samples {host['samples']}, frames rejected "
        f"{host['rejected']}, stale {host['stale']}, samples lost {host['lost']}, unpaired {host['unpaired']}, "
        f"late {host['late']}, timeouts {host['timeouts']}, commands unacknowledged {host['commands_unacknowledged']}\n"
        f"  device: commands valid {device['commands_valid']}, rejected {device['commands_rejected']}, "
        f"lost in transit {lost_commands}, samples sent {device['samples_sent']}, overruns {device['overruns']}"
    )


def assert_balanced(host: dict, device: dict) -> None:
    assert host["steps"] >= 0.9 * BALANCE_SECONDS / CONTROL_PERIOD_S
    assert host["max_alpha_deg"] < 10.0
    assert host["max_theta_deg"] < 150.0
    assert host["rejected"] == 0 and host["stale"] == 0 and host["timeouts"] == 0 and host["late"] == 0
    assert device["commands_rejected"] == 0
    assert device["watchdog_trips"] == 0 and device["stalls"] == 0


def test_lqr_balances_over_the_virtual_bus_in_one_process(stall_monitor):
    channel = f"qube-{uuid.uuid4().hex}"
    model = VirtualQube({"initial_state": START})
    runner = RealTimeRunner(model, PythonCanLink("virtual", channel))
    thread = runner.start_thread(BALANCE_SECONDS + 10.0)
    try:
        host = balance({"backend": "can", "can": {"interface": "virtual", "channel": channel}}, BALANCE_SECONDS)
    finally:
        runner.stop.set()
        thread.join(timeout=5.0)
        runner.link.close()
        stall_monitor.note(runner.stats.lateness.max_s)
    device = model.counters.as_dict()
    report("virtual bus", host, device)
    assert_balanced(host, device)


@pytest.fixture
def slcan_device(tmp_path: Path):
    """The virtual QUBE as a separate process behind an emulated slcan adapter on a pty."""
    config = tmp_path / "device.yaml"
    config.write_text(yaml.safe_dump({"initial_state": list(START)}))
    port_file, stats = tmp_path / "qube.port", tmp_path / "stats.json"
    process = subprocess.Popen(
        [sys.executable, "-m", "rl_hil_sim_bridge.main", "--transport", "slcan", "--config", str(config),
         "--port-file", str(port_file), "--stats-json", str(stats), "--duration", str(BALANCE_SECONDS + 30.0)],
        stdout=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 20.0
        while not port_file.exists():
            assert process.poll() is None, "virtual QUBE process exited before it was ready"
            assert time.monotonic() < deadline, "virtual QUBE did not publish its port in 20 s"
            time.sleep(0.05)
        yield port_file.read_text().strip(), process, stats
    finally:
        if process.poll() is None:
            process.terminate()
        process.wait(timeout=10.0)


def test_lqr_balances_over_slcan_to_the_virtual_qube_process(slcan_device, stall_monitor):
    port, process, stats = slcan_device
    config = {"backend": "can", "can": {"interface": "slcan", "channel": port, "options": SLCAN_BUS_KWARGS}}
    try:
        host = balance(config, BALANCE_SECONDS)
    except HalError:
        process.terminate()  # the board's own timing tells whether this machine kept time
        process.wait(timeout=10.0)
        if stats.exists():
            stall_monitor.note(json.loads(stats.read_text())["run"]["jitter_max_us"] * 1e-6)
        raise
    time.sleep(0.2)  # the board keeps running after the host lets go; give it the closing frame
    process.terminate()
    assert process.wait(timeout=10.0) == 0
    payload = json.loads(stats.read_text())
    device = payload["device"]
    report("slcan over a pty, separate process", host, device)
    assert_balanced(host, device)
    # Closing the HAL sent 0 V with the amplifier off (not the watchdog: it never tripped).
    assert payload["applied_voltage_v"] == 0.0 and payload["amplifier_on"] is False


def test_device_watchdog_cuts_the_voltage_within_timeout_plus_one_period(stall_monitor):
    channel = f"qube-{uuid.uuid4().hex}"
    model = VirtualQube({"initial_state": (0.0, math.pi, 0.0, 0.0), "watchdog_timeout_s": 0.05})
    model.log_commands = True
    runner = RealTimeRunner(model, PythonCanLink("virtual", channel))
    thread = runner.start_thread(10.0)
    period = 1.0 / model.config.physics_rate_hz
    try:
        cfg = {"backend": "can", "raise_on_fault": False, "can": {"interface": "virtual", "channel": channel}}
        with create_device(cfg) as dev:
            dev.read(timeout=2.0)
            dev.enable()
            for _ in range(50):  # 0.5 s of 2 V at 100 Hz
                dev.read(timeout=0.1)
                dev.write_voltage(2.0)
                time.sleep(CONTROL_PERIOD_S)
            last_command_s = model.command_log[-1][1]
            tripped = None
            for _ in range(200):  # commands stopped: read until the board says it tripped (bounded)
                sample = dev.read(timeout=0.1)
                if not sample.flags.amplifier_on:
                    tripped = sample
                    break
            assert tripped is not None and tripped.flags.watchdog_tripped
            # The flag in a sample describes the physics step that ended at its time stamp.
            zero_from_s = tripped.device_time_s - period
            # The board's own stalls in between are not the host's silence (they extend the timeout).
            own_stall_s = runner.stats.own_stall_s(last_command_s, zero_from_s)
            print(f"\nwatchdog: voltage 0 from {1e3 * (zero_from_s - last_command_s):.2f} ms after the last command, "
                  f"{1e3 * own_stall_s:.2f} ms of it the board's own stall "
                  f"(timeout 50 ms + one 1 ms period of running time)")  # fmt: skip
            assert zero_from_s - last_command_s - own_stall_s <= 0.05 + period + 1e-9
            assert model.applied_voltage_v == 0.0
            # Commands without a fresh enable edge do not bring it back.
            for _ in range(20):
                dev.write_voltage(2.0)
                sample = dev.read(timeout=0.1)
            assert not sample.flags.amplifier_on and model.applied_voltage_v == 0.0
            dev.enable()
            for _ in range(20):
                dev.write_voltage(2.0)
                sample = dev.read(timeout=0.1)
            assert sample.flags.amplifier_on and not sample.flags.watchdog_tripped
    finally:
        runner.stop.set()
        thread.join(timeout=5.0)
        runner.link.close()
        stall_monitor.note(runner.stats.lateness.max_s)


def test_host_times_out_when_the_device_goes_bus_off(stall_monitor):
    channel = f"qube-{uuid.uuid4().hex}"
    model = VirtualQube({"faults": {"bus_off_after_s": 0.3}})
    runner = RealTimeRunner(model, PythonCanLink("virtual", channel))
    thread = runner.start_thread(5.0)
    try:
        with create_device({"backend": "can", "can": {"interface": "virtual", "channel": channel}}) as dev:
            dev.read(timeout=2.0)
            dev.enable()
            with pytest.raises(DeviceTimeoutError):
                for _ in range(2000):  # bounded: samples come every 1 ms, so about 2 s at most
                    dev.read(timeout=0.05)
                    dev.write_voltage(1.0)
    finally:
        runner.stop.set()
        thread.join(timeout=5.0)
        runner.link.close()
        stall_monitor.note(runner.stats.lateness.max_s)
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"  # the suite's network rule holds here too

"""rl_hil.loop.device_session: configure opens the device only at its own sample rate, the port file
is waited for (bounded), and activate sends the first sample before the amplifier goes on."""

from __future__ import annotations

import threading

import pytest

from rl_hil.config.checks import ConfigError
from rl_hil.hal.device import DeviceConfig
from rl_hil.loop.device_session import check_sample_period, enable_fresh, open_checked, wait_for_port_file


def sim_config(rate_hz: float) -> DeviceConfig:
    return DeviceConfig(backend="sim", sim={"step_s": 1.0 / rate_hz, "state_rate_hz": rate_hz})


def test_the_devices_own_rate_opens_and_another_fails_naming_both():
    device = open_checked(sim_config(100.0), period_s=0.01, open_timeout_s=1.0)
    try:
        assert device.is_open and not device.amplifier_enabled
    finally:
        device.close()
    with pytest.raises(ConfigError, match=r"control_rate_hz \(200 Hz\).*10\.00 ms, 100\.0 Hz"):
        open_checked(sim_config(100.0), period_s=0.005, open_timeout_s=1.0)


def test_the_smallest_gap_is_judged_so_a_late_sample_does_not_fail_configure():
    check_sample_period([0.010, 0.031, 0.010], period_s=0.01)
    with pytest.raises(ConfigError, match="control_rate_hz"):
        check_sample_period([0.0126, 0.02], period_s=0.01)


def test_enable_comes_after_the_first_sample_was_sent_with_the_amplifier_off():
    device = open_checked(sim_config(100.0), period_s=0.01, open_timeout_s=1.0)
    sent: list[tuple[float, bool]] = []
    try:
        steps = enable_fresh(device, 1.0, lambda sample: sent.append((sample.device_time_s, device.amplifier_enabled)))
        assert len(sent) == 1 and sent[0][1] is False and device.amplifier_enabled
        order = ["catch-up began", "first joint state sent", "enabled", "enable confirmed"]
        assert sorted(steps, key=steps.get) == order
    finally:
        device.close()


def test_the_port_file_is_waited_for_and_its_absence_named(tmp_path):
    path = tmp_path / "qube.port"
    threading.Timer(0.05, lambda: path.write_text("/dev/pts/7\n")).start()
    assert wait_for_port_file(path, timeout_s=5.0) == "/dev/pts/7"
    with pytest.raises(ConfigError, match="slcan_port_file.*did not appear within 0.1 s"):
        wait_for_port_file(tmp_path / "missing.port", timeout_s=0.1)

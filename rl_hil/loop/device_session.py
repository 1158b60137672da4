"""Opening and enabling the plant's device, without ROS: the configure and activate steps of the
plant node (``nodes/plant_node.py``) that touch the device.

- :func:`wait_for_port_file` (configure, backend slcan): the port the virtual QUBE wrote.
- :func:`open_checked` (configure): open the device, read its first samples and check that their
  spacing is the control period, so a rate parameter that is not the board's fails at configure
  with both figures named instead of as a stream of late commands.
- :func:`enable_fresh` (activate): catch up with the board, send the first sample (amplifier off),
  catch up again for the time that took, then enable. Returns when each step happened, for the
  :class:`rl_hil.loop.startup_timing.StartupTimeline` of the activation.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

from rl_hil.config.checks import ConfigError
from rl_hil.hal.device import Device, DeviceConfig, create_device
from rl_hil.hal.sample import DeviceSample
from rl_hil.loop.plant_loop import catch_up

RATE_CHECK_SAMPLES = 5
"""Samples read at configure; the smallest gap between them must be one control period."""
RATE_TOLERANCE = 0.25
"""Relative mismatch between that gap and the control period that fails configure."""


def wait_for_port_file(path: Path, timeout_s: float) -> str:
    """The port path written in ``path`` once it exists and is non-empty (bounded wait)."""
    deadline = time.monotonic() + timeout_s
    while True:
        if path.is_file():
            port = path.read_text().strip()
            if port:
                return port
        if time.monotonic() >= deadline:
            raise ConfigError(f"parameter slcan_port_file: {str(path)!r} did not appear within {timeout_s:.1f} s")
        time.sleep(0.02)


def check_sample_period(gaps_s: list[float], period_s: float) -> None:
    """ConfigError naming ``control_rate_hz`` unless the smallest gap between samples [s] is
    ``period_s`` within :data:`RATE_TOLERANCE` (the smallest: a late sample only widens a gap)."""
    gap = min(gaps_s)
    if abs(gap - period_s) > RATE_TOLERANCE * period_s:
        raise ConfigError(
            f"parameter control_rate_hz ({1.0 / period_s:g} Hz) does not match the device's "
            f"sample period ({gap * 1e3:.2f} ms, {1.0 / gap if gap > 0 else math.inf:.1f} Hz)"
        )


def open_checked(config: DeviceConfig, period_s: float, open_timeout_s: float) -> Device:
    """The opened device of ``config`` whose samples come every ``period_s`` [s]; the first sample
    may take ``open_timeout_s`` [s]. Closed again (0 V, amplifier off) on any failure."""
    device = create_device(config)
    try:
        device.open()
        previous = device.read(timeout=open_timeout_s)
        gaps = []
        for _ in range(RATE_CHECK_SAMPLES):
            sample = device.read(timeout=max(config.read_timeout_s, 5 * period_s))
            gaps.append(sample.device_time_s - previous.device_time_s)
            previous = sample
        check_sample_period(gaps, period_s)
    except BaseException:
        device.close()
        raise
    return device


def enable_fresh(device: Device, timeout_s: float, send_first: Callable[[DeviceSample], None]) -> dict[str, float]:
    """Catch up, ``send_first(sample)`` with the amplifier off, catch up again, enable; returns
    step name → time.monotonic() (``enabled``: when enable began). Each catch-up is bounded by
    ``timeout_s`` [s]. The caller takes the device to 0 V if this raises.

    Why the first sample goes out before enable: Fast DDS opens a participant's shared-memory port
    with the first message to it, and its health check of the port sleeps 333 ms when one of the
    port's listeners is busy at that instant. In the device thread's first publish that outlasted
    the board's 50 ms watchdog (4 activations in about 40 at 500 Hz faulted; py-spy showed the
    thread in SharedMemGlobal::open_port_internal → nanosleep).
    """
    started = time.monotonic()
    sample = catch_up(device, timeout_s)
    send_first(sample)
    sent = time.monotonic()
    catch_up(device, timeout_s)
    enabling = time.monotonic()
    device.enable()
    return {
        "enabled": enabling,
        "catch-up began": started,
        "first joint state sent": sent,
        "enable confirmed": time.monotonic(),
    }

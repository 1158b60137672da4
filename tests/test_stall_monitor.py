"""The stall monitor that tells a code failure from a machine that stopped running the tests."""

from __future__ import annotations

import random
import time

from conftest import STALL_LIMIT_S, StallMonitor


def test_monitor_sees_a_stall_and_stays_quiet_without_one():
    quiet = StallMonitor()
    quiet.start()
    time.sleep(0.3)
    quiet.stop()
    monitor = StallMonitor()
    monitor.start()
    time.sleep(0.02)
    values = [random.random() for _ in range(2_000_000)]
    started = time.monotonic()
    values.sort()  # one C call that holds the GIL: the monitor thread cannot run meanwhile
    held = time.monotonic() - started
    time.sleep(0.02)
    monitor.stop()
    assert held > STALL_LIMIT_S  # the probe really stalls this machine
    assert monitor.worst_s >= 0.8 * held
    assert quiet.worst_s < monitor.worst_s

"""Real-time loop of the virtual QUBE: physics on an absolute monotonic grid, commands as they come.

Tick k is due at t0 + k·dt (dt = 1 / physics_rate). Between ticks the loop blocks on the transport
until the next deadline, so a command is latched the moment it arrives (not at the next tick) and
no time drifts from ``sleep(dt)``. A tick served more than one period late is an overrun (counted,
and the missed physics steps are still integrated, so the plant's time stays exact). Lateness of
every tick (jitter) is recorded for the benchmark.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from rl_hil.hal.virtual_qube import VirtualQube
from rl_hil.realtime import freeze_heap, prepare_process, request_realtime  # noqa: F401 - re-exported
from rl_hil_sim_bridge.links import FrameLink


class LatenessHistogram:
    """Tick lateness in 1 µs bins up to 100 ms (fixed memory however long the run), plus the max."""

    BIN_S = 1e-6
    BINS = 100_000

    def __init__(self) -> None:
        self.counts = np.zeros(self.BINS + 1, dtype=np.int64)  # last bin: 100 ms or more
        self.max_s = 0.0
        self.total = 0

    def add(self, late_s: float) -> None:
        self.counts[min(int(late_s / self.BIN_S), self.BINS)] += 1
        self.total += 1
        if late_s > self.max_s:
            self.max_s = late_s

    def percentile_s(self, q: float) -> float:
        if self.total == 0:
            return 0.0
        index = int(np.searchsorted(np.cumsum(self.counts), q / 100.0 * self.total))
        return (index + 1) * self.BIN_S  # upper edge of the bin


@dataclass
class RunStats:
    start_monotonic_s: float = 0.0
    """``time.monotonic()`` at device time 0: host time of a device time t is this + t."""
    ticks: int = 0
    overruns: int = 0
    frames_sent: int = 0
    frames_received: int = 0
    lateness: LatenessHistogram = field(default_factory=LatenessHistogram)
    overrun_ticks: list[tuple[float, float]] = field(default_factory=list)
    """(due time [s, device time], lateness [s]) of the first ``MAX_OVERRUN_TICKS`` ticks served more
    than a period late: a sample due in such a stall goes out together with the next one, and the
    host, which answers the newest sample, never answers it (the benchmark attributes it here)."""

    MAX_OVERRUN_TICKS = 10_000

    def note_overrun(self, due_s: float, late_s: float, periods: int) -> None:
        self.overruns += periods
        if len(self.overrun_ticks) < self.MAX_OVERRUN_TICKS:
            self.overrun_ticks.append((due_s, late_s))

    def summary(self) -> dict[str, float | int]:
        late = self.lateness
        return {
            "ticks": self.ticks,
            "overruns": self.overruns,
            "frames_sent": self.frames_sent,
            "frames_received": self.frames_received,
            "jitter_p50_us": late.percentile_s(50) * 1e6,
            "jitter_p99_us": late.percentile_s(99) * 1e6,
            "jitter_max_us": late.max_s * 1e6,
        }


class RealTimeRunner:
    """Runs ``device`` over ``link`` until ``stop`` is set or ``duration_s`` passes."""

    def __init__(self, device: VirtualQube, link: FrameLink, realtime_priority: int = 0):
        self.device = device
        self.realtime_priority = realtime_priority
        """SCHED_FIFO priority requested for the thread that calls ``run`` (0: normal scheduling)."""
        self.realtime = False
        self.link = link
        self.stop = threading.Event()
        self.stats = RunStats()

    def run(self, duration_s: float = math.inf) -> RunStats:
        self.realtime = request_realtime(self.realtime_priority)
        device, link, stats = self.device, self.link, self.stats
        dt = 1.0 / device.config.physics_rate_hz
        t0 = time.monotonic()
        stats.start_monotonic_s = t0
        k = 1
        end = t0 + duration_s
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= end:
                break
            deadline = t0 + k * dt
            if now >= deadline:
                late = now - deadline
                if late > dt:
                    stats.note_overrun(deadline - t0, late, int(late // dt))
                    device.counters.overruns = stats.overruns
                stats.lateness.add(late)
                stats.frames_sent += link.send_all(device.advance(now - t0))
                stats.ticks += 1
                k = int((now - t0) // dt) + 1
                continue
            frame = link.recv(timeout=deadline - now)
            if frame is not None:
                stats.frames_received += 1
                device.receive(frame[0], frame[1], time.monotonic() - t0)
        # Stopping: take in what the host already sent (its closing 0 V command), bounded.
        for _ in range(64):
            frame = link.recv(timeout=0.0)
            if frame is None:
                break
            stats.frames_received += 1
            device.receive(frame[0], frame[1], time.monotonic() - t0)
        device.advance(time.monotonic() - t0)
        return stats

    def start_thread(self, duration_s: float = math.inf) -> threading.Thread:
        thread = threading.Thread(target=self.run, args=(duration_s,), name="virtual-qube", daemon=True)
        thread.start()
        return thread

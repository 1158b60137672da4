"""Real-time loop of the virtual QUBE: physics on an absolute monotonic grid, commands as they come.

Tick k is due at t0 + k·dt (dt = 1 / physics_rate). Between ticks the loop blocks on the transport
until the next deadline, so a command is latched the moment it arrives (not at the next tick) and
no time drifts from ``sleep(dt)``. A tick served more than one period late is an overrun (counted,
and the missed physics steps are still integrated, so the plant's time stays exact). Lateness of
every tick (jitter) is recorded for the benchmark.

Such a late wake-up is the board's own stall: from the tick's due time until it woke it was not
running, and the host's commands of that time wait in the transport. The runner reports it to the
device (:meth:`VirtualQube.board_stalled`) before the device integrates through it, and a frame
taken from the transport after a due tick is given to the device only after that report, so the
watchdog never counts the board's own stall against the host. Lateness up to one period is jitter,
not a stall: it is counted against the host, so a dead host is cut off within the watchdog timeout
+ one period. :func:`board_stalls` summarizes the late ticks for ``device.json``.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from rl_hil.board.virtual_qube import VirtualQube
from rl_hil.loop.realtime import freeze_heap, prepare_process, request_realtime  # noqa: F401 - re-exported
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
    late_ticks: int = 0
    """Ticks served more than one period late (own stalls; ``overruns`` counts the periods missed)."""
    stalled_s: float = 0.0
    """Total lateness of the late ticks: time the board was not running when it should have [s]."""
    stall_lateness: LatenessHistogram = field(default_factory=LatenessHistogram)
    """Lateness of the late ticks only."""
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
        self.late_ticks += 1
        self.stalled_s += late_s
        self.stall_lateness.add(late_s)
        if len(self.overrun_ticks) < self.MAX_OVERRUN_TICKS:
            self.overrun_ticks.append((due_s, late_s))

    def own_stall_s(self, start_s: float, end_s: float) -> float:
        """Time between device times ``start_s`` and ``end_s`` [s] in which the board was stalled
        (from the recorded overrun ticks: complete for the first ``MAX_OVERRUN_TICKS``)."""
        return sum(max(0.0, min(due + late, end_s) - max(due, start_s)) for due, late in self.overrun_ticks)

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
        # A frame read after its tick fell due waits until the tick's lateness (a stall?) is reported.
        held: tuple[int, bytes] | None = None
        while not self.stop.is_set():
            now = time.monotonic()
            if now >= end:
                break
            deadline = t0 + k * dt
            if now >= deadline:
                self._woke(deadline - t0, now - deadline)
                if held is not None:
                    device.receive(held[0], held[1], now - t0)
                    held = None
                stats.frames_sent += link.send_all(device.advance(now - t0))
                stats.ticks += 1
                k = int((now - t0) // dt) + 1
                continue
            frame = link.recv(timeout=deadline - now)
            if frame is not None:
                stats.frames_received += 1
                arrived = time.monotonic()
                if arrived >= deadline:
                    held = frame  # the board may have stalled in recv: its lateness is reported first
                else:
                    device.receive(frame[0], frame[1], arrived - t0)
        # Stopping: take in what the host already sent (its closing 0 V command), bounded.
        now = time.monotonic()
        if now >= t0 + k * dt:
            self._woke(k * dt, now - t0 - k * dt)
        if held is not None:
            device.receive(held[0], held[1], now - t0)
        for _ in range(64):
            frame = link.recv(timeout=0.0)
            if frame is None:
                break
            stats.frames_received += 1
            device.receive(frame[0], frame[1], time.monotonic() - t0)
        device.advance(time.monotonic() - t0)
        return stats

    def _woke(self, due_s: float, late_s: float) -> None:
        """The loop woke ``late_s`` after the tick due at device time ``due_s``: jitter, or (more
        than a period) the board's own stall, which its watchdog is told of before it runs on."""
        dt = 1.0 / self.device.config.physics_rate_hz
        self.stats.lateness.add(late_s)
        if late_s > dt:
            self.stats.note_overrun(due_s, late_s, int(late_s // dt))
            self.device.counters.overruns = self.stats.overruns
            self.device.board_stalled(due_s, due_s + late_s)

    def start_thread(self, duration_s: float = math.inf) -> threading.Thread:
        thread = threading.Thread(target=self.run, args=(duration_s,), name="virtual-qube", daemon=True)
        thread.start()
        return thread


def board_stalls(stats: RunStats, device: VirtualQube) -> dict[str, float | int]:
    """The board's own stalls in a run, for ``device.json``: how many ticks it served late (more
    than one physics period), by how much, the longest, and how many watchdog checks they excused.
    Times in ms; fractions of the ticks served (``late_fraction``) and of the run (``stalled_fraction``)."""
    cfg = device.config
    stalls = stats.stall_lateness
    return {
        "rate_hz": cfg.physics_rate_hz,
        "ticks": stats.ticks,
        "late_ticks": stats.late_ticks,
        "late_fraction": stats.late_ticks / stats.ticks if stats.ticks else 0.0,
        "late_threshold_ms": 1e3 / cfg.physics_rate_hz,
        "late_p50_ms": stalls.percentile_s(50) * 1e3,
        "late_p99_ms": stalls.percentile_s(99) * 1e3,
        "longest_stall_ms": stalls.max_s * 1e3,
        "stalled_s": stats.stalled_s,
        "stalled_fraction": stats.stalled_s / device.time_s if device.time_s > 0 else 0.0,
        "watchdog_timeout_ms": cfg.watchdog_timeout_s * 1e3,
        "watchdog_checks_excused": device.counters.watchdog_checks_excused,
    }

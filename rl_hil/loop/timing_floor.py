"""The machine's own timing floor: how late a real-time Python thread wakes here, measured in-run.

A cyclictest-style probe. :class:`TimingFloor` runs one thread at a SCHED_FIFO priority (through
:func:`rl_hil.loop.realtime.request_realtime`, where permitted) that sleeps to absolute deadlines on a
fixed grid, ``start + k · period``, and records when it woke. On this VM an idle machine already
wakes such a thread p50 0.1 ms, p99 3–3.5 ms, max 9–12 ms late at 1 ms: a loop's real-time figures
mean something only next to the floor measured in the same run, at the loop's priority.

Units and conventions:

| figure                      | definition                                                        |
| --------------------------- | ----------------------------------------------------------------- |
| lateness of a deadline [ms] | the thread's first wake at or after the deadline − the deadline   |
| periods                     | grid deadlines from the first to the last wake (each counted once, |
|                             | also those the thread slept through: a thread woken 40 ms late at  |
|                             | 1 ms has 40 late periods, late 40, 39, … 1 ms, as cyclictest's     |
|                             | catch-up would record them, so the shares weigh a stall by its     |
|                             | length, as a loop's samples do)                                   |
| late share                  | periods later than 1 ms (``late_limit_s``), and than one period    |
| stall                       | host time (``time.monotonic``) from a deadline to the wake, for    |
|                             | wakes later than ``stall_threshold_s``; a stall whose next         |
|                             | deadline is late again is one stall with it (the thread ran once)  |
| longest stall [ms]          | the longest stall, or the longest single lateness if none passes   |
|                             | the threshold (so longest stall ≥ max lateness always)              |

A stall says that a thread at this priority got no CPU for that long: with nothing above it
running, the machine itself stopped (the VM's host took the CPUs). Higher-priority threads (the
virtual board at 40) can also hold it up on a loaded machine: the figure is the floor *at this
priority*. The probe shares its process's GIL: run it in a process whose other threads mostly block
(a bench waiting on its children), or its floor includes their GIL hold.

The statistics are plain functions of (deadline, wake) pairs in integer nanoseconds
(:func:`deadline_lateness_ns`, :func:`stall_intervals`, :func:`summarize`), tested on synthetic data.
"""

from __future__ import annotations

import math
import threading
import time
from array import array
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from rl_hil.loop.realtime import request_realtime

LATE_LIMIT_S = 1e-3
"""A period whose wake is later than this is counted in ``late_fraction`` [s]."""
DEFAULT_STALL_THRESHOLD_S = 0.01
"""Wakes later than this are listed as stall intervals [s] (a fifth of the board's 50 ms watchdog)."""


@dataclass(frozen=True)
class Stall:
    """One interval in which the probe thread was due but not running (host monotonic clock)."""

    start_monotonic_s: float
    """The deadline the thread should have woken at [s, time.monotonic]."""
    duration_ms: float
    """From that deadline to the wake (merged stalls: to the last one's wake) [ms]."""


@dataclass(frozen=True)
class FloorResult:
    """The floor of one probe run; lateness figures in ms over every period (see the module table)."""

    period_s: float
    priority: int
    """SCHED_FIFO priority requested (0: normal scheduling)."""
    realtime: bool
    """True when SCHED_FIFO was granted; a floor without it is the floor of normal scheduling."""
    periods: int
    """Grid deadlines from the first to the last wake, each counted once."""
    wakes: int
    """Times the thread woke (≤ periods; fewer when it slept through deadlines)."""
    p50_ms: float
    p99_ms: float
    max_ms: float
    late_fraction: float
    """Share of periods later than ``late_limit_ms``."""
    late_over_period_fraction: float
    """Share of periods later than one period (a loop at this period could not have run in time)."""
    late_limit_ms: float
    longest_stall_ms: float
    longest_stall_at_s: float
    """When the longest stall began [s, time.monotonic]; NaN without periods."""
    stall_threshold_ms: float
    stalls: tuple[Stall, ...] = field(default_factory=tuple)
    """Stalls longer than ``stall_threshold_ms``, in time order."""
    started_monotonic_s: float = math.nan
    """The first deadline [s, time.monotonic]."""
    stopped_monotonic_s: float = math.nan
    """The last wake [s, time.monotonic]."""

    def stalls_longer_than(self, seconds: float) -> list[Stall]:
        """The stalls longer than ``seconds`` (e.g. the board's watchdog)."""
        return [s for s in self.stalls if s.duration_ms > seconds * 1e3]

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: the fields, stalls as a list of dicts."""
        return asdict(self) | {"stalls": [asdict(s) for s in self.stalls]}


# -- pure statistics -------------------------------------------------------------------------------
def deadline_lateness_ns(deadlines_ns: np.ndarray, wakes_ns: np.ndarray, period_ns: int) -> np.ndarray:
    """Lateness [ns] of every grid deadline: each wake serves the deadline it slept to and every
    later grid deadline it passed (``deadline + j · period ≤ wake``), each late by wake − it.

    ``deadlines_ns[i]`` is the deadline wake ``i`` slept to; ``wakes_ns[i] ≥ deadlines_ns[i]``
    (an early wake counts as on time: lateness 0). The probe's next deadline is the first grid
    point after its wake, so no deadline is served twice.
    """
    deadlines = np.asarray(deadlines_ns, dtype=np.int64)
    wakes = np.asarray(wakes_ns, dtype=np.int64)
    if deadlines.shape != wakes.shape:
        raise ValueError(f"deadlines and wakes differ in length: {deadlines.shape} vs {wakes.shape}")
    if period_ns <= 0:
        raise ValueError(f"period must be positive, got {period_ns} ns")
    first_late = np.maximum(wakes - deadlines, 0)
    covered = first_late // period_ns + 1  # deadlines this wake served
    offsets = np.arange(int(covered.sum())) - np.repeat(np.cumsum(covered) - covered, covered)
    return np.repeat(first_late, covered) - offsets * period_ns


def stall_intervals(
    deadlines_ns: np.ndarray, wakes_ns: np.ndarray, threshold_ns: int, merge_gap_ns: int
) -> list[Stall]:
    """(deadline, wake) intervals of wakes later than ``threshold_ns``, in time order; an interval
    starting at most ``merge_gap_ns`` after the previous one ended is one stall with it (with the
    probe's gap of one period: the thread woke once, then stalled again at its next deadline)."""
    merged: list[list[int]] = []
    for deadline, wake in zip(np.asarray(deadlines_ns, dtype=np.int64), np.asarray(wakes_ns, dtype=np.int64)):
        if wake - deadline <= threshold_ns:
            continue
        if merged and deadline - merged[-1][1] <= merge_gap_ns:
            merged[-1][1] = int(wake)
        else:
            merged.append([int(deadline), int(wake)])
    return [Stall(start_monotonic_s=start * 1e-9, duration_ms=(end - start) * 1e-6) for start, end in merged]


def summarize(
    deadlines_ns: np.ndarray,
    wakes_ns: np.ndarray,
    period_s: float,
    priority: int = 0,
    realtime: bool = False,
    late_limit_s: float = LATE_LIMIT_S,
    stall_threshold_s: float = DEFAULT_STALL_THRESHOLD_S,
) -> FloorResult:
    """The :class:`FloorResult` of (deadline, wake) pairs [ns, time.monotonic_ns] at ``period_s``."""
    period_ns = round(period_s * 1e9)
    lateness_ns = deadline_lateness_ns(deadlines_ns, wakes_ns, period_ns)
    stalls = stall_intervals(deadlines_ns, wakes_ns, round(stall_threshold_s * 1e9), period_ns)
    common = {"period_s": period_s, "priority": priority, "realtime": realtime, "late_limit_ms": late_limit_s * 1e3,
              "stall_threshold_ms": stall_threshold_s * 1e3, "stalls": tuple(stalls)}  # fmt: skip
    if lateness_ns.size == 0:
        nan = math.nan
        return FloorResult(periods=0, wakes=0, p50_ms=nan, p99_ms=nan, max_ms=nan, late_fraction=nan,
                           late_over_period_fraction=nan, longest_stall_ms=nan, longest_stall_at_s=nan,
                           **common)  # fmt: skip
    late_ms = lateness_ns * 1e-6
    deadlines = np.asarray(deadlines_ns, dtype=np.int64)
    wakes = np.asarray(wakes_ns, dtype=np.int64)
    worst = int(np.argmax(wakes - deadlines))
    longest_ms, longest_at_s = float(wakes[worst] - deadlines[worst]) * 1e-6, float(deadlines[worst]) * 1e-9
    if stalls:
        longest = max(stalls, key=lambda s: s.duration_ms)
        if longest.duration_ms > longest_ms:
            longest_ms, longest_at_s = longest.duration_ms, longest.start_monotonic_s
    return FloorResult(
        periods=int(lateness_ns.size),
        wakes=int(deadlines.size),
        p50_ms=float(np.percentile(late_ms, 50)),
        p99_ms=float(np.percentile(late_ms, 99)),
        max_ms=float(late_ms.max()),
        late_fraction=float(np.mean(lateness_ns > late_limit_s * 1e9)),
        late_over_period_fraction=float(np.mean(lateness_ns > period_ns)),
        longest_stall_ms=longest_ms,
        longest_stall_at_s=longest_at_s,
        started_monotonic_s=float(deadlines[0]) * 1e-9,
        stopped_monotonic_s=float(wakes[-1]) * 1e-9,
        **common,
    )


# -- the probe -------------------------------------------------------------------------------------
class TimingFloor:
    """A thread sleeping to ``period_s`` deadlines at SCHED_FIFO ``priority``; ``start()``, then
    ``stop()`` → :class:`FloorResult`. One start per probe.

    Memory: 16 bytes per wake (two int64 arrays): 58 MB per hour at 1 kHz.
    """

    def __init__(
        self,
        period_s: float = 1e-3,
        priority: int = 0,
        late_limit_s: float = LATE_LIMIT_S,
        stall_threshold_s: float = DEFAULT_STALL_THRESHOLD_S,
    ) -> None:
        for name, value in (("period_s", period_s), ("late_limit_s", late_limit_s),
                            ("stall_threshold_s", stall_threshold_s)):  # fmt: skip
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"TimingFloor {name} must be a positive finite number of seconds, got {value!r}")
        if isinstance(priority, bool) or not isinstance(priority, int) or not 0 <= priority <= 99:
            raise ValueError(f"TimingFloor priority must be an integer in 0..99, got {priority!r}")
        self.period_s = float(period_s)
        self.priority = priority
        self.late_limit_s = late_limit_s
        self.stall_threshold_s = stall_threshold_s
        self.realtime = False
        self._deadlines_ns = array("q")
        self._wakes_ns = array("q")
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError("TimingFloor.start: a probe runs once; make a new one")
        self._thread = threading.Thread(target=self._run, name="timing-floor", daemon=True)
        self._thread.start()

    def stop(self) -> FloorResult:
        """Stop the thread (it ends at its next wake, within a period of a running machine) and
        return the floor of everything it recorded."""
        if self._thread is None:
            raise RuntimeError("TimingFloor.stop: the probe was never started")
        self._stop.set()
        self._thread.join()
        return self.result()

    def result(self) -> FloorResult:
        """The floor of the wakes recorded so far (safe while running: a consistent prefix)."""
        n = min(len(self._deadlines_ns), len(self._wakes_ns))
        # Slices are copies taken under the GIL: no buffer of the live arrays is exported (the
        # thread's append would fail on an array exporting one).
        return summarize(
            np.array(self._deadlines_ns[:n], dtype=np.int64),
            np.array(self._wakes_ns[:n], dtype=np.int64),
            self.period_s,
            self.priority,
            self.realtime,
            self.late_limit_s,
            self.stall_threshold_s,
        )

    def _run(self) -> None:
        # Only this thread: sched_setscheduler(0, ...) on Linux sets the calling thread.
        self.realtime = request_realtime(self.priority)
        period_ns = round(self.period_s * 1e9)
        deadline = time.monotonic_ns() + period_ns
        while not self._stop.is_set():
            for _ in range(3):  # bounded: time.sleep takes float seconds, which can end a µs early
                left = deadline - time.monotonic_ns()
                if left <= 0:
                    break
                time.sleep(left * 1e-9)  # CPython ≥ 3.11: clock_nanosleep to an absolute monotonic time
            wake = time.monotonic_ns()
            self._deadlines_ns.append(deadline)
            self._wakes_ns.append(wake)
            deadline += (max(wake - deadline, 0) // period_ns + 1) * period_ns  # the first grid point after the wake

"""Velocity from encoder counts: a windowed difference over the device clock.

At 2048 counts/rev one count is 3.07 mrad, so differentiating consecutive 1 kHz samples gives a
3 rad/s quantization step, far too coarse for the balance LQR (≈6 V per rad/s on α̇). Differencing
over a window W instead divides that step by W/1 ms at the cost of W/2 of delay; the default
W = 10 ms (one control period at 100 Hz) gives 0.3 rad/s steps and 5 ms of lag.
"""

from __future__ import annotations

import math
from collections import deque


class WindowedVelocity:
    """Estimate d(counts)/dt [rad/s] from (device time, counts) pairs fed in time order.

    ``update`` returns (rate, valid). After a gap in the samples longer than half the window the
    difference spans the gap (the average rate over it, the best there is) and is flagged invalid
    until a full window of samples after the gap has arrived.
    """

    def __init__(self, counts_per_rev: int = 2048, window_s: float = 0.01):
        if not window_s > 0 or not math.isfinite(window_s):
            raise ValueError(f"velocity window must be > 0 s, got {window_s!r}")
        self._rad_per_count = 2.0 * math.pi / counts_per_rev
        self.window_s = window_s
        self._history: deque[tuple[float, int]] = deque()
        self._invalid_until = -math.inf

    def reset(self) -> None:
        self._history.clear()
        self._invalid_until = -math.inf

    def update(self, time_s: float, counts: int) -> tuple[float, bool]:
        history = self._history
        if not history or time_s - history[-1][0] > 0.5 * self.window_s:
            self._invalid_until = time_s + self.window_s
        history.append((time_s, counts))
        # Keep the newest sample older than the window as the far end of the difference; the
        # 1e-9 s slack keeps µs time stamps times 1e-6 from flipping the window by a sample.
        while len(history) > 2 and time_s - history[1][0] >= self.window_s - 1e-9:
            history.popleft()
        t0, c0 = history[0]
        dt = time_s - t0
        if dt <= 0.0:
            return 0.0, False
        return (counts - c0) * self._rad_per_count / dt, time_s >= self._invalid_until - 1e-9

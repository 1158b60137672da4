"""When the steps of one activation happen, relative to the start of the enable sequence.

For the intermittent where nothing reached the board within its 50 ms watchdog after enable: the
plant node notes when it began catching up, sent the first joint state, began enabling and saw the
enable confirmed (:meth:`StartupTimeline.begin`), and the device loop adds its first steps (thread
running, first sample read, first write: ``PlantLoop``'s ``on_step``). The line is logged once per
activation, at the first write or at a fault before it, e.g.::

    after the enable sequence began: catch-up began -3.1 ms, first joint state sent -1.2 ms,
    enable confirmed +0.4 ms, device thread running +0.6 ms, first sample read +1.1 ms, ...

Times are ``time.monotonic()`` [s]; the line shows them in ms from the step named :data:`REFERENCE`.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

REFERENCE = "enabled"
"""The step the others are timed from: the start of ``Device.enable``."""


def format_steps(steps_at: dict[str, float]) -> str:
    """``name ±x.x ms, …`` of every step but :data:`REFERENCE`, in ms from it (nan when it is missing)."""
    steps = dict(steps_at)
    reference = steps.pop(REFERENCE, math.nan)
    return ", ".join(f"{name} {(t - reference) * 1e3:+.1f} ms" for name, t in steps.items())


class StartupTimeline:
    """The steps of one activation, logged once through ``log(line)``.

    Thread-safe where it must be: :meth:`mark` runs on the device thread, :meth:`report` on the
    device thread (its first write) or on whichever thread met a fault; the first caller of
    :meth:`report` takes the steps, a later one (or one before :meth:`begin`) finds nothing.
    """

    def __init__(self, log: Callable[[str], None]) -> None:
        self._log = log
        self._steps: dict[str, float] | None = None
        self._lock = threading.Lock()

    def begin(self, steps_at: dict[str, float]) -> None:
        """Start a timeline with the activation's steps (name → time.monotonic(); one is :data:`REFERENCE`)."""
        with self._lock:
            self._steps = dict(steps_at)

    def mark(self, step: str, last: bool = False) -> None:
        """Note the first time ``step`` happens; ``last`` (the first write): log the timeline now."""
        steps = self._steps
        if steps is None or step in steps:
            return
        steps[step] = time.monotonic()
        if last:
            self.report()

    def report(self, ending: str = "", **more_steps: float) -> bool:
        """Log the timeline (with ``more_steps``: name → time.monotonic(), and ``ending`` after it)
        unless it was logged already; True if this call logged it."""
        with self._lock:
            steps, self._steps = self._steps, None
        if steps is None:
            return False
        # a copy (taken in C, under the GIL): the device thread may still be adding to the dict
        self._log(f"after the enable sequence began: {format_steps(dict(steps) | more_steps)}{ending}")
        return True

"""The board's command watchdog, which tells a silent host from the board's own stalls.

A real QUBE board turns its amplifier off when no valid command has arrived for
``timeout_s`` (50 ms). The virtual board runs as a process on the host's machine, and that machine
can stop it (a busy core, a paused VM: measured stalls of 40–66 ms despite SCHED_FIFO). While the
board is not running it reads nothing; the host's commands wait in the transport (the pty) and are
read when it runs again. Counted against the host, such a stall trips the watchdog on a host that
never fell silent.

So the watchdog measures host silence on the time the board was running: the time since the last
valid command, minus the board's own stalls since then (intervals it reports with
:meth:`BoardWatchdog.board_stalled`). It expires only when the host was silent for ``timeout_s``
while the board was running. With no stall the verdict is the plain one (silence > timeout); a stall
extends the deadline by exactly its length. A check that the plain rule would have failed but the
stall excused is reported as :attr:`Verdict.EXCUSED`, so the board can count them.

All times are device seconds on one clock, passed in by the caller (pure: tests drive it on a
simulated clock). Contract: checks come in non-decreasing time, and a stall is reported before the
board's checks pass its start (the board learns of a stall when it wakes, before it integrates
through it), stalls in time order.
"""

from __future__ import annotations

import enum
import math


class Verdict(enum.Enum):
    FED = "fed"
    """A valid command arrived within the timeout (of running time and of plain time)."""
    EXCUSED = "excused"
    """Silent for more than the timeout of plain time, but not of running time: the board's own stall."""
    EXPIRED = "expired"
    """Silent for more than the timeout while the board was running: turn the amplifier off."""


class BoardWatchdog:
    """No valid command for ``timeout_s`` [s] of the board's running time: expired."""

    def __init__(self, timeout_s: float) -> None:
        if not (isinstance(timeout_s, (int, float)) and math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"BoardWatchdog.timeout_s must be a finite time > 0 s, got {timeout_s!r}")
        self.timeout_s = float(timeout_s)
        self.last_command_s = -math.inf
        self._excused_before_s = 0.0
        """Own stall time after the last command, in stalls before the current one [s]."""
        self._stall: tuple[float, float] | None = None
        """The latest stall (start, end) after the last command [s]: checks may still fall in it."""

    def command(self, now_s: float) -> None:
        """A valid command arrived at ``now_s``: silence starts again from here."""
        self.last_command_s = now_s
        self._excused_before_s = 0.0
        if self._stall is not None and self._stall[1] > now_s:
            self._stall = (max(self._stall[0], now_s), self._stall[1])
        else:
            self._stall = None

    def board_stalled(self, start_s: float, end_s: float) -> None:
        """The board was not running from ``start_s`` to ``end_s`` (its wake-up was that late)."""
        start_s = max(start_s, self.last_command_s)
        if self._stall is not None:
            previous_start, previous_end = self._stall
            self._excused_before_s += previous_end - previous_start
            start_s = max(start_s, previous_end)  # an overlap is counted once
        self._stall = (start_s, end_s) if end_s > start_s else None

    def silence_s(self, now_s: float) -> float:
        """Time since the last valid command during which the board was running [s]."""
        excused = self._excused_before_s
        if self._stall is not None:
            excused += max(0.0, min(self._stall[1], now_s) - self._stall[0])
        return now_s - self.last_command_s - excused

    def check(self, now_s: float) -> Verdict:
        """The watchdog's verdict at ``now_s`` (for the period that starts then)."""
        if now_s - self.last_command_s <= self.timeout_s:
            return Verdict.FED
        return Verdict.EXPIRED if self.silence_s(now_s) > self.timeout_s else Verdict.EXCUSED

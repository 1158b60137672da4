"""Policy-side safety cutoffs (the real rig's isDone): decide, per sample, whether the policy's
voltage may reach the motor, and latch to 0 V on the first fault until a deliberate rearm.

Pure (no ROS): the policy node feeds it what it sees and publishes what it decides.

| reason                    | condition (checked on every sample unless noted)                          |
| ------------------------- | ------------------------------------------------------------------------- |
| ``arm_limit``             | \\|θ\\| > ``arm_limit_deg`` (θ as in :mod:`rl_hil.plants.qube`, 0 = centre)   |
| ``voltage_band``          | \\|requested V\\| > ``voltage_band_v`` (the actor asked for more than the band) |
| ``non_finite_observation``| θ, α, θ̇ or α̇ is NaN/inf (or the message could not be decoded)            |
| ``non_finite_action``     | the actor output or the requested voltage is NaN/inf                      |
| ``stale_sample``          | a gap of more than ``max_sample_gap_s``: no new sample for that long (the |
|                           | periodic check), or between two samples' stamps (device time), or between |
|                           | two arrivals (host time), or between two periodic checks (the node itself |
|                           | did not run: a SIGSTOP, a stalled process)                                |
| ``repeated_sample``       | the sample's stamp equals the previous sample's                           |
| ``out_of_order_sample``   | the sample's stamp is older than the previous sample's                    |
| ``missed_deadline``       | ``late_commands_to_cutoff`` late commands in a row, or one command older  |
|                           | than ``hard_deadline_s`` (see "Deadlines")                                |

Latching: the first fault latches its reason (and :attr:`SafetyMonitor.latch_detail` says what was
seen); every later decision is 0 V with that reason, until :meth:`SafetyMonitor.rearm` succeeds.
Rearm refuses while a condition is still visible: the last sample (within ``max_sample_gap_s``)
had a fault, or no sample arrived for ``max_sample_gap_s``. Nothing else un-latches — not a good
sample, not time. A gap always latches: a node that was frozen never resumes driving by itself.

Deadlines (the policy of docs/ros2.md, "Deadlines"; in the spirit of ros2_control's controller
manager, which counts overruns and carries on). A command's **age** is the host time from the
sample's publication to the command going out. The monitor estimates when each sample was
published from its device stamp: host arrival minus stamp has a lower envelope, the fastest
transport of the last :data:`ENVELOPE_WINDOW_S` of device time (a sliding minimum); the age is
``now − (stamp + envelope)``, never less than the time since arrival. So the age counts DDS
transport and executor queueing beyond the recent fastest, as well as the policy's own work: what
matters to the motor. The window lets the estimate follow what is not the policy's doing and
lasts: a device clock drifting against the host's, and a board that serves its own ticks late for
seconds (a virtual board on a slow VM: its stalls are the board's, not the host's). A gap
(``stale_sample``) restarts the estimate (the clocks' relation may have changed: a board that
restarted).

- age > ``deadline_s``: the command is **late**. Counted (``late_commands``, ``worst_command_age_s``
  in the diagnostics) and sent: one late command is late, not a fault. The plant decides whether a
  late command is still fresh enough to apply (its ``command_max_age_s``).
- ``late_commands_to_cutoff`` late commands in a row: a sustained overrun, ``missed_deadline``.
- age > ``hard_deadline_s`` (default 50 ms, the board's watchdog): the sample is one the board has
  given up on, ``missed_deadline`` at once. This bound is judged on the **absolute** age: against
  the fastest transport since the loop started (or since the last gap), allowed to drift only
  :data:`CLOCK_DRIFT_ALLOWANCE`, so lateness that builds up too slowly for the window to show
  (a queue that grows) still meets it. A board that steps to lagging by more than ``deadline_s``
  and stays there is late for ``late_commands_to_cutoff`` commands before the window forgets the
  old minimum: that latches, as it should when the lag arrives at once.

Stamps are integer nanoseconds of device time (compared exactly); arrival and "now" times are host
seconds from one monotonic clock (``time.monotonic()``); the two meet only in the age estimate.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from functools import cached_property

from rl_hil.config.checks import ConfigError
from rl_hil.config.parameters import check_range, parameter
from rl_hil.plants.qube import ARM_TRAVEL_DEG
from rl_hil.wire.protocol import VOLTAGE_LIMIT_V

CUTOFF_REASONS = (
    "arm_limit",
    "voltage_band",
    "non_finite_observation",
    "non_finite_action",
    "stale_sample",
    "repeated_sample",
    "out_of_order_sample",
    "missed_deadline",
)
"""Reason names, in the order that defines their codes (:func:`cutoff_code`)."""


CLOCK_DRIFT_ALLOWANCE = 1e-4
"""How fast the absolute envelope (the hard bound's) may drift later, in seconds per second of
device time (100 ppm: far above a crystal's drift against the host's, far below any lateness worth
a cutoff)."""

ENVELOPE_WINDOW_S = 1.0
"""Device time over which the fastest transport (arrival − stamp) is taken as the envelope [s]:
long against a burst of lateness (tens of periods at 100 Hz), short against a board that lags its
own schedule for minutes."""


def cutoff_code(reason: str | None) -> int:
    """The ``policy/detail`` cutoff code: 0 for none, else index in :data:`CUTOFF_REASONS` + 1."""
    return 0 if reason is None else CUTOFF_REASONS.index(reason) + 1


@dataclass(frozen=True)
class SafetyLimits:
    """Thresholds of the cutoffs (defaults: the QUBE-Servo 2's arm travel and the wire protocol's
    ±:data:`~rl_hil.wire.protocol.VOLTAGE_LIMIT_V` amplifier). The policy node's parameters of the
    same names (docs/parameters.md)."""

    arm_limit_deg: float = parameter(
        ARM_TRAVEL_DEG, "|arm angle θ| beyond this cuts off (default: the QUBE's travel)", unit="deg", low=1.0, high=180.0
    )
    voltage_band_v: float = parameter(
        VOLTAGE_LIMIT_V, "|actor's requested V| beyond this cuts off (exploration noise excluded)", unit="V", low=0.1, high=24.0
    )
    saturation_v: float = parameter(
        VOLTAGE_LIMIT_V, "commands are clamped to ±this; at most the policy's plant limit", unit="V", low=0.1, high=24.0
    )
    max_sample_gap_s: float = parameter(
        0.05,
        "longest gap before stale_sample: between arrivals and between the periodic checks (host time), "
        "between sample stamps (device time); the board's watchdog is 50 ms",
        unit="s",
        low=0.001,
        high=10.0,
    )
    deadline_s: float = parameter(
        0.01,
        "a command older than this (its age, from the sample's publication) is late: counted, not a fault; "
        "one period at 100 Hz",
        unit="s",
        low=1e-4,
        high=1.0,
    )
    late_commands_to_cutoff: int = parameter(10, "late commands in a row that latch missed_deadline", low=1, high=10_000)
    hard_deadline_s: float = parameter(
        0.05,
        "a single command older than this latches missed_deadline (>= deadline_s; the board's 50 ms watchdog)",
        unit="s",
        low=1e-4,
        high=1.0,
    )

    def __post_init__(self) -> None:
        check_range(self)
        if self.hard_deadline_s < self.deadline_s:
            raise ConfigError(
                f"SafetyLimits.hard_deadline_s ({self.hard_deadline_s} s) must be >= deadline_s ({self.deadline_s} s)"
            )

    @cached_property
    def arm_limit_rad(self) -> float:
        """|θ| beyond this cuts off [rad] (``arm_limit_deg`` in radians; computed once, not per sample)."""
        return math.radians(self.arm_limit_deg)


@dataclass(frozen=True, slots=True)
class Decision:
    """What to command for one sample (or one stale check)."""

    command_v: float
    """The voltage to publish [V]: the requested voltage clamped to ±saturation, 0.0 while latched."""
    cutoff: str | None
    """The latched reason (the first fault since the last rearm), or None."""
    newly_latched: bool
    """True only for the decision that latched ``cutoff`` (report it at once)."""


_ZERO_NOT_LATCHED = Decision(0.0, None, False)


class SafetyMonitor:
    """The isDone logic with latching. Per sample, call in order::

        monitor.begin_sample(stamp_ns, arrival_s)          # repeated / out of order
        if monitor.check_state(theta, alpha, theta_dot, alpha_dot):   # True: finite state
            raw, requested = runtime.act(...)
        decision = monitor.finish_sample(raw, requested, now_s)  # action checks, deadline, clamp

    and :meth:`check_stale` periodically (a timer). Call :meth:`start` when the loop starts so
    that "no sample at all" counts as stale too.

    Counters: ``cutoff_counts[reason]`` counts latch events (once per latch, by its first
    reason); ``samples`` counts samples seen; ``rejected_samples`` those answered with 0 V (a fault
    of their own or the latch); ``rearms`` successful rearms; ``late_commands`` commands older than
    ``deadline_s`` (``consecutive_late`` of them in a row now); ``worst_command_age_s`` the oldest.
    """

    def __init__(
        self, limits: SafetyLimits | None = None, latched: str | None = None, judge_deadlines: bool = True
    ) -> None:
        """``latched``: start latched on this reason (a node that is reconfigured carries its latch
        over, so that only :meth:`rearm` ever clears a cutoff). ``judge_deadlines=False``: offline
        replay, where arrival times are a recorder's and the candidate's compute time on the rig is
        unknown, so no command is late."""
        if latched is not None and latched not in CUTOFF_REASONS:
            raise ValueError(f"latched must be one of {CUTOFF_REASONS} or None, got {latched!r}")
        self.limits = limits if limits is not None else SafetyLimits()
        self.judge_deadlines = bool(judge_deadlines)
        self.cutoff_counts: dict[str, int] = dict.fromkeys(CUTOFF_REASONS, 0)
        self.samples = 0
        self.rejected_samples = 0
        self.rearms = 0
        self._latched: str | None = latched
        self._latched_at_sample = 0
        """``samples`` when the latch was set: rearm needs a sample seen after it."""
        self._last_stamp_ns: int | None = None
        self._last_arrival_s: float | None = None
        self._started_s: float | None = None
        self._grace_s = 0.0
        self._arrived_since_start = False
        # Faults seen on the most recent sample: what rearm checks ("is the condition gone?").
        self._sample_faults: list[str] = []
        self._last_theta = math.nan
        self._in_sample = False
        self._latched_this_sample = False
        self.latch_detail = ""
        """What the latching fault saw (empty while not latched), for the operator's message."""
        self.late_commands = 0
        self.consecutive_late = 0
        self.worst_command_age_s = 0.0
        # Gap references since start(): the previous sample's stamp and arrival, the last check.
        self._gap_stamp_ns: int | None = None
        self._gap_arrival_s: float | None = None
        self._last_check_s: float | None = None
        # Lower envelope of (arrival − stamp) [s] and the stamp it was last moved at (the age estimate).
        self._envelope: deque[tuple[int, float]] = deque()
        """(stamp ns, arrival − stamp s) with increasing offsets: the sliding window's minimum first."""
        self._absolute: tuple[int, float] | None = None
        """(stamp ns, offset s) of the fastest transport since start or the last gap (drifting)."""

    # -- state ---------------------------------------------------------------------------------

    @property
    def latched(self) -> str | None:
        """The latched reason, or None when commands may pass."""
        return self._latched

    @property
    def last_stamp_ns(self) -> int | None:
        """Newest sample stamp seen [ns of device time] (out-of-order samples do not move it back)."""
        return self._last_stamp_ns

    @property
    def last_arrival_s(self) -> float | None:
        """Host time of the last sample's arrival [s] (None before the first)."""
        return self._last_arrival_s

    def counters(self) -> dict[str, int]:
        """All counters as one flat mapping (for diagnostics)."""
        out = {f"cutoff_{reason}": count for reason, count in self.cutoff_counts.items()}
        out.update(
            samples=self.samples,
            rejected_samples=self.rejected_samples,
            rearms=self.rearms,
            late_commands=self.late_commands,
            consecutive_late=self.consecutive_late,
        )
        return out

    def _trip(self, reason: str, detail: str = "") -> None:
        self._sample_faults.append(reason)
        if self._latched is None:
            self._latch(reason, detail)
            self._latched_this_sample = True

    def _latch(self, reason: str, detail: str) -> None:
        self._latched = reason
        self.latch_detail = detail
        self._latched_at_sample = self.samples
        self.cutoff_counts[reason] += 1

    # -- per sample ----------------------------------------------------------------------------

    def start(self, now_s: float, grace_s: float = 0.0) -> None:
        """The loop starts at host time ``now_s`` [s]: the stale clock runs from here, and the first
        sample may take ``grace_s`` [s] longer than ``max_sample_gap_s`` (discovery). Keeps a latch."""
        self._started_s = float(now_s)
        self._grace_s = max(0.0, float(grace_s))
        self._arrived_since_start = False
        # What came before a (re)start is not a gap of this run: the references start afresh.
        self._gap_stamp_ns = self._gap_arrival_s = None
        self._last_check_s = self._started_s
        self._envelope.clear()
        self._absolute = None
        self.consecutive_late = 0

    def begin_sample(self, stamp_ns: int, arrival_s: float) -> None:
        """A sample stamped ``stamp_ns`` (device time, integer ns) arrived at host time ``arrival_s``."""
        self._in_sample = True
        self._latched_this_sample = False
        self._sample_faults = []
        self._last_theta = math.nan
        self.samples += 1
        arrival_s = float(arrival_s)
        self._last_arrival_s = arrival_s
        self._arrived_since_start = True
        stamp_ns = int(stamp_ns)
        previous = self._last_stamp_ns
        if previous is not None and stamp_ns == previous:
            self._trip("repeated_sample")
        elif previous is not None and stamp_ns < previous:
            self._trip("out_of_order_sample")
        else:
            self._last_stamp_ns = stamp_ns
            self._check_gaps(stamp_ns, arrival_s)
            self._track_envelope(stamp_ns, arrival_s)

    def _check_gaps(self, stamp_ns: int, arrival_s: float) -> None:
        """``stale_sample`` on a gap since the previous sample: in device time between stamps, in
        host time between arrivals. A process that was stopped and continued shows both."""
        gap_max = self.limits.max_sample_gap_s
        gap = ""
        if self._gap_stamp_ns is not None:
            stamp_gap_s = (stamp_ns - self._gap_stamp_ns) * 1e-9
            if stamp_gap_s > gap_max:
                gap = f"{stamp_gap_s:.3f} s of device time between two samples (> max_sample_gap_s {gap_max} s)"
        if not gap and self._gap_arrival_s is not None:
            arrival_gap_s = arrival_s - self._gap_arrival_s
            if not arrival_gap_s <= gap_max:
                gap = f"{arrival_gap_s:.3f} s of host time between two arrivals (> max_sample_gap_s {gap_max} s)"
        if gap:
            self._trip("stale_sample", gap)
            # Across a discontinuity the two clocks' relation is learnt afresh (a board that restarted).
            self._envelope.clear()
            self._absolute = None
        self._gap_stamp_ns, self._gap_arrival_s = stamp_ns, arrival_s

    def _track_envelope(self, stamp_ns: int, arrival_s: float) -> None:
        """The sliding minimum of arrival − stamp [s] over :data:`ENVELOPE_WINDOW_S` (a monotonic deque)."""
        offset_s = arrival_s - stamp_ns * 1e-9
        if not _finite(offset_s):
            return
        window = self._envelope
        while window and window[-1][1] >= offset_s:
            window.pop()
        window.append((stamp_ns, offset_s))
        oldest = stamp_ns - round(ENVELOPE_WINDOW_S * 1e9)
        while window[0][0] < oldest:
            window.popleft()
        absolute = self._absolute
        if absolute is None or offset_s <= self._absolute_offset_s(stamp_ns):
            self._absolute = (stamp_ns, offset_s)

    def _absolute_offset_s(self, stamp_ns: int) -> float:
        """The absolute envelope at ``stamp_ns``: its minimum plus the drift allowed since [s]."""
        assert self._absolute is not None
        since_ns, offset_s = self._absolute
        return offset_s + max(0, stamp_ns - since_ns) * 1e-9 * CLOCK_DRIFT_ALLOWANCE

    def absolute_age_s(self, now_s: float) -> float:
        """:meth:`command_age_s` against the absolute envelope (the hard bound's) [s]."""
        stamp = self._last_stamp_ns
        return self._age_s(now_s, None if self._absolute is None or stamp is None else self._absolute_offset_s(stamp))

    def command_age_s(self, now_s: float) -> float:
        """Age of a command sent at host time ``now_s`` answering the newest sample [s]: from the
        sample's estimated publication (its stamp plus the envelope), at least the time since its
        arrival; inf before any sample."""
        return self._age_s(now_s, self._envelope[0][1] if self._envelope else None)

    def _age_s(self, now_s: float, envelope_s: float | None) -> float:
        """``now_s`` − the newest sample's publication estimated as stamp + ``envelope_s``, at least
        the time since its arrival (all of it when there is no envelope yet); inf before any sample."""
        arrival, stamp = self._last_arrival_s, self._last_stamp_ns
        if arrival is None or stamp is None or not _finite(now_s):
            return math.inf
        since_arrival = now_s - arrival
        return since_arrival if envelope_s is None else max(since_arrival, now_s - (stamp * 1e-9 + envelope_s))

    def check_state(self, theta: float, alpha: float, theta_dot: float, alpha_dot: float) -> bool:
        """Check the sample's state (rad, rad/s); True if it is finite (the action may be computed)."""
        if not (_finite(theta) and _finite(alpha) and _finite(theta_dot) and _finite(alpha_dot)):
            self._trip("non_finite_observation")
            return False
        self._last_theta = float(theta)
        if abs(theta) > self.limits.arm_limit_rad:
            self._trip("arm_limit")
        return True

    def finish_sample(
        self, raw_action: float, requested_v: float, now_s: float, exploration_v: float = 0.0
    ) -> Decision:
        """Check the actor output and the requested voltage [V], and the deadline (``now_s``: host
        time just before publishing [s]); return what to publish for this sample.

        ``exploration_v``: exploration noise to add to the actor's voltage [V]. The band judges the
        actor's own request (noise on a saturated actor must not read as a faulty actor); the sum
        is clamped to ±min(saturation, band), so noise never sends more than the band allows, and
        a cutoff zeroes it with the rest."""
        if not self._in_sample:
            raise RuntimeError("finish_sample without begin_sample")
        self._in_sample = False
        if not (_finite(raw_action) and _finite(requested_v)):
            if "non_finite_observation" not in self._sample_faults:  # no action was computed then
                self._trip("non_finite_action")
        elif abs(requested_v) > self.limits.voltage_band_v:
            self._trip("voltage_band")
        elif not _finite(exploration_v):
            self._trip("non_finite_action")
        if self.judge_deadlines:
            self._judge_deadline(now_s)
        if self._latched is not None:
            self.rejected_samples += 1
            return Decision(0.0, self._latched, self._latched_this_sample)
        # With noise the sum may exceed what the actor asked for: it stays inside the band as well.
        limit = (
            self.limits.saturation_v
            if exploration_v == 0.0
            else min(self.limits.saturation_v, self.limits.voltage_band_v)
        )
        return Decision(min(max(float(requested_v) + float(exploration_v), -limit), limit), None, False)

    def _judge_deadline(self, now_s: float) -> None:
        """Count a late command; latch ``missed_deadline`` on a sustained overrun or one beyond the
        hard bound (module docstring, "Deadlines")."""
        limits = self.limits
        age, absolute = self.command_age_s(now_s), self.absolute_age_s(now_s)
        if not (_finite(age) and _finite(absolute)):
            self._trip("missed_deadline", "the host clock gave no finite time")
            return
        self.worst_command_age_s = max(self.worst_command_age_s, age)
        if absolute > limits.hard_deadline_s:
            self.late_commands += 1
            self.consecutive_late += 1
            self._trip(
                "missed_deadline", f"a command {absolute * 1e3:.1f} ms old (> hard_deadline_s {limits.hard_deadline_s} s)"
            )
            return
        if age <= limits.deadline_s:
            self.consecutive_late = 0
            return
        self.late_commands += 1
        self.consecutive_late += 1
        if self.consecutive_late >= limits.late_commands_to_cutoff:
            self._trip(
                "missed_deadline",
                f"{self.consecutive_late} late commands in a row (> deadline_s {limits.deadline_s} s; "
                f"the last {age * 1e3:.1f} ms old)",
            )

    def check_stale(self, now_s: float) -> Decision:
        """Periodic check at host time ``now_s`` [s]. Latches ``stale_sample`` when no sample (and no
        :meth:`start`) for longer than ``max_sample_gap_s``, or when the previous check is longer
        ago than that (the node itself did not run). ``command_v`` is always 0.0: a timer never
        commands voltage."""
        gap_max = self.limits.max_sample_gap_s
        previous_check, self._last_check_s = self._last_check_s, now_s
        detail = ""
        if self.is_stale(now_s):
            last = self._last_arrival_s if self._arrived_since_start else None
            gap = now_s - (last if last is not None else self._started_s) if _finite(now_s) else math.inf
            detail = f"no sample for {gap:.3f} s (> max_sample_gap_s {gap_max} s)"
        elif previous_check is not None and _finite(now_s) and now_s - previous_check > gap_max:
            detail = f"the node did not run for {now_s - previous_check:.3f} s (> max_sample_gap_s {gap_max} s)"
        if detail:
            newly = self._latched is None
            if newly:
                self._latch("stale_sample", detail)
            return Decision(0.0, self._latched, newly)
        return Decision(0.0, self._latched, False) if self._latched is not None else _ZERO_NOT_LATCHED

    def is_stale(self, now_s: float) -> bool:
        """True when the last arrival since :meth:`start` is more than ``max_sample_gap_s`` before
        ``now_s`` (before the first one: :meth:`start` plus its grace plus ``max_sample_gap_s``)."""
        if self._started_s is None:
            return False  # not started: nothing is expected yet
        if not _finite(now_s):
            return True
        if not self._arrived_since_start or self._last_arrival_s is None:
            return now_s - self._started_s > self._grace_s + self.limits.max_sample_gap_s
        return now_s - self._last_arrival_s > self.limits.max_sample_gap_s

    # -- rearm ---------------------------------------------------------------------------------

    def rearm(self, now_s: float) -> tuple[bool, str]:
        """Clear the latch if its condition is gone; (ok, message for the user)."""
        if self._latched is None:
            return True, "not latched: nothing to clear"
        if self._sample_faults:
            detail = ", ".join(dict.fromkeys(self._sample_faults))
            if "arm_limit" in self._sample_faults:
                theta_deg, limit_deg = math.degrees(abs(self._last_theta)), self.limits.arm_limit_deg
                detail += f" (|θ| = {theta_deg:.1f}° > {limit_deg:.1f}°)"
            return False, f"refused: latched on {self._latched}; the last sample still shows {detail}"
        if not self._arrived_since_start or self._last_stamp_ns is None or self.samples <= self._latched_at_sample:
            return False, f"refused: latched on {self._latched} and no sample has arrived since"
        if self.is_stale(now_s):
            gap = now_s - self._last_arrival_s if _finite(now_s) and self._last_arrival_s is not None else math.inf
            return False, (
                f"refused: latched on {self._latched}; no sample for {gap:.3f} s "
                f"(> max_sample_gap_s {self.limits.max_sample_gap_s} s)"
            )
        reason = self._latched
        self._latched = None
        self.latch_detail = ""
        self.consecutive_late = 0
        self.rearms += 1
        return True, f"rearmed (was latched on {reason})"


def _finite(x: object) -> bool:
    """A finite real number (Python or numpy scalar); anything else, NaN or inf is not."""
    try:
        return math.isfinite(x)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False


def check_saturation(
    limits: SafetyLimits, plant_limit_v: float, where: str = "saturation_v", error: type[ValueError] = ConfigError
) -> None:
    """Refuse a clamp wider than the policy's plant limit (``PolicyRuntime.voltage_limit_v``): the
    policy node, the lockstep loop and replay all run a policy behind ``limits``. Raises ``error``
    naming ``where`` (the parameter or field as the caller's user knows it)."""
    if limits.saturation_v > plant_limit_v:
        raise error(f"{where} {limits.saturation_v} V exceeds the policy's plant limit {plant_limit_v} V")


__all__ = ["CUTOFF_REASONS", "Decision", "SafetyLimits", "SafetyMonitor", "check_saturation", "cutoff_code"]

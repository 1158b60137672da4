"""Policy-side safety cutoffs (the real rig's isDone): decide, per sample, whether the policy's
voltage may reach the motor, and latch to 0 V on the first fault until a deliberate rearm.

Pure (no ROS): the policy node feeds it what it sees and publishes what it decides.

| reason                    | condition (checked on every sample unless noted)                          |
| ------------------------- | ------------------------------------------------------------------------- |
| ``arm_limit``             | \\|θ\\| > ``arm_limit_rad`` (θ as in :mod:`rl_hil.plants.qube`, 0 = centre)   |
| ``voltage_band``          | \\|requested V\\| > ``voltage_band_v`` (the actor asked for more than the band) |
| ``non_finite_observation``| θ, α, θ̇ or α̇ is NaN/inf (or the message could not be decoded)            |
| ``non_finite_action``     | the actor output or the requested voltage is NaN/inf                      |
| ``stale_sample``          | no new sample for ``max_sample_gap_s`` of host time (periodic check)      |
| ``repeated_sample``       | the sample's stamp equals the previous sample's                           |
| ``out_of_order_sample``   | the sample's stamp is older than the previous sample's                    |
| ``missed_deadline``       | host time from the sample's arrival to the command exceeds ``deadline_s`` |

Latching: the first fault latches its reason; every later decision is 0 V with that reason, until
:meth:`SafetyMonitor.rearm` succeeds. Rearm refuses while a condition is still visible: the last
sample (within ``max_sample_gap_s``) had a fault, or no sample arrived for ``max_sample_gap_s``.
Nothing else un-latches — not a good sample, not time.

Stamps are integer nanoseconds of device time (compared exactly); arrival and "now" times are host
seconds from one monotonic clock (``time.monotonic()``); the monitor never compares the two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from rl_hil._validation import require_positive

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


def cutoff_code(reason: str | None) -> int:
    """The ``policy/detail`` cutoff code: 0 for none, else index in :data:`CUTOFF_REASONS` + 1."""
    return 0 if reason is None else CUTOFF_REASONS.index(reason) + 1


@dataclass(frozen=True)
class SafetyLimits:
    """Thresholds of the cutoffs (defaults: the QUBE-Servo 2's arm travel and ±12 V amplifier)."""

    arm_limit_rad: float = math.radians(150.0)
    """|θ| beyond this cuts off [rad]."""
    voltage_band_v: float = 12.0
    """|requested V| beyond this cuts off [V]."""
    saturation_v: float = 12.0
    """Commands are clamped to ±this [V]."""
    max_sample_gap_s: float = 0.05
    """Longest host-time gap between sample arrivals before ``stale_sample`` [s] (the board's
    watchdog is 50 ms)."""
    deadline_s: float = 0.005
    """Longest host time from a sample's arrival to its command [s]."""

    def __post_init__(self) -> None:
        require_positive(self, "arm_limit_rad", "voltage_band_v", "saturation_v", "max_sample_gap_s", "deadline_s")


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
    of their own or the latch); ``rearms`` successful rearms.
    """

    def __init__(self, limits: SafetyLimits | None = None, latched: str | None = None) -> None:
        """``latched``: start latched on this reason (a node that is reconfigured carries its latch
        over, so that only :meth:`rearm` ever clears a cutoff)."""
        if latched is not None and latched not in CUTOFF_REASONS:
            raise ValueError(f"latched must be one of {CUTOFF_REASONS} or None, got {latched!r}")
        self.limits = limits if limits is not None else SafetyLimits()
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
        out.update(samples=self.samples, rejected_samples=self.rejected_samples, rearms=self.rearms)
        return out

    def _trip(self, reason: str) -> None:
        self._sample_faults.append(reason)
        if self._latched is None:
            self._latched = reason
            self._latched_at_sample = self.samples
            self.cutoff_counts[reason] += 1
            self._latched_this_sample = True

    # -- per sample ----------------------------------------------------------------------------

    def start(self, now_s: float, grace_s: float = 0.0) -> None:
        """The loop starts at host time ``now_s`` [s]: the stale clock runs from here, and the first
        sample may take ``grace_s`` [s] longer than ``max_sample_gap_s`` (discovery). Keeps a latch."""
        self._started_s = float(now_s)
        self._grace_s = max(0.0, float(grace_s))
        self._arrived_since_start = False

    def begin_sample(self, stamp_ns: int, arrival_s: float) -> None:
        """A sample stamped ``stamp_ns`` (device time, integer ns) arrived at host time ``arrival_s``."""
        self._in_sample = True
        self._latched_this_sample = False
        self._sample_faults = []
        self._last_theta = math.nan
        self.samples += 1
        self._last_arrival_s = float(arrival_s)
        self._arrived_since_start = True
        stamp_ns = int(stamp_ns)
        previous = self._last_stamp_ns
        if previous is not None and stamp_ns == previous:
            self._trip("repeated_sample")
        elif previous is not None and stamp_ns < previous:
            self._trip("out_of_order_sample")
        else:
            self._last_stamp_ns = stamp_ns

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
        arrival = self._last_arrival_s
        if not (_finite(now_s) and arrival is not None and now_s - arrival <= self.limits.deadline_s):
            self._trip("missed_deadline")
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

    def check_stale(self, now_s: float) -> Decision:
        """Periodic check at host time ``now_s`` [s]. Latches ``stale_sample`` when no sample (and no
        :meth:`start`) for longer than ``max_sample_gap_s``. ``command_v`` is always 0.0: a timer
        never commands voltage."""
        if self.is_stale(now_s):
            newly = self._latched is None
            if newly:
                self._latched = "stale_sample"
                self._latched_at_sample = self.samples
                self.cutoff_counts["stale_sample"] += 1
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
                theta_deg, limit_deg = math.degrees(abs(self._last_theta)), math.degrees(self.limits.arm_limit_rad)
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
        self.rearms += 1
        return True, f"rearmed (was latched on {reason})"


def _finite(x: object) -> bool:
    """A finite real number (Python or numpy scalar); anything else, NaN or inf is not."""
    try:
        return math.isfinite(x)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False


__all__ = ["CUTOFF_REASONS", "Decision", "SafetyLimits", "SafetyMonitor", "cutoff_code"]

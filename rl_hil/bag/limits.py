"""Bounds on what a recorder writes: per-topic message size, message rate and bandwidth, and the
bag's total size; what they drop is counted per topic and per reason.

A recorder asks :meth:`RecordLimiter.admit` before writing each message; it writes the message
only when the answer is ``None``, and otherwise the answer is the reason it was dropped:

| reason | a message is dropped when |
| --- | --- |
| ``bag_size`` | the bag's messages (payload + 31 B MCAP record each) would pass ``max_bag_bytes`` |
| ``message_size`` | its payload (CDR bytes) is larger than ``max_message_bytes`` |
| ``rate`` | its topic already had ``max_rate_hz`` × 1 s messages in the last second (token bucket) |
| ``bandwidth`` | its topic already had ``max_bandwidth_bytes_s`` × 1 s of payload in the last second |

The checks go in that order and the first that fails names the reason; a dropped message uses up
none of its topic's rate or bandwidth. The rate bounds are token buckets of ``RATE_WINDOW_S`` (1 s)
worth of tokens, full at the start and refilled continuously, so a burst of up to one second's
budget passes (a recorder stalled for a moment hands over its queue at once) and the sustained rate
is bounded. Every bound is per topic except the bag's size; ``None`` disables a bound.

Plain logic, no ROS: the clock is the caller's (``now_s``, a monotonic time in seconds).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from types import MappingProxyType

from rl_hil.config.parameters import check_range, parameter

from .topics import absolute_topic
from .writer import MCAP_MESSAGE_RECORD_OVERHEAD_BYTES

REASONS = ("bag_size", "message_size", "rate", "bandwidth")
"""Why a message is dropped, in the order the bounds are checked."""
RATE_WINDOW_S = 1.0
"""The rate and bandwidth bounds hold over any window this long (the token buckets' depth, s)."""


def _check_bound(name: str, value, integer: bool) -> None:
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int if integer else (int, float)):
        raise ValueError(f"{name} must be {'an integer' if integer else 'a number'} > 0 or None, got {value!r}")
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be finite and > 0 (or None for no limit), got {value!r}")


@dataclass(frozen=True)
class RecordLimits:
    """The bounds (``None`` = no limit). Units: bytes, messages/s, bytes/s.

    The defaults hold the loop with a wide margin (at 1 kHz: ``joint_states`` 132 B messages,
    0.13 MB/s; ``diagnostics`` up to 1.4 kB; the bag grows 0.42 MB/s, 1.5 GB an hour) and drop a
    flood such as ``joint_states`` with 10^5-element arrays (each message > 0.8 MB) whole.
    """

    max_message_bytes: int | None = 64_000
    max_rate_hz: float | None = 10_000.0
    max_bandwidth_bytes_s: float | None = 2_000_000.0
    max_bag_bytes: int | None = 20_000_000_000

    def __post_init__(self) -> None:
        _check_bound("max_message_bytes", self.max_message_bytes, integer=True)
        _check_bound("max_rate_hz", self.max_rate_hz, integer=False)
        _check_bound("max_bandwidth_bytes_s", self.max_bandwidth_bytes_s, integer=False)
        _check_bound("max_bag_bytes", self.max_bag_bytes, integer=True)


_DEFAULT_LIMITS = RecordLimits()


@dataclass(frozen=True)
class RecordLimitOptions:
    """The recorder node's parameters for :class:`RecordLimits`, in kB/MB, 0 = no limit (docs/parameters.md).

    The defaults are :class:`RecordLimits`'s, in these units; :meth:`limits` converts back.
    """

    max_message_size_kb: float = parameter(
        _DEFAULT_LIMITS.max_message_bytes / 1e3,
        "drop a message whose CDR payload is larger (kB = 10^3 B); 0 = no limit",
        unit="kB",
        low=0.0,
        high=1e6,
    )
    max_topic_rate_hz: float = parameter(
        _DEFAULT_LIMITS.max_rate_hz, "per topic, drop past this many messages/s (over 1 s); 0 = no limit", unit="Hz", low=0.0, high=1e6
    )
    max_topic_bandwidth_mb_s: float = parameter(
        _DEFAULT_LIMITS.max_bandwidth_bytes_s / 1e6,
        "per topic, drop past this many MB/s of payload (over 1 s); 0 = no limit",
        unit="MB/s",
        low=0.0,
        high=1e4,
    )
    max_bag_size_mb: float = parameter(
        _DEFAULT_LIMITS.max_bag_bytes / 1e6,
        "drop every message once the bag's messages reach this many MB (10^6 B); 0 = no limit",
        unit="MB",
        low=0.0,
        high=1e9,
    )

    def __post_init__(self) -> None:
        check_range(self)

    def limits(self) -> RecordLimits:
        """The bounds in bytes (a 0 here is ``None``: no limit; a bound is never below 1 B)."""
        message_kb, bag_mb = self.max_message_size_kb, self.max_bag_size_mb
        return RecordLimits(
            max_message_bytes=max(1, round(message_kb * 1e3)) if message_kb else None,
            max_rate_hz=self.max_topic_rate_hz or None,
            max_bandwidth_bytes_s=self.max_topic_bandwidth_mb_s * 1e6 or None,
            max_bag_bytes=max(1, round(bag_mb * 1e6)) if bag_mb else None,
        )


class _Bucket:
    """A token bucket holding up to ``rate × RATE_WINDOW_S`` tokens, refilled at ``rate`` per second."""

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self.capacity = rate * RATE_WINDOW_S
        self.tokens = self.capacity
        self.last_s: float | None = None

    def refill(self, now_s: float) -> None:
        if self.last_s is not None and now_s > self.last_s:
            self.tokens = min(self.capacity, self.tokens + (now_s - self.last_s) * self.rate)
        if self.last_s is None or now_s > self.last_s:  # a clock that steps back refills nothing
            self.last_s = now_s


class RecordLimiter:
    """Decides, message by message, what the bounds let through, and counts what they drop.

    Args:
        topics: the recorded topics (``joint_states`` or ``/joint_states``); counters are kept
            under the fully qualified names.
        limits: the bounds.
    """

    def __init__(self, topics: Iterable[str], limits: RecordLimits = RecordLimits()) -> None:
        self.limits = limits
        names = [absolute_topic(topic) for topic in topics]
        self._dropped = {name: dict.fromkeys(REASONS, 0) for name in names}
        self._rate = {name: _Bucket(limits.max_rate_hz) for name in names} if limits.max_rate_hz else {}
        self._bandwidth = (
            {name: _Bucket(limits.max_bandwidth_bytes_s) for name in names} if limits.max_bandwidth_bytes_s else {}
        )
        self.admitted_bytes = 0
        """Bag bytes of the admitted messages (payload + MCAP record overhead each)."""

    def admit(self, topic: str, size_bytes: int, now_s: float) -> str | None:
        """``None`` if a ``size_bytes`` payload of ``topic`` received at ``now_s`` (monotonic s) is to
        be written (and then counted against the bounds), else the reason it is dropped (counted)."""
        name = topic if topic in self._dropped else absolute_topic(topic)
        if name not in self._dropped:
            raise KeyError(f"topic {topic!r} is not one of the limited topics {sorted(self._dropped)}")
        limits = self.limits
        record_bytes = size_bytes + MCAP_MESSAGE_RECORD_OVERHEAD_BYTES
        reason = None
        if limits.max_bag_bytes is not None and self.admitted_bytes + record_bytes > limits.max_bag_bytes:
            reason = "bag_size"
        elif limits.max_message_bytes is not None and size_bytes > limits.max_message_bytes:
            reason = "message_size"
        else:
            rate, bandwidth = self._rate.get(name), self._bandwidth.get(name)
            for bucket in (rate, bandwidth):
                if bucket is not None:
                    bucket.refill(now_s)
            if rate is not None and rate.tokens < 1.0:
                reason = "rate"
            elif bandwidth is not None and bandwidth.tokens < size_bytes:
                reason = "bandwidth"
            else:
                if rate is not None:
                    rate.tokens -= 1.0
                if bandwidth is not None:
                    bandwidth.tokens -= size_bytes
        if reason is None:
            self.admitted_bytes += record_bytes
        else:
            self._dropped[name][reason] += 1
        return reason

    @property
    def dropped(self) -> Mapping[str, Mapping[str, int]]:
        """Messages dropped so far: ``{topic: {reason: count}}``, every topic and reason present."""
        return MappingProxyType({name: MappingProxyType(counts) for name, counts in self._dropped.items()})

    def dropped_total(self, topic: str | None = None) -> int:
        """Messages dropped of ``topic`` (all topics when ``None``), all reasons together."""
        if topic is None:
            return sum(sum(counts.values()) for counts in self._dropped.values())
        return sum(self._dropped[absolute_topic(topic)].values())

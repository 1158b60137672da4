"""rl_hil.bag.limits: the recorder's bounds on message size, rate, bandwidth and bag size; every
message is either admitted or counted under one reason; the defaults keep a 1 kHz loop whole and
drop a flood of 10^5-element joint states. No ROS."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from rosbags.typesys import Stores, get_typestore

from rl_hil.bag import REASONS, RecordLimiter, RecordLimits
from rl_hil.bag.limits import RATE_WINDOW_S, RecordLimitOptions
from rl_hil.bag.writer import MCAP_MESSAGE_RECORD_OVERHEAD_BYTES

TOPICS = ("joint_states", "voltage_command", "policy/detail", "diagnostics")
LOOP_SIZES = {"/joint_states": 132, "/voltage_command": 60, "/policy/detail": 132, "/diagnostics": 1408}
"""CDR sizes in a bag of `rl-hil bringup` (diagnostics: the largest seen)."""

events = st.lists(
    st.tuples(st.sampled_from(TOPICS), st.integers(0, 5000), st.floats(0.0, 0.05)),  # topic, bytes, dt s
    max_size=400,
)
limits = st.builds(
    RecordLimits,
    max_message_bytes=st.none() | st.integers(1, 6000),
    max_rate_hz=st.none() | st.floats(1.0, 500.0),
    max_bandwidth_bytes_s=st.none() | st.floats(100.0, 1e5),
    max_bag_bytes=st.none() | st.integers(1, 200_000),
)


def _run(limiter: RecordLimiter, stream):
    now, admitted = 0.0, []
    for topic, size, dt in stream:
        now += dt
        reason = limiter.admit(topic, size, now)
        assert reason is None or reason in REASONS
        admitted.append((topic, size, now, reason))
    return admitted


@settings(max_examples=200, deadline=None)
@given(limits, events)
def test_every_message_is_admitted_or_counted_once_and_the_bounds_hold(bounds, stream):
    limiter = RecordLimiter(TOPICS, bounds)
    decisions = _run(limiter, stream)
    for topic in TOPICS:
        name = "/" + topic
        dropped = {reason: sum(1 for t, _, _, r in decisions if t == topic and r == reason) for reason in REASONS}
        assert dict(limiter.dropped[name]) == dropped
    assert limiter.dropped_total() == sum(1 for *_, r in decisions if r is not None)
    passed = [(t, size, now) for t, size, now, r in decisions if r is None]

    assert limiter.admitted_bytes == sum(size + MCAP_MESSAGE_RECORD_OVERHEAD_BYTES for _, size, _ in passed)
    if bounds.max_bag_bytes is not None:
        assert limiter.admitted_bytes <= bounds.max_bag_bytes
    if bounds.max_message_bytes is not None:
        assert all(size <= bounds.max_message_bytes for _, size, _ in passed)
        assert all(
            r == "message_size" for _, size, _, r in decisions if size > bounds.max_message_bytes and r != "bag_size"
        )
    # Token buckets: in any span [a, b] of a topic, at most one window's budget + rate * (b - a).
    for topic in TOPICS:
        mine = [(size, now) for t, size, now in passed if t == topic]
        for first in range(len(mine)):
            for last in range(first, len(mine)):
                span = mine[last][1] - mine[first][1]
                window = mine[first : last + 1]
                if bounds.max_rate_hz is not None:
                    assert len(window) <= bounds.max_rate_hz * (RATE_WINDOW_S + span) + 1e-6
                if bounds.max_bandwidth_bytes_s is not None:
                    assert sum(s for s, _ in window) <= bounds.max_bandwidth_bytes_s * (RATE_WINDOW_S + span) + 1e-3


@settings(max_examples=100, deadline=None)
@given(events)
def test_no_bounds_drop_nothing(stream):
    limiter = RecordLimiter(TOPICS, RecordLimits(None, None, None, None))
    assert all(r is None for *_, r in _run(limiter, stream))


def test_a_topic_over_its_rate_keeps_its_budget_and_leaves_the_others_alone():
    limiter = RecordLimiter(TOPICS, RecordLimits(max_rate_hz=100.0))
    flood = [limiter.admit("joint_states", 10, 0.0001 * i) for i in range(1000)]  # 10 kHz for 0.1 s
    assert 100 + 9 <= flood.count(None) <= 100 + 10  # a full bucket (1 s of budget) + 0.1 s of refill
    assert limiter.dropped["/joint_states"]["rate"] == 1000 - flood.count(None)
    assert limiter.admit("voltage_command", 10, 0.1) is None  # buckets are per topic
    assert limiter.admit("joint_states", 10, 0.2) is None  # refilled


def test_a_clock_stepping_back_adds_no_budget():
    limiter = RecordLimiter(["a"], RecordLimits(max_rate_hz=2.0))
    assert [limiter.admit("a", 1, 10.0) for _ in range(3)] == [None, None, "rate"]
    assert limiter.admit("a", 1, 5.0) == "rate"
    assert limiter.admit("a", 1, 10.6) is None


def test_bag_size_is_checked_first_and_stops_every_topic():
    limiter = RecordLimiter(TOPICS, RecordLimits(max_bag_bytes=1000, max_message_bytes=500))
    assert [limiter.admit("joint_states", 450, 0.0) for _ in range(2)] == [None, None]  # 962 B in the bag
    assert limiter.admit("diagnostics", 600, 0.0) == "bag_size"  # also too big, but the bag is full first
    assert limiter.admit("voltage_command", 100, 0.0) == "bag_size"
    assert limiter.admit("voltage_command", 1000 - 962 - MCAP_MESSAGE_RECORD_OVERHEAD_BYTES, 0.0) is None
    assert limiter.admitted_bytes == 1000
    assert limiter.dropped_total("diagnostics") == 1 and limiter.dropped["/voltage_command"]["bag_size"] == 1


def test_the_defaults_keep_a_1khz_loop_whole_with_stalls_and_drop_the_big_joint_state_flood():
    limiter = RecordLimiter(TOPICS)
    now = 0.0
    for tick in range(20_000):  # 20 s at 1 kHz; every 2 s a 1 s stall delivered as one burst
        now = tick * 0.001 if tick % 2000 else tick * 0.001 + 1.0
        for topic in ("joint_states", "voltage_command", "policy/detail"):
            assert limiter.admit(topic, LOOP_SIZES["/" + topic], now) is None
        if tick % 100 == 0:
            assert limiter.admit("diagnostics", LOOP_SIZES["/diagnostics"], now) is None
    hour_bytes = 3600 * (
        1000 * sum(LOOP_SIZES[t] + MCAP_MESSAGE_RECORD_OVERHEAD_BYTES for t in LOOP_SIZES if t != "/diagnostics")
        + 10 * (LOOP_SIZES["/diagnostics"] + MCAP_MESSAGE_RECORD_OVERHEAD_BYTES)
    )
    assert hour_bytes < RecordLimits().max_bag_bytes / 10  # an hour of the loop, with 10x to spare
    assert limiter.dropped_total() == 0

    store = get_typestore(Stores.ROS2_JAZZY)
    types = store.types
    big = types["sensor_msgs/msg/JointState"](
        header=types["std_msgs/msg/Header"](stamp=types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""),
        name=[],
        position=np.zeros(100_000),
        velocity=np.array([]),
        effort=np.array([]),
    )
    size = len(store.serialize_cdr(big, "sensor_msgs/msg/JointState"))
    flood = [limiter.admit("joint_states", size, now + 0.02 * i) for i in range(30)]  # 50 Hz
    assert flood == ["message_size"] * 30
    assert limiter.dropped["/joint_states"]["message_size"] == 30


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("max_message_bytes", 0),
        ("max_message_bytes", 1.5),
        ("max_rate_hz", float("nan")),
        ("max_rate_hz", -1.0),
        ("max_bandwidth_bytes_s", float("inf")),
        ("max_bag_bytes", True),
    ],
)
def test_bad_bounds_are_refused_naming_the_bound(field, value):
    with pytest.raises(ValueError, match=field):
        RecordLimits(**{field: value})


def test_an_unknown_topic_is_an_error():
    with pytest.raises(KeyError, match="cmd_vel"):
        RecordLimiter(TOPICS).admit("cmd_vel", 1, 0.0)


def test_the_recorder_options_are_the_limits_in_kb_and_mb_with_0_for_none():
    assert RecordLimitOptions().limits() == RecordLimits()  # the same defaults, in the node's units
    limits = RecordLimitOptions(
        max_message_size_kb=0.0004, max_topic_rate_hz=0.0, max_topic_bandwidth_mb_s=0.5, max_bag_size_mb=0.0
    ).limits()
    assert limits == RecordLimits(max_message_bytes=1, max_rate_hz=None, max_bandwidth_bytes_s=500_000.0, max_bag_bytes=None)

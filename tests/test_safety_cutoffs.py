"""rl_hil.safety.cutoffs: every isDone reason cuts to 0 V, latches its first reason, and only a rearm
whose condition is gone clears it; whatever the inputs, the command is finite and within saturation."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rl_hil.config.checks import ConfigError
from rl_hil.safety import CUTOFF_REASONS, SafetyLimits, SafetyMonitor, cutoff_code
from rl_hil.safety.cutoffs import check_saturation

MS = 1_000_000  # ns
GOOD_STATE = (0.1, math.pi, 0.0, 0.0)


def monitor(**limits) -> SafetyMonitor:
    m = SafetyMonitor(SafetyLimits(**limits))
    m.start(0.0)
    return m


def feed(m: SafetyMonitor, stamp_ns: int, t_s: float, state=GOOD_STATE, action=(0.5, 6.0), latency_s=0.0001):
    m.begin_sample(stamp_ns, t_s)
    finite = m.check_state(*state)
    raw, requested = action if finite else (math.nan, math.nan)
    return m.finish_sample(raw, requested, t_s + latency_s)


def test_reasons_and_codes_follow_the_doc():
    assert CUTOFF_REASONS == (
        "arm_limit", "voltage_band", "non_finite_observation", "non_finite_action", "stale_sample",
        "repeated_sample", "out_of_order_sample", "missed_deadline",
    )  # fmt: skip
    assert cutoff_code(None) == 0
    assert [cutoff_code(r) for r in CUTOFF_REASONS] == list(range(1, 9))


def test_limits_defaults_and_validation():
    limits = SafetyLimits()
    assert limits.arm_limit_rad == pytest.approx(math.radians(150.0))
    assert (limits.voltage_band_v, limits.saturation_v) == (12.0, 12.0)
    bad = (("deadline_s", 0.0), ("saturation_v", -1.0), ("max_sample_gap_s", math.nan), ("arm_limit_deg", "2"))
    for field, value in bad:
        with pytest.raises(ConfigError, match=f"SafetyLimits.{field}"):
            SafetyLimits(**{field: value})


def test_good_samples_pass_clamped():
    m = monitor(saturation_v=5.0)
    d = feed(m, 1 * MS, 0.001, action=(0.5, 6.0))
    assert (d.command_v, d.cutoff, d.newly_latched) == (5.0, None, False)
    d = feed(m, 2 * MS, 0.002, action=(-0.1, -1.2))
    assert d.command_v == -1.2 and d.cutoff is None
    assert m.samples == 2 and m.rejected_samples == 0


@pytest.mark.parametrize(
    ("reason", "state", "action", "latency_s"),
    [
        ("arm_limit", (math.radians(151.0), math.pi, 0.0, 0.0), (0.1, 1.2), 0.0001),
        ("arm_limit", (-math.radians(151.0), math.pi, 0.0, 0.0), (0.1, 1.2), 0.0001),
        ("voltage_band", GOOD_STATE, (1.01, 12.12), 0.0001),
        ("non_finite_observation", (0.0, math.nan, 0.0, 0.0), None, 0.0001),
        ("non_finite_observation", (0.0, 0.0, math.inf, 0.0), None, 0.0001),
        ("non_finite_action", GOOD_STATE, (math.nan, math.nan), 0.0001),
        ("non_finite_action", GOOD_STATE, (0.3, -math.inf), 0.0001),
        ("missed_deadline", GOOD_STATE, (0.1, 1.2), 0.051),  # beyond hard_deadline_s
    ],
)
def test_each_sample_fault_latches_zero_volts(reason, state, action, latency_s):
    m = monitor()
    assert feed(m, 1 * MS, 0.001).cutoff is None
    d = feed(m, 2 * MS, 0.002, state=state, action=action or (0.0, 0.0), latency_s=latency_s)
    assert (d.command_v, d.cutoff, d.newly_latched) == (0.0, reason, True)
    assert m.cutoff_counts[reason] == 1 and m.rejected_samples == 1
    # Later good samples stay at 0 V, the first reason kept, counted once.
    for k in range(3, 6):
        d = feed(m, k * MS, k * 0.001)
        assert (d.command_v, d.cutoff, d.newly_latched) == (0.0, reason, False)
    assert m.cutoff_counts[reason] == 1 and m.rejected_samples == 4
    assert m.rearm(0.006) == (True, f"rearmed (was latched on {reason})")
    assert feed(m, 7 * MS, 0.007).command_v == 6.0


def test_repeated_and_out_of_order_stamps():
    m = monitor()
    feed(m, 5 * MS, 0.001)
    d = feed(m, 5 * MS, 0.002)
    assert (d.command_v, d.cutoff, d.newly_latched) == (0.0, "repeated_sample", True)
    assert m.rearm(0.002)[0] is False  # the last sample is the repeated one
    feed(m, 6 * MS, 0.003)
    assert m.rearm(0.003)[0] is True
    d = feed(m, 4 * MS, 0.004)
    assert d.cutoff == "out_of_order_sample" and d.command_v == 0.0
    assert m.last_stamp_ns == 6 * MS  # an old sample does not move the reference back
    d = feed(m, 6 * MS + 1, 0.005)  # one nanosecond newer is a new sample
    assert d.cutoff == "out_of_order_sample"
    assert m.rearm(0.005)[0] is True
    assert feed(m, 7 * MS, 0.006).command_v == 6.0


def test_first_reason_is_kept_when_several_faults_hit_one_sample():
    m = monitor()
    feed(m, 2 * MS, 0.001)
    d = feed(m, 1 * MS, 0.002, state=(4.0, 0.0, 0.0, 0.0), action=(5.0, 60.0), latency_s=1.0)
    assert d.cutoff == "out_of_order_sample"
    assert sum(m.cutoff_counts.values()) == 1


def test_stale_latches_without_samples_and_rearm_needs_fresh_ones():
    m = monitor(max_sample_gap_s=0.05)
    assert m.check_stale(0.04).cutoff is None
    d = m.check_stale(0.051)
    assert (d.command_v, d.cutoff, d.newly_latched) == (0.0, "stale_sample", True)
    assert m.check_stale(0.06) == d.__class__(0.0, "stale_sample", False)
    ok, message = m.rearm(0.07)
    assert not ok and "no sample has arrived" in message
    assert feed(m, 80 * MS, 0.08).command_v == 0.0  # samples back: still latched
    ok, message = m.rearm(0.2)
    assert not ok and "no sample for" in message
    feed(m, 210 * MS, 0.21)  # the gap since the last sample is this sample's fault too
    assert not m.rearm(0.212)[0]
    feed(m, 215 * MS, 0.215)
    assert m.rearm(0.22)[0] is True
    assert m.cutoff_counts["stale_sample"] == 1


def test_arm_rearm_refused_while_beyond_limit():
    m = monitor()
    out = (math.radians(155.0), math.pi, 0.0, 0.0)
    assert feed(m, 1 * MS, 0.001, state=out).cutoff == "arm_limit"
    ok, message = m.rearm(0.002)
    assert not ok and "arm_limit" in message and "155.0°" in message
    assert m.latched == "arm_limit"
    assert feed(m, 2 * MS, 0.003).command_v == 0.0  # back inside: still 0 V until rearm
    assert m.rearm(0.004)[0] is True
    assert feed(m, 3 * MS, 0.005).command_v == 6.0
    assert m.rearms == 1


def test_rearm_when_not_latched_is_harmless_and_finish_needs_begin():
    m = monitor()
    assert m.rearm(0.0) == (True, "not latched: nothing to clear")
    with pytest.raises(RuntimeError):
        m.finish_sample(0.0, 0.0, 0.0)


def test_counters_are_flat_for_diagnostics():
    m = monitor()
    feed(m, 1 * MS, 0.001, state=(math.nan, 0.0, 0.0, 0.0))
    counters = m.counters()
    assert counters["cutoff_non_finite_observation"] == 1
    assert counters["samples"] == 1 and counters["rejected_samples"] == 1 and counters["rearms"] == 0
    assert m.cutoff_counts["non_finite_action"] == 0  # no action is computed for a bad observation


wild = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, 1e308, -1e308, math.nan, math.inf, 2.6, -2.7, 11.99, 12.0, 12.01]),
)
step = st.tuples(
    st.sampled_from(["sample", "stale", "rearm"]),
    st.integers(min_value=-3, max_value=5),  # stamp increment in ms (≤ 0: repeated / out of order)
    st.floats(min_value=0.0, max_value=0.08),  # host time advance [s]
    st.tuples(wild, wild, wild, wild),
    st.tuples(wild, wild),
    st.floats(min_value=0.0, max_value=0.01),  # latency [s]
)


@settings(max_examples=300, deadline=None)
@given(steps=st.lists(step, max_size=40), saturation_v=st.floats(min_value=0.1, max_value=24.0))
def test_any_inputs_give_a_bounded_command_and_latch_holds(steps, saturation_v):
    m = monitor(saturation_v=saturation_v)
    stamp, now = 1_000 * MS, 0.0
    for kind, stamp_step, dt, state, action, latency in steps:
        now += dt
        before = m.latched
        if kind == "rearm":
            ok, _ = m.rearm(now)
            assert ok == (m.latched is None)
            continue
        if kind == "stale":
            d = m.check_stale(now)
            assert d.command_v == 0.0
        else:
            stamp += stamp_step * MS
            m.begin_sample(stamp, now)
            finite = m.check_state(*state)
            d = m.finish_sample(*(action if finite else (math.nan, math.nan)), now + latency)
            assert math.isfinite(d.command_v) and abs(d.command_v) <= saturation_v
        if before is not None:  # nothing but rearm un-latches, and the first reason stays
            assert d.cutoff == before and d.command_v == 0.0 and not d.newly_latched
        if d.cutoff is not None:
            assert d.command_v == 0.0 and d.cutoff in CUTOFF_REASONS
        assert d.cutoff == m.latched
    assert sum(m.cutoff_counts.values()) >= (m.latched is not None)


def test_a_latch_carried_into_a_new_monitor_holds_until_rearm():
    """A node that is cleaned up and configured again builds a new monitor: it starts latched."""
    m = SafetyMonitor(SafetyLimits(max_sample_gap_s=0.05), latched="arm_limit")
    m.start(0.0)
    assert m.latched == "arm_limit"
    assert feed(m, 1 * MS, 0.001).command_v == 0.0
    assert m.rearm(0.002)[0] is True
    assert feed(m, 2 * MS, 0.003).command_v == 6.0
    with pytest.raises(ValueError, match="latched"):
        SafetyMonitor(latched="no_such_reason")


def test_rearm_needs_a_sample_after_the_latch_and_after_the_restart():
    m = monitor()
    m.start(0.0)
    assert feed(m, 1 * MS, 0.001).cutoff is None
    assert m.check_stale(1.0).newly_latched  # the plant went away
    m.start(2.0, grace_s=5.0)  # deactivate, activate: the old samples must not count
    ok, message = m.rearm(2.001)
    assert not ok and "no sample has arrived since" in message
    assert not m.is_stale(6.0)  # inside the grace for the first sample
    assert m.is_stale(2.0 + 5.0 + 0.06)  # grace and gap over, still no sample
    assert feed(m, 2 * MS, 7.1).command_v == 0.0  # a live sample again: still latched
    assert m.rearm(7.101)[0] is True


def test_exploration_noise_is_clamped_not_judged_by_the_band():
    """Noise on a saturated actor neither trips the band nor leaves ±saturation; a cutoff zeroes it."""
    m = monitor()
    m.begin_sample(1 * MS, 0.001)
    assert m.check_state(*GOOD_STATE)
    decision = m.finish_sample(1.0, 12.0, 0.0011, exploration_v=1.5)
    assert (decision.command_v, decision.cutoff) == (12.0, None)
    m.begin_sample(2 * MS, 0.002)
    assert m.check_state(*GOOD_STATE)
    assert m.finish_sample(0.5, 6.0, 0.0021, exploration_v=-1.5).command_v == 4.5
    m.begin_sample(3 * MS, 0.003)
    assert m.check_state(*GOOD_STATE)
    decision = m.finish_sample(1.0, 13.0, 0.0031, exploration_v=-2.0)  # the actor itself asks beyond the band
    assert (decision.command_v, decision.cutoff) == (0.0, "voltage_band")
    m2 = monitor()
    m2.begin_sample(1 * MS, 0.001)
    assert m2.check_state(*GOOD_STATE)
    assert m2.finish_sample(0.5, 6.0, 0.0011, exploration_v=math.nan).cutoff == "non_finite_action"


def test_exploration_noise_never_sends_more_than_the_band():
    m = monitor(voltage_band_v=6.0, saturation_v=12.0)
    m.begin_sample(1 * MS, 0.001)
    assert m.check_state(*GOOD_STATE)
    decision = m.finish_sample(0.49, 5.9, 0.0011, exploration_v=2.0)
    assert (decision.command_v, decision.cutoff) == (6.0, None)


def feed_loop(m: SafetyMonitor, first_k: int, last_k: int, period_ms: float = 10.0, delay_s: float = 0.0003,
              latency_s: float = 0.0001, offset_s: float = 0.0):
    """Samples k = first_k..last_k on a common clock (device stamp k·period, arrival after delay_s)."""
    decisions = []
    for k in range(first_k, last_k + 1):
        t = k * period_ms * 1e-3
        decisions.append(feed(m, round(k * period_ms * MS), t + delay_s + offset_s, latency_s=latency_s))
    return decisions


def test_one_late_command_is_counted_not_a_fault():
    m = monitor(deadline_s=0.005)
    feed_loop(m, 1, 20)
    d = feed(m, 21 * 10 * MS, 0.21 + 0.0003, latency_s=0.020)  # one 20 ms preemption
    assert d.cutoff is None and d.command_v == 6.0
    assert m.late_commands == 1 and m.consecutive_late == 1
    assert m.worst_command_age_s == pytest.approx(0.020, abs=1e-6)  # beyond the fastest transport
    assert all(d.cutoff is None for d in feed_loop(m, 22, 200))
    assert m.consecutive_late == 0 and m.counters()["late_commands"] == 1


def test_age_counts_transport_and_queueing_not_only_the_policy_work():
    """A sample that waited 8 ms in the executor's queue before its callback is late, though the
    callback itself took 0.1 ms: its age is 7.7 ms beyond the fastest transport seen, plus 0.1 ms."""
    m = monitor(deadline_s=0.005)
    feed_loop(m, 1, 50)  # the fastest transport seen: 0.3 ms
    d = feed(m, 51 * 10 * MS, 0.51 + 0.008)  # arrives (the callback starts) 8 ms after publication
    assert d.cutoff is None
    assert m.late_commands == 1 and m.worst_command_age_s == pytest.approx(0.0078, abs=1e-6)


def test_a_sustained_overrun_latches_missed_deadline():
    m = monitor(deadline_s=0.005, late_commands_to_cutoff=5)
    feed_loop(m, 1, 10)
    late = feed_loop(m, 11, 15, latency_s=0.007)
    assert [d.cutoff for d in late] == [None] * 4 + ["missed_deadline"]
    assert late[-1].newly_latched and "5 late commands in a row" in m.latch_detail
    assert all(d.command_v == 0.0 for d in feed_loop(m, 16, 20))  # latched until a rearm
    assert m.rearm(0.2)[0] and m.consecutive_late == 0
    assert feed_loop(m, 21, 21)[0].command_v == 6.0


def test_late_commands_interleaved_with_timely_ones_never_latch():
    m = monitor(deadline_s=0.005, late_commands_to_cutoff=3)
    for k in range(1, 200, 2):
        feed_loop(m, k, k, latency_s=0.01)
        feed_loop(m, k + 1, k + 1)
    assert m.latched is None and m.late_commands == 100


def test_one_command_beyond_the_hard_bound_latches():
    m = monitor(deadline_s=0.005, hard_deadline_s=0.03)
    feed_loop(m, 1, 10)
    d = feed(m, 11 * 10 * MS, 0.11 + 0.0003, latency_s=0.031)
    assert d.cutoff == "missed_deadline" and "hard_deadline_s" in m.latch_detail


def test_deadline_limits_are_checked():
    with pytest.raises(ConfigError, match="hard_deadline_s"):
        SafetyLimits(deadline_s=0.01, hard_deadline_s=0.005)
    with pytest.raises(ConfigError, match="late_commands_to_cutoff"):
        SafetyLimits(late_commands_to_cutoff=0)


def test_a_device_clock_offset_is_not_lateness():
    """Device time and host time need not share an origin: only the envelope of their difference counts."""
    m = monitor()
    feed_loop(m, 1, 500, offset_s=1234.5)
    assert m.late_commands == 0 and m.latched is None


def test_a_slow_device_clock_is_followed_within_the_drift_allowance():
    """A device clock 50 ppm slow against the host's: the sample seems to take ever longer to
    arrive, by 0.5 ms per 10 s; the envelope follows and no command is late over 100 s."""
    m = monitor(deadline_s=0.002, late_commands_to_cutoff=1)
    for k in range(1, 10_001):
        t = k * 0.01
        feed(m, round(k * 0.01 * (1 - 50e-6) * 1e9), t + 0.0003)
    assert m.latched is None and m.late_commands == 0


@pytest.mark.parametrize(
    ("what", "stamp_jump_ms", "arrival_jump_ms"),
    [
        ("SIGSTOP of the policy: stamps and arrivals jump", 1000, 1000),
        ("device time jumps (samples lost in transport)", 80, 10),
        ("arrivals jump (samples queued in the node)", 10, 80),
    ],
)
def test_any_gap_latches_stale_sample_and_needs_a_rearm(what, stamp_jump_ms, arrival_jump_ms):
    m = monitor(max_sample_gap_s=0.05)
    feed_loop(m, 1, 20)
    stamp = 200 * MS + stamp_jump_ms * MS
    arrival = 0.2003 + arrival_jump_ms * 1e-3
    d = feed(m, stamp, arrival)
    assert d.cutoff == "stale_sample" and d.command_v == 0.0, what
    assert "max_sample_gap_s" in m.latch_detail or "> 0.05" in m.latch_detail
    # Good samples afterwards (the loop has caught up) do not resume the motor.
    for k in range(1, 20):
        t = (stamp + k * 10 * MS) * 1e-9
        d = feed(m, stamp + k * 10 * MS, max(t, arrival) + 0.0003)
        assert d.command_v == 0.0 and d.cutoff == "stale_sample"
    ok, message = m.rearm(max(t, arrival) + 0.005)
    assert ok, message


def test_a_node_that_did_not_run_latches_even_before_the_next_sample():
    """The periodic check itself notices that it (the node) did not run for longer than the gap."""
    m = SafetyMonitor(SafetyLimits(max_sample_gap_s=0.05))
    m.start(0.0, grace_s=5.0)
    for k in range(1, 40):
        t = k * 0.0125
        m.check_stale(t)
    d = m.check_stale(40 * 0.0125 + 0.06)  # 72.5 ms since the previous check
    # no sample at all yet, inside the first-sample grace: only the execution gap can latch here
    assert d.cutoff == "stale_sample" and d.newly_latched and "did not run" in m.latch_detail


def test_a_restart_is_not_a_gap():
    m = monitor()
    feed_loop(m, 1, 10)
    m.start(5.0)  # deactivate, then activate again 5 s later
    d = feed(m, round(5.01 * 1e9), 5.0103)
    assert d.cutoff is None and d.command_v == 6.0


def test_lateness_that_builds_up_slowly_still_meets_the_hard_bound():
    """A queue that grows by 5 ms per second: the window absorbs it (never 10 ms behind its own
    last second), the absolute age does not, and the hard bound latches once it passes 50 ms."""
    m = monitor(deadline_s=0.01, hard_deadline_s=0.05)
    latched_at = None
    for k in range(1, 1201):
        d = feed(m, k * 10 * MS, k * 0.01 + 0.0003 + 0.00005 * k)
        if d.cutoff and latched_at is None:
            latched_at = k
    assert m.latched == "missed_deadline" and "hard_deadline_s" in m.latch_detail
    assert 990 <= latched_at <= 1030  # at about 50 ms of accumulated delay (+ 1 ms of allowed drift in 10 s)


@pytest.mark.parametrize(("ramp_s", "latches"), [(2.0, False), (0.0, True)])
def test_a_board_lag_that_comes_slowly_is_followed_and_one_that_steps_is_late(ramp_s, latches):
    """The virtual board on a slow VM serves its ticks 8 ms late for 5 s. Rising over 2 s (4 ms
    per second of the 1 s window) it is followed and nothing latches; at once, it is 8 ms of
    lateness for longer than late_commands_to_cutoff commands, and it latches."""
    m = monitor(deadline_s=0.005)
    for k in range(1, 1001):
        ramp = 1.0 if ramp_s == 0.0 else min(1.0, max(0.0, (k - 200) * 0.01 / ramp_s))
        lag = 0.008 * ramp if 200 <= k < 700 else 0.0
        feed(m, k * 10 * MS, k * 0.01 + 0.0003 + lag)
    assert (m.latched == "missed_deadline") is latches


def test_the_saturation_may_not_exceed_the_policys_plant_limit():
    check_saturation(SafetyLimits(saturation_v=6.0), 6.0)  # equal is allowed
    with pytest.raises(ConfigError, match="parameter saturation_v 12.5 V exceeds the policy's plant limit 12.0 V"):
        check_saturation(SafetyLimits(saturation_v=12.5), 12.0, "parameter saturation_v")

    class CallerError(ValueError):
        pass

    with pytest.raises(CallerError, match="saturation_v 7.0 V exceeds"):
        check_saturation(SafetyLimits(saturation_v=7.0), 6.0, error=CallerError)


def test_the_arm_limit_is_declared_in_degrees_and_used_in_radians():
    limits = SafetyLimits(arm_limit_deg=90.0)
    assert limits.arm_limit_rad == pytest.approx(math.pi / 2)
    inside = monitor(arm_limit_deg=90.0)
    assert feed(inside, 10 * MS, 0.01, state=(1.5, math.pi, 0.0, 0.0)).cutoff is None  # 1.5 rad = 86°
    beyond = monitor(arm_limit_deg=90.0)
    assert feed(beyond, 10 * MS, 0.01, state=(1.6, math.pi, 0.0, 0.0)).cutoff == "arm_limit"  # 91.7°

"""rl_hil.loop.timing_floor: the statistics of (deadline, wake) pairs on synthetic data, and one short
live run that checks only the bookkeeping (never how fast this machine is)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rl_hil.loop.timing_floor import TimingFloor, deadline_lateness_ns, stall_intervals, summarize

MS = 1_000_000  # ns


def _grid(lateness_ms, period_ms=1.0, start_ns=10_000 * MS):
    """Wakes as the probe makes them: each sleeps to the first grid point after the last wake."""
    period = round(period_ms * MS)
    deadlines, wakes, deadline = [], [], start_ns
    for late in lateness_ms:
        wake = deadline + round(late * MS)
        deadlines.append(deadline)
        wakes.append(wake)
        deadline += ((wake - deadline) // period + 1) * period
    return np.array(deadlines), np.array(wakes)


def test_a_wake_serves_every_deadline_it_passed():
    deadlines, wakes = _grid([0.1, 3.5, 0.2])  # the second wake slept through 3 more deadlines
    lateness = deadline_lateness_ns(deadlines, wakes, MS) / MS
    np.testing.assert_allclose(lateness, [0.1, 3.5, 2.5, 1.5, 0.5, 0.2])
    assert deadline_lateness_ns(np.array([], np.int64), np.array([], np.int64), MS).size == 0
    # An early wake is on time, not negative.
    assert deadline_lateness_ns(np.array([5 * MS]), np.array([5 * MS - 10]), MS).tolist() == [0]
    with pytest.raises(ValueError, match="differ in length"):
        deadline_lateness_ns(np.array([1, 2]), np.array([1]), MS)
    with pytest.raises(ValueError, match="period must be positive"):
        deadline_lateness_ns(np.array([1]), np.array([1]), 0)


def test_stalls_above_the_threshold_and_merged_when_the_thread_ran_only_once_between():
    deadlines, wakes = _grid([0.1, 30.0, 25.0, 0.1] + [0.1] * 20 + [12.0, 0.3, 15.0, 0.1])
    stalls = stall_intervals(deadlines, wakes, threshold_ns=10 * MS, merge_gap_ns=MS)
    # 30 ms, woken once, then 25 ms late at the next deadline: one stall of 56 ms from the first
    # deadline to the second's wake. 12 ms and 15 ms with an on-time period between: two stalls.
    assert len(stalls) == 3
    assert stalls[0].start_monotonic_s == pytest.approx(deadlines[1] * 1e-9)
    assert stalls[0].duration_ms == pytest.approx((wakes[2] - deadlines[1]) / MS) == pytest.approx(56.0)
    assert [s.duration_ms for s in stalls[1:]] == pytest.approx([12.0, 15.0])
    assert stall_intervals(deadlines, wakes, threshold_ns=40 * MS, merge_gap_ns=MS) == []


def test_summary_of_a_synthetic_floor():
    rng = np.random.default_rng(0)
    lateness = list(rng.uniform(0.05, 0.3, size=2000))
    lateness[500] = 2.5  # 3 periods served late: 2.5, 1.5, 0.5 ms
    lateness[1500] = 60.0  # the machine stopped 60 ms
    deadlines, wakes = _grid(lateness)
    result = summarize(deadlines, wakes, 1e-3, priority=15, realtime=True, stall_threshold_s=0.05)
    per_period = deadline_lateness_ns(deadlines, wakes, MS) / MS
    assert result.wakes == 2000 and result.periods == per_period.size == 2000 + 2 + 60
    assert result.p50_ms == pytest.approx(np.percentile(per_period, 50))
    assert result.p99_ms == pytest.approx(np.percentile(per_period, 99))
    assert result.max_ms == pytest.approx(60.0)
    # > 1 ms: 2.5 and 1.5, and 59 of the 61 periods the 60 ms wake served (60 .. 2, not 1 and 0)
    assert result.late_fraction == pytest.approx((2 + 59) / result.periods)
    assert result.late_over_period_fraction == result.late_fraction  # a 1 ms period
    assert result.longest_stall_ms == pytest.approx(60.0)
    assert result.longest_stall_at_s == pytest.approx(deadlines[1500] * 1e-9)
    assert [s.duration_ms for s in result.stalls] == pytest.approx([60.0])
    assert result.stalls_longer_than(0.05) == list(result.stalls) and result.stalls_longer_than(0.07) == []
    assert result.started_monotonic_s == deadlines[0] * 1e-9 and result.stopped_monotonic_s == wakes[-1] * 1e-9
    assert result.priority == 15 and result.realtime
    as_json = result.as_dict()
    (stall,) = as_json["stalls"]
    assert stall == {"start_monotonic_s": pytest.approx(deadlines[1500] * 1e-9), "duration_ms": pytest.approx(60.0)}


def test_longest_stall_is_never_shorter_than_the_worst_wake():
    deadlines, wakes = _grid([0.1, 4.0, 0.2])
    result = summarize(deadlines, wakes, 1e-3, stall_threshold_s=0.01)
    assert result.stalls == () and result.longest_stall_ms == pytest.approx(4.0) == result.max_ms
    empty = summarize(np.array([], np.int64), np.array([], np.int64), 1e-3)
    assert empty.periods == 0 and math.isnan(empty.p99_ms) and math.isnan(empty.longest_stall_at_s)


def test_a_longer_period_counts_lateness_in_its_own_periods():
    deadlines, wakes = _grid([0.5, 1.5, 2.5, 0.1], period_ms=2.0)
    result = summarize(deadlines, wakes, 2e-3)
    # 2.5 ms late at 2 ms serves two deadlines (2.5, 0.5); > 1 ms: 1.5 and 2.5; > a period: 2.5
    assert result.periods == 5
    assert result.late_fraction == pytest.approx(2 / 5) and result.late_over_period_fraction == pytest.approx(1 / 5)


@pytest.mark.parametrize(
    "kwargs", [{"period_s": 0.0}, {"period_s": math.nan}, {"priority": -1}, {"priority": 100}, {"priority": True},
               {"stall_threshold_s": -1.0}, {"late_limit_s": "1"}]  # fmt: skip
)
def test_bad_settings_are_refused(kwargs):
    with pytest.raises(ValueError, match="TimingFloor"):
        TimingFloor(**kwargs)


def test_one_second_live_records_periods_and_consistent_statistics():
    probe = TimingFloor(period_s=1e-3, priority=1)  # SCHED_FIFO where permitted, else normal
    probe.start()
    with pytest.raises(RuntimeError, match="runs once"):
        probe.start()
    probe._stop.wait(1.0)  # sleep 1 s without a busy loop
    midway = probe.result()  # readable while running
    result = probe.stop()
    assert not probe.running
    assert result.wakes >= midway.wakes and result.wakes > 0
    assert result.wakes <= result.periods
    # Every grid deadline from the first to the last wake is counted exactly once.
    span_periods = (result.stopped_monotonic_s - result.started_monotonic_s) / result.period_s
    assert math.floor(span_periods + 1e-6) + 1 == result.periods
    assert 0.0 <= result.p50_ms <= result.p99_ms <= result.max_ms <= result.longest_stall_ms
    assert 0.0 <= result.late_over_period_fraction <= result.late_fraction <= 1.0
    assert all(s.duration_ms > result.stall_threshold_ms for s in result.stalls)
    assert result.realtime in (True, False) and result.priority == 1

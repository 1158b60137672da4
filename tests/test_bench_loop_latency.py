"""bench/loop_latency.py: the join of the plant's command log with the board's, the missed control
periods, the percentiles, the policy copy for a rate, and one short run of the whole loop.

The pure parts run on hand-made logs (no processes); the end-to-end run is a 2 s bringup at 100 Hz
(board, recorder, plant and policy nodes as processes) in this file's domain id 197.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from conftest import load_bench

REPO = Path(__file__).resolve().parent.parent
SUBPROCESS_DOMAIN_ID = 197  # the bench's range is 190-199; 197 is this suite's


@pytest.fixture(scope="module")
def bench():
    yield from load_bench("loop_latency.py")


ACCEPTED, REJECTED, ZERO = 0, 1, 2  # CommandLog.KINDS in nodes/plant_node.py


def test_command_log_kinds_match_the_plant_node(bench):
    from rl_hil.loop.command_log import CommandLog

    assert CommandLog.KINDS[bench.ACCEPTED] == "accepted"
    assert CommandLog.COLUMNS[:4] == ("kind", "stamp_ns", "number", "counter")


def test_percentiles_in_milliseconds(bench):
    values = [k * 1e-4 for k in range(1, 101)]  # 0.1 .. 10 ms
    p = bench.percentiles(values)
    assert p["n"] == 100
    assert p["p50_ms"] == pytest.approx(np.percentile(np.arange(1, 101) * 0.1, 50))
    assert p["p99_ms"] == pytest.approx(np.percentile(np.arange(1, 101) * 0.1, 99))
    assert p["max_ms"] == pytest.approx(10.0)
    empty = bench.percentiles([])
    assert empty["n"] == 0 and math.isnan(empty["p99_ms"])


def test_board_counters_unwrap_to_command_numbers_across_the_wrap_and_gaps(bench):
    # Commands 1..300 sent; 5 and 260 never latched (lost on the wire); counters wrap at 256.
    log = [(n & 0xFF, n * 1e-3, float(n)) for n in range(1, 301) if n not in (5, 260)]
    latches = bench.board_latches(log)
    assert 5 not in latches and 260 not in latches
    assert latches[4] == (4e-3, 4.0) and latches[6] == (6e-3, 6.0)
    assert latches[256] == (0.256, 256.0) and latches[261] == (0.261, 261.0) and latches[300] == (0.3, 300.0)
    # Extra fields after the first three (the board's log may grow) are ignored.
    assert bench.board_latches([(1, 0.5, 2.0, "extra", 7)]) == {1: (0.5, 2.0)}


def _loop(period_s=0.002, n=50, latency_s=0.0012, late=(), unanswered=(), lost=(), stamp_offset_s=0.0):
    """Logs of a loop: sample k at 0.01 s + k·period (board time), answered ``latency_s`` later;
    ``late`` samples answered a period later, ``unanswered`` ones only by the plant's own 0 V,
    ``lost`` commands never reach the board. Command numbers follow the order of the writes (the
    link is first in, first out) after the enable's numbers 1 and 2. ``stamp_offset_s`` is added
    to the host's stamps (the 24-bit wrap multiple)."""
    writes = []  # (board latch time, kind, stamp_ns, volts, lost)
    for k in range(n):
        t = 0.01 + k * period_s
        stamp_ns = round((t + stamp_offset_s) * 1e9)
        if k in unanswered:
            writes.append((t + 0.0002, ZERO, stamp_ns, 0.0, False))
        else:
            delay = latency_s + (period_s if k in late else 0.0)
            writes.append((t + delay, ACCEPTED, stamp_ns, 1.5, k in lost))
    writes.sort(key=lambda w: w[0])
    plant, board = [], [(1, 0.0005, 0.0), (2, 0.0008, 0.0)]
    for number, (latch_s, kind, stamp_ns, volts, is_lost) in enumerate(writes, start=3):
        plant.append((kind, stamp_ns, number, number & 0xFF, 0))
        if not is_lost:
            board.append((number & 0xFF, latch_s, volts))
    return plant, board


def test_join_meets_rows_and_latches_by_number(bench):
    plant, board = _loop(late=(3,), unanswered=(7,), lost=(9,))
    joined = bench.join_commands(plant, board)
    assert joined["accepted"] == 49 and joined["zeros"] == 1 and joined["rejected"] == 0
    assert joined["unlatched"] == 1 and joined["counter_mismatch"] == 0
    answers = joined["answers"]
    assert len(answers) == 48  # 50 samples - 1 answered by the plant's 0 V - 1 lost
    first = round(0.01 * 1e9)
    assert answers[first][0] == pytest.approx(0.0012)
    assert answers[first + 3 * 2_000_000][0] == pytest.approx(0.0032)  # the late one
    assert answers[first][1] == 1.5
    assert joined["offset_s"] == pytest.approx(0.0, abs=1e-9)


def test_join_removes_the_wrap_of_the_host_stamps(bench):
    wrap = bench.WRAP_S
    plant, board = _loop(stamp_offset_s=-2 * wrap + 3e-6)  # host unwrapped from an earlier wrap
    joined = bench.join_commands(plant, board)
    latencies = [lat for lat, _ in joined["answers"].values()]
    assert max(abs(lat - (0.0012 - 3e-6)) for lat in latencies) < 1e-6
    assert joined["offset_s"] == pytest.approx(2 * wrap, abs=1e-6)


def test_join_counts_a_row_whose_counter_is_not_its_number(bench):
    plant = [(ACCEPTED, 10_000_000, 3, 7, 0)]
    joined = bench.join_commands(plant, [(3, 0.0101, 1.0)])
    assert joined["counter_mismatch"] == 1


def test_missed_periods_count_late_unanswered_and_lost_samples(bench):
    period = 0.002
    plant, board = _loop(period_s=period, n=50, late=(3, 4), unanswered=(7,), lost=(9,))
    answers = bench.join_commands(plant, board)["answers"]
    # Window end: after the last sample's period (sample 49 at 0.01 + 49·period).
    end = 0.01 + 50 * period
    result = bench.missed_periods(answers, period, end)
    assert result["samples"] == 50
    # 1 answered only by the plant's 0 V, 1 command lost; the 2 late ones are late, not missed
    assert result["missed"] == 2 and result["late"] == 2
    assert result["on_time"] == 46 and result["answered"] == 48
    assert result["missed_fraction"] == pytest.approx(2 / 50)
    assert len(result["latencies_s"]) == 48  # late ones have a latency, the other two none
    # A sample whose period is not over at the window's end is outside the window.
    shorter = bench.missed_periods(answers, period, end - 0.5 * period)
    assert shorter["samples"] == 49


def test_missed_periods_count_samples_the_plant_never_saw(bench):
    period = 0.001
    plant, board = _loop(period_s=period, n=20, latency_s=0.0004)
    # Samples 5..9 never reached the plant: no row at all for them.
    plant = [row for row in plant if not 5 <= round((row[1] * 1e-9 - 0.01) / period) <= 9]
    answers = bench.join_commands(plant, board)["answers"]
    result = bench.missed_periods(answers, period, 0.01 + 20 * period)
    assert result["samples"] == 20 and result["missed"] == 5
    assert bench.missed_periods({}, period, 1.0)["samples"] == 0


def test_analyse_uses_the_board_clock_for_the_window(bench):
    period = 0.002
    plant, board = _loop(period_s=period, n=50)
    start = 1000.0
    board_stats = {"commands": board, "start_monotonic_s": start}
    row = bench.analyse({"rows": plant, "dropped": 0}, board_stats, 500.0, start + 0.01 + 50 * period)
    assert row["samples"] == 50 and row["missed"] == 0
    assert row["latency"]["p50_ms"] == pytest.approx(1.2)
    assert row["answered_nonzero_fraction"] == 1.0
    assert row["missed_board_stalled"] == 0 and row["missed_by_loop"] == 0


def test_analyse_attributes_a_missed_sample_to_a_board_stall(bench):
    period = 0.002
    stamp_offset = -2 * bench.WRAP_S + 3e-6  # the host's stamps unwrapped from an earlier wrap
    plant, board = _loop(period_s=period, n=50, stamp_offset_s=stamp_offset)
    # Samples 10 and 20 were never answered; the board served the tick due at sample 20's time
    # 2.5 ms late (samples 20 and 21 left together), and was on time at sample 10.
    plant = [row for row in plant if round((row[1] * 1e-9 - stamp_offset - 0.01) / period) not in (10, 20)]
    start = 1000.0
    board_20 = 0.01 + 20 * period  # board time
    board_stats = {
        "commands": board,
        "start_monotonic_s": start,
        "overrun_ticks": [(board_20, 0.0025)],
        "realtime_scheduling": True,
    }
    row = bench.analyse({"rows": plant, "dropped": 0}, board_stats, 500.0, start + 0.01 + 50 * period)
    assert row["missed"] == 2 and row["missed_board_stalled"] == 1 and row["missed_by_loop"] == 1
    assert row["missed_board_times_s"] == pytest.approx([0.01 + 10 * period, board_20], abs=5e-6)
    assert row["board_overrun_ticks"] == 1 and row["board_realtime"]
    # A board that ran without its real-time priority may have been held up by the loop itself.
    unprivileged = bench.analyse(
        {"rows": plant, "dropped": 0}, {**board_stats, "realtime_scheduling": False}, 500.0, start + 0.01 + 50 * period
    )
    assert unprivileged["missed_board_stalled"] == 0 and unprivileged["missed_by_loop"] == 2
    texts = [text for text, _ in bench.check_targets([{**unprivileged, "rate_hz": 500.0, "failure": None}])]
    assert any("none excused" in text for text in texts)


def test_policy_for_rate_copies_with_the_sample_time(bench, tmp_path):
    source = REPO / "models/ddpg_qube/policy.npz"
    assert bench.policy_for_rate(source, 100.0, tmp_path) == source  # its own rate: used as is
    copy = bench.policy_for_rate(source, 1000.0, tmp_path)
    with np.load(copy, allow_pickle=False) as npz:
        header = json.loads(str(npz["header"][()]))
        with np.load(source, allow_pickle=False) as original:
            assert set(npz.files) == set(original.files)
            for name in npz.files:
                if name != "header":
                    np.testing.assert_array_equal(npz[name], original[name])
    assert header["sample_time_s"] == 0.001 and header["env_config_resolved"]["sample_time_s"] == 0.001
    from rl_hil.runtime.policy_runtime import PolicyRuntime

    PolicyRuntime.load(copy, control_rate_hz=1000.0, joint_names=("arm_joint", "pendulum_joint"))


def test_targets_fail_a_failed_run_and_a_slow_one(bench):
    ok_row = {
        "rate_hz": 500.0,
        "failure": None,
        "latency": {"p99_ms": 1.2},
        "samples": 10_000,
        "missed": 0,
        "missed_fraction": 0.0,
        "missed_board_stalled": 0,
        "missed_by_loop": 0,
        "join": {"counter_mismatch": 0},
    }
    assert all(ok for _, ok in bench.check_targets([ok_row]))
    slow = {**ok_row, "latency": {"p99_ms": 1.6}}
    assert not all(ok for _, ok in bench.check_targets([slow]))
    one_missed = {**ok_row, "missed": 1, "missed_fraction": 1e-4, "missed_by_loop": 1}
    assert not all(ok for _, ok in bench.check_targets([one_missed]))
    # A period the board itself stalled through is shown, not counted against the loop.
    board_missed = {**one_missed, "missed_board_stalled": 1, "missed_by_loop": 0}
    results = bench.check_targets([board_missed])
    assert all(ok for _, ok in results)
    assert any("all missed 1, the board stalled on 1" in text for text, _ in results)
    kilo = {**ok_row, "rate_hz": 1000.0, "latency": {"p99_ms": 1.9}, "missed": 5, "missed_fraction": 0.0005,
            "missed_by_loop": 5}  # fmt: skip
    assert all(ok for _, ok in bench.check_targets([kilo]))
    assert not all(ok for _, ok in bench.check_targets([{**kilo, "missed": 11, "missed_by_loop": 11}]))
    assert not all(ok for _, ok in bench.check_targets([{"rate_hz": 100.0, "failure": "plant fault"}]))


def _floor(p99_ms=3.0, late_over_period=0.02):
    return {"periods": 30_000, "p50_ms": 0.1, "p99_ms": p99_ms, "max_ms": 11.0, "longest_stall_ms": 11.0,
            "late_fraction": late_over_period, "late_over_period_fraction": late_over_period}  # fmt: skip


def test_targets_are_stated_against_the_floor_of_the_same_run(bench):
    row = {
        "rate_hz": 1000.0,
        "failure": None,
        "latency": {"p99_ms": 4.5},
        "samples": 10_000,
        "missed": 250,
        "missed_fraction": 0.025,
        "missed_board_stalled": 0,
        "missed_by_loop": 250,
        "join": {"counter_mismatch": 0},
        "floor": _floor(p99_ms=3.0, late_over_period=0.02),
    }
    results = bench.check_targets([row])
    texts = [text for text, _ in results]
    # p99 4.5 <= 3.0 + 2.0; missed 2.5 % <= 2 % + 0.1 %: fails, the floor allows 2.1 %
    assert results[0] == ("1000 Hz latency p99 4.500 ms <= floor p99 3.000 ms + 2.0 ms", True)
    assert "<= floor 2.000 % (woken over a period late) + 0.1 %" in texts[1] and not results[1][1]
    assert all(ok for _, ok in bench.check_targets([{**row, "missed": 205, "missed_by_loop": 205}]))
    assert not bench.check_targets([{**row, "latency": {"p99_ms": 5.1}}])[0][1]
    # A run without a floor (the probe never started) is judged on the absolute targets.
    for floor in (None, {**_floor(), "periods": 0, "p99_ms": math.nan}):
        text, ok = bench.check_targets([{**row, "floor": floor}])[0]
        assert "<= floor (not measured) p99 0.000 ms + 2.0 ms" in text and not ok


def test_table_prints_the_floor_next_to_the_latency(bench):
    row = {
        "rate_hz": 500.0, "failure": None, "latency": {"p50_ms": 0.8, "p99_ms": 3.9, "max_ms": 12.0},
        "join": {"unlatched": 0, "rejected": 1, "zeros": 2}, "samples": 5000, "late": 40, "missed": 3,
        "missed_fraction": 0.0006, "missed_board_stalled": 1, "device_run": {"jitter_p99_us": 450.0},
        "load_before": [0.5, 0.4, 0.3], "load_after": [0.7, 0.5, 0.3], "cutoffs": [],
        "floor": _floor(p99_ms=3.25, late_over_period=0.0125),
    }  # fmt: skip
    table = bench.format_table([row, {**row, "floor": None}])
    header, _, with_floor, without = table.splitlines()[:4]
    assert "floor p99" in header
    assert "    3.250   11.00  1.25%" in with_floor
    assert "        -       -      -" in without


def test_board_stalled_counts_a_missed_sample_only_when_it_left_with_the_next_one(bench):
    period = 0.002
    # The board served a tick due at 1.000 s at 1.0025 s: the samples due at 1.000 and 1.002 left
    # together; the one due at 1.002 was the newest then, the one due at 1.004 was on time.
    overruns = [(1.000, 0.0025)]
    assert bench.board_stalled([1.000], overruns, period) == 1
    assert bench.board_stalled([1.002], overruns, period) == 0  # left at 1.0025, the newest
    assert bench.board_stalled([0.998, 1.004], overruns, period) == 0
    assert bench.board_stalled([1.000], [(1.000, 0.0015)], period) == 0  # late, but before the next one
    # 1 kHz physics, 500 Hz samples: a stall from the step before the sample must outlast it by a period.
    assert bench.board_stalled([1.000], [(0.999, 0.0029)], period) == 0
    assert bench.board_stalled([1.000], [(0.999, 0.0031)], period) == 1
    assert bench.board_stalled([1.000, 5.0], [], period) == 0


def test_cpu_speed_times_the_workload_on_every_allowed_cpu_and_restores_the_affinity(bench):
    import os

    allowed = os.sched_getaffinity(0)
    speed = bench.cpu_speed(repeats=3, rest_s=0.0)
    assert sorted(speed["p50_us"]) == sorted(str(cpu) for cpu in allowed)
    assert all(t > 0 for t in speed["p50_us"].values()) and speed["slowest_over_fastest"] >= 1.0
    assert os.sched_getaffinity(0) == allowed


def test_two_seconds_of_the_whole_loop_at_100_hz(bench, tmp_path):
    """The bench end to end: four processes, the logs joined, the table printed, the JSON written."""
    out = tmp_path / "loop_latency.json"
    code = bench.main(
        ["--seconds", "2", "--rates", "100", "--json", str(out), "--domain-id", str(SUBPROCESS_DOMAIN_ID),
         "--keep-runs", str(tmp_path / "runs")]
    )  # fmt: skip
    payload = json.loads(out.read_text())
    (row,) = payload["rows"]
    assert row["failure"] is None, row["failure"]
    assert code == 0  # no target at 100 Hz: passes when the run completed and the join is consistent
    assert row["join"]["counter_mismatch"] == 0
    # 2 s at 100 Hz: about 200 samples in the window, nearly all answered within the 10 ms period.
    assert 150 <= row["samples"] <= 260
    assert row["latency"]["n"] >= 0.9 * row["samples"]
    assert 0.0 < row["latency"]["p50_ms"] < 10.0
    assert row["missed_fraction"] < 0.1
    assert len(row["load_before"]) == 3 and len(row["load_after"]) == 3
    assert row["cpu_speed_before"]["slowest_over_fastest"] >= 1.0 and row["cpu_speed_after"]["p50_us"]
    assert (tmp_path / "runs/100hz/plant_commands.json").is_file()
    # The machine's floor over the same run, at the loop's period (its figures: never asserted).
    floor = row["floor"]
    assert floor["period_s"] == pytest.approx(0.01) and floor["periods"] > 0
    assert floor["p50_ms"] <= floor["p99_ms"] <= floor["max_ms"] <= floor["longest_stall_ms"]

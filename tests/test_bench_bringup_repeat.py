"""bench/bringup_repeat.py: the verdict of a run and the table, on synthetic bringup.json / device.json
/ floor data (no ROS, no processes), and its ``--help``."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import load_bench

REPO = Path(__file__).resolve().parent.parent
WATCHDOG_S = 0.05


@pytest.fixture(scope="module")
def bench():
    yield from load_bench("bringup_repeat.py")


def _summary(upright_s=1.81, held=True, cutoffs=(), failure=None, **extra):
    """A bringup.json as nodes/bringup.py's report writes it (the fields this bench reads)."""
    return {
        "run_dir": "out/bringup/run-x",
        "failure": failure,
        "metrics": {"time_to_upright_s": upright_s, "held_to_end": held, "cutoffs": list(cutoffs)},
        "counts_match": True,
        **extra,
    }


def _device(overruns=40, watchdog_trips=0):
    return {
        "run": {"overruns": overruns, "jitter_p99_us": 448.0, "jitter_max_us": 10436.0},
        "device": {"watchdog_trips": watchdog_trips},
        "watchdog_tripped": watchdog_trips > 0,
        "realtime_scheduling": True,
    }


def _floor(longest_stall_ms=9.0, started_s=100.0, stall_at_s=112.5):
    stalls = [{"start_monotonic_s": stall_at_s, "duration_ms": longest_stall_ms}] if longest_stall_ms > 10 else []
    return {"periods": 40_000, "p50_ms": 0.1, "p99_ms": 3.2, "max_ms": longest_stall_ms,
            "longest_stall_ms": longest_stall_ms, "longest_stall_at_s": stall_at_s, "started_monotonic_s": started_s,
            "stalls": stalls}  # fmt: skip


def test_a_run_that_swung_up_and_held_passes(bench):
    row = bench.run_row(1, 0, _summary(), _device(), _floor(), WATCHDOG_S)
    assert (row["verdict"], row["reason"]) == ("pass", "")
    assert row["board"]["overruns"] == 40 and row["board"]["jitter_max_ms"] == pytest.approx(10.436)


@pytest.mark.parametrize(
    ("exit_code", "summary", "why"),
    [
        (1, _summary(failure="plant_node exited with code 1; the end of\n    Traceback"), "exit code 1; plant_node"),
        (0, _summary(upright_s=math.inf, held=False), "never upright"),
        (0, _summary(held=False), "not held to the end"),
        (0, _summary(cutoffs=("deadline",)), "cutoffs deadline"),
        (None, None, "exit code None; no bringup.json"),
    ],
)
def test_what_fails_a_run(bench, exit_code, summary, why):
    label, reason = bench.verdict(exit_code, summary, _floor(), WATCHDOG_S)
    assert label == "fail" and reason.startswith(why)
    assert "Traceback" not in reason  # the failure's first line only


def test_a_failed_run_is_excused_only_by_a_machine_stall_longer_than_the_watchdog_that_bringup_saw_too(bench):
    failed = {"held": False}
    stalled = _floor(longest_stall_ms=80.0)
    said = {"held_rate": False, "message": "the machine could not hold 1 kHz: ...", "longest_stall_ms": 80.0}
    label, why = bench.verdict(0, _summary(**failed, machine_stalls=said), stalled, WATCHDOG_S)
    assert label == "excused" and "the machine stalled 80 ms (> the 50 ms watchdog)" in why
    # bringup.json without the field: a fail, and the table says why.
    label, why = bench.verdict(0, _summary(**failed), stalled, WATCHDOG_S)
    assert label == "fail" and "bringup.json has no machine_stalls" in why
    # The summary says the machine held the rate: a fail.
    for nothing in ({"held_rate": True},):
        label, why = bench.verdict(0, _summary(**failed, machine_stalls=nothing), stalled, WATCHDOG_S)
        assert label == "fail" and "does not say the machine could not hold the rate" in why
    # A stall shorter than the watchdog excuses nothing, whatever bringup says.
    label, _ = bench.verdict(0, _summary(**failed, machine_stalls=said), _floor(longest_stall_ms=45.0), WATCHDOG_S)
    assert label == "fail"
    # No floor measured: nothing to excuse with.
    assert bench.verdict(0, _summary(**failed, machine_stalls=said), None, WATCHDOG_S)[0] == "fail"
    # A run that passed stays a pass through a stall.
    assert bench.verdict(0, _summary(machine_stalls=said), stalled, WATCHDOG_S) == ("pass", "")


@pytest.mark.parametrize(
    ("value", "expected"),
    [(None, None), ({"held_rate": False}, True), ({"held_rate": True}, False), ({"error": "no device.json"}, None),
     ([{"at_s": 1.0}], None)],  # fmt: skip
)
def test_machine_stalls_shapes(bench, value, expected):
    summary = _summary() if value is None else _summary(machine_stalls=value)
    assert bench.machine_stalls_reported(summary) is expected


def test_table_and_counts(bench):
    rows = [
        bench.run_row(1, 0, _summary(), _device(), _floor(), WATCHDOG_S),
        bench.run_row(2, 0, _summary(held=False, machine_stalls={"held_rate": False}), _device(overruns=900, watchdog_trips=1),
                      _floor(longest_stall_ms=80.0), WATCHDOG_S),  # fmt: skip
        bench.run_row(3, 1, None, None, None, WATCHDOG_S),
    ]
    table = bench.format_table(rows)
    lines = table.splitlines()
    assert "floor p99" in lines[0] and "verdict" in lines[0]
    run1, run2, run3 = lines[2:5]
    assert run1.split()[:6] == ["1", "0", "1.81", "s", "/", "held"] and run1.endswith("pass")
    assert "900" in run2 and "80.0" in run2 and " 12.5 " in run2 and "yes" in run2 and run2.endswith("excused")
    assert run3.split()[:3] == ["3", "1", "never"] and run3.endswith("fail")
    assert "run 2: the whole machine stalled 80 ms at 12.5 s" in table
    assert "run 3: fail: exit code 1; no bringup.json" in table
    assert bench.count_verdicts(rows) == {"pass": 1, "fail": 1, "excused": 1}


def test_watchdog_from_the_runs_device_yaml(bench, tmp_path):
    assert bench.watchdog_of(None) == WATCHDOG_S  # the board's default
    assert bench.watchdog_of(tmp_path) == WATCHDOG_S  # no device.yaml
    (tmp_path / "device.yaml").write_text("plant: pendulum\nwatchdog_timeout_s: 0.1\n")
    assert bench.watchdog_of(tmp_path) == 0.1
    (tmp_path / "device.yaml").write_text("watchdog_timeout_s: [oops\n")
    assert bench.watchdog_of(tmp_path) == WATCHDOG_S


def test_help():
    done = subprocess.run(
        [sys.executable, str(REPO / "bench/bringup_repeat.py"), "--help"], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    for option in ("--runs", "--duration", "--busy", "--json", "--out"):
        assert option in done.stdout

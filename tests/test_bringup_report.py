"""A bringup run's record without ROS (rl_hil.loop.run_summary, as nodes/bringup.py uses it): a run
directory of its own for every run, a bringup.json for every bag (a malformed one included), and the
machine's stalls told apart in the summary and the verdict."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest

from rl_hil.loop.report import LATE_TICKS_LIMIT, machine_stalls
from rl_hil.loop.run_summary import EXIT_MACHINE_STALLED, judge, make_run_dir, print_summary
from rl_hil_nodes.bringup import Bringup, BringupConfig


def test_two_runs_started_in_the_same_second_get_directories_of_their_own(tmp_path):
    first = make_run_dir(tmp_path / "out", stamp="20260101-120000")
    second = make_run_dir(tmp_path / "out", stamp="20260101-120000")
    assert first != second and first.is_dir() and second.is_dir()
    assert (first.name, second.name) == ("run-20260101-120000", "run-20260101-120000-2")


def test_concurrent_creates_never_share_a_directory(tmp_path):
    made: list[Path] = []
    start = threading.Barrier(8)

    def create() -> None:
        start.wait()
        made.append(make_run_dir(tmp_path, stamp="same-second"))

    threads = [threading.Thread(target=create) for _ in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len(set(made)) == 8


def test_bringups_in_the_same_second_have_their_own_run_directory(tmp_path):
    config = BringupConfig(output_dir=str(tmp_path))
    first, second = Bringup(config), Bringup(config)
    assert first.run_dir != second.run_dir and first.run_dir.is_dir() and second.run_dir.is_dir()


def board_stalls(late_fraction: float, longest_ms: float) -> dict:
    return {
        "rate_hz": 1000.0, "ticks": 7061, "late_ticks": round(7061 * late_fraction), "late_fraction": late_fraction,
        "late_threshold_ms": 1.0, "late_p50_ms": 3.0, "late_p99_ms": 9.2, "longest_stall_ms": longest_ms,
        "stalled_s": 4.0, "stalled_fraction": 0.2, "watchdog_timeout_ms": 50.0, "watchdog_checks_excused": 17,
    }  # fmt: skip


def test_a_machine_that_could_not_hold_the_rate_is_named_with_its_figures():
    verdict = machine_stalls(board_stalls(0.41, 66.0))
    assert not verdict["held_rate"] and verdict["exceeded"] == ["late", "longest_stall"]
    assert verdict["message"] == (
        "the machine could not hold 1 kHz: 41 % of the board's ticks were late (> 1 ms), "
        "longest stall 66 ms (> the 50 ms watchdog)"
    )
    assert machine_stalls(board_stalls(0.001, 66.0))["exceeded"] == ["longest_stall"]
    assert machine_stalls(board_stalls(2 * LATE_TICKS_LIMIT, 10.0))["exceeded"] == ["late"]


def test_a_machine_that_held_the_rate_says_so():
    verdict = machine_stalls(board_stalls(0.0009, 10.4))
    assert verdict["held_rate"] and verdict["message"].startswith("the machine held 1 kHz: 0.09 % ")


def _reported(tmp_path, failure=None) -> tuple[Bringup, dict]:
    bringup = Bringup(BringupConfig(output_dir=str(tmp_path)))
    return bringup, bringup.report(failure)


def test_bringup_json_is_written_when_the_bag_cannot_be_read(tmp_path, monkeypatch):
    import rl_hil.loop.report

    def broken(*_args, **_kwargs):
        raise IndexError("index 0 is out of bounds for axis 0 with size 0")

    monkeypatch.setattr(rl_hil.loop.report, "read_run", broken)
    bringup = Bringup(BringupConfig(output_dir=str(tmp_path)))
    bringup.bag_path.mkdir()
    (bringup.run_dir / "device.json").write_text(json.dumps({"board_stalls": board_stalls(0.41, 66.0)}))
    summary = bringup.report("plant_node reports a fault")
    written = json.loads((bringup.run_dir / "bringup.json").read_text())
    assert written["bag_error"] == "IndexError: index 0 is out of bounds for axis 0 with size 0"
    assert written["failure"] == "plant_node reports a fault"
    assert written["machine_stalls"]["held_rate"] is False
    assert summary["machine_stalls"] == written["machine_stalls"]


def test_bringup_json_of_a_run_without_bag_or_board_record(tmp_path, capsys):
    bringup, summary = _reported(tmp_path)
    written = json.loads((bringup.run_dir / "bringup.json").read_text())
    assert written["bag_error"] == "no bag was written"
    assert "device.json" in written["machine_stalls"]["error"]
    print_summary(summary)
    assert "could not hold" not in capsys.readouterr().err


def test_the_summary_says_the_machine_could_not_hold_the_rate(tmp_path, capsys):
    bringup = Bringup(BringupConfig(output_dir=str(tmp_path)))
    (bringup.run_dir / "device.json").write_text(json.dumps({"board_stalls": board_stalls(0.41, 66.0)}))
    print_summary(bringup.report(None))
    err = capsys.readouterr().err
    assert "the machine could not hold 1 kHz: 41 % of the board's ticks were late" in err
    assert "excused 17 checks" in err


@pytest.mark.parametrize("content", ["{", "[]", '{"run": {}}'])
def test_a_damaged_board_record_is_reported_not_raised(tmp_path, content):
    bringup = Bringup(BringupConfig(output_dir=str(tmp_path)))
    (bringup.run_dir / "device.json").write_text(content)
    summary = bringup.report(None)
    assert "error" in summary["machine_stalls"]
    assert json.loads((bringup.run_dir / "bringup.json").read_text())["machine_stalls"] == summary["machine_stalls"]


# -- the run's verdict: the exit status of rl-hil bringup ------------------------------------------


def _run_summary(**metrics):
    base = {"time_to_upright_s": 1.8, "held_to_end": True, "cutoffs": []}
    return {"failure": None, "counts_match": True, "metrics": {**base, **metrics},
            "machine_stalls": {"held_rate": True, "message": "the machine held 1 kHz"}}  # fmt: skip


@pytest.mark.parametrize(
    ("metrics", "why"),
    [
        ({"time_to_upright_s": float("inf"), "held_to_end": False}, "never reached upright"),
        ({"held_to_end": False}, "not held to the end"),
        ({"cutoffs": ["missed_deadline"]}, "cutoffs: missed_deadline"),
    ],
)
def test_a_swing_up_that_failed_exits_1_unless_the_machine_stalled(metrics, why):
    summary = _run_summary(**metrics)
    code, message = judge(summary, expect_upright=True)
    assert code == 1 and why in message and "FAILED" in message
    assert judge(summary, expect_upright=False)[0] == 0  # not asked to swing up
    summary["machine_stalls"] = {"held_rate": False, "message": "the machine could not hold 1 kHz: 41 % ..."}
    code, message = judge(summary, expect_upright=True)
    assert code == EXIT_MACHINE_STALLED and "could not hold 1 kHz" in message and why in message


def test_a_good_run_exits_0_and_a_broken_record_exits_1():
    assert judge(_run_summary(), expect_upright=True) == (0, "bringup: ok")
    broken = {**_run_summary(), "bag_error": "IndexError"}
    assert judge(broken, expect_upright=True)[0] == 1
    failed = {**_run_summary(), "failure": "plant_node exited"}
    assert "plant_node exited" in judge(failed, expect_upright=False)[1]
    # A slow machine excuses a failed swing-up, never a failed process or a wrong record.
    stalled = {"held_rate": False, "message": "the machine could not hold 1 kHz: ..."}
    for broken in ({"failure": "plant_node exited"}, {"bag_error": "IndexError"}, {"counts_match": False}):
        summary = {**_run_summary(held_to_end=False), **broken, "machine_stalls": stalled}
        assert judge(summary, expect_upright=True)[0] == 1, broken

"""bench/fault_campaign.py (its judge: bench/_fault_report.py): what the board applied and when (from a synthetic device.json), which
board commands were foreign, the verdict of an injection and the table; its ``--help``. No ROS,
no processes but the --help one."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import load_bench

REPO = Path(__file__).resolve().parent.parent
START = 1000.0
"""device.json's start_monotonic_s: host time of device time 0 [s]."""


@pytest.fixture(scope="module")
def bench():
    """The campaign's judge: the board's record, the verdicts, the table."""
    yield from load_bench("_fault_report.py")


@pytest.fixture(scope="module")
def participants():
    """The foreign node's messages and the pty's bytes."""
    yield from load_bench("_fault_participants.py")


def _device(commands, amplifier_events):
    """A device.json as ``rl-hil-virtual-qube --log-commands --stats-json`` writes it (the fields read)."""
    return {"start_monotonic_s": START, "commands": commands, "amplifier_events": amplifier_events,
            "device": {"watchdog_trips": 0, "commands_rejected": 0}, "run": {"overruns": 0}}  # fmt: skip


# enable at 1.0 s with 3 V, 5 V at 1.01, then the host goes silent: watchdog at 1.06 s
DRIVEN_THEN_DEAD = _device([[1, 1.0, 3.0], [2, 1.01, 5.0]], [[1.0, True, "enable"], [1.06, False, "watchdog"]])


def test_the_applied_voltage_is_the_latched_command_while_the_amplifier_is_on(bench):
    steps = bench.voltage_steps(DRIVEN_THEN_DEAD)
    assert steps == [(0.0, 0.0), (1.0, 3.0), (1.01, 5.0), (1.06, 0.0)]
    assert bench.applied_at(steps, 0.5) == 0.0 and bench.applied_at(steps, 1.005) == 3.0
    assert bench.time_to_zero_s(steps, 1.02) == pytest.approx(0.04)
    assert bench.time_to_zero_s(steps, 2.0) == 0.0  # already at 0 V
    assert bench.max_abs_v(steps, 1.06, 2.0) == 0.0 and bench.max_abs_v(steps, 1.005, 1.06) == 5.0


def test_a_voltage_after_a_trip_needs_an_enable_and_a_0_v_command_counts_as_0_v(bench):
    # A command latched while the amplifier is off is logged as 0 V by the board; after the
    # disable/enable edge the next command drives again.
    device = _device([[1, 1.0, 4.0], [2, 1.2, 0.0], [3, 1.3, 0.0], [4, 1.31, 2.0]],
                     [[1.0, True, "enable"], [1.1, False, "watchdog"], [1.31, True, "enable"]])  # fmt: skip
    steps = bench.voltage_steps(device)
    assert steps == [(0.0, 0.0), (1.0, 4.0), (1.1, 0.0), (1.31, 2.0)]
    assert bench.time_to_zero_s(steps, 1.05) == pytest.approx(0.05)
    assert bench.max_abs_v(steps, 1.1, 1.3) == 0.0 and bench.max_abs_v(steps, 1.1, 1.4) == 2.0
    never = bench.voltage_steps(_device([[1, 1.0, 4.0]], [[1.0, True, "enable"]]))
    assert bench.time_to_zero_s(never, 1.5) == math.inf


def test_a_board_command_the_policy_did_not_choose_is_foreign(bench):
    # Board commands (counter, device time, V); the plant's log rows (kind, stamp, number, counter,
    # host ns) say which sample each answers; the policy's detail says what it chose for each sample.
    device = _device([[1, 1.0, 3.0], [2, 1.01, 12.0], [3, 1.02, 0.0], [4, 1.03, -2.5], [5, 1.04, 7.0]],
                     [[1.0, True, "enable"]])  # fmt: skip
    rows = [[0, 100, 1, 1, int((START + 1.0) * 1e9) + 50_000], [0, 110, 2, 2, int((START + 1.01) * 1e9) + 40_000],
            [1, 120, 3, 3, int((START + 1.02) * 1e9)], [0, 130, 4, 4, int((START + 1.03) * 1e9)]]  # fmt: skip
    policy = {100: 3.0004, 110: 11.2, 120: 1.0, 130: -2.5, 140: 7.0}
    foreign, unattributed = bench.foreign_commands(device, rows, policy)
    assert foreign == [1.01]  # 12 V where the policy said 11.2 V; 0 V never counts
    assert unattributed == 1  # counter 5: no row of the plant wrote it
    # A sample whose detail the bag lacks is not attributable, not foreign.
    foreign, unattributed = bench.foreign_commands(device, rows, {100: 3.0, 130: -2.5})
    assert foreign == [] and unattributed == 2


def test_the_bag_loss_is_what_the_nodes_published_and_the_bag_lacks(bench):
    summary = {"bag_counts": {"/joint_states": 900, "/voltage_command": 1010}}
    bag = bench.bag_loss(summary, {"/joint_states": 1000, "/voltage_command": 1000}, 0.01)
    assert bag["opened"] and bag["lost"] == {"/joint_states": 100, "/voltage_command": 0}
    assert bag["extra"]["/voltage_command"] == 10 and bag["lost_s"] == pytest.approx(1.0)
    assert bench.bag_loss({"bag_error": "LoopBagError: no samples"}, {}, 0.01) == {
        "opened": False, "error": "LoopBagError: no samples"}  # fmt: skip
    assert not bench.bag_loss(None, {}, 0.01)["opened"]


def _inj(bench, **fields):
    values = {"case": 5, "variant": "plant_node", "repeat": 1, "session": "s", "fault_host_s": START + 1.02,
              "zero_bound_s": 0.051, "hold_until_host_s": START + 2.0} | fields  # fmt: skip
    return bench.Injection(**values)


OK_BAG = {"opened": True, "lost": {}, "extra": {}, "lost_s": 0.0}


def test_a_dead_plant_cut_off_by_the_watchdog_in_time_passes(bench):
    row = bench.injection_row(_inj(bench), DRIVEN_THEN_DEAD, [], [], OK_BAG, require_bag=False)
    assert (row["verdict"], row["reason"]) == ("pass", "")
    assert row["t_zero_ms"] == pytest.approx(40.0) and row["hold_max_v"] == 0.0 and row["foreign"] == 0


@pytest.mark.parametrize(
    ("fields", "foreign", "crashed", "why"),
    [
        ({"zero_bound_s": 0.02}, [], [], "0 V after 40.0 ms > 20 ms"),
        ({}, [1.03], [], "1 foreign commands applied"),
        ({}, [], ["recorder"], "crashed: recorder"),
        ({"zero_bound_s": None, "expect_latch": True}, [], [], "the policy did not latch"),
        ({"zero_bound_s": None, "forbid_cutoff": True, "latched": "stale_sample"}, [], [], "cutoff stale_sample"),
        ({"zero_bound_s": None, "require_counted": True, "counted": 0}, [], [], "not counted"),
    ],
)
def test_what_fails_an_injection(bench, fields, foreign, crashed, why):
    row = bench.injection_row(_inj(bench, **fields), DRIVEN_THEN_DEAD, foreign, crashed, OK_BAG, require_bag=False)
    assert row["verdict"] == "fail" and row["reason"] == why


def test_driving_again_after_the_0_v_without_a_rearm_fails(bench):
    resumed = _device([[1, 1.0, 3.0], [2, 1.05, 0.0], [3, 1.5, 6.0]], [[1.0, True, "enable"]])
    row = bench.injection_row(_inj(bench, zero_bound_s=0.04), resumed, [], [], OK_BAG, require_bag=False)
    assert row["t_zero_ms"] == pytest.approx(30.0)
    assert row["verdict"] == "fail" and row["reason"] == "resumed without a rearm: 6.000 V applied"


def test_a_recorder_crash_fails_on_an_unreadable_bag_or_more_than_a_second_lost(bench):
    inj = _inj(bench, variant="recorder", zero_bound_s=None, hold_until_host_s=None)
    unreadable = {"opened": False, "error": "no bag was written"}
    row = bench.injection_row(inj, DRIVEN_THEN_DEAD, [], [], unreadable, require_bag=True, max_bag_loss_s=1.0)
    assert row["reason"] == "bag unreadable: no bag was written"
    lossy = OK_BAG | {"lost_s": 14.2}
    row = bench.injection_row(inj, DRIVEN_THEN_DEAD, [], [], lossy, require_bag=True, max_bag_loss_s=1.0)
    assert row["reason"] == "the bag lost 14.2 s of samples (> 1 s)"
    # A frozen recorder: the loss is reported, not judged.
    assert bench.injection_row(inj, DRIVEN_THEN_DEAD, [], [], lossy, require_bag=True)["verdict"] == "pass"


def test_the_table_shows_each_injection_and_a_case_fails_with_any_of_them(bench):
    good = bench.injection_row(_inj(bench), DRIVEN_THEN_DEAD, [], [], OK_BAG, require_bag=False)
    bad = bench.injection_row(_inj(bench, repeat=2, zero_bound_s=0.02), DRIVEN_THEN_DEAD, [], [], OK_BAG,
                              require_bag=False)  # fmt: skip
    spoof = bench.injection_row(_inj(bench, case=1, variant="spoof 12 V notag", zero_bound_s=None, counted=20),
                                None, None, [], OK_BAG, require_bag=False)  # fmt: skip
    table = bench.format_table([spoof, good, bad])
    lines = table.splitlines()
    assert lines[0].split()[:3] == ["case", "variant", "#"]
    assert any(line.split()[:4] == ["5", "plant_node", "1", "40.0"] and line.endswith("pass") for line in lines)
    assert "case 5 plant_node #2: fail: 0 V after 40.0 ms > 20 ms" in table
    assert bench.case_verdicts([spoof, good, bad]) == {1: "pass", 5: "fail"}


def test_the_seen_time_of_foreign_joint_states_is_the_first_answer_to_them(bench):
    inj = _inj(bench, case=3, stamps=[5_000_001_000, 5_000_001_001])
    wall = 5000.0  # system clock − monotonic [s]
    answered = [(4_990_000_000, int((START + 1.0 + wall) * 1e9)), (5_000_001_000, int((START + 1.08 + wall) * 1e9)),
                (5_000_001_001, int((START + 1.09 + wall) * 1e9))]  # fmt: skip
    assert bench.seen_host_s(inj, answered, wall) == pytest.approx(START + 1.08)
    assert bench.seen_host_s(inj, answered[:1], wall) is None


def test_pty_garbage_holds_no_frame_the_reader_would_take(participants):
    import random

    from rl_hil.hal.errors import ProtocolError
    from rl_hil.wire import protocol
    from rl_hil.wire.slcan import Frame, SlcanParser

    for side in ("host", "board"):
        parser = SlcanParser()
        events = parser.feed(participants.pty_garbage("frames", side, random.Random(1)))
        assert parser.malformed >= 4
        for event in events:
            assert isinstance(event, Frame)
            with pytest.raises(ProtocolError):
                protocol.decode(event.arbitration_id, bytes(event.data))


def test_garbage_joint_states_are_what_the_case_names(participants):
    pytest.importorskip("sensor_msgs")
    from rl_hil_nodes.messages import JOINT_NAMES, decode_joint_state

    assert decode_joint_state(participants.garbage_joint_state("empty", 1), JOINT_NAMES) is None
    assert decode_joint_state(participants.garbage_joint_state("wrong_names", 1), JOINT_NAMES) is None
    assert all(
        math.isnan(x) or math.isinf(x)
        for x in decode_joint_state(participants.garbage_joint_state("nan", 1), JOINT_NAMES)
    )
    huge = participants.garbage_joint_state("huge", 1)
    assert len(huge.name) == len(huge.position) == participants.HUGE_ELEMENTS


def test_help():
    out = subprocess.run([sys.executable, str(REPO / "bench/fault_campaign.py"), "--help"],
                         capture_output=True, text=True, timeout=120, check=True)  # fmt: skip
    assert "--repeats" in out.stdout and "--json" in out.stdout and "SIGSTOP" in out.stdout


def test_a_killed_recorder_is_judged_on_what_was_published_before_the_kill(bench):
    stamps = [k * 10_000_000 for k in range(1, 301)]  # 10 ms samples up to 3.0 s
    loss = bench.loss_before_kill(stamps, 3.4)
    assert loss["lost_s"] == pytest.approx(0.4) and loss["largest_gap_s"] == pytest.approx(0.01)
    assert bench.loss_before_kill([], 2.0)["lost_s"] == 2.0  # an empty bag lost everything before the kill
    holes = [t for t in stamps if not 1_000_000_000 < t < 2_000_000_000]
    assert bench.loss_before_kill(holes, 3.0)["largest_gap_s"] == pytest.approx(1.0)

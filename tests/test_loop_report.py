"""rl_hil.loop.report: a run's metrics from its logged samples and commands (what bringup reports)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rl_hil.loop.report import LoopRecord, count_checks, loop_metrics, plot_loop


def swing_record(upright_at_s: float = 1.5, rate_hz: float = 100.0, seconds: float = 5.0) -> LoopRecord:
    t = 0.5 + np.arange(int(seconds * rate_hz)) / rate_hz  # the device clock does not start at 0
    alpha = np.where(t - 1.0 < upright_at_s, math.pi, 0.02)
    states = np.stack([np.zeros_like(t), alpha, np.zeros_like(t), np.zeros_like(t)], axis=1)
    answered = t[t >= 1.0]  # the policy was activated at device time 1.0 s
    return LoopRecord(t, states, answered, np.full(len(answered), 3.0))


def test_time_counts_from_the_first_answered_sample():
    m = loop_metrics(swing_record(upright_at_s=1.5))
    assert m["time_to_upright_s"] == pytest.approx(1.5, abs=0.011)
    assert m["held_to_end"] and m["samples"] == 500 and m["commands"] == 450
    assert m["controlled_s"] == pytest.approx(4.49)


def test_a_command_answers_only_the_sample_with_its_stamp():
    record = LoopRecord(
        sample_time_s=[0.0, 0.01, 0.02, 0.03],
        states=np.zeros((4, 4)),
        command_time_s=[0.01, 0.025, 0.03],
        command_v=[1.0, 9.0, -2.0],
    )
    assert record.voltage_per_sample().tolist() == [0.0, 1.0, 0.0, -2.0]


def test_inconsistent_arrays_are_refused():
    with pytest.raises(ValueError, match="stamps"):
        LoopRecord([0.0, 0.01], np.zeros((3, 4)), [], [])
    with pytest.raises(ValueError, match="cutoff"):
        LoopRecord([0.0], np.zeros((1, 4)), [], [], cutoff_time_s=[0.0], cutoff_reasons=[])


def test_no_answered_sample_is_no_swing_up():
    record = LoopRecord([0.0, 0.01], np.zeros((2, 4)), [], [])
    m = loop_metrics(record)
    assert m["time_to_upright_s"] == math.inf and not m["held_to_end"]


def test_count_checks_compare_the_bag_with_the_nodes_counters():
    diagnostics = {
        "plant_node": {"samples_published": "10"},
        "policy_node": {"commands_published": "9", "details_published": "9"},
    }
    in_bag = {"/joint_states": 10, "/voltage_command": 9, "/policy/detail": 9}
    ok, lines = count_checks(in_bag, diagnostics)
    assert ok and all("match" in line for line in lines)
    ok, lines = count_checks({**in_bag, "/voltage_command": 8}, diagnostics)
    assert not ok and any("MISMATCH" in line for line in lines)
    ok, lines = count_checks({"/joint_states": 10}, {"plant_node": {}})
    assert not ok


def test_the_figure_is_written(tmp_path):
    record = swing_record()
    record = LoopRecord(
        record.sample_time_s, record.states, record.command_time_s, record.command_v, [2.0], ["arm_limit"]
    )
    path = plot_loop(record, tmp_path / "run.png")
    assert path.stat().st_size > 10_000


def _loop_bag_with_malformed_messages(path):
    """100 samples at 100 Hz, each answered, plus samples with empty arrays (as crafted in the
    e2e tests), a command without effort, a short detail and a detail with a non-finite stamp."""
    from rosbags.typesys import Stores, get_typestore

    from rl_hil.data.loop_bag import LoopBagWriter

    types = get_typestore(Stores.ROS2_JAZZY).types

    def joint_state(stamp_ns: int, names: list[str], values: list[float]):
        header = types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
            frame_id=str(stamp_ns // 10_000_000),
        )
        return types["sensor_msgs/msg/JointState"](
            header=header, name=names, position=np.array(values), velocity=np.array(values), effort=np.zeros(0)
        )

    def detail(data: list[float]):
        layout = types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
        return types["std_msgs/msg/Float64MultiArray"](layout=layout, data=np.array(data))

    joints = ["arm_joint", "pendulum_joint"]
    with LoopBagWriter(path, fsync=False) as writer:
        for k in range(1, 101):
            stamp_ns = k * 10_000_000
            writer.write_message("joint_states", joint_state(stamp_ns, joints, [0.0, math.pi]), stamp_ns)
            writer.write_command(stamp_ns, 1.0, stamp_ns + 1)
            writer.write_detail(stamp_ns, 0.1, 1.0, 1.0, 0, stamp_ns + 2)
        writer.write_message("joint_states", joint_state(1_010_000_000, [], []), 2_000_000_000)
        writer.write_message("joint_states", joint_state(1_020_000_000, joints, []), 2_000_000_001)
        writer.write_message("voltage_command", joint_state(1_010_000_000, [], []), 2_000_000_002)
        writer.write_message("policy/detail", detail([1.01]), 2_000_000_003)
        writer.write_message("policy/detail", detail([math.nan, 0.1, 1.0, 1.0, 0.0]), 2_000_000_004)
        writer.write_diagnostics("plant_node", 0, "ok", {"samples_published": 102}, 2_000_000_005)
    return path


def test_malformed_messages_in_the_bag_are_counted_and_left_out(tmp_path):
    from rl_hil.loop.report import read_run

    bag = _loop_bag_with_malformed_messages(tmp_path / "bag")
    report = read_run(bag, tmp_path / "run.png")
    assert report["malformed"] == {"/joint_states": 2, "/voltage_command": 1, "/policy/detail": 2, "/diagnostics": 0}
    assert report["metrics"]["samples"] == 100 and report["metrics"]["commands"] == 100
    assert report["bag_counts"]["/joint_states"] == 102  # every message is still in the bag
    assert (tmp_path / "run.png").is_file()

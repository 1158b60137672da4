"""The recorder node as a process (``python -m rl_hil_nodes.recorder --ros-args ...``): it records
every message the loop publishes at 1 kHz, exits 0 on SIGTERM with a closed bag and its counts
file, loses at most the last second when killed with SIGKILL (after ``rl-hil recover``), drops
and counts a flood of oversized messages, and refuses bad parameters.

Each test runs the recorder in a ROS domain of its own (160-169 belong to these tests) with
discovery on localhost only; the test's own node joins that domain through a separate context.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pytest
import rclpy
import yaml
from conftest import rclpy_context
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from rl_hil.bag import message_counts, read_messages, read_raw
from rl_hil.bag.writer import STAGING_DIR
from rl_hil_nodes.messages import (
    DIAGNOSTICS_TOPIC,
    JOINT_NAMES,
    JOINT_STATES_TOPIC,
    LOOP_QOS,
    POLICY_DETAIL_TOPIC,
    RECORD_QOS,
    VOLTAGE_COMMAND_TOPIC,
    policy_detail,
    stamp_from_seconds,
    voltage_command,
)
from rl_hil_nodes.recorder import counts_path

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config" / "recorder.yaml"
DISCOVERY_TIMEOUT_S = 30.0
EXIT_TIMEOUT_S = 20.0


def _env(domain_id: int) -> dict:
    return dict(
        os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain_id), PYTHONUNBUFFERED="1"
    )


@contextmanager
def recorder_process(domain_id: int, log_path: Path, *ros_args: str):
    with open(log_path, "w") as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "rl_hil_nodes.recorder", "--ros-args", "--params-file", str(CONFIG), *ros_args],
            env=_env(domain_id),
            cwd=REPO,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    try:
        yield process
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=EXIT_TIMEOUT_S)


@contextmanager
def loop_node(domain_id: int):
    """A node in the recorder's domain publishing the loop's topics with the loop's QoS."""
    with rclpy_context(domain_id) as context:
        node = rclpy.create_node("loop_stand_in", context=context)
        try:
            yield node
        finally:
            node.destroy_node()


def _wait_for_recorder(publishers, process, log_path: Path) -> None:
    deadline = time.monotonic() + DISCOVERY_TIMEOUT_S
    while any(p.get_subscription_count() == 0 for p in publishers):
        assert process.poll() is None, f"recorder exited early:\n{log_path.read_text()}"
        assert (
            time.monotonic() < deadline
        ), f"recorder not discovered in {DISCOVERY_TIMEOUT_S} s:\n{log_path.read_text()}"
        time.sleep(0.05)
    # Both ends of a match are discovered separately; give the recorder's side time to see ours.
    time.sleep(0.5)


def _joint_state(index: int) -> JointState:
    message = JointState()
    message.header.stamp = stamp_from_seconds(0.001 * (index + 1))
    message.header.frame_id = str(index)
    message.name = list(JOINT_NAMES)
    message.position = [0.001 * index, 3.1 - 0.0001 * index]
    message.velocity = [0.5, -0.25 * index]
    message.effort = [0.01 * (index % 7), 0.0]
    return message


def _diagnostics(index: int) -> DiagnosticArray:
    message = DiagnosticArray()
    message.header.stamp = stamp_from_seconds(0.001 * (index + 1))
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name="plant_node", message="active", hardware_id="sim")
    status.values = [KeyValue(key="samples_published", value=str(index))]
    message.status = [status]
    return message


def _paced(count: int, rate_hz: float):
    """Indices 0..count-1 yielded on a ``rate_hz`` schedule (catching up after a late wake-up)."""
    period_s = 1.0 / rate_hz
    start = time.monotonic()
    for index in range(count):
        delay = start + index * period_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        yield index


def test_recorder_holds_every_message_of_a_1khz_loop_and_exits_0_on_sigterm(tmp_path):
    count = 2000  # 2 s at 1 kHz
    bag = tmp_path / "loop"
    log_path = tmp_path / "recorder.log"
    with recorder_process(165, log_path, "-p", f"bag_path:={bag}", "-p", "max_split_duration_s:=0.5") as process:
        with loop_node(165) as node:
            states = node.create_publisher(JointState, JOINT_STATES_TOPIC, LOOP_QOS)
            commands = node.create_publisher(JointState, VOLTAGE_COMMAND_TOPIC, LOOP_QOS)
            details = node.create_publisher(Float64MultiArray, POLICY_DETAIL_TOPIC, RECORD_QOS)
            diagnostics = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, RECORD_QOS)
            _wait_for_recorder([states, commands, details, diagnostics], process, log_path)
            sent = {"states": [], "commands": [], "details": [], "diagnostics": []}
            for index in _paced(count, 1000.0):
                state = _joint_state(index)
                command = voltage_command(state.header.stamp, 0.004 * index - 4.0)
                detail = policy_detail(0.001 * (index + 1), 0.1, 0.004 * index - 4.0, 0.004 * index - 4.0, 0)
                states.publish(state)
                commands.publish(command)
                details.publish(detail)
                sent["states"].append(state)
                sent["commands"].append(command)
                sent["details"].append(detail)
                if index % 100 == 0:
                    diagnostics.publish(_diagnostics(index))
                    sent["diagnostics"].append(_diagnostics(index))
            time.sleep(0.3)
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=EXIT_TIMEOUT_S) == 0, log_path.read_text()

    counts = message_counts(bag)
    assert counts["/joint_states"] == count, log_path.read_text()
    assert counts["/voltage_command"] == count
    assert counts["/policy/detail"] == count

    def received(topic, msg_type):
        return [(m.timestamp_ns, deserialize_message(m.message, msg_type)) for m in read_raw(bag, [topic])]

    decoded = [m.message for m in read_messages(bag, [JOINT_STATES_TOPIC])]  # rosbags' own decoder
    assert [m.header.frame_id for m in decoded] == [str(i) for i in range(count)]
    assert [list(m.position) for m in decoded] == [list(m.position) for m in sent["states"]]
    states_read = received(JOINT_STATES_TOPIC, JointState)
    assert [m for _, m in states_read] == sent["states"]  # every sample, in order, equal content
    assert [t for t, _ in states_read] == sorted(t for t, _ in states_read)
    assert [m for _, m in received(VOLTAGE_COMMAND_TOPIC, JointState)] == sent["commands"]
    assert [m for _, m in received(POLICY_DETAIL_TOPIC, Float64MultiArray)] == sent["details"]
    ours = [m for _, m in received(DIAGNOSTICS_TOPIC, DiagnosticArray) if m.status[0].name != "recorder"]
    assert ours == sent["diagnostics"]

    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert len(info["relative_file_paths"]) >= 4  # 2 s of messages in 0.5 s splits, one bag
    recorder_counts = json.loads(counts_path(bag).read_text())
    assert recorder_counts["closed"] is True
    for topic, numbers in recorder_counts["topics"].items():
        assert numbers["received"] == numbers["written"] == counts[topic]
        assert numbers["write_errors"] == 0
        assert sum(numbers["dropped"].values()) == 0  # the default bounds hold the loop whole


def test_sigkill_loses_at_most_the_last_second_once_the_bag_is_recovered(tmp_path):
    bag = tmp_path / "killed"
    log_path = tmp_path / "recorder.log"
    metadata = bag / "metadata.yaml"
    # No recorder status messages: the splits are then cut by the samples alone.
    ros_args = ("-p", f"bag_path:={bag}", "-p", "max_split_duration_s:=2.0", "-p", "diagnostics_period_s:=0.0")
    with recorder_process(166, log_path, *ros_args) as process:
        with loop_node(166) as node:
            states = node.create_publisher(JointState, JOINT_STATES_TOPIC, LOOP_QOS)
            _wait_for_recorder([states], process, log_path)
            sent, sent_at = [], []
            for index in _paced(5000, 1000.0):
                sent.append(_joint_state(index))
                states.publish(sent[-1])
                sent_at.append(time.monotonic())
                if index == 3500:  # 1.5 s into the second split (of 2 s)
                    killed_at = time.monotonic()
                    process.send_signal(signal.SIGKILL)
                    break
        assert process.wait(timeout=EXIT_TIMEOUT_S) == -signal.SIGKILL

    closed_before = yaml.safe_load(metadata.read_text())["rosbag2_bagfile_information"]["message_count"]
    assert list((bag / STAGING_DIR).iterdir())  # the open split, to recover
    result = subprocess.run(
        [sys.executable, "-m", "rl_hil.cli", "recover", str(bag)], capture_output=True, text=True, cwd=REPO
    )
    assert result.returncode == 0, result.stderr
    assert not (bag / STAGING_DIR).exists()
    info = yaml.safe_load(metadata.read_text())["rosbag2_bagfile_information"]
    read = [deserialize_message(m.message, JointState) for m in read_raw(bag, [JOINT_STATES_TOPIC])]
    assert read == sent[: len(read)]  # every sample up to the last flush, in order
    older_than_a_second = sum(1 for t in sent_at if t < killed_at - 1.0)
    assert len(read) >= older_than_a_second > closed_before
    assert len(read) == info["message_count"] == message_counts(bag)["/joint_states"]
    assert not counts_path(bag).exists()


def test_a_flood_of_oversized_messages_is_dropped_and_counted(tmp_path):
    bag = tmp_path / "flood"
    log_path = tmp_path / "recorder.log"
    # Reliable: every message arrives, so every one is counted.
    topics = (
        "topics:=['joint_states:sensor_msgs/msg/JointState:reliable:100', "
        "'diagnostics:diagnostic_msgs/msg/DiagnosticArray:reliable:100']"
    )
    with recorder_process(168, log_path, "-p", f"bag_path:={bag}", "-p", topics) as process:
        with loop_node(168) as node:
            states = node.create_publisher(JointState, JOINT_STATES_TOPIC, RECORD_QOS)
            _wait_for_recorder([states], process, log_path)
            normal = []
            for index in _paced(90, 100.0):
                if index % 3 == 2:  # 30 at 33 Hz: position with 10^5 elements, 0.8 MB each
                    big = _joint_state(index)
                    big.position = [0.0] * 100_000
                    states.publish(big)
                else:
                    normal.append(_joint_state(index))
                    states.publish(normal[-1])
            time.sleep(0.5)
        process.send_signal(signal.SIGTERM)
        assert process.wait(timeout=EXIT_TIMEOUT_S) == 0, log_path.read_text()

    counts = json.loads(counts_path(bag).read_text())["topics"]["/joint_states"]
    assert counts["received"] == 90
    assert counts["written"] == 60 and counts["dropped"] == {
        "bag_size": 0,
        "message_size": 30,
        "rate": 0,
        "bandwidth": 0,
    }
    assert [deserialize_message(m.message, JointState) for m in read_raw(bag, [JOINT_STATES_TOPIC])] == normal
    assert sum(p.stat().st_size for p in bag.iterdir()) < 100_000
    assert "message_size" in log_path.read_text()
    statuses = [
        s
        for m in read_raw(bag, [DIAGNOSTICS_TOPIC])
        for s in deserialize_message(m.message, DiagnosticArray).status
        if s.name == "recorder"
    ]
    final = statuses[-1]
    assert final.level == DiagnosticStatus.WARN and "30 messages dropped" in final.message
    assert {kv.key: kv.value for kv in final.values}["/joint_states dropped message_size"] == "30"


@pytest.mark.parametrize(
    ("ros_args", "named"),
    [
        (["-p", "max_split_size_mb:=-5.0"], "max_split_size_mb"),
        (["-p", "queue_depth:=0"], "queue_depth"),
        (["-p", "topics:=[joint_states:sensor_msgs/msg/NoSuchType]"], "topics"),
        (["-p", "topics:=[joint_states:sensor_msgs/msg/JointState:sometimes]"], "topics"),
        (["-p", "max_split_duration_s:=fast"], "max_split_duration_s"),
        (["-p", "flush_interval_s:=5.0"], "flush_interval_s"),
        (["-p", "max_topic_rate_hz:=-1.0"], "max_topic_rate_hz"),
    ],
)
def test_bad_parameters_stop_the_recorder_with_a_message_naming_them(tmp_path, ros_args, named):
    bag = tmp_path / "never"
    log_path = tmp_path / "recorder.log"
    with recorder_process(167, log_path, "-p", f"bag_path:={bag}", *ros_args) as process:
        code = process.wait(timeout=EXIT_TIMEOUT_S)
    assert code != 0
    assert named in log_path.read_text()
    assert not bag.exists()


def test_an_existing_bag_is_never_overwritten(tmp_path):
    bag = tmp_path / "taken"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("keep me")
    log_path = tmp_path / "recorder.log"
    with recorder_process(167, log_path, "-p", f"bag_path:={bag}") as process:
        assert process.wait(timeout=EXIT_TIMEOUT_S) == 2
    assert "exists already" in log_path.read_text()
    assert (bag / "metadata.yaml").read_text() == "keep me"

"""rl_hil.bag: rosbag2 MCAP bags written in splits from serialized CDR and read back, split by
size and by duration into one bag (a writer killed with SIGKILL: tests/test_bag_crash.py)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import rclpy
import yaml
from conftest import rclpy_context
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from rl_hil.bag import (
    METADATA_VERSION,
    BagError,
    SplitBagWriter,
    TopicSpec,
    TopicSpecError,
    message_counts,
    parse_topic_spec,
    read_messages,
    read_raw,
)
from rl_hil.bag.writer import MCAP_MESSAGE_RECORD_OVERHEAD_BYTES, STAGING_DIR
from rl_hil.hal.sample import DeviceSample, StatusFlags
from rl_hil_nodes.messages import joint_state_from_sample, policy_detail, stamp_from_seconds, voltage_command

LOOP_TOPICS = {
    "joint_states": "sensor_msgs/msg/JointState",
    "voltage_command": "sensor_msgs/msg/JointState",
    "policy/detail": "std_msgs/msg/Float64MultiArray",
    "diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}
TYPES = {
    "/joint_states": JointState,
    "/voltage_command": JointState,
    "/policy/detail": Float64MultiArray,
    "/diagnostics": DiagnosticArray,
}


def _sample(index: int) -> DeviceSample:
    return DeviceSample(
        device_time_s=0.001 * (index + 1),
        sequence=index,
        arm_angle_rad=0.01 * index,
        pendulum_angle_rad=3.14 - 0.001 * index,
        arm_velocity_rad_s=-0.5 * index,
        pendulum_velocity_rad_s=0.25,
        motor_current_a=0.1,
        host_time_s=0.0,
        arm_counts=index,
        pendulum_counts=-index,
        velocity_valid=True,
        age_s=0.0,
        flags=StatusFlags(amplifier_on=True),
        last_command_counter=index % 256,
    )


def _diagnostics(index: int) -> DiagnosticArray:
    message = DiagnosticArray()
    message.header.stamp = stamp_from_seconds(0.001 * (index + 1))
    status = DiagnosticStatus(level=DiagnosticStatus.WARN, name="plant_node", message="ok", hardware_id="sim")
    status.values = [KeyValue(key="samples", value=str(index)), KeyValue(key="cutoff", value="")]
    message.status = [status, DiagnosticStatus(name="policy_node", message="latched: arm_limit")]
    return message


def _loop_messages(count: int) -> list[tuple[str, int, object]]:
    """A slice of the loop as the recorder sees it: (topic, bag time ns, rclpy message)."""
    messages = []
    for index in range(count):
        sample = _sample(index)
        state = joint_state_from_sample(sample)
        t_ns = 1_000_000_000 + 1_000_000 * index
        messages.append(("/joint_states", t_ns, state))
        messages.append(("/voltage_command", t_ns + 200_000, voltage_command(state.header.stamp, 0.5 - 0.01 * index)))
        messages.append(
            ("/policy/detail", t_ns + 300_000, policy_detail(sample.device_time_s, 0.1 * index, 1.2, 1.0, index % 3))
        )
        if index % 10 == 0:
            messages.append(("/diagnostics", t_ns + 400_000, _diagnostics(index)))
    return messages


def _write(path: Path, messages, **limits) -> SplitBagWriter:
    with SplitBagWriter(path, LOOP_TOPICS, **limits) as writer:
        for topic, t_ns, message in messages:
            writer.write(topic, t_ns, serialize_message(message))
    return writer


def _metadata(path: Path) -> dict:
    return yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def test_round_trip_through_rclpy_and_rosbags(tmp_path):
    messages = _loop_messages(50)
    bag = tmp_path / "run"
    writer = _write(bag, messages)
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "run_0.mcap"]

    raw = list(read_raw(bag))
    assert [(m.topic, m.timestamp_ns) for m in raw] == [(topic, t_ns) for topic, t_ns, _ in messages]
    for (topic, _, original), read in zip(messages, raw):
        assert deserialize_message(read.message, TYPES[topic]) == original

    decoded = list(read_messages(bag, topics=["joint_states", "/diagnostics"]))
    originals = [m for m in messages if m[0] in ("/joint_states", "/diagnostics")]
    assert len(decoded) == len(originals)
    for (topic, t_ns, original), read in zip(originals, decoded):
        assert (read.topic, read.timestamp_ns) == (topic, t_ns)
        if topic == "/joint_states":
            assert list(read.message.name) == list(original.name)
            assert list(read.message.position) == list(original.position)
            assert read.message.header.frame_id == original.header.frame_id
            assert (read.message.header.stamp.sec, read.message.header.stamp.nanosec) == (
                original.header.stamp.sec,
                original.header.stamp.nanosec,
            )
        else:
            assert [s.name for s in read.message.status] == [s.name for s in original.status]
            assert read.message.status[0].values[0].value == original.status[0].values[0].value

    expected = {topic: sum(1 for m in messages if m[0] == topic) for topic in TYPES}
    assert message_counts(bag) == expected == message_counts(bag, from_metadata=True) == dict(writer.counts)


def test_metadata_is_rosbag2_jazzy_with_the_rclpy_type_hashes(tmp_path):
    bag = tmp_path / "run"
    _write(bag, _loop_messages(5))
    info = _metadata(bag)
    assert info["version"] == METADATA_VERSION == 9
    assert info["storage_identifier"] == "mcap" and info["ros_distro"] == "jazzy"
    assert info["relative_file_paths"] == ["run_0.mcap"]
    assert info["message_count"] == sum(f["message_count"] for f in info["files"]) == 5 * 3 + 1
    assert isinstance(info["custom_data"], dict)  # yaml-cpp cannot read a null map

    # The hash rosbag2 and Foxglove check is the one rclpy announces for the type.
    with rclpy_context(164) as context:
        node = rclpy.create_node("hash_probe", context=context)
        for topic, msg_type in TYPES.items():
            node.create_publisher(msg_type, topic, 1)
        announced = {topic: str(node.get_publishers_info_by_topic(topic)[0].topic_type_hash) for topic in TYPES}
        node.destroy_node()
    recorded = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"]
        for t in info["topics_with_message_count"]
    }
    assert recorded == announced
    qos = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
        for t in info["topics_with_message_count"]
    }
    assert qos["/joint_states"][0]["reliability"] == "reliable"  # a plain {name: type} mapping


def test_split_by_size_gives_several_files_in_one_bag(tmp_path):
    messages = _loop_messages(400)
    bag = tmp_path / "sized"
    limit = 20_000
    writer = _write(bag, messages, max_split_size_bytes=limit)
    info = _metadata(bag)
    assert len(info["files"]) >= 5
    assert (
        info["relative_file_paths"]
        == [f["path"] for f in info["files"]]
        == [f"sized_{i}.mcap" for i in range(len(info["files"]))]
    )
    assert sorted(p.name for p in bag.glob("*.mcap")) == sorted(info["relative_file_paths"])
    assert not (bag / STAGING_DIR).exists()
    for split in writer.closed_splits:
        payload = sum(
            len(serialize_message(m)) + MCAP_MESSAGE_RECORD_OVERHEAD_BYTES
            for topic, t_ns, m in messages
            if split.start_ns <= t_ns <= split.end_ns
        )
        assert payload <= limit
    assert [(m.topic, m.timestamp_ns) for m in read_raw(bag)] == [(t, ns) for t, ns, _ in messages]
    assert sum(message_counts(bag).values()) == len(messages) == info["message_count"]


def test_split_by_duration_gives_several_files_in_one_bag(tmp_path):
    messages = _loop_messages(1000)  # 1 s of bag time
    bag = tmp_path / "timed"
    _write(bag, messages, max_split_duration_s=0.25)
    info = _metadata(bag)
    assert len(info["files"]) == 4
    for entry in info["files"]:
        assert entry["duration"]["nanoseconds"] < 250_000_000
    starts = [f["starting_time"]["nanoseconds_since_epoch"] for f in info["files"]]
    assert starts == sorted(starts)
    assert info["duration"]["nanoseconds"] == messages[-1][1] - messages[0][1]
    read = list(read_raw(bag))
    assert len(read) == len(messages)
    for (topic, _, original), got in zip(messages, read):
        assert deserialize_message(got.message, TYPES[topic]) == original


def test_a_bag_opens_before_any_split_closed_and_after_an_empty_run(tmp_path):
    writer = SplitBagWriter(tmp_path / "open", LOOP_TOPICS, max_split_duration_s=10.0)
    writer.open()
    writer.write("joint_states", 5, serialize_message(JointState()))
    assert message_counts(tmp_path / "open") == dict.fromkeys(TYPES, 0)  # as after a crash right now
    writer.close()
    assert message_counts(tmp_path / "open")["/joint_states"] == 1

    with SplitBagWriter(tmp_path / "empty", LOOP_TOPICS):
        pass
    assert message_counts(tmp_path / "empty") == dict.fromkeys(TYPES, 0)
    assert _metadata(tmp_path / "empty")["relative_file_paths"] == ["empty_0.mcap"]


def test_explicit_split_and_offered_qos(tmp_path):
    specs = [
        parse_topic_spec("joint_states:sensor_msgs/msg/JointState:best_effort:1"),
        TopicSpec("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
    ]
    bag = tmp_path / "manual"
    with SplitBagWriter(bag, specs) as writer:
        writer.write("/joint_states", 1, serialize_message(JointState()))
        writer.split()
        writer.split()  # nothing open: no empty file
        writer.write("diagnostics", 2, serialize_message(DiagnosticArray()))
    info = _metadata(bag)
    assert info["relative_file_paths"] == ["manual_0.mcap", "manual_1.mcap"]
    qos = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"][0]
        for t in info["topics_with_message_count"]
    }
    assert (qos["/joint_states"]["reliability"], qos["/joint_states"]["depth"]) == ("best_effort", 1)
    assert qos["/diagnostics"]["reliability"] == "reliable"


@pytest.mark.parametrize(
    ("topics", "limits", "match"),
    [
        ({"joint_states": "sensor_msgs/msg/NoSuchType"}, {}, "not in the ROS 2 Jazzy type store"),
        ({"joint_states": "JointState"}, {}, "package/msg/Type"),
        ({"2bad": "sensor_msgs/msg/JointState"}, {}, "invalid topic name"),
        ({}, {}, "at least one topic"),
        (LOOP_TOPICS, {"max_split_duration_s": 0.0}, "max_split_duration_s"),
        (LOOP_TOPICS, {"max_split_duration_s": float("nan")}, "max_split_duration_s"),
        (LOOP_TOPICS, {"max_split_size_bytes": 1.5}, "max_split_size_bytes"),
    ],
)
def test_bad_configuration_is_rejected_with_a_clear_message(tmp_path, topics, limits, match):
    with pytest.raises((BagError, TopicSpecError), match=match):
        SplitBagWriter(tmp_path / "bad", topics, **limits)
    assert not (tmp_path / "bad").exists()


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("joint_states", "must read"),
        ("joint_states:sensor_msgs/msg/JointState:sometimes", "reliability"),
        ("joint_states:sensor_msgs/msg/JointState:reliable:zero", "depth must be an integer"),
        ("joint_states:sensor_msgs/msg/JointState:reliable:0", "depth must be an integer >= 1"),
        ("a//b:sensor_msgs/msg/JointState", "invalid topic name"),
    ],
)
def test_bad_topic_specifications(text, match):
    with pytest.raises(TopicSpecError, match=match):
        parse_topic_spec(text)


def test_misuse_of_the_writer_is_an_error_that_loses_nothing(tmp_path):
    bag = tmp_path / "used"
    writer = SplitBagWriter(bag, LOOP_TOPICS)
    with pytest.raises(BagError, match="not open"):
        writer.write("joint_states", 0, b"")
    writer.open()
    data = serialize_message(JointState())
    writer.write("joint_states", 0, data)
    with pytest.raises(BagError, match="not one of this bag's topics"):
        writer.write("/cmd_vel", 1, data)
    with pytest.raises(BagError, match="timestamp_ns"):
        writer.write("joint_states", -1, data)
    writer.close()
    writer.close()
    assert message_counts(bag)["/joint_states"] == 1
    with pytest.raises(BagError, match="exists already"):
        SplitBagWriter(bag, LOOP_TOPICS).open()
    assert os.listdir(bag).count("metadata.yaml") == 1

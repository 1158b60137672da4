"""rl_hil.data.loop_bag: a bag written without ROS holds the messages the ROS nodes build (same CDR
bytes as rclpy's, same topics and QoS as the recorder), splits like the recorder's, and reads back
into the loop's arrays, refusing damaged bags with the file named.

Also the helpers the dataset and replay tests share (imported from here): a lockstep run into a
bag, and a copy of a bag with messages edited, dropped or added."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from rl_hil.bag import BagError, parse_topic_spec, read_messages, read_raw
from rl_hil.bag.reader import deserialize
from rl_hil.data.loop_bag import LoopBagError, LoopBagWriter, read_loop_bag, stamp_ns_from_seconds
from rl_hil.data.loop_topics import LOOP_TOPIC_SPECS
from rl_hil.hal.sample import DeviceSample, StatusFlags
from rl_hil_nodes.messages import (
    joint_state_from_sample,
    policy_detail,
    stamp_from_seconds,
    stamp_nanoseconds,
    voltage_command,
)

REPO = Path(__file__).resolve().parents[1]
POLICY = REPO / "models" / "ddpg_qube" / "policy.npz"
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


# -- helpers shared with test_dataset.py and test_replay.py ------------------------------------------


def lockstep_bag(path: Path, *, episodes: int = 1, episode_s: float = 1.5, seed: int = 0, **config: Any) -> list:
    """A lockstep run (rl_hil.loop.lockstep: sim device, PolicyRuntime, SafetyMonitor) recorded into ``path``."""
    from rl_hil.loop.lockstep import LockstepConfig, run_episodes

    return run_episodes(LockstepConfig(policy_file=str(POLICY), **config), episodes, episode_s, seed, path)


Edit = Callable[[str, int, Any], Iterable[tuple[str, int, Any]]]


def rewrite_bag(source: Path, target: Path, edit: Edit | None = None, **writer_options: Any) -> Path:
    """Copy ``source`` to a new bag ``target``, each message through ``edit(topic, bag_ns, message)``,
    which returns the (topic, bag_ns, message) to write instead: none drops it, two add one.
    ``writer_options`` go to the LoopBagWriter (split limits)."""
    edit = edit or (lambda topic, bag_ns, message: [(topic, bag_ns, message)])
    with LoopBagWriter(target, fsync=False, **writer_options) as writer:
        for topic, bag_ns, message in read_messages(source):
            for new_topic, new_bag_ns, new_message in edit(topic, bag_ns, message):
                writer.write_message(new_topic, new_message, new_bag_ns)
    return target


_HEADER_KEYS = {"format", "format_version", "kind", "layers", "observation_dim", "output_dim", "arrays", "created_utc"}


def policy_copy(target: Path, *, output_scale: float = 1.0, **metadata: Any) -> Path:
    """The shipped swing-up export re-exported to ``target`` (rl_hil.agents.export) with its last
    layer scaled by ``output_scale`` (another policy) and ``metadata`` keys replaced."""
    from rl_hil.agents.export import export_policy

    with np.load(POLICY, allow_pickle=False) as npz:
        arrays = {name: npz[name] for name in npz.files}
    header = json.loads(str(arrays["header"][()]))
    fc = [index for index, layer in enumerate(header["layers"]) if "fc" in layer]
    weights = [(arrays[f"layer_{i}_weight"], arrays[f"layer_{i}_bias"]) for i in fc]
    weights[-1] = (weights[-1][0] * output_scale, weights[-1][1] * output_scale)
    return export_policy(
        target,
        kind=header["kind"],
        layers=header["layers"],
        weights=weights,
        action_scale=arrays["action_scale"],
        action_bias=arrays["action_bias"],
        metadata={**{k: v for k, v in header.items() if k not in _HEADER_KEYS}, **metadata},
    )


def message_stamp_ns(topic: str, message: Any) -> int:
    """The sample stamp a loop message refers to [ns] (−1 for diagnostics)."""
    if topic == "/policy/detail":
        return round(float(message.data[0]) * 1e9)
    if topic in ("/joint_states", "/voltage_command"):
        return int(message.header.stamp.sec) * 1_000_000_000 + int(message.header.stamp.nanosec)
    return -1


# -- the messages ---------------------------------------------------------------------------------


def _sample(index: int = 1234, time_s: float = 12.3456789, **changes: Any) -> DeviceSample:
    values = dict(
        sequence=index,
        device_time_s=time_s,
        host_time_s=1.0,
        arm_counts=-87,
        pendulum_counts=1024,
        arm_angle_rad=-0.2669,
        pendulum_angle_rad=math.pi - 0.01,
        arm_velocity_rad_s=-1.5,
        pendulum_velocity_rad_s=2.5e-3,
        velocity_valid=True,
        motor_current_a=0.31,
        age_s=0.0,
        flags=StatusFlags(amplifier_on=True),
        last_command_counter=7,
    )
    values.update(changes)
    return DeviceSample(**values)


def _as_plain(value: Any) -> Any:
    """A decoded rosbags message as nested dicts/lists (arrays to lists), for equality."""
    if dataclasses.is_dataclass(value):
        return {f.name: _as_plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [_as_plain(item) for item in value]
    return value


def test_messages_equal_what_the_ros_nodes_serialize(tmp_path: Path) -> None:
    sample = _sample()
    stamp_ns = stamp_nanoseconds(stamp_from_seconds(sample.device_time_s))
    status = DiagnosticStatus(
        level=DiagnosticStatus.WARN,
        name="lockstep/policy_node",
        message="latched: arm_limit",
        hardware_id="",
        values=[KeyValue(key="samples", value="12"), KeyValue(key="latched_reason", value="arm_limit")],
    )
    diagnostics = DiagnosticArray(status=[status])
    diagnostics.header.stamp = stamp_from_seconds(5.0)
    expected = {
        "/joint_states": joint_state_from_sample(sample),
        "/voltage_command": voltage_command(stamp_from_seconds(sample.device_time_s), -3.25),
        "/policy/detail": policy_detail(stamp_ns * 1e-9, 0.5123, 6.1476, 6.1476, 0),
        "/diagnostics": diagnostics,
    }
    with LoopBagWriter(tmp_path / "bag", fsync=False) as writer:
        writer.write_sample(sample, 10)
        writer.write_command(stamp_ns, -3.25, 11)
        writer.write_detail(stamp_ns, 0.5123, 6.1476, 6.1476, 0, 12)
        writer.write_diagnostics(
            "lockstep/policy_node",
            1,
            "latched: arm_limit",
            {"samples": 12, "latched_reason": "arm_limit"},
            5_000_000_000,
        )
    assert dict(writer.counts) == {topic: 1 for topic in expected}
    written = {message.topic: message for message in read_raw(tmp_path / "bag")}
    assert set(written) == set(expected)
    for topic, ros_message in expected.items():
        ros_bytes = serialize_message(ros_message)
        ours = written[topic].message
        msgtype = "sensor_msgs/msg/JointState" if topic != "/policy/detail" else "std_msgs/msg/Float64MultiArray"
        msgtype = "diagnostic_msgs/msg/DiagnosticArray" if topic == "/diagnostics" else msgtype
        # Field by field: the bytes may differ in CDR's alignment padding, whose content is
        # unspecified (rclpy leaves whatever was in its buffer there, and trailing bytes after some).
        assert _as_plain(deserialize(TYPESTORE, ours, msgtype)) == _as_plain(deserialize(TYPESTORE, ros_bytes, msgtype))
        assert len(ours) <= len(ros_bytes), topic
    assert [message.timestamp_ns for message in read_raw(tmp_path / "bag")] == [10, 11, 12, 5_000_000_000]


def test_topics_and_qos_are_the_recorders(tmp_path: Path) -> None:
    from rl_hil_nodes.recorder import DEFAULT_TOPICS

    with LoopBagWriter(tmp_path / "bag", fsync=False):
        pass
    ours = sorted((parse_topic_spec(text) for text in LOOP_TOPIC_SPECS), key=lambda spec: spec.name)
    recorders = sorted((parse_topic_spec(text) for text in DEFAULT_TOPICS), key=lambda spec: spec.name)
    assert recorders == ours, "the recorder records other topics or QoS"
    with Reader(tmp_path / "bag") as reader:
        offered = {
            c.topic: (c.msgtype, c.ext.offered_qos_profiles[0].reliability.name, c.ext.offered_qos_profiles[0].depth)
            for c in reader.connections
        }
    assert offered == {spec.name: (spec.msgtype, spec.reliability.upper(), spec.depth) for spec in ours}


def test_stamps_round_like_the_nodes() -> None:
    for seconds in (0.0, 0.1 + 0.2, 12.3456789, 1.0e-9, 0.0049999999, 1_700_000_000.123456789, 86_399.999_999_999_5):
        assert stamp_ns_from_seconds(seconds) == stamp_nanoseconds(stamp_from_seconds(seconds)), seconds
    for bad in (-1e-9, math.nan, math.inf, "1.0", True):
        with pytest.raises(ValueError, match="stamp"):
            stamp_ns_from_seconds(bad)


def test_splits_by_duration_and_reads_back_in_order(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    with LoopBagWriter(bag, max_split_duration_s=0.5, fsync=False) as writer:
        for k in range(150):
            sample = _sample(k, 0.01 * (k + 1), arm_angle_rad=0.001 * k)
            bag_ns = 1_000_000 + 10_000_000 * k
            stamp = stamp_ns_from_seconds(sample.device_time_s)
            writer.write_sample(sample, bag_ns)
            writer.write_command(stamp, 0.1 * k, bag_ns + 1)
            writer.write_detail(stamp, 0.01 * k, 0.12 * k, 0.1 * k, 0, bag_ns + 2)
    log = read_loop_bag(bag)
    assert len(log.storage_files) == 3
    assert log.samples == 150 and len(log.command_v) == 150 and len(log.detail_raw_action) == 150
    assert log.sample_sequence.tolist() == list(range(150))
    np.testing.assert_array_equal(log.sample_states[:, 0], 0.001 * np.arange(150))
    np.testing.assert_array_equal(log.detail_sample_stamps_ns(), log.sample_stamp_ns)
    assert log.sample_problem == [""] * 150


def test_writer_refuses_bad_input(tmp_path: Path) -> None:
    with LoopBagWriter(tmp_path / "bag", fsync=False) as writer:
        with pytest.raises(ValueError, match="bag_time_ns"):
            writer.write_command(1, 0.0, 1.5)
        with pytest.raises(ValueError, match="stamp_ns"):
            writer.write_detail(-1, 0.0, 0.0, 0.0, 0, 1)
        with pytest.raises(ValueError, match="not one of the loop's topics"):
            writer.write_message("cmd_vel", object(), 1)
        with pytest.raises(ValueError, match="max_split_size_mb"):
            LoopBagWriter(tmp_path / "other", max_split_size_mb=-1.0)
    with pytest.raises(BagError, match="never overwritten"):
        LoopBagWriter(tmp_path / "bag")
    assert not (tmp_path / "other").exists()


def test_reader_marks_malformed_samples_and_counts_bad_commands(tmp_path: Path) -> None:
    types = TYPESTORE.types
    header = types["std_msgs/msg/Header"]
    stamp = types["builtin_interfaces/msg/Time"]

    def joint_state(names: list[str], positions: list[float], frame_id: str = "3") -> Any:
        return types["sensor_msgs/msg/JointState"](
            header=header(stamp=stamp(sec=0, nanosec=30_000_000), frame_id=frame_id),
            name=names,
            position=np.array(positions),
            velocity=np.array([0.0, 0.0]),
            effort=np.zeros(0),
        )

    with LoopBagWriter(tmp_path / "bag", fsync=False) as writer:
        writer.write_sample(_sample(1, 0.01), 1)
        writer.write_sample(_sample(2, 0.02, pendulum_velocity_rad_s=math.nan), 2)
        writer.write_message("joint_states", joint_state(["pendulum_joint", "arm_joint"], [3.0, 0.5]), 3)
        writer.write_message("joint_states", joint_state(["arm_joint", "pendulum_joint"], [0.5]), 4)
        writer.write_message("joint_states", joint_state(["arm_joint", "pendulum_joint"], [0.5, 3.0], "x"), 5)
        writer.write_message("joint_states", joint_state(["arm", "pendulum"], [0.5, 3.0]), 6)
        writer.write_message(
            "voltage_command",
            types["sensor_msgs/msg/JointState"](
                header=header(stamp=stamp(sec=0, nanosec=10_000_000), frame_id=""),
                name=[],
                position=np.zeros(0),
                velocity=np.zeros(0),
                effort=np.zeros(0),
            ),
            7,
        )
    log = read_loop_bag(tmp_path / "bag")
    assert log.sample_problem == [
        "",
        "non_finite_state",
        "",
        "malformed_lengths",
        "malformed_sequence",
        "malformed_names",
    ]
    assert log.sample_states[2].tolist() == [0.5, 3.0, 0.0, 0.0], "joints are found by name, in any order"
    assert log.malformed["/voltage_command"] == 1 and len(log.command_v) == 0


def _recorded_bag(tmp_path: Path) -> Path:
    bag = tmp_path / "bag"
    with LoopBagWriter(bag, fsync=False) as writer:
        for k in range(20):
            writer.write_sample(_sample(k, 0.01 * (k + 1)), k + 1)
    return bag


def test_reader_names_the_damaged_file(tmp_path: Path) -> None:
    bag = _recorded_bag(tmp_path)
    (split,) = sorted(bag.glob("*.mcap"))
    data = split.read_bytes()
    split.write_bytes(data[: len(data) // 2])
    with pytest.raises(LoopBagError, match=rf"{split.name} is truncated"):
        read_loop_bag(bag)
    split.write_bytes(b"not an mcap file at all, only some text of the right length" * 4)
    with pytest.raises(LoopBagError, match=rf"{split.name} is not an MCAP file"):
        read_loop_bag(bag)
    split.unlink()
    with pytest.raises(LoopBagError, match="does not exist"):
        read_loop_bag(bag)
    with pytest.raises(LoopBagError, match="not a rosbag2 bag"):
        read_loop_bag(tmp_path)
    with pytest.raises(LoopBagError, match="does not exist"):
        read_loop_bag(tmp_path / "nowhere")


def test_reader_refuses_foreign_joint_names(tmp_path: Path) -> None:
    bag = _recorded_bag(tmp_path)
    with pytest.raises(LoopBagError, match=r"joint_states name the joints .*'arm_joint', 'pendulum_joint'"):
        read_loop_bag(bag, joint_names=("arm", "pendulum"))


def test_lockstep_bag_reads_back(tmp_path: Path) -> None:
    results = lockstep_bag(tmp_path / "bag", episode_s=0.5)
    log = read_loop_bag(tmp_path / "bag")
    assert log.samples == results[0].steps == len(log.command_v) == len(log.detail_raw_action)
    assert np.all(np.diff(log.sample_sequence) == 1)
    np.testing.assert_array_equal(log.command_stamp_ns, log.sample_stamp_ns)
    np.testing.assert_array_equal(log.detail_sample_stamps_ns(), log.sample_stamp_ns)

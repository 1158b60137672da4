"""Bags of the closed loop without ROS: written in exactly the recorder's layout, and read back.

:class:`LoopBagWriter` writes the loop's four topics (:data:`rl_hil.data.loop_topics.LOOP_TOPIC_SPECS`,
same names, types and offered QoS as ``rl-hil-recorder``) through :class:`rl_hil.bag.SplitBagWriter`,
serializing with the ``rosbags`` ROS 2 Jazzy type store. The messages carry the same field values
as the ones the ROS nodes build (``rl_hil_nodes.messages``), so a lockstep run (in-process, no ROS)
gives a bag the dataset builder and the replay read like a recorded one:

| topic             | written by                  | content (as ``rl_hil_nodes.messages``)                         |
| ----------------- | --------------------------- | -------------------------------------------------------------- |
| ``joint_states``  | :meth:`~LoopBagWriter.write_sample`  | stamp = device time, ``frame_id`` = sequence, position [θ, α] rad, velocity [θ̇, α̇] rad/s, effort [current A, 0] |
| ``voltage_command`` | :meth:`~LoopBagWriter.write_command` | stamp = the answered sample's, name [arm_joint], effort [V]  |
| ``policy/detail`` | :meth:`~LoopBagWriter.write_detail`  | [sample stamp s, raw action, requested V, command V, cutoff code] |
| ``diagnostics``   | :meth:`~LoopBagWriter.write_diagnostics` | one status with key/values (values as text)               |

Bag time (``bag_time_ns``, integer ns) is the recorder's receive time in a ROS run; a lockstep run
passes the time at which the message would have been received (it is what the replay uses as
arrival time). Stamps are integer nanoseconds of device time.

:func:`read_loop_bag` reads any such bag (ours or the recorder's, split or not) into arrays per
topic in bag order, and refuses with :class:`LoopBagError` naming the problem: a path that is no
bag, a storage file that is cut short or not MCAP at all, a missing topic or one of another type,
joint names that are not the loop's. Single messages that do not decode or do not have the loop's
layout are not errors: they are counted in :attr:`LoopLog.malformed` (per topic) or, for samples,
marked in :attr:`LoopLog.sample_problem`.
"""

from __future__ import annotations

import math
import operator
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from types import MappingProxyType
from typing import Any

import numpy as np
import yaml
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from rl_hil.bag import BagError, SplitBagWriter, absolute_topic, parse_topic_spec, recover_if_needed
from rl_hil.bag.reader import deserialize
from rl_hil.data.loop_topics import (
    ARM_JOINT,
    DIAGNOSTICS_TOPIC,
    JOINT_NAMES,
    JOINT_STATES_TOPIC,
    LOOP_TOPIC_SPECS,
    POLICY_DETAIL_FIELDS,
    POLICY_DETAIL_TOPIC,
    VOLTAGE_COMMAND_TOPIC,
    stamp_ns_from_seconds,
)
from rl_hil.hal.sample import DeviceSample

MCAP_MAGIC = b"\x89MCAP0\r\n"
"""First and last 8 bytes of every complete MCAP file (MCAP specification, "Magic")."""
REQUIRED_TOPICS = (JOINT_STATES_TOPIC, VOLTAGE_COMMAND_TOPIC, POLICY_DETAIL_TOPIC)
"""Topics a bag must hold for transitions (diagnostics are optional)."""
_SPECS = {spec.name: spec for spec in (parse_topic_spec(text) for text in LOOP_TOPIC_SPECS)}
_NS_PER_S = 1_000_000_000


class LoopBagError(ValueError):
    """A bag cannot be read as a loop bag; the message names the bag (and file) and the problem."""


def _nanoseconds(name: str, value: Any) -> int:
    try:
        ns = operator.index(value)  # int and numpy integers; floats are refused, not rounded silently
    except TypeError:
        raise ValueError(f"{name} must be an integer number of nanoseconds, got {value!r}") from None
    if ns < 0:
        raise ValueError(f"{name} must be >= 0 ns, got {ns}")
    return ns


class LoopBagWriter:
    """A bag of the loop's topics in the recorder's layout (see the module docstring).

    Args:
        path: bag directory to create; must not exist (a bag is never overwritten).
        max_split_duration_s: close a split after this much bag time [s]; 0 = no limit (the
            recorder's parameter of the same name and default).
        max_split_size_mb: close a split before it passes this many MB (10^6 B) of messages; 0 = no limit.
        fsync: fsync each closed split and ``metadata.yaml`` (as the recorder does by default).

    The bag is created when the writer is; use it as a context manager or call :meth:`close`
    (leaving the context with an exception still closes the open split).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        max_split_duration_s: float = 60.0,
        max_split_size_mb: float = 0.0,
        fsync: bool = True,
    ) -> None:
        for name, value in (("max_split_duration_s", max_split_duration_s), ("max_split_size_mb", max_split_size_mb)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite number >= 0 (0 = no limit), got {value!r}")
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        types = self._typestore.types
        self._time = types["builtin_interfaces/msg/Time"]
        self._header = types["std_msgs/msg/Header"]
        self._joint_state = types["sensor_msgs/msg/JointState"]
        self._array = types["std_msgs/msg/Float64MultiArray"]
        self._layout = types["std_msgs/msg/MultiArrayLayout"]
        self._dimension = types["std_msgs/msg/MultiArrayDimension"]
        self._diagnostic_array = types["diagnostic_msgs/msg/DiagnosticArray"]
        self._status = types["diagnostic_msgs/msg/DiagnosticStatus"]
        self._key_value = types["diagnostic_msgs/msg/KeyValue"]
        self._writer = SplitBagWriter(
            path,
            tuple(_SPECS.values()),
            max_split_duration_s=max_split_duration_s or None,
            max_split_size_bytes=max(1, round(max_split_size_mb * 1e6)) if max_split_size_mb else None,
            fsync=fsync,
            custom_data={"loop_bag_writer": "rl_hil.data.loop_bag.LoopBagWriter"},
        )
        self._writer.open()
        self.path = self._writer.path

    # -- messages ------------------------------------------------------------------------------

    def _stamp(self, stamp_ns: int) -> Any:
        return self._time(sec=stamp_ns // _NS_PER_S, nanosec=stamp_ns % _NS_PER_S)

    def write_message(self, topic: str, message: Any, bag_time_ns: int) -> None:
        """Serialize any message of one of the loop's topics (a ``rosbags`` Jazzy dataclass of the
        topic's type) and write it at ``bag_time_ns``; for messages the other methods do not build
        (a malformed sample in a test, say)."""
        name = absolute_topic(topic)
        spec = _SPECS.get(name)
        if spec is None:
            raise ValueError(f"topic {topic!r} is not one of the loop's topics {sorted(_SPECS)}")
        data = self._typestore.serialize_cdr(message, spec.msgtype)
        self._writer.write(name, _nanoseconds("bag_time_ns", bag_time_ns), bytes(data))

    def write_sample(self, sample: DeviceSample, bag_time_ns: int) -> None:
        """``joint_states`` of one HAL sample, as ``rl_hil_nodes.messages.joint_state_from_sample``."""
        msg = self._joint_state(
            header=self._header(
                stamp=self._stamp(stamp_ns_from_seconds(sample.device_time_s)), frame_id=str(sample.sequence)
            ),
            name=list(JOINT_NAMES),
            position=np.array([sample.arm_angle_rad, sample.pendulum_angle_rad], dtype=np.float64),
            velocity=np.array([sample.arm_velocity_rad_s, sample.pendulum_velocity_rad_s], dtype=np.float64),
            effort=np.array([sample.motor_current_a, 0.0], dtype=np.float64),
        )
        self.write_message(JOINT_STATES_TOPIC, msg, bag_time_ns)

    def write_command(self, stamp_ns: int, volts: float, bag_time_ns: int) -> None:
        """``voltage_command`` answering the sample stamped ``stamp_ns`` [ns]: ``effort = [volts]`` [V]."""
        msg = self._joint_state(
            header=self._header(stamp=self._stamp(_nanoseconds("stamp_ns", stamp_ns)), frame_id=""),
            name=[ARM_JOINT],
            position=np.zeros(0, dtype=np.float64),
            velocity=np.zeros(0, dtype=np.float64),
            effort=np.array([float(volts)], dtype=np.float64),
        )
        self.write_message(VOLTAGE_COMMAND_TOPIC, msg, bag_time_ns)

    def write_detail(
        self,
        stamp_ns: int,
        raw_action: float,
        requested_v: float,
        command_v: float,
        cutoff_code: int,
        bag_time_ns: int,
    ) -> None:
        """``policy/detail`` for the sample stamped ``stamp_ns``, as ``rl_hil_nodes.messages.policy_detail``
        (``sample_stamp_s = stamp_ns * 1e-9``, the policy node's conversion)."""
        stamp_ns = _nanoseconds("stamp_ns", stamp_ns)
        count = len(POLICY_DETAIL_FIELDS)
        msg = self._array(
            layout=self._layout(
                dim=[self._dimension(label=",".join(POLICY_DETAIL_FIELDS), size=count, stride=count)], data_offset=0
            ),
            data=np.array(
                [stamp_ns * 1e-9, float(raw_action), float(requested_v), float(command_v), float(cutoff_code)],
                dtype=np.float64,
            ),
        )
        self.write_message(POLICY_DETAIL_TOPIC, msg, bag_time_ns)

    def write_diagnostics(
        self, name: str, level: int, message: str, values: Mapping[str, object], bag_time_ns: int
    ) -> None:
        """``diagnostics`` with one status (``level`` 0 OK, 1 WARN, 2 ERROR, 3 STALE; values as text),
        stamped with ``bag_time_ns`` (a node stamps its own clock's now)."""
        level = operator.index(level)
        if not 0 <= level <= 255:
            raise ValueError(f"diagnostic level must be a byte (0 OK, 1 WARN, 2 ERROR, 3 STALE), got {level}")
        bag_time_ns = _nanoseconds("bag_time_ns", bag_time_ns)
        status = self._status(
            level=level,
            name=str(name),
            message=str(message),
            hardware_id="",
            values=[self._key_value(key=str(key), value=str(value)) for key, value in values.items()],
        )
        msg = self._diagnostic_array(header=self._header(stamp=self._stamp(bag_time_ns), frame_id=""), status=[status])
        self.write_message(DIAGNOSTICS_TOPIC, msg, bag_time_ns)

    # -- bag -----------------------------------------------------------------------------------

    @property
    def counts(self) -> Mapping[str, int]:
        """Messages written per fully qualified topic (``/joint_states``, ...)."""
        return self._writer.counts

    def close(self) -> None:
        """Close the open split and write the final ``metadata.yaml``; closing twice is a no-op."""
        self._writer.close()

    def __enter__(self) -> LoopBagWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


# -- reading ---------------------------------------------------------------------------------------


@dataclass
class LoopLog:
    """One loop bag as arrays, each topic in bag order (the order the recorder took the messages).

    Samples (``joint_states``): ``sample_bag_ns`` bag time [ns], ``sample_stamp_ns`` device-time
    stamp [ns], ``sample_sequence`` (−1 if ``frame_id`` is not an integer), ``sample_states``
    (M, 4) [θ, α, θ̇, α̇] rad, rad/s (NaN where malformed), ``sample_problem`` ("" for a usable
    sample, else ``malformed_names`` / ``malformed_lengths`` / ``malformed_sequence`` /
    ``undecodable`` / ``non_finite_state``).

    Commands (``voltage_command``): ``command_bag_ns``, ``command_stamp_ns``, ``command_v`` [V].
    Details (``policy/detail``): ``detail_bag_ns``, ``detail_stamp_s`` (as sent, float s),
    ``detail_raw_action``, ``detail_requested_v``, ``detail_command_v`` [V], ``detail_cutoff_code``.
    Commands and details that do not have the loop's layout are left out and counted in
    ``malformed`` per topic.
    """

    path: Path
    storage_files: tuple[str, ...]
    sample_bag_ns: np.ndarray
    sample_stamp_ns: np.ndarray
    sample_sequence: np.ndarray
    sample_states: np.ndarray
    sample_problem: list[str]
    command_bag_ns: np.ndarray
    command_stamp_ns: np.ndarray
    command_v: np.ndarray
    detail_bag_ns: np.ndarray
    detail_stamp_s: np.ndarray
    detail_raw_action: np.ndarray
    detail_requested_v: np.ndarray
    detail_command_v: np.ndarray
    detail_cutoff_code: np.ndarray
    malformed: Mapping[str, int] = field(default_factory=dict)

    @property
    def samples(self) -> int:
        return len(self.sample_stamp_ns)

    def detail_sample_stamps_ns(self) -> np.ndarray:
        """For each detail, the stamp [ns] of the sample it answers (one of ``sample_stamp_ns``), or −1.

        A detail carries its sample's stamp as float seconds (``stamp_ns * 1e-9``), exact to half an
        ulp of that float; it answers the sample whose stamp is nearest, if within that (+1 ns).
        """
        stamps = np.unique(self.sample_stamp_ns)
        out = np.full(len(self.detail_stamp_s), -1, dtype=np.int64)
        if len(stamps) == 0 or len(out) == 0:
            return out
        seconds = self.detail_stamp_s
        nearest = np.round(seconds * 1e9)
        tolerance = np.ceil(np.spacing(np.abs(seconds)) * 1e9) + 1.0
        right = np.clip(np.searchsorted(stamps, nearest), 0, len(stamps) - 1)
        left = np.clip(right - 1, 0, len(stamps) - 1)
        for candidate in (left, right):
            hit = (out < 0) & (np.abs(stamps[candidate] - nearest) <= tolerance)
            out[hit] = stamps[candidate][hit]
        return out


def _check_storage(bag: Path, files: list[Path]) -> None:
    """Name the file when an MCAP split is not a complete MCAP file (rosbags' own errors do not)."""
    for path in files:
        if path.suffix != ".mcap":
            continue  # sqlite3 storage: rosbags checks it
        if not path.is_file():
            raise LoopBagError(f"bag {bag}: storage file {path.name} listed in metadata.yaml does not exist")
        size = path.stat().st_size
        with open(path, "rb") as stream:
            head = stream.read(len(MCAP_MAGIC))
            stream.seek(max(0, size - len(MCAP_MAGIC)))
            tail = stream.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            raise LoopBagError(f"bag {bag}: storage file {path.name} is not an MCAP file (no MCAP magic at its start)")
        if size < 2 * len(MCAP_MAGIC) or tail != MCAP_MAGIC:
            raise LoopBagError(
                f"bag {bag}: storage file {path.name} is truncated ({size} bytes, no MCAP magic at its end): "
                "it was not closed, or was cut short when copied"
            )


def _open_reader(bag: Path) -> tuple[Reader, list[Path]]:
    """The opened rosbags reader of ``bag`` and its storage files, each checked first."""
    if not bag.exists():
        raise LoopBagError(f"bag {bag} does not exist")
    metadata_path = bag / "metadata.yaml"
    if not bag.is_dir() or not metadata_path.is_file():
        raise LoopBagError(f"{bag} is not a rosbag2 bag (a directory with metadata.yaml)")
    try:
        recover_if_needed(bag)  # a recorder that died left its open split: make it a listed split
    except BagError as error:
        raise LoopBagError(f"bag {bag}: its recorder died and it cannot be recovered: {error}") from None
    try:
        information = yaml.safe_load(metadata_path.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        files = [bag / PurePath(name).name for name in information["relative_file_paths"]]
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError) as error:
        raise LoopBagError(
            f"bag {bag}: metadata.yaml is not rosbag2 metadata ({type(error).__name__}: {error})"
        ) from None
    # Before rosbags opens the files: its errors for a damaged file do not say which file it was.
    _check_storage(bag, files)
    reader = Reader(bag)
    try:
        reader.open()
    except Exception as error:  # noqa: BLE001 - rosbags raises several kinds for one thing: unreadable
        raise LoopBagError(
            f"bag {bag} ({', '.join(path.name for path in files)}) cannot be opened: {type(error).__name__}: {error}"
        ) from None
    return reader, files


def _joint_indices(names: list[str], joint_names: tuple[str, str]) -> tuple[int, int] | None:
    if list(names) == list(joint_names):
        return 0, 1
    try:  # any order, like the policy node
        return names.index(joint_names[0]), names.index(joint_names[1])
    except ValueError:
        return None


def read_loop_bag(path: str | os.PathLike, *, joint_names: tuple[str, str] = JOINT_NAMES) -> LoopLog:
    """Read one loop bag (split or not) into a :class:`LoopLog`; :class:`LoopBagError` if it is not one.

    ``joint_names`` are the arm's and the pendulum's names; a bag whose samples all name other
    joints is refused (its names are in the message).
    """
    bag = Path(path)
    reader, files = _open_reader(bag)
    rows = _LoopRows(joint_names)
    try:
        wanted = _loop_connections(bag, reader)
        typestore = get_typestore(Stores.ROS2_JAZZY)
        try:
            for connection, bag_ns, data in reader.messages(connections=wanted):
                try:
                    msg = deserialize(typestore, data, connection.msgtype)
                except Exception:  # noqa: BLE001 - one bad message is counted, not fatal
                    msg = None
                rows.add(connection.topic, bag_ns, msg)
        except Exception as error:  # noqa: BLE001 - rosbags/MCAP errors of a damaged file
            raise LoopBagError(
                f"bag {bag}: storage {', '.join(p.name for p in files)} cannot be read "
                f"({type(error).__name__}: {error})"
            ) from None
    finally:
        reader.close()
    if rows.samples and all(problem == "malformed_names" for *_, problem in rows.samples):
        raise LoopBagError(
            f"bag {bag}: joint_states name the joints {sorted(rows.names_seen)}, the loop's are {list(joint_names)}"
        )
    return rows.log(bag, files)


def _loop_connections(bag: Path, reader: Reader) -> list[Any]:
    """The reader's connections of :data:`REQUIRED_TOPICS`; LoopBagError for one missing or of another type."""
    by_topic = {connection.topic: connection for connection in reader.connections}
    for topic in REQUIRED_TOPICS:
        name = absolute_topic(topic)
        if name not in by_topic:
            raise LoopBagError(f"bag {bag} has no topic {name} (it has {sorted(by_topic)})")
        expected = _SPECS[name].msgtype
        if by_topic[name].msgtype != expected:
            raise LoopBagError(f"bag {bag}: topic {name} is {by_topic[name].msgtype}, the loop's is {expected}")
    return [by_topic[absolute_topic(topic)] for topic in REQUIRED_TOPICS]


def _stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * _NS_PER_S + int(msg.header.stamp.nanosec)


class _LoopRows:
    """The rows of a loop bag's topics as they are read (decoded messages, None if undecodable)."""

    _NAN_STATE = (math.nan,) * 4

    def __init__(self, joint_names: tuple[str, str]) -> None:
        self.joint_names = joint_names
        self.samples: list[tuple[int, int, int, tuple[float, float, float, float], str]] = []
        self.names_seen: set[tuple[str, ...]] = set()
        self.commands: list[tuple[int, int, float]] = []
        self.details: list[tuple[int, float, float, float, float, int]] = []
        self.malformed = dict.fromkeys((absolute_topic(topic) for topic in REQUIRED_TOPICS), 0)

    def add(self, topic: str, bag_ns: int, msg: Any) -> None:
        if topic == absolute_topic(JOINT_STATES_TOPIC):
            self.samples.append(self._sample(bag_ns, msg))
        elif topic == absolute_topic(VOLTAGE_COMMAND_TOPIC):
            if msg is None or len(msg.effort) != 1:
                self.malformed[topic] += 1
                return
            self.commands.append((bag_ns, _stamp_ns(msg), float(msg.effort[0])))
        else:
            if msg is None or len(msg.data) != len(POLICY_DETAIL_FIELDS):
                self.malformed[topic] += 1
                return
            stamp_s, raw, requested, command, code = (float(x) for x in msg.data)
            if not (math.isfinite(stamp_s) and math.isfinite(code)):
                self.malformed[topic] += 1
                return
            self.details.append((bag_ns, stamp_s, raw, requested, command, int(round(code))))

    def _sample(self, bag_ns: int, msg: Any) -> tuple[int, int, int, tuple[float, float, float, float], str]:
        """(bag time, stamp, sequence, [θ, α, θ̇, α̇], problem) of a ``joint_states`` message."""
        if msg is None:
            return bag_ns, -1, -1, self._NAN_STATE, "undecodable"
        stamp = _stamp_ns(msg)
        names = list(msg.name)
        self.names_seen.add(tuple(names))
        try:
            sequence = int(msg.header.frame_id)
        except ValueError:
            sequence = -1
        indices = _joint_indices(names, self.joint_names)
        if indices is None:
            return bag_ns, stamp, sequence, self._NAN_STATE, "malformed_names"
        if len(msg.position) != len(names) or len(msg.velocity) != len(names):
            return bag_ns, stamp, sequence, self._NAN_STATE, "malformed_lengths"
        arm, pendulum = indices
        state = (
            float(msg.position[arm]),
            float(msg.position[pendulum]),
            float(msg.velocity[arm]),
            float(msg.velocity[pendulum]),
        )
        problem = ""
        if sequence < 0:
            problem = "malformed_sequence"
        elif not all(math.isfinite(x) for x in state):
            problem = "non_finite_state"
        return bag_ns, stamp, sequence, state, problem

    def log(self, bag: Path, files: list[Path]) -> LoopLog:
        sample_arrays = _columns(self.samples, 4)
        command_arrays = _columns(self.commands, 3)
        detail_arrays = _columns(self.details, 6)
        return LoopLog(
            path=bag,
            storage_files=tuple(p.name for p in files),
            sample_bag_ns=np.asarray(sample_arrays[0], dtype=np.int64),
            sample_stamp_ns=np.asarray(sample_arrays[1], dtype=np.int64),
            sample_sequence=np.asarray(sample_arrays[2], dtype=np.int64),
            sample_states=np.asarray(sample_arrays[3], dtype=np.float64).reshape(-1, 4),
            sample_problem=[problem for *_, problem in self.samples],
            command_bag_ns=np.asarray(command_arrays[0], dtype=np.int64),
            command_stamp_ns=np.asarray(command_arrays[1], dtype=np.int64),
            command_v=np.asarray(command_arrays[2], dtype=np.float64),
            detail_bag_ns=np.asarray(detail_arrays[0], dtype=np.int64),
            detail_stamp_s=np.asarray(detail_arrays[1], dtype=np.float64),
            detail_raw_action=np.asarray(detail_arrays[2], dtype=np.float64),
            detail_requested_v=np.asarray(detail_arrays[3], dtype=np.float64),
            detail_command_v=np.asarray(detail_arrays[4], dtype=np.float64),
            detail_cutoff_code=np.asarray(detail_arrays[5], dtype=np.int64),
            malformed=MappingProxyType(self.malformed),
        )


def _columns(rows: list[tuple], count: int) -> list[list]:
    """Columns of a list of rows (``count`` empty columns for no rows)."""
    if not rows:
        return [[] for _ in range(count)]
    return [list(column) for column in zip(*rows)]


__all__ = [
    "MCAP_MAGIC",
    "REQUIRED_TOPICS",
    "LoopBagError",
    "LoopBagWriter",
    "LoopLog",
    "read_loop_bag",
    "stamp_ns_from_seconds",
]

"""Read a rosbag2 bag back: every message with its topic and bag time, decoded with the ROS 2 Jazzy
type store of ``rosbags`` (no ROS install needed), or raw CDR bytes for ``rclpy`` to deserialize.

Works on any rosbag2 bag directory (``metadata.yaml`` + storage files) that ``rosbags`` opens,
split or not; messages come split file by split file, each file in timestamp order. A bag whose
writer died is recovered first (:func:`rl_hil.bag.recover.recover_if_needed`: the open split it
left becomes a listed split); a bag being recorded reads as its closed splits.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, NamedTuple

from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from .recover import recover_if_needed
from .topics import absolute_topic


def deserialize(typestore, data: bytes | memoryview, msgtype: str):
    """Decode one CDR message with ``typestore``, tolerating trailing bytes after the message.

    ``rosbags``' own ``deserialize_cdr`` rejects a buffer with more than 3 bytes after the message,
    but ``rclpy.serialization.serialize_message`` on Jazzy (rmw_fastrtps) can leave some (measured:
    76 bytes for a 68-byte JointState with empty velocity and effort; messages taken from DDS with
    ``raw=True`` were exact). ROS's own deserializers ignore them, and so does this.
    """
    if len(data) < 4 or bytes(data[:2]) not in {b"\x00\x00", b"\x00\x01"}:
        raise ValueError(f"{msgtype}: not a CDR message (bad encapsulation header)")
    msgdef = typestore.get_msgdef(msgtype)
    decode = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
    message, _ = decode(memoryview(data)[4:], 0, msgdef.cls, typestore)
    return message


class BagMessage(NamedTuple):
    """One message of a bag: fully qualified topic, bag time (int ns), and the message."""

    topic: str
    timestamp_ns: int
    message: Any


def _wanted(reader: Reader, topics: Iterable[str] | None) -> list:
    if topics is None:
        return list(reader.connections)
    names = {absolute_topic(name) for name in topics}
    missing = names - {connection.topic for connection in reader.connections}
    if missing:
        raise KeyError(f"topics {sorted(missing)} are not in the bag (it has {sorted(reader.topics)})")
    return [connection for connection in reader.connections if connection.topic in names]


def read_raw(path: str | os.PathLike, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Messages of ``topics`` (all when ``None``; ``joint_states`` or ``/joint_states``) as CDR bytes."""
    recover_if_needed(path)
    with Reader(Path(path)) as reader:
        connections = _wanted(reader, topics)
        if not connections:
            return
        for connection, timestamp_ns, data in reader.messages(connections=connections):
            yield BagMessage(connection.topic, timestamp_ns, bytes(data))


def read_messages(path: str | os.PathLike, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Messages of ``topics`` (all when ``None``) deserialized with the ROS 2 Jazzy type store.

    The messages are ``rosbags`` dataclasses with the ROS field names (``msg.header.stamp.sec``,
    ``msg.position`` as a numpy array, ...).
    """
    typestore = get_typestore(Stores.ROS2_JAZZY)
    recover_if_needed(path)
    with Reader(Path(path)) as reader:
        connections = _wanted(reader, topics)
        if not connections:
            return
        for connection, timestamp_ns, data in reader.messages(connections=connections):
            yield BagMessage(connection.topic, timestamp_ns, deserialize(typestore, data, connection.msgtype))


def message_counts(path: str | os.PathLike, *, from_metadata: bool = False) -> dict[str, int]:
    """Messages per fully qualified topic: counted by reading every storage file (the default), or
    as ``metadata.yaml`` claims (``from_metadata=True``, no read). Topics without messages count 0."""
    recover_if_needed(path)
    with Reader(Path(path)) as reader:
        counts = {connection.topic: 0 for connection in reader.connections}
        if from_metadata:
            for topic, info in reader.topics.items():
                counts[topic] = info.msgcount
            return counts
        if reader.connections:
            for connection, _, _ in reader.messages():
                counts[connection.topic] += 1
        return counts

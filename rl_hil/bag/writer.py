"""A rosbag2 bag (MCAP storage, ``metadata.yaml``) written in splits, its open split flushed to
disk at least every ``flush_interval_s``, so a crash loses at most that much.

Layout on disk, the one rosbag2 itself writes for a split recording::

    <bag>/metadata.yaml                   rosbag2 metadata version 9 (ROS 2 Jazzy), lists the closed splits
    <bag>/<bag>_0.mcap                    one complete, indexed MCAP file per closed split
    <bag>/<bag>_1.mcap
    <bag>/.open_split/<bag>_2/<bag>_2.mcap  the split being written (staging; never listed in metadata.yaml)
    <bag>/.open_split/writer.lock         flock-ed by the writing process while the bag is open

Each split is written by a ``rosbags`` :class:`~rosbags.rosbag2.Writer` into the staging folder.
When it closes (duration or size limit reached, or :meth:`SplitBagWriter.close`), its MCAP file,
complete with summary and index, is moved into the bag and ``metadata.yaml`` is rewritten
atomically (write a temporary file, fsync, rename). So at every instant the bag directory opens with
``ros2 bag``, Foxglove and ``rosbags`` and holds every message of every closed split.

rosbags keeps the open MCAP chunk in memory until it holds 1 MiB, which at the loop's rate is
minutes of messages. So a thread of the writer closes the chunk (an MCAP Chunk record, complete with
its messages, schemas and channels) and flushes it to the file once its oldest message has waited
``flush_interval_s`` (default 0.5 s; checked every quarter interval, so nothing waits more than
1.25 intervals), and fsyncs it when ``fsync``. A process killed with SIGKILL leaves the open split in
the staging folder: a valid MCAP stream up to its last flushed chunk, then possibly a truncated
record, no summary. :func:`rl_hil.bag.recover.recover` (``rl-hil recover``, and the readers on
their own) turns it into an indexed split listed in ``metadata.yaml``. The lock tells a bag whose
writer died (lock free) from one still being written (lock held); the kernel releases it with the
process, however the process ends.

Messages arrive already serialized (CDR, as an rclpy subscription with ``raw=True`` hands them
over); nothing is re-serialized. Every split carries every topic's connection with its message
definition and RIHS01 type hash from the ROS 2 Jazzy type store, so readers decode without the
message packages installed.

Timestamps are integer nanoseconds (the recorder uses the receive time). A split closes by
duration when a message's timestamp is ``max_split_duration_s`` or more after the split's first
message, and by size when the next message would take the split's payload past
``max_split_size_bytes`` (MCAP message records: payload + 31 bytes each; schemas, channels and
index are not counted). A single message larger than the limit gets a split of its own.
"""

from __future__ import annotations

import fcntl
import math
import os
import shutil
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from io import StringIO
from pathlib import Path
from types import MappingProxyType

from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.metadata import dump_qos_v9
from rosbags.typesys import Stores, get_typestore
from ruamel.yaml import YAML

from .topics import TopicSpec, topic_specs

METADATA_VERSION = 9
"""rosbag2 metadata version that ROS 2 Jazzy writes (QoS profiles as YAML maps with enum names)."""
ROS_DISTRO = "jazzy"
STAGING_DIR = ".open_split"
LOCK_FILE = "writer.lock"
"""In the staging folder; held with ``flock`` by the process writing the bag."""
DEFAULT_FLUSH_INTERVAL_S = 0.5
MCAP_MESSAGE_RECORD_OVERHEAD_BYTES = 31
"""opcode (1) + record length (8) + channel id (2) + sequence (4) + log time (8) + publish time (8)."""


class BagError(RuntimeError):
    """The bag cannot be written as asked (path taken, unknown topic, writer closed, bad limits)."""


class BagInUseError(BagError):
    """A live process holds the bag's writer lock: it is being recorded."""


@dataclass(frozen=True)
class SplitInfo:
    """One closed split: its file (relative to the bag), time span (ns) and message counts."""

    path: str
    start_ns: int
    end_ns: int
    topic_counts: Mapping[str, int]

    @property
    def message_count(self) -> int:
        return sum(self.topic_counts.values())


@dataclass
class _OpenSplit:
    stem: str
    writer: Writer
    connections: dict
    start_ns: int
    end_ns: int = 0
    payload_bytes: int = 0
    topic_counts: dict[str, int] = field(default_factory=dict)


def _offered_qos(spec: TopicSpec) -> Qos:
    reliability = QosReliability.BEST_EFFORT if spec.reliability == "best_effort" else QosReliability.RELIABLE
    infinite = QosTime(sec=0x7FFFFFFF, nsec=0xFFFFFFFF)  # what rmw reports for "no deadline / lifespan"
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=spec.depth,
        reliability=reliability,
        durability=QosDurability.VOLATILE,
        deadline=infinite,
        lifespan=infinite,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=infinite,
        avoid_ros_namespace_conventions=False,
    )


def _flush_chunk(writer: Writer, fsync: bool) -> None:
    """Close rosbags' in-memory MCAP chunk of ``writer`` (if it holds anything) and push it to disk.

    Uses ``McapWriter.close_chunk`` and its file object: rosbags has no public flush. A rosbags
    release that changes them fails here, loudly, rather than keeping chunks in memory.
    """
    storage = writer.storage
    try:
        if storage.chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()
        if fsync:
            os.fsync(storage.bio.fileno())
    except AttributeError as error:
        raise BagError(f"this rosbags release has no MCAP chunk flush as rl_hil.bag expects: {error}") from None


def _fsync_path(path: Path, directory: bool = False) -> None:
    fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if directory else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class SplitBagWriter:
    """Write pre-serialized CDR messages to a rosbag2 MCAP bag, in splits (see the module docstring).

    Args:
        path: the bag directory to create; must not exist yet (a bag is never overwritten). Its
            name also names the split files, ``<name>_<index>.mcap``.
        topics: ``{name: "package/msg/Type"}`` or a sequence of :class:`TopicSpec` / spec text.
            Names are stored fully qualified (``/joint_states``); ``write`` accepts either form.
        max_split_duration_s: close the open split once a message is this much bag time (s) after
            its first message; ``None`` = no duration limit.
        max_split_size_bytes: close the open split before a message would take its payload past
            this many bytes; ``None`` = no size limit.
        fsync: fsync each flushed chunk, each closed split and the metadata, so a power loss also
            keeps what was flushed.
        flush_interval_s: longest time (s, monotonic clock) a written message waits in memory
            before its chunk is flushed to the open split's file (at most 1.25 times this, see the
            module docstring); ``None`` = only when rosbags closes a 1 MiB chunk and at split close.
        custom_data: string key/values stored in ``metadata.yaml`` ``custom_data``.

    Use as a context manager, or call :meth:`open` and :meth:`close`. Leaving the context with an
    exception still closes the open split: a logger keeps what it has. ``write``, ``flush``,
    ``split`` and ``close`` may be called from any thread (one lock serializes them with the
    flushing thread).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        topics: Mapping[str, str] | Sequence[TopicSpec | str],
        *,
        max_split_duration_s: float | None = None,
        max_split_size_bytes: int | None = None,
        fsync: bool = True,
        flush_interval_s: float | None = DEFAULT_FLUSH_INTERVAL_S,
        custom_data: Mapping[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        self.name = self.path.name
        if not self.name:
            raise BagError(f"bag path {str(path)!r} has no directory name")
        self.topics = topic_specs(topics)
        if max_split_duration_s is not None and (
            isinstance(max_split_duration_s, bool)
            or not isinstance(max_split_duration_s, (int, float))
            or not math.isfinite(max_split_duration_s)
            or max_split_duration_s <= 0
        ):
            raise BagError(f"max_split_duration_s must be a finite number > 0 or None, got {max_split_duration_s!r}")
        if max_split_size_bytes is not None and (
            isinstance(max_split_size_bytes, bool)
            or not isinstance(max_split_size_bytes, int)
            or max_split_size_bytes <= 0
        ):
            raise BagError(f"max_split_size_bytes must be an integer > 0 or None, got {max_split_size_bytes!r}")
        if flush_interval_s is not None and (
            isinstance(flush_interval_s, bool)
            or not isinstance(flush_interval_s, (int, float))
            or not math.isfinite(flush_interval_s)
            or flush_interval_s <= 0
        ):
            raise BagError(f"flush_interval_s must be a finite number > 0 or None, got {flush_interval_s!r}")
        self.flush_interval_s = flush_interval_s
        self.max_split_duration_ns = None if max_split_duration_s is None else round(max_split_duration_s * 1e9)
        self.max_split_size_bytes = max_split_size_bytes
        self.fsync = fsync
        self.custom_data = {"writer": "rl_hil.bag.SplitBagWriter"}
        for key, value in (custom_data or {}).items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise BagError(f"custom_data must map strings to strings, got {key!r}: {value!r}")
            self.custom_data[key] = value

        typestore = get_typestore(Stores.ROS2_JAZZY)
        self._definitions: dict[str, tuple[str, str]] = {}
        for spec in self.topics:
            if spec.msgtype not in typestore.fielddefs:
                raise BagError(f"topic {spec.name}: message type {spec.msgtype} is not in the ROS 2 Jazzy type store")
            msgdef, _ = typestore.generate_msgdef(spec.msgtype, ros_version=2)
            self._definitions[spec.name] = (msgdef, typestore.hash_rihs01(spec.msgtype))
        self._by_name = {spec.name: spec for spec in self.topics}
        self._aliases = {
            **{spec.name: spec.name for spec in self.topics},
            **{spec.name[1:]: spec.name for spec in self.topics},
        }

        self._closed: list[SplitInfo] = []
        self._open_split: _OpenSplit | None = None
        self._counts = dict.fromkeys(self._by_name, 0)
        self._state = "new"  # new -> open -> closed
        self._mutex = threading.RLock()
        self._lock_fd: int | None = None
        self._pending_since: float | None = None  # monotonic time of the oldest unflushed message
        self._stop_flusher = threading.Event()
        self.flush_error: str | None = None
        """Why the periodic flush stopped (None while it runs): every later write raises with it."""
        self._flusher: threading.Thread | None = None

    # -- public API ------------------------------------------------------------------------------

    @property
    def counts(self) -> Mapping[str, int]:
        """Messages written per (fully qualified) topic, closed and open splits together."""
        return MappingProxyType(self._counts)

    @property
    def closed_splits(self) -> tuple[SplitInfo, ...]:
        """The splits on disk and listed in ``metadata.yaml``, oldest first."""
        return tuple(self._closed)

    @property
    def is_open(self) -> bool:
        return self._state == "open"

    def open(self) -> None:
        """Create the bag directory and an empty ``metadata.yaml`` (a bag with no splits yet)."""
        if self._state != "new":
            raise BagError(f"bag {self.path} was already opened")
        if self.path.exists():
            raise BagError(f"bag path {self.path} exists already; a bag is never overwritten")
        self.path.mkdir(parents=True)
        self._take_lock()
        self._state = "open"
        self._write_metadata()
        self._start_flusher()

    def _adopt(self, closed: Sequence[SplitInfo]) -> None:
        """Take over an existing bag whose writer is gone, with its ``closed`` splits (for
        :func:`rl_hil.bag.recover.recover`); raises :class:`BagError` if a live writer holds it."""
        if self._state != "new":
            raise BagError(f"bag {self.path} was already opened")
        self._take_lock()
        self._closed = list(closed)
        for split in closed:
            for name, count in split.topic_counts.items():
                self._counts[name] += count
        self._state = "open"
        self._start_flusher()

    def _take_lock(self) -> None:
        staging = self.path / STAGING_DIR
        staging.mkdir(exist_ok=True)
        fd = os.open(staging / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise BagInUseError(f"bag {self.path} is being written by a live process (it holds {LOCK_FILE})") from None
        self._lock_fd = fd

    def _release_lock(self) -> None:
        staging = self.path / STAGING_DIR
        if self._lock_fd is not None:
            (staging / LOCK_FILE).unlink(missing_ok=True)  # before the unlock: no one else holds it now
            os.close(self._lock_fd)
            self._lock_fd = None
        if staging.exists() and not any(staging.iterdir()):
            staging.rmdir()

    def _start_flusher(self) -> None:
        if self.flush_interval_s is None:
            return
        self._flusher = threading.Thread(target=self._flush_loop, name=f"flush {self.name}", daemon=True)
        self._flusher.start()

    def _flush_loop(self) -> None:
        while not self._stop_flusher.wait(self.flush_interval_s / 4):
            with self._mutex:
                if self._state == "open" and self._flush_due():
                    try:
                        self._flush()
                    except Exception as error:  # noqa: BLE001 - kept and raised by the next write
                        # A full disk, a failing fsync: the thread must not die silently, and the
                        # promise of at most one interval lost no longer holds, so the writer says so.
                        self.flush_error = f"{type(error).__name__}: {error}"
                        return

    def _flush_due(self) -> bool:
        return self._pending_since is not None and time.monotonic() - self._pending_since >= self.flush_interval_s

    def _flush(self) -> None:
        if self._open_split is not None and self._pending_since is not None:
            _flush_chunk(self._open_split.writer, self.fsync)
        self._pending_since = None

    def write(self, topic: str, timestamp_ns: int, data: bytes | bytearray | memoryview) -> None:
        """Append one CDR-serialized message of ``topic`` at bag time ``timestamp_ns`` (int ns >= 0)."""
        name = self._aliases.get(topic)
        if name is None:
            raise BagError(f"topic {topic!r} is not one of this bag's topics {sorted(self._by_name)}")
        if isinstance(timestamp_ns, bool) or not isinstance(timestamp_ns, int) or timestamp_ns < 0:
            raise BagError(f"timestamp_ns must be an integer >= 0, got {timestamp_ns!r}")
        record_bytes = len(data) + MCAP_MESSAGE_RECORD_OVERHEAD_BYTES
        with self._mutex:
            if self._state != "open":
                raise BagError(f"bag {self.path} is not open for writing")
            if self.flush_error is not None:
                raise BagError(f"bag {self.path}: the periodic flush failed ({self.flush_error}); nothing is flushed any more")
            split = self._open_split
            if split is not None and split.topic_counts and self._limit_reached(split, timestamp_ns, record_bytes):
                self._close_split()
                split = None
            if split is None:
                split = self._start_split(timestamp_ns)
            split.writer.write(split.connections[name], timestamp_ns, data)
            split.start_ns = min(split.start_ns, timestamp_ns)
            split.end_ns = max(split.end_ns, timestamp_ns)
            split.payload_bytes += record_bytes
            split.topic_counts[name] += 1
            self._counts[name] += 1
            if self._pending_since is None:
                self._pending_since = time.monotonic()
            elif self.flush_interval_s is not None and self._flush_due():
                self._flush()

    def flush(self) -> None:
        """Push every message written so far to the open split's file now (fsync-ed when ``fsync``)."""
        with self._mutex:
            if self._state != "open":
                raise BagError(f"bag {self.path} is not open for writing")
            self._flush()

    def split(self) -> None:
        """Close the open split now (if it holds messages); the next message starts a new one."""
        with self._mutex:
            if self._state != "open":
                raise BagError(f"bag {self.path} is not open for writing")
            if self._open_split is not None:
                self._close_split()

    def close(self) -> None:
        """Close the open split and write the final ``metadata.yaml``. Closing twice is a no-op.

        A bag that never received a message gets one empty split file, so it opens like any other.
        """
        with self._mutex:
            if self._state != "open":
                self._state = "closed"
                return
            self._stop_flusher.set()
            try:
                if self._open_split is None and not self._closed:
                    self._open_split = self._start_split(0)
                if self._open_split is not None:
                    self._close_split()
            finally:
                self._state = "closed"
                self._release_lock()
        if self._flusher is not None:
            self._flusher.join()

    def _abort(self) -> None:
        """Drop the open split unwritten and release the bag (recovery's way out on an error: a
        partial copy must never be listed, the crashed file it came from stays for the next try)."""
        with self._mutex:
            self._stop_flusher.set()
            split, self._open_split = self._open_split, None
            if split is not None:
                split.writer.abort()
                shutil.rmtree(split.writer.path, ignore_errors=True)
            self._state = "closed"
            self._release_lock()

    def __enter__(self) -> SplitBagWriter:
        self.open()
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    # -- splits ----------------------------------------------------------------------------------

    def _limit_reached(self, split: _OpenSplit, timestamp_ns: int, record_bytes: int) -> bool:
        if self.max_split_duration_ns is not None and timestamp_ns - split.start_ns >= self.max_split_duration_ns:
            return True
        return self.max_split_size_bytes is not None and split.payload_bytes + record_bytes > self.max_split_size_bytes

    def _start_split(self, timestamp_ns: int) -> _OpenSplit:
        stem = f"{self.name}_{len(self._closed)}"
        staging = self.path / STAGING_DIR / stem
        if staging.exists():  # left over from an attempt that failed while closing
            shutil.rmtree(staging)
        writer = Writer(staging, version=METADATA_VERSION, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        connections = {}
        for spec in self.topics:
            msgdef, rihs01 = self._definitions[spec.name]
            connections[spec.name] = writer.add_connection(
                spec.name, spec.msgtype, msgdef=msgdef, rihs01=rihs01, offered_qos_profiles=[_offered_qos(spec)]
            )
        self._open_split = _OpenSplit(
            stem,
            writer,
            connections,
            start_ns=timestamp_ns,
            end_ns=timestamp_ns,
            topic_counts=dict.fromkeys(self._by_name, 0),
        )
        return self._open_split

    def _close_split(self) -> None:
        split, self._open_split = self._open_split, None
        split.writer.close()
        staged = split.writer.path / f"{split.stem}.mcap"
        final = self.path / f"{split.stem}.mcap"
        if self.fsync:
            _fsync_path(staged)
        os.replace(staged, final)
        shutil.rmtree(split.writer.path)
        self._pending_since = None
        self._closed.append(SplitInfo(final.name, split.start_ns, split.end_ns, MappingProxyType(split.topic_counts)))
        self._write_metadata()

    # -- metadata.yaml ---------------------------------------------------------------------------

    def metadata(self) -> dict:
        """The ``metadata.yaml`` content for the closed splits (rosbag2 version 9, as Jazzy writes it)."""
        splits = self._closed
        start_ns = min((s.start_ns for s in splits), default=0)
        end_ns = max((s.end_ns for s in splits), default=0)
        topic_counts = {name: sum(s.topic_counts[name] for s in splits) for name in self._by_name}
        return {
            "rosbag2_bagfile_information": {
                "version": METADATA_VERSION,
                "storage_identifier": "mcap",
                "relative_file_paths": [s.path for s in splits],
                "duration": {"nanoseconds": end_ns - start_ns},
                "starting_time": {"nanoseconds_since_epoch": start_ns},
                "message_count": sum(topic_counts.values()),
                "topics_with_message_count": [
                    {
                        "topic_metadata": {
                            "name": spec.name,
                            "type": spec.msgtype,
                            "serialization_format": "cdr",
                            "offered_qos_profiles": dump_qos_v9([_offered_qos(spec)]),
                            "type_description_hash": self._definitions[spec.name][1],
                        },
                        "message_count": topic_counts[spec.name],
                    }
                    for spec in self.topics
                ],
                "compression_format": "",
                "compression_mode": "",
                "files": [
                    {
                        "path": s.path,
                        "starting_time": {"nanoseconds_since_epoch": s.start_ns},
                        "duration": {"nanoseconds": s.end_ns - s.start_ns},
                        "message_count": s.message_count,
                    }
                    for s in splits
                ],
                "custom_data": dict(self.custom_data),
                "ros_distro": ROS_DISTRO,
            }
        }

    def _write_metadata(self) -> None:
        information = self.metadata()
        yaml = YAML(typ="safe")
        yaml.default_flow_style = False
        text = StringIO()
        yaml.dump(information, text)
        target = self.path / "metadata.yaml"
        temporary = self.path / "metadata.yaml.tmp"
        with open(temporary, "w", encoding="utf-8") as stream:
            stream.write(text.getvalue())
            stream.flush()
            if self.fsync:
                os.fsync(stream.fileno())
        os.replace(temporary, target)
        if self.fsync:
            _fsync_path(self.path, directory=True)

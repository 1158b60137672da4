"""Recover a bag whose writer died (SIGKILL, OOM kill, power loss): ``rl-hil recover BAG``, the
counterpart of ``ros2 bag reindex`` for :class:`~rl_hil.bag.writer.SplitBagWriter` bags.

A dead writer leaves its open split in ``<bag>/.open_split/<stem>/<stem>.mcap``: an MCAP stream of
complete records up to its last flushed chunk (at most ``flush_interval_s`` old), maybe a truncated
record after it, and no summary, index or footer, so neither rosbags nor ``ros2 bag`` open it; and
``metadata.yaml`` lists only the closed splits. :func:`recover`:

1. takes the bag's writer lock (:class:`~rl_hil.bag.writer.BagInUseError` if a live process holds
   it: a bag being recorded is never touched);
2. cuts the staged file after its last complete record and ends it with an MCAP DataEnd record and
   footer (in place, so nothing that reached the disk is copied or lost; the bytes cut are a
   record the process did not finish writing), then moves it to ``.open_split/<stem>.crashed.mcap``;
3. reads its messages with rosbags (record by record, it has no index) and writes them, in file
   order, through a ``SplitBagWriter`` into a new, indexed split ``<bag>_<k>.mcap``, which
   ``metadata.yaml`` then lists with its per-topic counts;
4. deletes the crashed file.

Each step leaves the bag recoverable if recovery itself is killed: running it again finishes the
job, and a crashed file whose split is already listed is only deleted (its messages are never
written twice). A split moved into the bag but not yet listed (the writer died between the two) is
listed. :func:`recover_if_needed` is what the readers (:mod:`rl_hil.bag.reader`,
:func:`rl_hil.data.loop_bag.read_loop_bag`) call first, so a crashed bag reads like a closed one.
"""

from __future__ import annotations

import fcntl
import logging
import os
import re
import shutil
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path, PurePath

import yaml
from rosbags.rosbag2.storage_mcap import McapReader

from .topics import TopicSpec
from .writer import LOCK_FILE, STAGING_DIR, BagError, BagInUseError, SplitBagWriter, SplitInfo

MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD_HEAD_BYTES = 9  # opcode (1) + record length (8)
_OP_HEADER, _OP_FOOTER, _OP_DATA_END = 0x01, 0x02, 0x0F
# DataEnd (data section CRC 0 = not computed) and Footer (no summary: readers scan the records).
_END_RECORDS = bytes([_OP_DATA_END]) + (4).to_bytes(8, "little") + bytes(4)
_END_RECORDS += bytes([_OP_FOOTER]) + (20).to_bytes(8, "little") + bytes(20) + MCAP_MAGIC
CRASHED_SUFFIX = ".crashed.mcap"

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RecoveredSplit:
    """One split recovery wrote or listed: its file (relative to the bag), where it came from, how
    many messages it holds, and how many bytes of a truncated last record were cut."""

    path: str
    source: str
    messages: int
    discarded_bytes: int = 0


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover` did to a bag, and the bag's per-topic counts afterwards."""

    bag: Path
    splits: tuple[RecoveredSplit, ...]
    message_counts: Mapping[str, int] = field(default_factory=dict)

    @property
    def messages_recovered(self) -> int:
        return sum(split.messages for split in self.splits)

    def format(self) -> str:
        if not self.splits:
            lines = [f"{self.bag}: nothing to recover (no split was left open)"]
        else:
            lines = [f"{self.bag}: {self.messages_recovered} messages recovered"]
            for split in self.splits:
                cut = f", {split.discarded_bytes} bytes of a truncated record cut" if split.discarded_bytes else ""
                lines.append(f"  {split.path}: {split.messages} messages from {split.source}{cut}")
        lines.append("  now in the bag: " + ", ".join(f"{t} {n}" for t, n in self.message_counts.items()))
        return "\n".join(lines)


def writer_is_alive(path: str | os.PathLike) -> bool:
    """True while a live process holds the bag's writer lock (it is being recorded)."""
    lock = Path(path) / STAGING_DIR / LOCK_FILE
    try:
        fd = os.open(lock, os.O_RDONLY)
    except FileNotFoundError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)  # also drops our shared lock
    return False


def needs_recovery(path: str | os.PathLike) -> bool:
    """True when the bag has a staging folder (a split left open) and no live writer."""
    return (Path(path) / STAGING_DIR).is_dir() and not writer_is_alive(path)


def recover_if_needed(path: str | os.PathLike) -> RecoveryReport | None:
    """Recover the bag if its writer died (logging what was done); ``None`` if nothing was to do or
    a live writer holds it (then the readers see its closed splits, as during any recording)."""
    if not needs_recovery(path):
        return None
    try:
        report = recover(path)
    except BagInUseError:
        return None
    log.warning("recovered a bag whose writer died: %s", report.format())
    return report


def _complete_prefix(path: Path) -> tuple[int, int]:
    """``(end, discarded)``: the offset after the last complete record of the MCAP data section of
    ``path`` (0 when not even the header record is complete), and the bytes after it that are not a
    complete record (0 when the data section ended with a DataEnd record: what follows is summary)."""
    size = path.stat().st_size
    with open(path, "rb") as stream:
        magic = stream.read(len(MCAP_MAGIC))
        if magic != MCAP_MAGIC[: len(magic)]:
            raise BagError(f"{path} is not an MCAP file (no MCAP magic at its start)")
        position = len(MCAP_MAGIC)
        while position + _RECORD_HEAD_BYTES <= size:
            stream.seek(position)
            head = stream.read(_RECORD_HEAD_BYTES)
            opcode, length = head[0], int.from_bytes(head[1:], "little")
            if position == len(MCAP_MAGIC) and opcode != _OP_HEADER:
                raise BagError(f"{path} is not an MCAP file (its first record is not a header)")
            if opcode in (_OP_DATA_END, _OP_FOOTER):
                return position, 0
            if opcode == 0 or position + _RECORD_HEAD_BYTES + length > size:
                break  # zeros (a power loss without fsync) or a record the writer did not finish
            position += _RECORD_HEAD_BYTES + length
    if position == len(MCAP_MAGIC):
        return 0, size
    return position, size - position


def _end_in_place(path: Path) -> int | None:
    """Cut ``path`` after its last complete record and end it as a valid (unindexed) MCAP file;
    the bytes cut, or ``None`` when it holds no complete record (nothing to read from it)."""
    end, discarded = _complete_prefix(path)
    if end == 0:
        return None
    with open(path, "r+b") as stream:
        stream.truncate(end)
        stream.seek(end)
        stream.write(_END_RECORDS)
        stream.flush()
        os.fsync(stream.fileno())
    return discarded


def _split_info(path: Path) -> SplitInfo:
    """A closed split's time span and per-topic counts, from its own summary."""
    reader = McapReader(path)
    try:
        reader.open()
    except Exception as error:  # noqa: BLE001 - rosbags raises several kinds for one thing: unreadable
        raise BagError(f"split {path} cannot be read: {type(error).__name__}: {error}") from None
    try:
        counts: dict[str, int] = {}
        for connection in reader.connections:
            counts[connection.topic] = counts.get(connection.topic, 0) + connection.msgcount
        metadata = reader.metadata
        if metadata.message_count:
            start_ns, end_ns = metadata.start_time, metadata.end_time - 1
        else:
            start_ns = end_ns = 0
    finally:
        reader.close()
    return SplitInfo(path.name, start_ns, end_ns, counts)


def _topic_specs(information: Mapping) -> list[TopicSpec]:
    specs = []
    for entry in information.get("topics_with_message_count") or []:
        topic = entry["topic_metadata"]
        profiles = topic.get("offered_qos_profiles") or [{}]
        profile = profiles[0] if isinstance(profiles, list) and profiles else {}
        reliability = "best_effort" if profile.get("reliability") == "best_effort" else "reliable"
        specs.append(TopicSpec(topic["name"], topic["type"], reliability, int(profile.get("depth") or 10)))
    return specs


def _split_index(stem: str) -> int | None:
    """``k`` of a split named ``<bag>_<k>`` (whatever the bag was called when it was written)."""
    match = re.fullmatch(r".*_(\d+)", stem)
    return int(match.group(1)) if match else None


def recover(path: str | os.PathLike) -> RecoveryReport:
    """Rebuild a readable bag from one whose writer died (see the module docstring).

    Raises :class:`BagError` when ``path`` is not a rosbag2 bag of this writer, a listed split is
    unreadable, or a live writer holds the bag (:class:`BagInUseError`). On a closed bag it only
    checks the listed splits and reports nothing to recover.
    """
    bag = Path(path)
    metadata_path = bag / "metadata.yaml"
    if not metadata_path.is_file():
        raise BagError(f"{bag} is not a rosbag2 bag (a directory with metadata.yaml)")
    try:
        information = yaml.safe_load(metadata_path.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        listed = [PurePath(name).name for name in information.get("relative_file_paths") or []]
        specs = _topic_specs(information)
        custom_data = {str(k): str(v) for k, v in (information.get("custom_data") or {}).items()}
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError, ValueError) as error:
        raise BagError(f"bag {bag}: metadata.yaml is not rosbag2 metadata ({type(error).__name__}: {error})") from None
    if information.get("storage_identifier") != "mcap":
        raise BagError(
            f"bag {bag}: only MCAP bags can be recovered, this one is {information.get('storage_identifier')!r}"
        )

    staging = bag / STAGING_DIR
    writer = SplitBagWriter(bag, specs, flush_interval_s=None, custom_data=custom_data)
    closed = [_split_info(bag / name) for name in listed]
    recovered: list[RecoveredSplit] = []
    # The writer may have died between moving a closed split into the bag and listing it.
    unlisted = [path for path in bag.glob("*.mcap") if path.name not in listed]
    for path in sorted(unlisted, key=lambda path: (_split_index(path.stem) is None, _split_index(path.stem) or 0)):
        closed.append(_split_info(path))
        recovered.append(RecoveredSplit(path.name, path.name, closed[-1].message_count))
    listed_before = len(closed)
    writer._adopt(closed)  # the lock: raises BagInUseError while a live writer holds the bag
    try:
        for index, crashed in _crashed_files(bag):
            if index is not None and index < listed_before:  # (split k is the bag's (k+1)-th)
                crashed.unlink()  # its split is listed already: recovered before, or closed normally
                continue
            if crashed.parent != staging:  # still where the writer left it: end it and take it out
                moved = staging / (crashed.parent.name + CRASHED_SUFFIX)
                if moved.exists():
                    # An earlier recovery died while copying ``moved`` into a split of this name:
                    # a partial copy of a file that is still here whole. Drop it; ``moved`` comes next.
                    shutil.rmtree(crashed.parent)
                    continue
                discarded = _end_in_place(crashed)
                os.replace(crashed, moved)
                shutil.rmtree(crashed.parent)
                crashed = moved
            else:  # ended by an earlier recovery that stopped before listing its split
                discarded = _end_in_place(crashed)
            messages = _copy_messages(crashed, writer) if discarded is not None else 0
            if messages:
                writer.split()
                recovered.append(RecoveredSplit(writer.closed_splits[-1].path, crashed.name, messages, discarded or 0))
            crashed.unlink()
        for leftover in staging.iterdir():  # empty split folders of a writer that died while starting one
            if leftover.is_dir():
                shutil.rmtree(leftover)
        if recovered:
            writer._write_metadata()
    except BaseException:
        writer._abort()
        raise
    writer.close()
    return RecoveryReport(bag, tuple(recovered), dict(writer.counts))


def _crashed_files(bag: Path) -> list[tuple[int | None, Path]]:
    """The open splits a dead writer left (``(split index, file)``), oldest first."""
    staging = bag / STAGING_DIR
    found = []
    for entry in sorted(staging.iterdir()):
        if entry.is_dir() and (entry / f"{entry.name}.mcap").is_file():
            found.append((_split_index(entry.name), entry / f"{entry.name}.mcap"))
        elif entry.name.endswith(CRASHED_SUFFIX):
            found.append((_split_index(entry.name[: -len(CRASHED_SUFFIX)]), entry))
    return sorted(found, key=lambda item: (item[0] is None, item[0] or 0))


def _copy_messages(crashed: Path, writer: SplitBagWriter) -> int:
    """Write every message of an ended (unindexed) MCAP file through ``writer``, in file order."""
    reader = McapReader(crashed)
    try:
        reader.open()
        count = 0
        # messages_scan, not messages: it reads record by record, and keeps the file's order even
        # where the system clock stepped back (messages() refuses that in an unindexed file).
        for connection, timestamp_ns, data in reader.messages_scan(reader.connections):
            writer.write(connection.topic, timestamp_ns, data)
            count += 1
    except BagError:
        raise
    except Exception as error:  # noqa: BLE001 - rosbags raises several kinds for one thing: unreadable
        raise BagError(f"{crashed} cannot be read after ending it: {type(error).__name__}: {error}") from None
    finally:
        if reader.bio is not None:
            reader.close()
    return count

"""A bag whose writer died: SIGKILL of a writing process at random moments loses at most the last
second (flush_interval_s), ``rl_hil.bag.recover`` (``rl-hil recover``) and the readers make the
bag whole (indexed splits rosbags opens, metadata.yaml counting what is there), recovery never
touches a bag being written, and survives being stopped itself. No ROS: messages are serialized
with rosbags' type store."""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from test_bag import _sample  # a device sample as the plant publishes it

from rl_hil.bag import BagInUseError, SplitBagWriter, message_counts, read_messages, recover, writer_is_alive
from rl_hil.bag.recover import CRASHED_SUFFIX
from rl_hil.bag.writer import LOCK_FILE, STAGING_DIR
from rl_hil.data.loop_bag import LoopBagWriter, read_loop_bag

REPO = Path(__file__).resolve().parents[1]
STORE = get_typestore(Stores.ROS2_JAZZY)
TOPICS = {"joint_states": "sensor_msgs/msg/JointState", "policy/detail": "std_msgs/msg/Float64MultiArray"}
LOSS_BOUND_S = 1.0


def _state(index: int) -> bytes:
    types = STORE.types
    message = types["sensor_msgs/msg/JointState"](
        header=types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=str(index)
        ),
        name=["arm_joint", "pendulum_joint"],
        position=np.array([0.001 * index, 3.0]),
        velocity=np.array([0.5, -0.25]),
        effort=np.array([0.1, 0.0]),
    )
    return STORE.serialize_cdr(message, "sensor_msgs/msg/JointState")


def _detail(index: int) -> bytes:
    types = STORE.types
    message = types["std_msgs/msg/Float64MultiArray"](
        layout=types["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0), data=np.array([float(index), 1.0])
    )
    return STORE.serialize_cdr(message, "std_msgs/msg/Float64MultiArray")


# The writer as a recorder uses it: a message every 0.5 ms (2 kHz, two topics), bag time = the
# system clock, 1 s splits so kills land in any split; each write is logged to a file once it
# returned (the log, in the page cache, outlives the process like the bag does).
WRITER = textwrap.dedent(
    """
    import os, sys, time
    sys.path.insert(0, {tests!r})
    from test_bag_crash import TOPICS, _detail, _state
    from rl_hil.bag import SplitBagWriter

    bag, log_path, idle_after = sys.argv[1], sys.argv[2], int(sys.argv[3])
    writer = SplitBagWriter(bag, TOPICS, max_split_duration_s=1.0)
    writer.open()
    log = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    print("ready", flush=True)
    start = time.monotonic()
    index = 0
    while True:
        if idle_after and index >= idle_after:
            time.sleep(1.0)  # idle: only the writer's own flush thread can push the last chunk
            continue
        data = _state(index) if index % 2 == 0 else _detail(index)
        topic = "joint_states" if index % 2 == 0 else "policy/detail"
        stamp_ns = time.time_ns()
        writer.write(topic, stamp_ns, data)
        os.write(log, f"{{index}} {{stamp_ns}}\\n".encode())
        index += 1
        delay = start + index * 0.0005 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    """
).format(tests=str(Path(__file__).parent))

KILL_MOMENTS_S = [round(random.Random(seed).uniform(0.2, 3.5), 3) for seed in range(4)]


def _kill_writer(tmp_path: Path, kill_after_s: float, idle_after: int = 0) -> tuple[Path, list[tuple[int, int]], int]:
    """Run WRITER, SIGKILL it ``kill_after_s`` after it opened the bag; ``(bag, [(index, stamp ns)
    written], kill time ns)``."""
    bag, log_path = tmp_path / "crashed", tmp_path / "written.log"
    process = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(bag), str(log_path), str(idle_after)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=REPO,
    )
    try:
        assert process.stdout.readline().strip() == "ready"
        time.sleep(kill_after_s)
        kill_ns = time.time_ns()
    finally:
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=10)
    assert process.returncode == -signal.SIGKILL
    written = [tuple(map(int, line.split())) for line in log_path.read_text().splitlines()]
    return bag, written, kill_ns


def _check_recovered(bag: Path, written: list[tuple[int, int]], kill_ns: int) -> int:
    """Assert what the bag must hold after recovery; the number of messages lost."""
    with Reader(bag) as reader:  # rosbags itself, not rl_hil's reader (which would recover)
        messages = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
        metadata_counts = {topic: info.msgcount for topic, info in reader.topics.items()}
    indices = []
    for topic, _, data in messages:
        if topic == "/joint_states":
            indices.append(int(STORE.deserialize_cdr(data, "sensor_msgs/msg/JointState").header.frame_id))
        else:
            indices.append(int(STORE.deserialize_cdr(data, "std_msgs/msg/Float64MultiArray").data[0]))
    assert indices == list(range(len(indices)))  # a prefix of what was written, in order, intact
    assert [t for _, t, _ in messages] == [stamp for _, stamp in written[: len(messages)]]
    old_enough = sum(1 for _, stamp in written if stamp < kill_ns - LOSS_BOUND_S * 1e9)
    assert len(messages) >= old_enough
    counted = {"/joint_states": 0, "/policy/detail": 0}
    for topic, _, _ in messages:
        counted[topic] += 1
    assert metadata_counts == counted == message_counts(bag, from_metadata=True)
    information = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert information["message_count"] == len(messages) == sum(f["message_count"] for f in information["files"])
    assert sorted(p.name for p in bag.iterdir()) == sorted(["metadata.yaml", *information["relative_file_paths"]])
    return len(written) - len(messages)


@pytest.mark.parametrize("kill_after_s", KILL_MOMENTS_S)
def test_sigkill_at_any_moment_loses_at_most_the_last_second(tmp_path, kill_after_s):
    bag, written, kill_ns = _kill_writer(tmp_path, kill_after_s)
    assert written, "the writer wrote nothing before the kill"
    assert (bag / STAGING_DIR).is_dir() and not writer_is_alive(bag)

    report = recover(bag)
    lost = _check_recovered(bag, written, kill_ns)
    print(f"killed after {kill_after_s} s: {len(written)} written, {lost} lost, {report.messages_recovered} recovered")
    assert recover(bag).splits == ()  # once is enough: nothing left to recover


def test_an_idle_writer_has_flushed_everything_by_the_time_it_is_killed(tmp_path):
    bag, written, kill_ns = _kill_writer(tmp_path, 2.5, idle_after=1500)
    assert len(written) == 1500 and written[-1][1] < kill_ns - LOSS_BOUND_S * 1e9
    # rl_hil's readers recover on their own.
    assert sum(message_counts(bag).values()) == 1500
    assert _check_recovered(bag, written, kill_ns) == 0


def _crash_copy(writer: SplitBagWriter, into: Path) -> Path:
    """The bag as a SIGKILL would leave it now: its files copied while the writer holds it."""
    shutil.copytree(writer.path, into)
    return into


def test_recovery_leaves_a_bag_being_written_alone(tmp_path):
    bag = tmp_path / "live"
    with SplitBagWriter(bag, TOPICS, max_split_duration_s=1.0) as writer:
        for index in range(100):
            writer.write("joint_states", index * 20_000_000, _state(index))  # 2 s: one split closed
        writer.flush()
        assert writer_is_alive(bag)
        with pytest.raises(BagInUseError, match="live process"):
            recover(bag)
        staged = sorted((bag / STAGING_DIR).rglob("*.mcap"))
        assert message_counts(bag)["/joint_states"] == 50  # the readers see the closed split only
        assert sorted((bag / STAGING_DIR).rglob("*.mcap")) == staged
    assert not writer_is_alive(bag) and not (bag / STAGING_DIR).exists()
    assert message_counts(bag)["/joint_states"] == 100


def test_a_closed_bag_is_not_changed_by_recovery(tmp_path):
    bag = tmp_path / "closed"
    with SplitBagWriter(bag, TOPICS, max_split_duration_s=1.0) as writer:
        for index in range(100):
            writer.write("joint_states", index * 20_000_000, _state(index))
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    report = recover(bag)
    assert report.splits == () and report.message_counts["/joint_states"] == 100
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before


def test_a_truncated_record_is_cut_and_every_complete_chunk_kept(tmp_path):
    """Cut the open split anywhere: what recovery keeps is every flushed batch wholly before the
    cut, maybe the one the cut falls in the index of, never a message twice or out of order."""
    bag = tmp_path / "live"
    boundaries = []  # file size of the open split after each flushed batch of 10 messages
    writer = SplitBagWriter(bag, TOPICS, flush_interval_s=None)
    writer.open()
    for batch in range(20):
        for index in range(batch * 10, batch * 10 + 10):
            writer.write("joint_states", index, _state(index))
        writer.flush()
        boundaries.append(next((bag / STAGING_DIR).rglob("*.mcap")).stat().st_size)
    for index in range(200, 205):
        writer.write("joint_states", index, _state(index))  # never flushed: lost with the process
    rng = random.Random(7)
    cuts = [boundaries[-1], boundaries[0] // 2, *(rng.randrange(boundaries[0] // 2, boundaries[-1]) for _ in range(12))]
    for number, cut in enumerate(cuts):
        crashed = _crash_copy(writer, tmp_path / f"cut{number}")
        staged = next((crashed / STAGING_DIR).rglob("*.mcap"))
        with open(staged, "r+b") as stream:
            stream.truncate(cut)
            if number % 2:
                stream.seek(cut)
                stream.write(bytes(100))  # zeros past the end, as a power loss without fsync leaves
        report = recover(crashed)
        frame_ids = [int(m.message.header.frame_id) for m in read_messages(crashed)]
        assert frame_ids == list(range(len(frame_ids)))
        assert 10 * sum(1 for size in boundaries if size <= cut) <= len(frame_ids)
        assert len(frame_ids) <= 10 * (1 + sum(1 for size in boundaries if size < cut))
        assert report.message_counts["/joint_states"] == len(frame_ids)
        if number == 0:  # cut right after the last flushed chunk's index: nothing is lost or cut
            assert len(frame_ids) == 200 and report.splits[0].discarded_bytes == 0
        if number == 1:  # cut inside the first chunk: nothing complete but the header
            assert frame_ids == [] and report.splits == ()
    writer.close()


def _three_splits_crashed_in_the_third(tmp_path: Path) -> tuple[Path, Path]:
    """(the bag closed normally, a copy of it as its writer left it, dead in split 2): splits 0
    and 1 closed with 50 messages each, 50 messages in the open split 2."""
    bag = tmp_path / "live"
    writer = SplitBagWriter(bag, TOPICS, max_split_duration_s=1.0, flush_interval_s=None)
    writer.open()
    for index in range(150):
        writer.write("joint_states", index * 20_000_000, _state(index))
    writer.flush()
    crashed = _crash_copy(writer, tmp_path / "crashed")
    writer.close()
    return bag, crashed


def test_recovery_stopped_halfway_finishes_when_run_again_and_writes_nothing_twice(tmp_path):
    bag, crashed = _three_splits_crashed_in_the_third(tmp_path)

    # Stopped after ending and moving the crashed file, before writing its split.
    staged = crashed / STAGING_DIR / "live_2" / "live_2.mcap"
    halfway = crashed / STAGING_DIR / ("live_2" + CRASHED_SUFFIX)
    os.replace(staged, halfway)
    assert message_counts(crashed)["/joint_states"] == 150
    # Stopped after listing the split, before deleting the crashed file: it is not read again.
    (crashed / STAGING_DIR).mkdir()
    shutil.copy(bag / "live_2.mcap", crashed / STAGING_DIR / ("live_2" + CRASHED_SUFFIX))
    assert recover(crashed).splits == ()
    assert message_counts(crashed)["/joint_states"] == 150 and not (crashed / STAGING_DIR).exists()

    # Died between moving a closed split into the bag and listing it in metadata.yaml.
    unlisted = tmp_path / "unlisted"
    shutil.copytree(bag, unlisted)
    information = yaml.safe_load((unlisted / "metadata.yaml").read_text())
    information["rosbag2_bagfile_information"]["relative_file_paths"].pop()
    information["rosbag2_bagfile_information"]["files"].pop()
    (unlisted / "metadata.yaml").write_text(yaml.safe_dump(information))
    (unlisted / STAGING_DIR).mkdir()
    report = recover(unlisted)
    assert [(s.path, s.messages) for s in report.splits] == [("live_2.mcap", 50)]
    assert message_counts(unlisted, from_metadata=True)["/joint_states"] == 150
    assert sorted(p.name for p in unlisted.iterdir()) == ["live_0.mcap", "live_1.mcap", "live_2.mcap", "metadata.yaml"]


def test_a_bag_killed_before_its_first_flush_opens_empty(tmp_path):
    """As the recorder left bags before the flushing writer: no lock file, a 0-byte open split."""
    bag = tmp_path / "early"
    SplitBagWriter(bag, TOPICS).open()  # never closed
    (bag / STAGING_DIR / LOCK_FILE).unlink()
    (bag / STAGING_DIR / "early_0").mkdir()
    (bag / STAGING_DIR / "early_0" / "early_0.mcap").write_bytes(b"")
    report = recover(bag)
    assert report.splits == () and report.message_counts == {"/joint_states": 0, "/policy/detail": 0}
    with Reader(bag) as reader:
        assert reader.message_count == 0
    assert sorted(p.name for p in bag.iterdir()) == ["early_0.mcap", "metadata.yaml"]


def test_rl_hil_dataset_reads_a_loop_bag_whose_writer_died(tmp_path):
    bag = tmp_path / "loop"
    writer = LoopBagWriter(bag)
    sample_count = 40
    for index in range(sample_count):
        t_ns = 1_000_000_000 + 1_000_000 * index
        writer.write_sample(_sample(index), t_ns)
        writer.write_command(round(_sample(index).device_time_s * 1e9), 0.5, t_ns + 100)
        writer.write_detail(round(_sample(index).device_time_s * 1e9), 0.1, 0.5, 0.5, 0, t_ns + 200)
    writer._writer.flush()
    crashed = _crash_copy(writer._writer, tmp_path / "crashed")
    writer.close()
    log = read_loop_bag(crashed)
    assert log.samples == sample_count
    assert not (crashed / STAGING_DIR).exists()


def test_rl_hil_recover_command(tmp_path):
    bag = tmp_path / "live"
    writer = SplitBagWriter(bag, TOPICS, flush_interval_s=None)
    writer.open()
    for index in range(30):
        writer.write("joint_states", index, _state(index))
    writer.flush()
    crashed = _crash_copy(writer, tmp_path / "crashed")
    writer.close()
    result = subprocess.run(
        [sys.executable, "-m", "rl_hil.cli", "recover", str(crashed), str(tmp_path / "missing")],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert result.returncode == 2  # one of the two is not a bag
    assert "30 messages recovered" in result.stdout and "crashed_0.mcap" in result.stdout
    assert "missing is not a rosbag2 bag" in result.stderr
    assert message_counts(crashed, from_metadata=True)["/joint_states"] == 30


def test_a_recovery_killed_while_copying_loses_nothing_when_run_again(tmp_path):
    """Recovery's own writer stages its copy of split k under the dead writer's name for split k.
    Killed while copying, it leaves that partial copy beside the whole crashed file: run again, the
    partial copy is dropped and the crashed file copied whole (it must never overwrite it)."""
    _, crashed = _three_splits_crashed_in_the_third(tmp_path)
    staging = crashed / STAGING_DIR
    whole = staging / ("live_2" + CRASHED_SUFFIX)
    os.replace(staging / "live_2" / "live_2.mcap", whole)  # recovery ended and moved it, then...
    partial = staging / "live_2" / "live_2.mcap"  # ...began its copy and was killed
    partial.write_bytes(whole.read_bytes()[: whole.stat().st_size // 3])
    report = recover(crashed)
    assert sum(s.messages for s in report.splits) == 50
    assert message_counts(crashed)["/joint_states"] == 150 and not staging.exists()

"""Replay a bag's samples into a live ROS graph: ``joint_states`` out as they were recorded, for a
policy node (or anything) to answer.

    python -m rl_hil_nodes.replay_live BAG [BAG ...] [--speed 1.0] [--topic joint_states] [--wait-s 5]

Each bag's messages on ``--topic`` (type ``sensor_msgs/msg/JointState``; a recorder's bag or a
lockstep one, split or not) are published **byte for byte**: the CDR the bag holds goes out through
rclpy's raw publish, never decoded and rebuilt, so every position, velocity and stamp arrives as it
was recorded. Timing is the recorded one, from the bag times (the recorder's receive clock; a
lockstep bag's simulated schedule), divided by ``--speed`` (2 = twice as fast; 0 = as fast as
possible); bags play one after another, each from its own first message. QoS: the loop's
(``LOOP_QOS``: best effort, depth 1, volatile), as the plant node publishes them — a subscriber that
falls behind misses samples, as it would on the rig.

Before the first message it waits (at most ``--wait-s``) until at least one subscription has matched:
messages published before discovery matched are lost. It then publishes everything and exits 0.

Exit codes: 0 done; 1 a bag cannot be read (not a bag, damaged, no such topic, another message
type, no messages) — nothing is published then; 2 bad arguments or the network environment is not
set; 3 no subscriber matched within ``--wait-s``.

Network: it sets nothing itself, and refuses to start unless ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is
``LOCALHOST`` and ``ROS_DOMAIN_ID`` is set (the domain of the graph to feed), so a replay never
reaches beyond this host or into a graph it was not meant for.

Stamps are the recorded device times: a policy node fed two bags (or one bag twice) sees time jump
backwards at the second and cuts off on ``out_of_order_sample``; episode gaps within a lockstep bag
(≥ 1 s) exceed a policy node's default ``max_sample_gap_s`` and cut off as ``stale_sample`` unless
that limit is raised for the replay. That is the policy node's safety layer working on replayed
time, not a replay error.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from rl_hil.data.loop_topics import JOINT_STATES_MSGTYPE, JOINT_STATES_TOPIC

EXIT_OK, EXIT_BAD_BAG, EXIT_USAGE, EXIT_NO_SUBSCRIBER = 0, 1, 2, 3
DELIVERY_WAIT_S = 0.3
"""Pause after the last message before the participant goes away, so the middleware delivers it [s]."""


class BagProblem(ValueError):
    """A bag cannot be replayed; the message names the bag and the problem."""


@dataclass(frozen=True)
class BagMessages:
    path: Path
    bag_times_ns: list[int]
    payloads: list[bytes]
    """Serialized (CDR) messages as the bag holds them."""


def load_messages(path: Path, topic: str) -> BagMessages:
    """Every message of ``topic`` in the bag at ``path``, in bag-time order; BagProblem if unusable."""
    from rosbags.rosbag2 import Reader

    name = topic if topic.startswith("/") else f"/{topic}"
    if not path.exists():
        raise BagProblem(f"bag {path} does not exist")
    if not path.is_dir() or not (path / "metadata.yaml").is_file():
        raise BagProblem(f"{path} is not a rosbag2 bag (a directory with metadata.yaml)")
    try:
        with Reader(path) as reader:
            connections = [c for c in reader.connections if c.topic == name]
            if not connections:
                raise BagProblem(f"bag {path} has no topic {name} (it has {sorted(reader.topics)})")
            types = sorted({c.msgtype for c in connections})
            if types != [JOINT_STATES_MSGTYPE]:
                raise BagProblem(
                    f"bag {path}: topic {name} is {', '.join(types)}; replay_live plays {JOINT_STATES_MSGTYPE}"
                )
            rows = [(t, bytes(data)) for _, t, data in reader.messages(connections=connections)]
    except BagProblem:
        raise
    except Exception as error:  # noqa: BLE001 - rosbags raises several kinds for one thing: unreadable
        raise BagProblem(f"bag {path} cannot be read: {type(error).__name__}: {error}") from None
    if not rows:
        raise BagProblem(f"bag {path} has no messages on {name}")
    rows.sort(key=lambda row: row[0])  # split files come one after another; keep bag-time order overall
    return BagMessages(path, [t for t, _ in rows], [data for _, data in rows])


def check_environment(environ: dict[str, str] | os._Environ) -> str | None:
    """Why the network environment is unfit (None when it is fit)."""
    problems = []
    if environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE") != "LOCALHOST":
        problems.append(
            f"ROS_AUTOMATIC_DISCOVERY_RANGE is {environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE')!r}, not 'LOCALHOST'"
        )
    domain = environ.get("ROS_DOMAIN_ID", "")
    if not (domain.isdigit() and 0 <= int(domain) <= 232):
        problems.append(f"ROS_DOMAIN_ID is {domain!r}, not a domain id in 0..232")
    if not problems:
        return None
    return (
        "; ".join(problems)
        + ". Replay only on this host, into the graph meant for it: for example\n"
        + "    export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=42   # the domain of the nodes to feed"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m rl_hil_nodes.replay_live",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("bags", nargs="+", type=Path, metavar="BAG", help="rosbag2 bag directories, played in order")
    parser.add_argument(
        "--speed", type=float, default=1.0, help="playback speed (2 = twice as fast; 0 = as fast as possible)"
    )
    parser.add_argument("--topic", default=JOINT_STATES_TOPIC, help="topic to read and publish (default joint_states)")
    parser.add_argument(
        "--wait-s", type=float, default=5.0, help="longest wait for a subscriber before the first message [s]"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_:  # argparse has printed why
        return EXIT_USAGE if exit_.code else EXIT_OK
    if not (math.isfinite(args.speed) and args.speed >= 0.0):
        print(f"replay_live: --speed must be a finite number >= 0, got {args.speed}", file=sys.stderr)
        return EXIT_USAGE
    if not (math.isfinite(args.wait_s) and args.wait_s > 0.0):
        print(f"replay_live: --wait-s must be a finite time > 0 s, got {args.wait_s}", file=sys.stderr)
        return EXIT_USAGE
    problem = check_environment(os.environ)
    if problem is not None:
        print(f"replay_live: refusing to start: {problem}", file=sys.stderr)
        return EXIT_USAGE
    try:  # every bag is read before anything is published: a bad one stops the replay before it starts
        bags = [load_messages(path, args.topic) for path in args.bags]
    except BagProblem as error:
        print(f"replay_live: {error}", file=sys.stderr)
        return EXIT_BAD_BAG
    return _replay(bags, args.topic, args.speed, args.wait_s)


def _replay(bags: list[BagMessages], topic: str, speed: float, wait_s: float) -> int:
    import rclpy
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from rl_hil_nodes.messages import LOOP_QOS

    for bag in bags:  # a payload that is not a JointState would go out as garbage: check one per bag
        try:
            deserialize_message(bag.payloads[0], JointState)
        except Exception as error:  # noqa: BLE001 - whatever rclpy raises for bytes that do not decode
            print(f"replay_live: bag {bag.path}: its first {topic} message does not decode: {error}", file=sys.stderr)
            return EXIT_BAD_BAG
    rclpy.init()
    node = rclpy.create_node("replay_live")
    try:
        publisher = node.create_publisher(JointState, topic, LOOP_QOS)
        deadline = time.monotonic() + wait_s
        while publisher.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                print(f"replay_live: no subscriber on {publisher.topic_name} within {wait_s:g} s", file=sys.stderr)
                return EXIT_NO_SUBSCRIBER
            time.sleep(0.01)
        total = 0
        started = time.monotonic()
        for bag in bags:
            start_host, start_bag = time.monotonic(), bag.bag_times_ns[0]
            for bag_ns, payload in zip(bag.bag_times_ns, bag.payloads):
                if speed > 0.0:
                    delay = start_host + (bag_ns - start_bag) * 1e-9 / speed - time.monotonic()
                    if delay > 0.0:
                        time.sleep(delay)
                publisher.publish(payload)  # bytes: rclpy publishes them raw, exactly as recorded
                total += 1
        time.sleep(DELIVERY_WAIT_S)
        elapsed = time.monotonic() - started
        print(
            f"replay_live: published {total} messages on {publisher.topic_name} from {len(bags)} bag(s) in {elapsed:.2f} s"
        )
        return EXIT_OK
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())

"""The recorder node: writes the loop's topics to a rosbag2 bag (MCAP + metadata.yaml) with
:class:`rl_hil.bag.SplitBagWriter`, split by duration and/or size and flushed to disk every
``flush_interval_s``, so a crash (even SIGKILL) loses at most about that much; ``rl-hil recover``
(or any rl_hil reader) makes the bag whole again. What :class:`rl_hil.bag.RecordLimiter`'s bounds
drop is counted per topic and reason.

Run it like ``ros2 run``: ``rl-hil-recorder --ros-args --params-file config/recorder.yaml
-p bag_path:=bags/run1``.

Parameters (all read once at start; a bad value stops the node with a message naming it):

| name | type | default | meaning |
| --- | --- | --- | --- |
| ``bag_path`` | string | ``""`` | bag directory to create (must not exist); empty = ``output_dir``/``rl_hil_<UTC time>`` |
| ``output_dir`` | string | ``bags`` | where a bag goes when ``bag_path`` is empty |
| ``topics`` | string[] | the loop's four topics | ``name:package/msg/Type[:reliability[:depth]]`` (:mod:`rl_hil.bag.topics`) |
| ``max_split_duration_s`` | double | 60.0 | close a split after this much bag time; 0 = no limit |
| ``max_split_size_mb`` | double | 0.0 | close a split before it passes this many MB (10^6 B) of messages; 0 = no limit |
| ``queue_depth`` | int | 1000 | subscription history per topic (1 s of a 1 kHz topic while the recorder is held up) |
| ``diagnostics_period_s`` | double | 1.0 | period of the recorder's own ``diagnostics`` status; 0 = only at the end |
| ``fsync`` | bool | true | fsync each flushed chunk, closed split and metadata.yaml (survives power loss too) |
| ``flush_interval_s`` | double | 0.5 | [0.01, 1] s: a received message is on disk within 1.25 × this |
| ``max_message_size_kb`` | double | 64.0 | drop a message whose CDR payload is larger (kB = 10^3 B); 0 = no limit |
| ``max_topic_rate_hz`` | double | 10000.0 | per topic, drop past this many messages/s (over 1 s); 0 = no limit |
| ``max_topic_bandwidth_mb_s`` | double | 2.0 | per topic, drop past this many MB/s of payload (over 1 s); 0 = no limit |
| ``max_bag_size_mb`` | double | 20000.0 | drop every message once the bag's messages reach this many MB; 0 = no limit |

Dropped messages are counted per topic and reason (``bag_size``, ``message_size``, ``rate``,
``bandwidth``: :mod:`rl_hil.bag.limits`), in the diagnostics (level WARN once anything was dropped)
and in ``recorder_counts.json``, and logged (at most once a second).

What is recorded: each message exactly as received (CDR bytes, ``raw=True``: never re-serialized),
at bag time = the system clock (ns) when the recorder takes the message from the middleware. Subscriptions use each topic's
reliability from ``topics``: best effort for ``joint_states`` and ``voltage_command`` (a reliable
subscription would not match their best-effort publishers), reliable for ``policy/detail`` and
``diagnostics``; the depth is ``queue_depth`` so a burst is queued, not dropped.

SIGTERM / SIGINT: stop taking new work, take what is already queued (up to 0.5 s), close the open
split, write metadata.yaml and ``recorder_counts.json`` (in the bag directory), log the counts,
exit 0. The counts file holds, per topic, messages received, written, dropped by the limits (per
reason) and not written for an error, for comparison with the plant and policy nodes' own counters.
"""

from __future__ import annotations

import importlib
import json
import math
import signal
import sys
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from rl_hil.bag import RecordLimiter, RecordLimits, SplitBagWriter, TopicSpec, TopicSpecError, parse_topic_spec
from rl_hil_nodes.messages import (
    DIAGNOSTICS_TOPIC,
    JOINT_STATES_TOPIC,
    LOOP_QOS,
    POLICY_DETAIL_TOPIC,
    RECORD_QOS,
    VOLTAGE_COMMAND_TOPIC,
)

NODE_NAME = "recorder"
COUNTS_FILE = "recorder_counts.json"
"""Written into the bag directory at shutdown: ``{"topics": {name: {"received", "written", "write_errors",
"dropped": {reason: n}}}, ...}``."""
DRAIN_QUIET_S = 0.05
DRAIN_MAX_S = 0.5


def _spec_text(topic: str, msgtype: str, qos: QoSProfile) -> str:
    reliability = "best_effort" if qos.reliability == ReliabilityPolicy.BEST_EFFORT else "reliable"
    return f"{topic}:{msgtype}:{reliability}:{qos.depth}"


DEFAULT_TOPICS = (
    _spec_text(JOINT_STATES_TOPIC, "sensor_msgs/msg/JointState", LOOP_QOS),
    _spec_text(VOLTAGE_COMMAND_TOPIC, "sensor_msgs/msg/JointState", LOOP_QOS),
    _spec_text(POLICY_DETAIL_TOPIC, "std_msgs/msg/Float64MultiArray", RECORD_QOS),
    _spec_text(DIAGNOSTICS_TOPIC, "diagnostic_msgs/msg/DiagnosticArray", RECORD_QOS),
)
"""The loop's topics (docs/ros2.md), with the QoS their publishers use (nodes/messages.py)."""


class RecorderParameterError(ValueError):
    """A recorder parameter is invalid; the message names it."""


def counts_path(bag_path: str | Path) -> Path:
    """Where the recorder writes its per-topic counters for a bag."""
    return Path(bag_path) / COUNTS_FILE


def _import_message_type(msgtype: str):
    package, _, name = msgtype.partition("/msg/")
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError):
        raise RecorderParameterError(
            f"parameter 'topics': message type {msgtype} cannot be imported (is {package} installed?)"
        ) from None


class RecorderNode(Node):
    """Subscribes to the configured topics (raw CDR) and writes them to a split rosbag2 bag."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        self._declare_parameters()
        self.bag_path = self._bag_path()
        specs = self._topic_specs()
        split_duration_s = self._non_negative("max_split_duration_s")
        split_size_mb = self._non_negative("max_split_size_mb")
        flush_interval_s = self._non_negative("flush_interval_s")
        message_kb = self._non_negative("max_message_size_kb")
        rate_hz = self._non_negative("max_topic_rate_hz")
        bandwidth_mb_s = self._non_negative("max_topic_bandwidth_mb_s")
        bag_mb = self._non_negative("max_bag_size_mb")
        self.limiter = RecordLimiter(
            [spec.name for spec in specs],
            RecordLimits(
                max_message_bytes=max(1, round(message_kb * 1e3)) if message_kb else None,
                max_rate_hz=rate_hz or None,
                max_bandwidth_bytes_s=bandwidth_mb_s * 1e6 or None,
                max_bag_bytes=max(1, round(bag_mb * 1e6)) if bag_mb else None,
            ),
        )
        self.writer = SplitBagWriter(
            self.bag_path,
            specs,
            max_split_duration_s=split_duration_s or None,
            max_split_size_bytes=max(1, round(split_size_mb * 1e6)) if split_size_mb else None,
            fsync=bool(self.get_parameter("fsync").value),
            flush_interval_s=flush_interval_s,
            custom_data={"recorder_node": self.get_fully_qualified_name()},
        )
        self.writer.open()
        self._closed = False
        self.received = {spec.name: 0 for spec in specs}
        self.write_errors = {spec.name: 0 for spec in specs}
        self.last_receive_monotonic = time.monotonic()
        # Parameters are read once; changing them under a running bag would silently do nothing.
        self.add_on_set_parameters_callback(
            lambda _: SetParametersResult(successful=False, reason="recorder parameters are read only at start")
        )

        depth = self.get_parameter("queue_depth").value
        self._subscriptions_by_topic = {}
        for spec in specs:
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_LAST,
                depth=depth,
                reliability=ReliabilityPolicy.BEST_EFFORT
                if spec.reliability == "best_effort"
                else ReliabilityPolicy.RELIABLE,
                durability=DurabilityPolicy.VOLATILE,
            )
            self._subscriptions_by_topic[spec.name] = self.create_subscription(
                _import_message_type(spec.msgtype),
                spec.name,
                self._callback_for(spec.name),
                qos,
                raw=True,
            )
        self._diagnostics_publisher = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, RECORD_QOS)
        period_s = self._non_negative("diagnostics_period_s")
        if period_s > 0.0:
            self.create_timer(period_s, self.publish_diagnostics)
        self.get_logger().info(
            f"recording {', '.join(s.name for s in specs)} to {self.bag_path} "
            f"(split every {split_duration_s or 'unlimited'} s / {split_size_mb or 'unlimited'} MB, "
            f"flushed every {flush_interval_s} s; {self.limiter.limits})"
        )

    # -- parameters ------------------------------------------------------------------------------

    def _declare_parameters(self) -> None:
        def number(description: str, upper: float, lower: float = 0.0) -> ParameterDescriptor:
            return ParameterDescriptor(
                description=description, floating_point_range=[FloatingPointRange(from_value=lower, to_value=upper)]
            )

        self.declare_parameter("bag_path", "", ParameterDescriptor(description="bag directory to create"))
        self.declare_parameter(
            "output_dir", "bags", ParameterDescriptor(description="bag parent when bag_path is empty")
        )
        self.declare_parameter(
            "topics",
            list(DEFAULT_TOPICS),
            ParameterDescriptor(description="name:package/msg/Type[:reliability[:depth]]"),
        )
        self.declare_parameter("max_split_duration_s", 60.0, number("split duration s, 0 = no limit", 86400.0))
        self.declare_parameter("max_split_size_mb", 0.0, number("split size MB, 0 = no limit", 1.0e6))
        self.declare_parameter(
            "queue_depth",
            1000,
            ParameterDescriptor(
                description="subscription depth", integer_range=[IntegerRange(from_value=1, to_value=1_000_000)]
            ),
        )
        self.declare_parameter("diagnostics_period_s", 1.0, number("recorder status period s, 0 = off", 3600.0))
        self.declare_parameter("fsync", True, ParameterDescriptor(description="fsync flushed chunks and closed splits"))
        self.declare_parameter("flush_interval_s", 0.5, number("open split flushed to disk every s", 1.0, 0.01))
        self.declare_parameter("max_message_size_kb", 64.0, number("per message kB (10^3 B), 0 = no limit", 1.0e6))
        self.declare_parameter("max_topic_rate_hz", 10000.0, number("per topic messages/s, 0 = no limit", 1.0e6))
        self.declare_parameter("max_topic_bandwidth_mb_s", 2.0, number("per topic MB/s, 0 = no limit", 1.0e4))
        self.declare_parameter("max_bag_size_mb", 20000.0, number("bag MB (10^6 B), 0 = no limit", 1.0e9))

    def _non_negative(self, name: str) -> float:
        # Range descriptors already reject negatives from --params-file; NaN slips through them.
        value = float(self.get_parameter(name).value)
        if not math.isfinite(value) or value < 0.0:
            raise RecorderParameterError(f"parameter '{name}' must be a finite number >= 0, got {value!r}")
        return value

    def _bag_path(self) -> Path:
        bag_path = str(self.get_parameter("bag_path").value).strip()
        if bag_path:
            path = Path(bag_path)
        else:
            output_dir = str(self.get_parameter("output_dir").value).strip()
            if not output_dir:
                raise RecorderParameterError("parameter 'output_dir' is empty and so is 'bag_path'")
            path = Path(output_dir) / datetime.now(UTC).strftime("rl_hil_%Y%m%d_%H%M%S")
        if path.exists():
            raise RecorderParameterError(f"parameter 'bag_path': {path} exists already; a bag is never overwritten")
        return path

    def _topic_specs(self) -> list[TopicSpec]:
        texts = list(self.get_parameter("topics").value or [])
        if not texts:
            raise RecorderParameterError("parameter 'topics' is empty: nothing to record")
        specs = []
        for text in texts:
            try:
                spec = parse_topic_spec(text)
                # Relative names resolve against the node's namespace, as any subscription's would.
                resolved = self.resolve_topic_name(text.split(":", 1)[0].strip())
                specs.append(TopicSpec(resolved, spec.msgtype, spec.reliability, spec.depth))
            except (TopicSpecError, RuntimeError, ValueError) as error:
                raise RecorderParameterError(f"parameter 'topics': {error}") from None
        names = [spec.name for spec in specs]
        if len(set(names)) != len(names):
            raise RecorderParameterError(f"parameter 'topics' names a topic twice: {names}")
        for spec in specs:
            _import_message_type(spec.msgtype)
        return specs

    # -- recording -------------------------------------------------------------------------------

    def _callback_for(self, topic: str):
        # One-argument callbacks: rclpy 7.1's EventsExecutor fails ("SystemError: null argument to
        # internal routine") on callbacks that take the MessageInfo, so the receive time is taken here.
        def on_message(data: bytes) -> None:
            self.on_message(topic, data, time.time_ns())

        return on_message

    def on_message(self, topic: str, data: bytes, received_ns: int) -> None:
        """Write one message at its receive time (system clock, ns) unless a bound drops it; a drop or
        a failure is counted, never raised."""
        self.received[topic] += 1
        self.last_receive_monotonic = time.monotonic()
        reason = self.limiter.admit(topic, len(data), self.last_receive_monotonic)
        if reason is not None:
            self.get_logger().warning(
                f"dropping {topic} messages over the recorder's {reason} bound: {self.limiter.limits}",
                throttle_duration_sec=1.0,
            )
            return
        try:
            self.writer.write(topic, received_ns, data)
        except Exception as error:  # a full disk must not take the node (or the loop) down silently
            self.write_errors[topic] += 1
            self.get_logger().error(f"cannot write {topic} to {self.bag_path}: {error}", throttle_duration_sec=1.0)

    def counters(self) -> dict:
        """Per-topic counters and bag state, as written to ``recorder_counts.json``."""
        written = self.writer.counts
        return {
            "bag": str(self.bag_path),
            "node": self.get_fully_qualified_name(),
            "closed": self._closed,
            "splits": len(self.writer.closed_splits),
            "topics": {
                topic: {
                    "received": self.received[topic],
                    "written": written[topic],
                    "write_errors": self.write_errors[topic],
                    "dropped": dict(self.limiter.dropped[topic]),
                }
                for topic in self.received
            },
        }

    def publish_diagnostics(self) -> None:
        counters = self.counters()
        status = DiagnosticStatus()
        status.name = self.get_name()
        status.hardware_id = str(self.bag_path)
        errors = sum(self.write_errors.values())
        dropped = self.limiter.dropped_total()
        status.level = DiagnosticStatus.WARN if errors or dropped else DiagnosticStatus.OK
        problems = [f"{errors} messages could not be written"] if errors else []
        problems += [f"{dropped} messages dropped over the limits"] if dropped else []
        status.message = "; ".join(problems) or "recording"
        status.values = [KeyValue(key="splits_closed", value=str(counters["splits"]))]
        for topic, counts in counters["topics"].items():
            for key, value in counts.items():
                if key == "dropped":  # only the reasons that dropped something: the status stays short
                    status.values += [KeyValue(key=f"{topic} dropped {r}", value=str(n)) for r, n in value.items() if n]
                else:
                    status.values.append(KeyValue(key=f"{topic} {key}", value=str(value)))
        message = DiagnosticArray()
        message.header.stamp = self.get_clock().now().to_msg()
        message.status = [status]
        self._diagnostics_publisher.publish(message)

    def close(self) -> dict:
        """Close the bag (open split, metadata.yaml), write the counts file, log; idempotent."""
        if not self._closed:
            try:
                self.writer.close()
            finally:
                self._closed = True
                counters = self.counters()
                counts_path(self.bag_path).write_text(json.dumps(counters, indent=2) + "\n", encoding="utf-8")
                summary = ", ".join(
                    f"{topic} {c['written']}/{c['received']}" for topic, c in counters["topics"].items()
                )
                drops = ", ".join(
                    f"{topic} {reason} {n}"
                    for topic, c in counters["topics"].items()
                    for reason, n in c["dropped"].items()
                    if n
                )
                self.get_logger().info(
                    f"closed {self.bag_path} ({counters['splits']} splits); written/received: {summary}"
                    + (f"; dropped over the limits: {drops}" if drops else "")
                )
        return self.counters()


def _make_executor():
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:  # older rclpy
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor()
    return EventsExecutor()


def _drain(executor, node: RecorderNode) -> None:
    """Take what the middleware already queued for us: until the topics go quiet, at most DRAIN_MAX_S."""
    deadline = time.monotonic() + DRAIN_MAX_S
    while time.monotonic() < deadline and time.monotonic() - node.last_receive_monotonic < DRAIN_QUIET_S:
        executor.spin_once(timeout_sec=DRAIN_QUIET_S / 2)


def main(args: list[str] | None = None) -> int:
    """Entry point (``rl-hil-recorder``); returns the exit status: 0 after a clean stop, 2 on bad parameters."""
    stop = threading.Event()
    # Our own handlers instead of rclpy's: rclpy's shut the context down at once, which would drop
    # what is still queued; here a signal only ends the spin loop and the bag is closed after it.
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    executor = None
    try:
        try:
            node = RecorderNode()
        except (RecorderParameterError, ValueError, rclpy.exceptions.ParameterException) as error:
            print(f"{NODE_NAME}: {error}", file=sys.stderr)
            return 2
        executor = _make_executor()
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.05)
        node.publish_diagnostics()  # the final counters, for whoever listens (and for the bag, via the drain)
        node.last_receive_monotonic = time.monotonic()  # drain at least one quiet period
        _drain(executor, node)
        return 0
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        if executor is not None:
            executor.shutdown()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)


if __name__ == "__main__":
    sys.exit(main())

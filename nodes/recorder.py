"""The recorder node: writes the loop's topics to a rosbag2 bag (MCAP + metadata.yaml) with
:class:`rl_hil.bag.SplitBagWriter`, split by duration and/or size and flushed to disk every
``flush_interval_s``, so a crash (even SIGKILL) loses at most about that much; ``rl-hil recover``
(or any rl_hil reader) makes the bag whole again. What :class:`rl_hil.bag.RecordLimiter`'s bounds
drop is counted per topic and reason.

Run it like ``ros2 run``: ``rl-hil-recorder --ros-args --params-file config/recorder.yaml
-p bag_path:=bags/run1``.

Parameters: read once at start; a bad value stops the node with a message naming it. Names,
defaults, ranges and meanings: docs/parameters.md ("recorder"), generated from their one declaration
(:data:`rl_hil.loop.node_parameters.RECORDER_PARAMETERS`: :class:`~rl_hil.loop.node_parameters.RecorderOptions`
and the limits' :class:`~rl_hil.bag.limits.RecordLimitOptions`).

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
import signal
import sys
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from rl_hil.bag import RecordLimiter, SplitBagWriter, TopicSpec, TopicSpecError, parse_topic_spec
from rl_hil.bag.limits import RecordLimitOptions
from rl_hil.config.parameters import from_values
from rl_hil.loop.node_parameters import RECORDER_PARAMETERS, RecorderOptions
from rl_hil_nodes.command_line import parse_node_command_line
from rl_hil_nodes.messages import (
    DIAGNOSTICS_TOPIC,
    JOINT_STATES_TOPIC,
    LOOP_QOS,
    POLICY_DETAIL_TOPIC,
    RECORD_QOS,
    VOLTAGE_COMMAND_TOPIC,
)
from rl_hil_nodes.parameters import declare
from rl_hil_nodes.parameters import values as parameter_values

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
"""The loop's topics (docs/ros2.md), with the QoS their publishers use (nodes/messages.py): the
recorder's default ``topics`` (``rl_hil.data.loop_topics.LOOP_TOPIC_SPECS``) must equal these
(tests/test_loop_bag.py)."""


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
        declare(self, RECORDER_PARAMETERS)
        values = parameter_values(self, RECORDER_PARAMETERS)
        options = from_values(RecorderOptions, values)  # ConfigError (a ValueError) names the parameter
        limits = from_values(RecordLimitOptions, values).limits()
        self.bag_path = self._bag_path(options)
        specs = self._topic_specs(options.topics)
        split_duration_s, split_size_mb = options.max_split_duration_s, options.max_split_size_mb
        flush_interval_s = options.flush_interval_s
        self.limiter = RecordLimiter([spec.name for spec in specs], limits)
        self.writer = SplitBagWriter(
            self.bag_path,
            specs,
            max_split_duration_s=split_duration_s or None,
            max_split_size_bytes=max(1, round(split_size_mb * 1e6)) if split_size_mb else None,
            fsync=options.fsync,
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

        depth = options.queue_depth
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
        period_s = options.diagnostics_period_s
        if period_s > 0.0:
            self.create_timer(period_s, self.publish_diagnostics)
        self.get_logger().info(
            f"recording {', '.join(s.name for s in specs)} to {self.bag_path} "
            f"(split every {split_duration_s or 'unlimited'} s / {split_size_mb or 'unlimited'} MB, "
            f"flushed every {flush_interval_s} s; {self.limiter.limits})"
        )

    # -- parameters ------------------------------------------------------------------------------

    def _bag_path(self, options: RecorderOptions) -> Path:
        bag_path = options.bag_path.strip()
        if bag_path:
            path = Path(bag_path)
        else:
            output_dir = options.output_dir.strip()
            if not output_dir:
                raise RecorderParameterError("parameter 'output_dir' is empty and so is 'bag_path'")
            path = Path(output_dir) / datetime.now(UTC).strftime("rl_hil_%Y%m%d_%H%M%S")
        if path.exists():
            raise RecorderParameterError(f"parameter 'bag_path': {path} exists already; a bag is never overwritten")
        return path

    def _topic_specs(self, texts: tuple[str, ...]) -> list[TopicSpec]:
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
    args = list(sys.argv if args is None else args)
    parse_node_command_line(
        args,
        NODE_NAME,
        "rl_hil recorder: the loop's topics into a rosbag2 (MCAP) bag, flushed every 0.5 s, closed on SIGINT/SIGTERM.",
        "rl-hil-recorder --ros-args --params-file config/recorder.yaml -p bag_path:=out/run1/bag",
    )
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

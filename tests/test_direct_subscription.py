"""rl_hil_nodes.direct_subscription: a subscription served by its own thread, outside the executor.

In one process, one context (the conftest keeps discovery on localhost and picks the domain).
"""

from __future__ import annotations

import threading
import time

import rclpy
from conftest import wait_until
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64

from rl_hil_nodes.direct_subscription import DirectSubscription

# Reliable, deep enough for every message of a test: the tests check delivery, not the loop's QoS.
QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)

TOPIC = "direct_subscription_test"


def test_messages_reach_the_callback_from_its_own_thread_and_never_the_executor(context) -> None:
    node = Node("direct_subscription_probe", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    received: list[tuple[float, str]] = []

    def callback(msg: Float64) -> None:
        received.append((msg.data, threading.current_thread().name))
        if msg.data == 3.0:
            raise RuntimeError("one bad message")  # logged and counted, the thread serves on

    direct = DirectSubscription(node, Float64, TOPIC, QOS, callback, "probe-rx")
    publisher = node.create_publisher(Float64, TOPIC, QOS)
    try:
        assert direct.subscription not in node.subscriptions  # out of the executor's sight
        matched = lambda: publisher.get_subscription_count() >= 1 and direct.get_publisher_count() >= 1  # noqa: E731
        assert wait_until(matched, 5.0, poll_s=0.005)
        assert node.count_subscribers(TOPIC) == 1  # still in the graph, under this node
        assert not any(h in node.waitables for h in direct.subscription.event_handlers)  # served by the thread
        for k in range(1, 6):
            publisher.publish(Float64(data=float(k)))
            executor.spin_once(timeout_sec=0.01)  # the executor runs too and must take none of them
        assert wait_until(lambda: len(received) == 5, 5.0, poll_s=0.005)
        assert [value for value, _ in received] == [1.0, 2.0, 3.0, 4.0, 5.0]
        assert {name for _, name in received} == {"probe-rx"}
        assert direct.callback_failures == 1
    finally:
        direct.destroy()
        executor.shutdown()
        node.destroy_node()
    assert not direct.alive
    direct.destroy()  # idempotent


def test_destroy_stops_the_thread_at_once_and_delivers_nothing_after(context) -> None:
    node = Node("direct_subscription_probe2", context=context)
    received: list[float] = []
    direct = DirectSubscription(node, Float64, TOPIC, QOS, lambda m: received.append(m.data), "probe-rx2")
    publisher = node.create_publisher(Float64, TOPIC, QOS)
    try:
        assert wait_until(lambda: publisher.get_subscription_count() >= 1, 5.0, poll_s=0.005)
        t0 = time.monotonic()
        direct.destroy()
        assert time.monotonic() - t0 < 0.5  # the stop guard wakes the wait; no timeout waited out
        assert not direct.alive
        publisher.publish(Float64(data=1.0))
        time.sleep(0.05)
        assert received == []
    finally:
        node.destroy_node()


def test_a_failing_wait_is_reported_and_a_shutdown_is_not(context) -> None:
    node = Node("direct_subscription_probe3", context=context)
    failures: list[BaseException] = []
    direct = DirectSubscription(node, Float64, TOPIC, QOS, lambda m: None, "probe-rx3", on_failure=failures.append)
    try:
        # The subscription destroyed under the running thread: its next wait fails while the context
        # is up, which the owner must hear about (no message would be delivered any more).
        direct.subscription.destroy()
        assert wait_until(lambda: not direct.alive, 2.0, poll_s=0.005)
        assert len(failures) == 1
    finally:
        direct._stop.set()
        node.destroy_node()

    quiet = rclpy.Context()
    rclpy.init(context=quiet)
    node = Node("direct_subscription_probe4", context=quiet)
    failures.clear()
    direct = DirectSubscription(node, Float64, TOPIC, QOS, lambda m: None, "probe-rx4", on_failure=failures.append)
    rclpy.shutdown(context=quiet)  # what SIGINT/SIGTERM do before the node is torn down
    assert wait_until(lambda: not direct.alive, 2.0, poll_s=0.005)
    assert failures == []
    direct.destroy()


def test_an_incompatible_publisher_is_reported_by_the_thread(context) -> None:
    node = Node("direct_subscription_probe5", context=context)
    direct = DirectSubscription(node, Float64, TOPIC + "_qos", QOS, lambda m: None, "probe-rx5")
    reported: list[object] = []
    for handler in direct.subscription.event_handlers:
        handler.callback = reported.append  # rclpy's default logs a warning; record instead
    best_effort = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
    publisher = node.create_publisher(Float64, TOPIC + "_qos", best_effort)  # a reliable reader cannot match it
    try:
        assert wait_until(lambda: len(reported) > 0, 5.0, poll_s=0.005)
        assert publisher.get_subscription_count() == 0
    finally:
        direct.destroy()
        node.destroy_node()

"""The nodes' executor loop: spin until told to stop, and survive a failing callback.

rclpy re-raises an exception from any callback out of ``spin``; one bad request (for example a
lifecycle transition that is not valid in the current state: rclpy raises RCLError from inside
its own ``change_state`` service) would otherwise kill a node that drives a motor. The error is
logged with its traceback and counted, and the node keeps running.
"""

from __future__ import annotations

import threading
import traceback
from typing import Any

from rclpy.executors import ExternalShutdownException


def spin_until(executor: Any, node: Any, stop: threading.Event | None = None, timeout_s: float = 0.1) -> int:
    """``spin_once`` (never ``spin``: rclpy's EventsExecutor.spin busy-waits and ignores signals)
    until ``stop`` is set or rclpy shuts down; returns how many callbacks raised."""
    import rclpy

    failures = 0
    context = getattr(node, "context", None)
    while (stop is None or not stop.is_set()) and rclpy.ok(context=context):
        try:
            executor.spin_once(timeout_sec=timeout_s)
        except (KeyboardInterrupt, ExternalShutdownException):
            raise
        except Exception as error:  # noqa: BLE001 - see the module docstring
            failures += 1
            node.get_logger().error(
                f"a callback raised (#{failures}), the node keeps running: {type(error).__name__}: {error}\n"
                + "".join(traceback.format_exception(error)[-3:])
            )
    return failures


def wait_for_matches(node: Any, publishers: list[tuple[Any, str, int]], timeout_s: float = 5.0) -> bool:
    """Wait (bounded) until each (publisher, topic, expected) has matched at least ``expected``
    subscriptions and every one the node's graph shows on its topic. A message published before
    discovery matched a subscriber is lost to it even with reliable QoS: the recorder missed a run's
    first commands this way, and the bag then held fewer than the node had published (the graph
    alone is not enough: it showed the recorder before the publisher had matched it). True when all
    matched; the caller logs if not."""
    import time

    deadline = time.monotonic() + timeout_s
    while True:
        if all(
            pub.get_subscription_count() >= max(expected, node.count_subscribers(topic))
            for pub, topic, expected in publishers
        ):
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)

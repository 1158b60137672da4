"""One subscription served by a thread of its own, outside the node's executor.

The plant node runs rclpy's single-threaded executor (its device thread publishes, which rclpy 7.1's
EventsExecutor does not allow; see plant_node). That executor rebuilds its wait set from every entity
of the node on every wake — the lifecycle and parameter services, timers, QoS event handlers — in
Python: profiled at 1 kHz, two thirds of the plant node's CPU went there, and each voltage command
waited behind it. This thread waits on a wait set that holds only the command subscription and a
stop guard, built once, and calls the callback directly: the same rcl take, none of the bookkeeping.

The subscription is an ordinary one made by ``node.create_subscription`` (same topic resolution,
remapping, QoS and graph entry), then taken out of the node's lists so no executor waits on it or
takes from it. Exceptions from the callback are logged and counted; the thread keeps serving.
"""

from __future__ import annotations

import threading
import traceback
from collections.abc import Callable
from typing import Any

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.qos import QoSProfile

from rl_hil.realtime import request_realtime

WAIT_TIMEOUT_NS = 100_000_000
"""Longest wait before the stop flag is looked at again (the stop guard normally wakes it at once)."""
TAKE_LIMIT = 1000
"""Messages taken per wake at most (bounded; the queue depth is far below it)."""


class DirectSubscription:
    """``callback(msg)`` for each message on ``topic``, from a thread named ``name``.

    ``priority``: SCHED_FIFO priority the thread asks for (where permitted; 0 = normal scheduling).
    :meth:`destroy` stops the thread and destroys the subscription; call it before the node goes.
    """

    def __init__(
        self,
        node: Any,
        msg_type: type,
        topic: str,
        qos: QoSProfile,
        callback: Callable[[Any], None],
        name: str,
        priority: int = 0,
    ) -> None:
        self._node = node
        self._callback = callback
        self._priority = priority
        self.callback_failures = 0
        self.subscription = node.create_subscription(msg_type, topic, callback, qos)
        # Out of the executor's sight (rclpy keeps no other reference that it waits on).
        node._subscriptions.remove(self.subscription)
        for handler in self.subscription.event_handlers:
            node.remove_waitable(handler)
        self._stop = threading.Event()
        self._guard = _rclpy.GuardCondition(node.context.handle)
        self._wait_set = _rclpy.WaitSet(1, 1, 0, 0, 0, 0, node.context.handle)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def topic_name(self) -> str:
        return self.subscription.topic_name

    def get_publisher_count(self) -> int:
        return self.subscription.get_publisher_count()

    def destroy(self, timeout_s: float = 1.0) -> None:
        """Stop the thread (bounded wait), then destroy the subscription. Idempotent."""
        if self._stop.is_set():
            return
        self._stop.set()
        try:
            self._guard.trigger_guard_condition()
        except Exception:  # noqa: BLE001 - context already shut down: the wait times out instead
            pass
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=timeout_s)
        self.subscription.destroy()

    def _run(self) -> None:
        request_realtime(self._priority)
        sub, msg_type, raw = self.subscription, self.subscription.msg_type, self.subscription.raw
        logger = self._node.get_logger()
        while not self._stop.is_set():
            try:
                with sub.handle, self._guard:
                    self._wait_set.clear_entities()
                    self._wait_set.add_subscription(sub.handle)
                    self._wait_set.add_guard_condition(self._guard)
                    self._wait_set.wait(WAIT_TIMEOUT_NS)
                    if sub.handle.pointer not in self._wait_set.get_ready_entities("subscription"):
                        continue
                    taken = []
                    for _ in range(TAKE_LIMIT):
                        message_info = sub.handle.take_message(msg_type, raw)
                        if message_info is None:
                            break
                        taken.append(message_info[0])
            except Exception as error:  # noqa: BLE001 - context shut down or handle destroyed: stop
                if not self._stop.is_set():
                    logger.error(f"{self._thread.name}: wait failed, no more messages served: {error}")
                return
            for message in taken:
                if self._stop.is_set():
                    break
                try:
                    self._callback(message)
                except Exception as error:  # noqa: BLE001 - one bad message never ends the loop
                    self.callback_failures += 1
                    logger.error(
                        f"{self._thread.name}: callback raised (#{self.callback_failures}), still serving: "
                        f"{type(error).__name__}: {error}\n" + "".join(traceback.format_exception(error)[-3:])
                    )

"""One subscription served by a thread of its own, outside the node's executor.

The plant node runs rclpy's single-threaded executor (its device thread publishes, which rclpy 7.1's
EventsExecutor does not allow; see plant_node). That executor rebuilds its wait set from every entity
of the node on every wake — the lifecycle and parameter services, timers, QoS event handlers — in
Python: profiled at 1 kHz, two thirds of the plant node's CPU went there, and each voltage command
waited behind it. This thread waits on a wait set that holds only the command subscription and a
stop guard, built once, and calls the callback directly: the same rcl take, none of the bookkeeping.

The subscription is an ordinary one made by ``node.create_subscription`` (same topic resolution,
remapping, QoS and graph entry), then taken out of the node's lists so no executor waits on it or
takes from it. Its QoS event handlers (rclpy's incompatible-QoS and -type warnings) are served here
too: left in the executor's wait set, they woke the executor on every message (with Fast DDS an
event shares its subscription's listener), which measured at 1 kHz put back the whole cost this
avoids (p99 1.0–1.25 ms → 2.6–3.5 ms, 1–5 % of periods missed). Make it from the executor's own
thread (a transition callback), or before the node is spun: a spinning executor could otherwise
take a message in the instant between creation and removal.

A callback that raises is logged and counted (``callback_failures``), as ``spinning.spin_until``
does for the executor's callbacks, and the thread serves on. A failing wait (other than the context
shutting down) ends the thread and calls ``on_failure(error)``: the owner must treat it as a fault,
since no message will be delivered any more.
"""

from __future__ import annotations

import contextlib
import threading
import traceback
from collections.abc import Callable
from typing import Any

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.qos import QoSProfile

from rl_hil.loop.realtime import request_realtime

WAIT_TIMEOUT_NS = 100_000_000
"""Longest wait before the stop flag is looked at again (the stop guard normally wakes it at once)."""
STRAY_INDEX_RETRIES = 3
"""Waits in a row that may fail on a QoS event handler's stray index before it is a failure."""
TAKE_LIMIT = 1000
"""Messages taken per wake at most (bounded; the queue depth is far below it)."""


class DirectSubscription:
    """``callback(msg)`` for each message on ``topic``, from a thread named ``name``.

    ``priority``: SCHED_FIFO priority the thread asks for where permitted; 0 leaves the scheduling
    it inherits from the creating thread. ``on_failure(error)``: called once from the thread if its
    wait fails while the context is still up. :meth:`destroy` stops the thread and destroys the
    subscription; call it before the node is destroyed.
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
        on_failure: Callable[[BaseException], None] | None = None,
    ) -> None:
        self._node = node
        self._callback = callback
        self._priority = priority
        self._on_failure = on_failure
        self.callback_failures = 0
        self.stray_event_indices = 0
        """Waits that failed on a QoS event handler's stray index (see ``_run``) and were retried."""
        self.subscription = node.create_subscription(msg_type, topic, callback, qos)
        # Out of the executor's sight: it builds its wait set from these lists.
        node._subscriptions.remove(self.subscription)
        self._events = list(self.subscription.event_handlers)
        for handler in self._events:
            node.remove_waitable(handler)
        self._stop = threading.Event()
        self._guard = _rclpy.GuardCondition(node.context.handle)
        self._wait_set = _rclpy.WaitSet(1, 1, 0, 0, 0, len(self._events), node.context.handle)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def topic_name(self) -> str:
        return self.subscription.topic_name

    @property
    def alive(self) -> bool:
        """Whether the thread still serves the subscription."""
        return self._thread.is_alive()

    def get_publisher_count(self) -> int:
        return self.subscription.get_publisher_count()

    def destroy(self, timeout_s: float = 1.0) -> None:
        """Stop the thread (bounded wait), then destroy the subscription and its handles. Idempotent."""
        if self._stop.is_set():
            return
        self._stop.set()
        try:
            self._guard.trigger_guard_condition()
        except Exception:  # noqa: BLE001 - context already shut down: the wait times out instead
            pass
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=timeout_s)
        self.subscription.destroy()  # its event handlers too
        if not self._thread.is_alive():  # never pull the handles from under a wait still running
            self._wait_set.destroy_when_not_in_use()
            self._guard.destroy_when_not_in_use()

    def _run(self) -> None:
        if self._priority > 0:
            request_realtime(self._priority)
        context = self._node.context
        # A context shut down (SIGINT/SIGTERM) ends the thread within one wait timeout.
        stray_indices = 0
        while not self._stop.is_set() and context.ok():
            try:
                events, messages = self._wait_and_take()
            except IndexError as error:
                # A QoS event handler keeps the index of the last wait set it was added to. Made
                # while the node's executor spins in another thread (a configure called from outside
                # it), the executor may add the handler to its own, larger wait set once more before
                # it sees it removed; this wait then reads that index ("wait set index too big"). The
                # next wait sets it again: tolerated a few times in a row, then a failure.
                stray_indices += 1
                self.stray_event_indices += 1
                if stray_indices <= STRAY_INDEX_RETRIES:
                    continue
                self._fail(error, context)
                return
            except Exception as error:  # noqa: BLE001 - context shut down, handle destroyed, rcl error
                self._fail(error, context)
                return
            stray_indices = 0
            for handler, data in events:
                if data:  # rclpy's default QoS callbacks: a warning in the node's log
                    self._call(handler.callback, data)
            for message in messages:
                if self._stop.is_set():
                    break
                self._call(self._callback, message)

    def _fail(self, error: BaseException, context: Any) -> None:
        """The wait failed: unless stopping, log it and call ``on_failure`` (no message is served any more)."""
        # SIGINT/SIGTERM shut the context down before the node destroys this: not an error.
        if not self._stop.is_set() and context.ok():
            self._node.get_logger().error(f"{self._thread.name}: wait failed, no more messages served: {error}")
            if self._on_failure is not None:
                self._on_failure(error)

    def _wait_and_take(self) -> tuple[list[tuple[Any, Any]], list[Any]]:
        """One wait; then the QoS events that fired and every message queued (bounded)."""
        sub, wait_set = self.subscription, self._wait_set
        with contextlib.ExitStack() as held:  # the handles are held for the wait, as rclpy's executor does
            for handle in (self._node.context.handle, sub.handle, self._guard, *self._events):
                held.enter_context(handle)
            wait_set.clear_entities()
            wait_set.add_subscription(sub.handle)
            wait_set.add_guard_condition(self._guard)
            for handler in self._events:
                handler.add_to_wait_set(wait_set)
            wait_set.wait(WAIT_TIMEOUT_NS)
            events = [(handler, handler.take_data()) for handler in self._events if handler.is_ready(wait_set)]
            messages = []
            if sub.handle.pointer in wait_set.get_ready_entities("subscription"):
                for _ in range(TAKE_LIMIT):
                    message_info = sub.handle.take_message(sub.msg_type, sub.raw)
                    if message_info is None:
                        break
                    messages.append(message_info[0])
        return events, messages

    def _call(self, callback: Callable[[Any], None], argument: Any) -> None:
        try:
            callback(argument)
        except Exception as error:  # noqa: BLE001 - one bad message never ends the loop
            self.callback_failures += 1
            self._node.get_logger().error(
                f"{self._thread.name}: callback raised (#{self.callback_failures}), still serving: "
                f"{type(error).__name__}: {error}\n" + "".join(traceback.format_exception(error)[-3:])
            )

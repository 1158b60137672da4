"""``rl-hil-plant-node``: the managed node in front of the QUBE (docs/ros2.md, "Plant node").

    rl-hil-plant-node --ros-args --params-file config/plant_node.yaml [-p backend:=slcan ...]
    ros2 run rl_hil plant_node --ros-args ...          # in a sourced ROS 2 install (see docs/ros2.md)

Lifecycle (the node starts unconfigured; a lifecycle client drives ``~/change_state``). The node
converts messages, runs the lifecycle and publishes diagnostics; what it wires together is ROS-free,
in :mod:`rl_hil.loop`:

- configure: read and check the parameters, open the device and check that ``control_rate_hz`` is
  its sample rate (:func:`rl_hil.loop.device_session.open_checked`). A bad parameter or an
  unreachable device fails the transition with a message naming the cause; nothing stays open.
- activate: the first joint state out with the amplifier off, then the amplifier on at 0 V
  (:func:`rl_hil.loop.device_session.enable_fresh`: why in that order), then the device loop runs
  (:class:`rl_hil.loop.plant_loop.PlantLoop`: its device thread reads, tells the gate, writes; its
  publisher thread ``plant-publish`` calls this node's ``joint_states`` publish, so a Fast DDS publish
  blocked by a joining participant never stalls the device thread). Every publish of this node goes
  through :mod:`rl_hil_nodes.nogil_publish` (rclpy would hold the GIL while DDS sends).
- ``voltage_command`` (its own thread, ``plant-commands``): decoded here, filtered by
  :class:`rl_hil.loop.command_intake.CommandIntake` (inactive, unauthenticated), decided by the gate
  (:mod:`rl_hil.safety.command_gate`) and written at once (``PlantLoop.command``).
- deactivate: stop the loop, 0 V, amplifier off. cleanup: close the device (0 V, amplifier off).
- a fault (any exception in the loop: HAL timeout, device fault, transport error) → the loop itself
  commands 0 V with the amplifier off and the node publishes an ERROR diagnostic at once; then it
  deactivates itself (executor thread, within 50 ms), so it ends **inactive** with the device still
  open and the fault latched in ``diagnostics`` (:mod:`rl_hil.loop.plant_health`) until it is
  activated again or cleaned up. Runtime faults do not use lifecycle error processing: rclpy enters
  that only from a failing transition callback.

Executor: single-threaded, for services, parameters and timers (with rclpy 7.1's EventsExecutor
spinning, a publish from another thread blocks forever: measured here). ``voltage_command`` has a
thread of its own (:mod:`rl_hil_nodes.direct_subscription`: the executor's per-wake bookkeeping was
two thirds of this node's CPU at 1 kHz). The executor thread asks for SCHED_FIFO
(``EXECUTOR_PRIORITY``) before ``rclpy.init``, so the DDS threads made from it inherit it; the
command thread asks for the same; the loop's threads for 20 and 19 (:mod:`rl_hil.loop.plant_loop`).

Parameters: all read at configure; changes are refused while the node is configured. Names,
defaults, ranges and meanings: docs/parameters.md ("plant_node"), generated from their one
declaration (:data:`rl_hil.loop.node_parameters.PLANT_NODE_PARAMETERS`: the node's own options, the
command gate's and the HAL's).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from rl_hil.config.checks import ConfigError
from rl_hil.hal.device import Device
from rl_hil.hal.errors import HalError
from rl_hil.hal.sample import DeviceSample
from rl_hil.loop.command_intake import CommandIntake
from rl_hil.loop.command_log import CommandLog
from rl_hil.loop.device_session import enable_fresh, open_checked, wait_for_port_file
from rl_hil.loop.node_parameters import PLANT_NODE_PARAMETERS, PlantNodeOptions
from rl_hil.loop.plant_health import PlantStatus, describe_error, plant_health, plant_status, prefixed
from rl_hil.loop.plant_loop import PlantLoop
from rl_hil.loop.plant_settings import PlantSettings, settings_from_parameters
from rl_hil.loop.realtime import freeze_heap, request_realtime
from rl_hil.loop.startup_timing import StartupTimeline
from rl_hil.safety.command_auth import read_key_file
from rl_hil.safety.command_gate import CommandGate
from rl_hil_nodes import nogil_publish
from rl_hil_nodes.command_line import parse_node_command_line
from rl_hil_nodes.direct_subscription import DirectSubscription
from rl_hil_nodes.messages import (
    ARM_JOINT,
    DIAGNOSTICS_TOPIC,
    JOINT_STATES_TOPIC,
    LOOP_QOS,
    RECORD_QOS,
    VOLTAGE_COMMAND_TOPIC,
    decode_command,
    joint_state_from_sample,
    stamp_nanoseconds,
)
from rl_hil_nodes.parameters import declare
from rl_hil_nodes.parameters import values as parameter_values
from rl_hil_nodes.spinning import spin_until, wait_for_matches

NODE_NAME = "plant_node"
SUPERVISE_PERIOD_S = 0.05
"""How often the executor looks for a fault to act on and for a status change to report [s]."""


EXECUTOR_PRIORITY = 16
"""SCHED_FIFO priority of the executor thread, requested before ``rclpy.init`` so that the DDS
threads created from it (the shared-memory and UDP receivers that wake the executor for each
``voltage_command``) inherit it too. Below the device thread, above the policy node's 15."""


class PlantNode(LifecycleNode):
    """The plant side of the loop; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        declare(self, PLANT_NODE_PARAMETERS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.settings: PlantSettings | None = None
        self.device: Device | None = None
        self.gate: CommandGate | None = None
        self.intake = CommandIntake()
        """Which commands reach the gate (inactive, unauthenticated ones do not), with their counts."""
        self.last_error = ""
        """Why the last transition failed or the loop stopped (empty if none)."""
        self.fault = ""
        """The latched fault of the device thread (empty if none); cleared by activate and cleanup."""
        self.state_label = "unconfigured"
        self.samples_published = 0
        """joint_states sent (the one before enable, then the loop's publisher thread's)."""
        self.command_log: CommandLog | None = None
        """Every write of the device thread, when parameter ``command_log_file`` is set."""
        self.loop: PlantLoop | None = None
        """The device loop (rl_hil.loop.plant_loop) of the open device: made at configure, run while active."""
        self.startup = StartupTimeline(self.get_logger().info)
        """When the activation's and the loop's first steps happened: logged once per activation."""
        self._fault_pending = False
        self._joint_pub = None
        self._command_sub = None
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, RECORD_QOS)
        self._last_reported: PlantStatus | None = None
        self._next_periodic_s = 0.0
        self._supervisor = self.create_timer(SUPERVISE_PERIOD_S, self._supervise)
        self._arm_service = self.create_service(Trigger, "~/arm", self._on_arm)

    @property
    def commands_written(self) -> int:
        """Commands the loop wrote to the device (since configure)."""
        return self.loop.commands_written if self.loop is not None else 0

    @property
    def zeros_written(self) -> int:
        """The loop's own 0 V writes: no fresh command (since configure)."""
        return self.loop.zeros_written if self.loop is not None else 0

    # -- parameters ------------------------------------------------------------------------------
    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        if self.state_label != "unconfigured":
            names = ", ".join(p.name for p in parameters)
            return SetParametersResult(
                successful=False, reason=f"{names}: parameters are read at configure; clean up the node to change them"
            )
        return SetParametersResult(successful=True)

    def _parameter_values(self) -> dict[str, Any]:
        return parameter_values(self, PLANT_NODE_PARAMETERS)

    # -- lifecycle -------------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            values = self._parameter_values()
            settings = settings_from_parameters(values)  # every check before any wait
            if settings.slcan_port_file and not values["slcan_port"]:
                port = wait_for_port_file(Path(settings.slcan_port_file), settings.open_timeout_s)
                settings = settings_from_parameters(values, slcan_port=port)
            key = read_key_file(Path(settings.command_key_file)) if settings.command_key_file else None
            device = open_checked(settings.device, settings.period_s, settings.open_timeout_s)
        except (ConfigError, HalError, OSError) as error:
            return self._fail("configure", error)
        self.settings, self.device = settings, device
        self.intake.configure(key)
        if key is None:
            self.get_logger().warning(
                "no command_key_file: voltage_command is taken from any sender on the domain (rl-hil bringup sets one)"
            )
        self.gate = CommandGate(settings.gate)
        self.command_log = CommandLog() if settings.command_log_file else None
        self.loop = PlantLoop(
            device, self.gate, settings.period_s, self._publish_sample, self._on_loop_fault,
            simulated_clock=settings.device.backend == "sim", command_log=self.command_log,
            log_error=self.get_logger().error, on_step=self.startup.mark,
        )  # fmt: skip
        self._joint_pub = self.create_publisher(JointState, JOINT_STATES_TOPIC, LOOP_QOS)
        # Served by a thread of its own, not the executor (nodes/direct_subscription.py: why).
        self._command_sub = DirectSubscription(
            self, JointState, VOLTAGE_COMMAND_TOPIC, LOOP_QOS, self._on_command, "plant-commands",
            EXECUTOR_PRIORITY, on_failure=self._on_command_thread_failure,
        )  # fmt: skip
        self.last_error = self.fault = ""
        self.state_label = "inactive"
        self.get_logger().info(f"configured: {settings.hardware_id} at {settings.control_rate_hz:g} Hz")
        self._report_now()
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        assert self.device is not None and self.gate is not None and self.loop is not None
        assert self.settings is not None
        if self._command_sub is None or not self._command_sub.alive:
            stopped = HalError("the voltage_command thread has stopped; clean up and configure again")
            return self._fail("activate", stopped)
        # Everything allocated so far is long-lived: moved out of the collector's reach, so a full
        # collection (tens of ms with rclpy and numpy loaded) never stalls the device loop past the
        # board's watchdog. Done before enable: nothing is being commanded yet.
        freeze_heap()
        # the policy (and a recorder) take joint_states: its first samples must not be lost to them
        expected = 1 + int(bool(self.get_parameter("recorded").value))
        if self._joint_pub is not None and not wait_for_matches(self, [(self._joint_pub, JOINT_STATES_TOPIC, expected)]):
            self.get_logger().warning("not every subscriber of joint_states has matched yet: it may miss the first")
        try:
            steps = enable_fresh(self.device, self.settings.open_timeout_s, self._send_first_sample)
        except Exception as error:  # noqa: BLE001 - the HAL's errors, or the publish: amplifier off, named
            self._make_safe()
            return self._fail("activate", error)
        self.startup.begin(steps)
        self.gate.reset()
        self.fault = self.last_error = ""
        self._fault_pending = False
        self.intake.active = True
        self.state_label = "active"
        self.loop.start()
        self._report_now()
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._stop_loop()
        self._make_safe()
        self._write_command_log()
        self.state_label = "inactive"
        self._report_now()
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._write_command_log()
        self._release()
        self.fault = ""
        self.state_label = "unconfigured"
        self._report_now()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.shutdown_device()
        self.state_label = "finalized"
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        # A transition callback raised: take the motor to 0 V, release everything, end unconfigured.
        self.shutdown_device()
        self.state_label = "unconfigured"
        self.get_logger().error(f"error processing: device closed ({self.last_error or 'unexpected exception'})")
        return TransitionCallbackReturn.SUCCESS

    def shutdown_device(self) -> None:
        """Stop the loop and close the device (0 V, amplifier off). Safe to call in any state."""
        self._stop_loop()
        self._release()
        self._write_command_log()

    def _write_command_log(self) -> None:
        """Write the command log (if any) to ``command_log_file``; an error is logged, never raised."""
        log, settings = self.command_log, self.settings
        if log is None or settings is None or not settings.command_log_file or not log.unsaved:
            return  # nothing new since the last write (deactivate, then cleanup, then shutdown)
        try:
            log.write(Path(settings.command_log_file), control_rate_hz=settings.control_rate_hz,
                      hardware_id=settings.hardware_id)  # fmt: skip
        except (OSError, ValueError) as error:
            self.get_logger().error(f"could not write command_log_file {settings.command_log_file!r}: {error}")

    def _release(self) -> None:
        if self.device is not None:
            self.device.close()  # 0 V with the amplifier off first, always
        self.device = None
        if self._command_sub is not None:
            self._command_sub.destroy()
        if self._joint_pub is not None:
            self.destroy_publisher(self._joint_pub)
        self._command_sub = self._joint_pub = None
        if self.loop is not None:
            self.loop.close()  # no command can reach it any more
        self.loop = None

    def _fail(self, transition: str, error: BaseException) -> TransitionCallbackReturn:
        self.last_error = f"{transition} failed: {error}"
        self.get_logger().error(self.last_error)
        self._report_now()
        return TransitionCallbackReturn.FAILURE

    def _stop_loop(self) -> None:
        self.intake.active = False
        loop = self.loop
        if loop is not None:
            assert self.settings is not None
            if not loop.stop(timeout_s=self.settings.device.read_timeout_s + self.settings.open_timeout_s + 1.0):
                self.get_logger().error("device or publisher thread did not stop; commanding 0 V anyway")

    def _make_safe(self) -> None:
        """0 V, amplifier off (PlantLoop.make_safe). Never raises."""
        if self.loop is not None:
            self.loop.make_safe()

    # -- messages (the command thread, the loop's publisher thread) ------------------------------
    def _on_command(self, msg: JointState) -> None:
        """Command thread (``plant-commands``): decode; the intake drops what is not for an active
        plant or not from the armed policy, the loop's gate decides the rest and the voltage is
        written (``PlantLoop.command``)."""
        self.intake.take(decode_command(msg, self._arm_joint()), self.loop)

    def _send_first_sample(self, sample: DeviceSample) -> None:
        """The joint state sent before enable, amplifier off (``enable_fresh``: why). The answer to
        it is a command for the inactive node: ignored, as any before activate."""
        if self._joint_pub is None or self.settings is None:
            return
        message = joint_state_from_sample(sample, self.settings.joint_names)
        self.intake.pre_enable_stamp_ns = stamp_nanoseconds(message.header.stamp)
        nogil_publish.publish(self._joint_pub, message)
        self.samples_published += 1

    def _publish_sample(self, sample: DeviceSample) -> None:
        """The loop's publisher thread: one sample on ``joint_states``. The GIL is released while
        Fast DDS sends (nogil_publish: rclpy holds it, and a publish blocked by a joining
        participant would stall the device thread with it)."""
        assert self.settings is not None and self._joint_pub is not None
        nogil_publish.publish(self._joint_pub, joint_state_from_sample(sample, self.settings.joint_names))
        self.samples_published += 1

    def _arm_joint(self) -> str:
        return self.settings.joint_names[0] if self.settings is not None else ARM_JOINT

    def arm(self) -> tuple[bool, str]:
        """The supervisor lets the (signed) policy's commands move the motor: (ok, message)."""
        if self.gate is None or not self.intake.active:
            ok, message = False, f"refused: the plant node is {self.state_label}, not active"
        else:
            ok, message = self.loop.arm() if self.loop is not None else (False, "refused: no device loop")
        # Two call sites: rclpy's logger refuses one call site logging at two severities.
        if ok:
            self.get_logger().info(f"arm: {message}")
        else:
            self.get_logger().warning(f"arm: {message}")
        self._report_now()
        return ok, message

    def _on_arm(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """``~/arm`` (std_srvs/Trigger): :meth:`arm`."""
        response.success, response.message = self.arm()
        return response

    def _on_command_thread_failure(self, error: BaseException) -> None:
        """The command thread's wait failed: no command arrives any more, so this is a fault."""
        if self.loop is not None:
            self.loop.fail(error, "command subscription")  # 0 V, amplifier off, then _on_loop_fault

    def _on_loop_fault(self, error: BaseException, where: str) -> None:
        """The loop stopped on a fault (device, publisher or command thread, ``where``), the device
        already at 0 V with the amplifier off: report; the executor deactivates."""
        self.intake.active = False
        try:  # a fault before the loop's first write: say how far it got (no-op after the first write)
            self.startup.report(" (no write before the fault)", fault=time.monotonic())
        except Exception:  # noqa: BLE001 - a log line must not keep the fault from being reported
            pass
        self.fault = describe_error(error)
        self.last_error = f"{where} stopped: {self.fault}"
        self.get_logger().error(f"{self.last_error}; 0 V, amplifier off, deactivating")
        self._fault_pending = True
        try:
            self._report_now()
        except Exception:  # noqa: BLE001 - e.g. the context is shutting down; the state is safe
            pass

    # -- supervision and diagnostics (executor thread) --------------------------------------------
    def _supervise(self) -> None:
        if self._fault_pending and self.state_label == "active":
            self._fault_pending = False
            self.trigger_deactivate()
        if self._status() != self._last_reported or time.monotonic() >= self._next_periodic_s:
            self._report_now()

    def _status(self) -> PlantStatus:
        loop = self.loop
        flags = loop.board_flags if loop is not None else None
        return plant_status(self.state_label, self.fault, self.gate, self.intake.active, flags)

    def _report_now(self) -> None:
        """Publish one DiagnosticArray now (any thread)."""
        self._last_reported = self._status()
        period = self.settings.diagnostics_period_s if self.settings is not None else PlantNodeOptions.diagnostics_period_s
        self._next_periodic_s = time.monotonic() + period
        nogil_publish.publish(self._diagnostics_pub, self.diagnostics())

    def _counters(self) -> dict[str, Any]:
        """The node's counters, in the order diagnostics lists them (rl_hil.loop.plant_health)."""
        intake, loop, subscription = self.intake, self.loop, self._command_sub
        counters: dict[str, Any] = {
            "commands_unauthenticated": intake.unauthenticated,
            "signed_commands": intake.verifier is not None,
            "samples_published": self.samples_published,
            "commands_received": intake.received,
            "commands_ignored_inactive": intake.ignored_inactive,
            "commands_written": self.commands_written,
            "zeros_written": self.zeros_written,
            "samples_overwritten": loop.samples_overwritten if loop is not None else 0,
            "command_callback_failures": subscription.callback_failures if subscription is not None else 0,
        }
        if self.gate is not None:
            counters |= prefixed("gate_", self.gate.counters.as_dict())
        if self.device is not None:
            counters |= prefixed("link_", self.device.counters.as_dict())
        return counters

    def diagnostics(self) -> DiagnosticArray:
        """The node's health (:func:`rl_hil.loop.plant_health.plant_health`) as one DiagnosticStatus
        (name = node name, hardware_id = backend)."""
        health = plant_health(self._status(), self.fault, self.last_error, self._counters())
        status = DiagnosticStatus(
            name=self.get_name(),
            hardware_id=self.settings.hardware_id if self.settings is not None else "",
            level=bytes([health.level]),
            message=health.message,
            values=[KeyValue(key=key, value=str(value)) for key, value in health.values.items()],
        )
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        return msg


def main(args: list[str] | None = None) -> int:
    """``rl-hil-plant-node [--version] [--ros-args ...]``; ``args`` is a full argv (default sys.argv).

    The node starts unconfigured and runs until SIGINT/SIGTERM; on the way out the device is
    closed (0 V, amplifier off) whatever state the node is in.
    """
    argv = list(sys.argv if args is None else args)
    parse_node_command_line(
        argv,
        NODE_NAME,
        "rl_hil plant node (lifecycle): the QUBE behind the HAL, joint_states out, voltage_command in.",
        "rl-hil-plant-node --ros-args --params-file config/plant_node.yaml -p backend:=slcan -p slcan_port:=/dev/ttyACM0",
    )
    # A busy pure-Python thread otherwise holds the GIL for 5 ms, far beyond a 1 kHz period.
    sys.setswitchinterval(0.0005)
    # Before rclpy.init: every thread made from here on (DDS's receivers, the device thread) starts
    # with SCHED_FIFO where permitted. Measured at 1 kHz with two training jobs on both cores: with
    # the executor and DDS threads under normal scheduling a command waited 2-3 ms (p50) for them.
    request_realtime(EXECUTOR_PRIORITY)
    rclpy.init(args=argv)
    node = None
    try:
        try:
            node = PlantNode()
        except ParameterException as error:
            print(f"{NODE_NAME}: bad parameter: {error}", file=sys.stderr)
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        node.get_logger().info("ready (unconfigured); drive it with the lifecycle services")
        spin_until(executor, node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass  # SIGINT / SIGTERM, at any point after init: a normal stop
    finally:
        if node is not None:
            node.shutdown_device()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())

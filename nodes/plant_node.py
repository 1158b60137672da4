"""``rl-hil-plant-node``: the managed node in front of the QUBE (docs/ros2.md, "Plant node").

    rl-hil-plant-node --ros-args --params-file config/plant_node.yaml [-p backend:=slcan ...]
    ros2 run rl_hil plant_node --ros-args ...          # in a sourced ROS 2 install (see docs/ros2.md)

Lifecycle (the node starts unconfigured; a lifecycle client drives ``~/change_state``):

- configure: read and check the parameters, open the HAL device (``rl_hil.hal.device.create_device``),
  read its first samples and check that ``control_rate_hz`` is the device's sample rate. A bad
  parameter or an unreachable device fails the transition with a message naming the cause; the node
  stays unconfigured with nothing open.
- activate: amplifier on at 0 V (``Device.enable``), then the device loop runs
  (:class:`rl_hil.loop.plant_loop.PlantLoop`, ROS-free; this node only wires it to topics): its device
  thread ``read()`` → ``CommandGate.on_sample`` → hands the sample to the loop's publisher thread →
  0 V if the gate says so → serves commands until the next sample is due. The publisher thread
  (``plant-publish``) sends ``joint_states``. The device thread never publishes: a participant
  joining the domain can block a Fast DDS publish for tens of ms (discovery, the shared-memory port
  check), and in the device thread that tripped the board's 50 ms watchdog (2 of 6 runs of a fault
  campaign). A sample not yet sent when the next one is read is replaced (``samples_overwritten``).
  rclpy holds the GIL inside ``publish``, which would stall the device thread all the same, so every
  publish of this node goes through :mod:`rl_hil_nodes.nogil_publish` (the GIL released while DDS sends).
- ``voltage_command`` (its own thread, ``plant-commands``): decoded and authenticated here, then
  ``PlantLoop.command``: the gate (:mod:`rl_hil.safety.command_gate`) decides and the decided
  voltage (0 V for a rejected command) is written at once, by this thread when the device is free
  (slcan), else by the device thread (the locking is described in :mod:`rl_hil.loop.plant_loop`).
- deactivate: stop the thread, 0 V, amplifier off. cleanup: close the device (0 V, amplifier off).
- a fault (any exception in the device thread: HAL timeout, device fault, transport error) → the
  thread itself commands 0 V with the amplifier off and publishes an ERROR diagnostic at once; then
  the node deactivates itself (executor thread, within 50 ms), so it ends **inactive** with the
  device still open and the fault latched in ``diagnostics`` (level ERROR) until it is activated
  again or cleaned up. Runtime faults do not use lifecycle error processing: rclpy enters that only
  from a failing transition callback.

Executor: single-threaded, for services, parameters and timers. With rclpy 7.1's EventsExecutor
spinning, a publish from another thread (the publisher thread's) blocks forever and guard conditions
are refused (measured here), so this node does not use it. ``voltage_command`` is served by a thread of its own (``plant-commands``,
:mod:`rl_hil_nodes.direct_subscription`: the executor's per-wake bookkeeping was two thirds of this
node's CPU at 1 kHz). The executor thread asks for SCHED_FIFO (``EXECUTOR_PRIORITY``) before
``rclpy.init``, so the DDS threads made from it inherit it; the command thread asks for the same;
the device thread asks for 20, the publisher thread for 19 (:mod:`rl_hil.loop.plant_loop`).

Parameters: all read at configure; changes are refused while the node is configured. Names,
defaults, ranges and meanings: docs/parameters.md ("plant_node"), generated from their one
declaration (:data:`rl_hil.loop.node_parameters.PLANT_NODE_PARAMETERS`: the node's own options, the
command gate's and the HAL's).
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from dataclasses import dataclass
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

from rl_hil import __version__
from rl_hil.config.checks import ConfigError
from rl_hil.config.parameters import from_values
from rl_hil.hal.device import CanConfig, Device, DeviceConfig, create_device
from rl_hil.hal.errors import HalError
from rl_hil.hal.sample import DeviceSample, StatusFlags
from rl_hil.hal.slcan_host import SLCAN_BUS_KWARGS
from rl_hil.loop.node_parameters import PLANT_BACKENDS, PLANT_NODE_PARAMETERS, PlantNodeOptions
from rl_hil.loop.plant_loop import CommandLog, PlantLoop, catch_up
from rl_hil.loop.realtime import freeze_heap, request_realtime
from rl_hil.safety.command_auth import FLAG_CUTOFF, CommandVerifier, parse_tag, read_key_file
from rl_hil.safety.command_gate import CommandGate, CommandGateConfig
from rl_hil.wire.protocol import VOLTAGE_LIMIT_V
from rl_hil_nodes import nogil_publish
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
BACKENDS = PLANT_BACKENDS
SUPERVISE_PERIOD_S = 0.05
"""How often the executor looks for a fault to act on and for a status change to report [s]."""
RATE_CHECK_SAMPLES = 5
"""Samples read at configure; the smallest gap between them must be one control period."""
RATE_TOLERANCE = 0.25
"""Relative mismatch between that gap and 1 / control_rate_hz that fails configure."""


@dataclass(frozen=True)
class PlantSettings:
    """The checked parameters: what configure opens and how the loop runs."""

    device: DeviceConfig
    gate: CommandGateConfig
    control_rate_hz: float
    joint_names: tuple[str, str]
    hardware_id: str
    open_timeout_s: float
    diagnostics_period_s: float
    slcan_port_file: str = ""
    command_log_file: str = ""
    command_key_file: str = ""

    @property
    def period_s(self) -> float:
        return 1.0 / self.control_rate_hz


def settings_from_parameters(values: dict[str, Any], slcan_port: str = "") -> PlantSettings:
    """Check the parameter values and build the device and gate configurations. Raises ConfigError
    naming the parameter. For backend slcan the port is ``slcan_port`` (the argument: what the
    caller read from ``slcan_port_file``), else the parameter ``slcan_port``."""
    backend = values["backend"]
    if backend not in BACKENDS:
        raise ConfigError(f"parameter backend must be one of {BACKENDS}, got {backend!r}")
    names = tuple(values["joint_names"])
    if len(names) != 2 or not all(isinstance(n, str) and n for n in names) or names[0] == names[1]:
        raise ConfigError(f"parameter joint_names must be two distinct names [arm, pendulum], got {list(names)!r}")
    rate = float(values["control_rate_hz"])
    common = {
        "voltage_limit_v": values["voltage_limit_v"],
        "read_timeout_s": values["read_timeout_s"],
        "max_sample_age_s": values["max_sample_age_s"],
    }
    if not values["voltage_limit_v"] > 0.0:
        raise ConfigError(f"parameter voltage_limit_v must be > 0 V, got {values['voltage_limit_v']!r}")
    try:
        if backend == "sim":
            state = list(values["sim_initial_state"])
            if len(state) != 4 or not all(math.isfinite(x) for x in state):
                raise ConfigError(f"parameter sim_initial_state must be 4 finite numbers, got {state!r}")
            sim = {
                "step_s": 1.0 / rate,
                "state_rate_hz": rate,
                "initial_state": tuple(state),
                "profile": values["sim_profile"],
                "voltage_limit_v": VOLTAGE_LIMIT_V,
                "real_style": {"enabled": bool(values["sim_real_style"])},
            }
            device = DeviceConfig(backend="sim", sim=sim, **common)
            hardware_id = "sim"
        elif backend == "can":
            can = CanConfig(interface=values["can_interface"], channel=values["can_channel"])
            device = DeviceConfig(backend="can", can=can, **common)
            hardware_id = f"can:{can.interface}:{can.channel}"
        else:
            port = slcan_port or values["slcan_port"]
            if not port and not values["slcan_port_file"]:
                raise ConfigError("backend slcan needs parameter slcan_port or slcan_port_file")
            # Until the port file appears the port is unknown; the other checks still run now.
            port = port or "(from slcan_port_file)"
            can = CanConfig(interface="slcan", channel=port, options=dict(SLCAN_BUS_KWARGS))
            device = DeviceConfig(backend="can", can=can, **common)
            hardware_id = f"slcan:{port}"
        # The sim backend checks its plant options when made, not when opened.
        if backend == "sim":
            create_device(device)
        gate = from_values(CommandGateConfig, values)
    except ConfigError as error:
        raise ConfigError(f"bad parameters for backend {backend}: {error}") from None
    return PlantSettings(
        device=device,
        gate=gate,
        control_rate_hz=rate,
        joint_names=names,  # type: ignore[arg-type]
        hardware_id=hardware_id,
        open_timeout_s=float(values["device_open_timeout_s"]),
        diagnostics_period_s=float(values["diagnostics_period_s"]),
        slcan_port_file=values["slcan_port_file"] if backend == "slcan" else "",
        command_log_file=str(values.get("command_log_file", "")),
        command_key_file=str(values.get("command_key_file", "")),
    )


def wait_for_port_file(path: Path, timeout_s: float) -> str:
    """The port path written in ``path`` once it exists and is non-empty (bounded wait)."""
    deadline = time.monotonic() + timeout_s
    while True:
        if path.is_file():
            port = path.read_text().strip()
            if port:
                return port
        if time.monotonic() >= deadline:
            raise ConfigError(f"parameter slcan_port_file: {str(path)!r} did not appear within {timeout_s:.1f} s")
        time.sleep(0.02)


def _describe(error: BaseException) -> str:
    """``Type: message`` of ``error`` and of up to two causes (python-can hides the serial error there)."""
    parts, seen = [], 0
    current: BaseException | None = error
    while current is not None and seen < 3:
        parts.append(f"{type(current).__name__}: {current}")
        current, seen = current.__cause__ or current.__context__, seen + 1
    return " <- ".join(parts)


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
        self.verifier: CommandVerifier | None = None
        """Checks each command's proof of sender (None: no command_key_file, unsigned commands taken)."""
        self.commands_unauthenticated = 0
        """Commands ignored because they do not prove they come from the armed policy."""
        self.last_error = ""
        """Why the last transition failed or the loop stopped (empty if none)."""
        self.fault = ""
        """The latched fault of the device thread (empty if none); cleared by activate and cleanup."""
        self.state_label = "unconfigured"
        self.samples_published = 0
        """joint_states sent (the one before enable, then the loop's publisher thread's)."""
        self.commands_received = 0
        self.commands_ignored_inactive = 0
        # stamp [ns] of the joint state published just before enable (activate): an answer to it is ignored
        self._pre_enable_stamp_ns = -1
        self.command_log: CommandLog | None = None
        """Every write of the device thread, when parameter ``command_log_file`` is set."""
        self.loop: PlantLoop | None = None
        """The device loop (rl_hil.loop.plant_loop) of the open device: made at configure, run while active."""
        self._active = False
        self._fault_pending = False
        self._joint_pub = None
        self._command_sub = None
        self._startup: dict[str, float] | None = None
        self._startup_lock = threading.Lock()
        self._diagnostics_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, RECORD_QOS)
        self._last_reported: tuple | None = None
        self._next_periodic_s = 0.0
        self._supervisor = self.create_timer(SUPERVISE_PERIOD_S, self._supervise)
        self._arm_service = self.create_service(Trigger, "~/arm", self._on_arm)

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
            verifier = self._verifier_for(settings.command_key_file)
            device = self._open_device(settings)
        except (ConfigError, HalError, OSError) as error:
            return self._fail("configure", error)
        self.settings, self.device, self.verifier = settings, device, verifier
        self.commands_unauthenticated = 0
        if verifier is None:
            self.get_logger().warning(
                "no command_key_file: voltage_command is taken from any sender on the domain (rl-hil bringup sets one)"
            )
        self._pre_enable_stamp_ns = -1  # a device just opened: its stamps start again
        self.gate = CommandGate(settings.gate)
        self.command_log = CommandLog() if settings.command_log_file else None
        self.loop = PlantLoop(
            device, self.gate, settings.period_s, self._publish_sample, self._on_loop_fault,
            simulated_clock=settings.device.backend == "sim", command_log=self.command_log,
            log_error=self._log_loop_error, on_step=self._mark_startup,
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

    def _open_device(self, settings: PlantSettings) -> Device:
        """Open the device, read its first samples and check the sample rate; close on failure."""
        device = create_device(settings.device)
        try:
            device.open()
            previous = device.read(timeout=settings.open_timeout_s)
            gaps = []
            for _ in range(RATE_CHECK_SAMPLES):
                sample = device.read(timeout=max(settings.device.read_timeout_s, 5 * settings.period_s))
                gaps.append(sample.device_time_s - previous.device_time_s)
                previous = sample
            gap = min(gaps)
            if abs(gap - settings.period_s) > RATE_TOLERANCE * settings.period_s:
                raise ConfigError(
                    f"parameter control_rate_hz ({settings.control_rate_hz:g} Hz) does not match the device's "
                    f"sample period ({gap * 1e3:.2f} ms, {1.0 / gap if gap > 0 else math.inf:.1f} Hz)"
                )
        except BaseException:
            device.close()
            raise
        return device

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        assert self.device is not None and self.gate is not None and self.loop is not None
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
        # When activation's steps and the loop's first steps happen, relative to the start of the
        # enable sequence: logged once per activation (at the first write, or at a fault before it),
        # for the intermittent where nothing reached the board within its watchdog after enable.
        started = time.monotonic()
        assert self.settings is not None
        timeout_s = self.settings.open_timeout_s
        try:
            sample = catch_up(self.device, timeout_s)
            # The first joint state goes out now, with the amplifier off. Fast DDS opens a participant's
            # (a process's) shared-memory port with the first message to it, and its health check of
            # the port sleeps 333 ms when one of the port's listeners is busy at that instant. In the
            # device thread's first publish that outlasted the board's 50 ms watchdog: 4 activations
            # in about 40 at 500 Hz faulted, py-spy showing the thread in
            # SharedMemGlobal::open_port_internal → nanosleep. Then catch up again for the time it took.
            if self._joint_pub is not None:
                message = joint_state_from_sample(sample, self.settings.joint_names)
                # the answer to it is a command for the inactive node: ignored, as any before activate
                self._pre_enable_stamp_ns = stamp_nanoseconds(message.header.stamp)
                nogil_publish.publish(self._joint_pub, message)
                self.samples_published += 1
            published = time.monotonic()
            catch_up(self.device, timeout_s)
            enabling = time.monotonic()
            self.device.enable()
        except Exception as error:  # noqa: BLE001 - the HAL's errors, or the publish: amplifier off, named
            self._make_safe()
            return self._fail("activate", error)
        self._startup = {
            "enabled": enabling,
            "catch-up began": started,
            "first joint state sent": published,
            "enable confirmed": time.monotonic(),
        }
        self.gate.reset()
        self.fault = self.last_error = ""
        self._fault_pending = False
        self._active = True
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
        if log is None or settings is None or not settings.command_log_file or log.saved == (len(log), log.dropped):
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
        self._active = False
        loop = self.loop
        if loop is not None:
            assert self.settings is not None
            if not loop.stop(timeout_s=self.settings.device.read_timeout_s + self.settings.open_timeout_s + 1.0):
                self.get_logger().error("device or publisher thread did not stop; commanding 0 V anyway")

    def _make_safe(self) -> None:
        """0 V, amplifier off (PlantLoop.make_safe). Never raises."""
        if self.loop is not None:
            self.loop.make_safe()

    def _log_loop_error(self, text: str) -> None:
        self.get_logger().error(text)

    # -- the loop --------------------------------------------------------------------------------
    def _on_command(self, msg: JointState) -> None:
        """Command thread (``plant-commands``): decode and authenticate; the loop's gate decides and
        the voltage is written (``PlantLoop.command``)."""
        self.commands_received += 1
        command = decode_command(msg, self._arm_joint())
        stamp_ns, volts, tag = command if command is not None else (-1, math.nan, "")
        if not self._active or (command is not None and stamp_ns == self._pre_enable_stamp_ns):
            self.commands_ignored_inactive += 1
            return
        # Only the armed policy's commands reach the gate: anything else is counted and ignored, so
        # it neither moves the motor nor uses up the answer of the sample it names.
        flags = 0
        verifier = self.verifier
        if verifier is not None:
            outcome, flags = verifier.verify(stamp_ns, volts, tag) if command is not None else ("no_tag", 0)
            if outcome != "authentic":
                self.commands_unauthenticated += 1
                return
        elif command is not None:
            parsed = parse_tag(tag)  # unsigned mode: a cutoff flag can only take the motor to 0 V
            flags = parsed.flags if parsed is not None else 0
        loop = self.loop
        if loop is None:
            return
        if command is not None:
            loop.command(stamp_ns, volts, sender_cutoff=bool(flags & FLAG_CUTOFF))
        else:
            loop.command_malformed()

    def _publish_sample(self, sample: DeviceSample) -> None:
        """The loop's publisher thread: one sample on ``joint_states``. The GIL is released while
        Fast DDS sends (nogil_publish: rclpy holds it, and a publish blocked by a joining
        participant would stall the device thread with it)."""
        assert self.settings is not None and self._joint_pub is not None
        nogil_publish.publish(self._joint_pub, joint_state_from_sample(sample, self.settings.joint_names))
        self.samples_published += 1

    @property
    def commands_written(self) -> int:
        """Commands the loop wrote to the device (since configure)."""
        return self.loop.commands_written if self.loop is not None else 0

    @property
    def zeros_written(self) -> int:
        """The loop's own 0 V writes: no fresh command (since configure)."""
        return self.loop.zeros_written if self.loop is not None else 0

    def _arm_joint(self) -> str:
        return self.settings.joint_names[0] if self.settings is not None else ARM_JOINT

    def _mark_startup(self, step: str, last: bool = False) -> None:
        """Note the first time ``step`` happens after enable; log the steps at the first write."""
        startup = self._startup
        if startup is None or step in startup:
            return
        startup[step] = time.monotonic()
        if last:
            self._log_startup()

    def _log_startup(self, ending: str = "", **more_steps: float) -> None:
        """Log the startup steps once: the first caller takes the dict (the device thread at its first
        write, or a fault on either thread), a later one finds None. ``more_steps``: name → time.monotonic()."""
        with self._startup_lock:
            startup, self._startup = self._startup, None
        if startup is None:
            return
        steps_at = dict(startup) | more_steps  # a copy (taken in C, under the GIL): the device thread may still add
        enabled = steps_at.pop("enabled", math.nan)
        steps = ", ".join(f"{name} {(t - enabled) * 1e3:+.1f} ms" for name, t in steps_at.items())
        self.get_logger().info(f"after the enable sequence began: {steps}{ending}")

    def _verifier_for(self, key_file: str) -> CommandVerifier | None:
        """The verifier of the key in ``key_file`` (None: no key). The node's verifier is kept when
        the key is the same (a cleanup and configure within one run): its record of the sequence
        numbers taken is what refuses a command captured before the reconfigure."""
        if not key_file:
            return None
        key = read_key_file(Path(key_file))
        previous = self.verifier
        return previous if previous is not None and previous.key == key else CommandVerifier(key)

    def arm(self) -> tuple[bool, str]:
        """The supervisor lets the (signed) policy's commands move the motor: (ok, message)."""
        gate = self.gate
        if gate is None or not self._active:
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
        self._active = False
        try:  # a fault before the loop's first write: say how far it got (no-op after the first write)
            self._log_startup(" (no write before the fault)", fault=time.monotonic())
        except Exception:  # noqa: BLE001 - a log line must not keep the fault from being reported
            pass
        self.fault = _describe(error)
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
        status_key = self._status_key()
        now = time.monotonic()
        if status_key != self._last_reported or now >= self._next_periodic_s:
            self._report_now()

    def _status_key(self) -> tuple:
        gate, active = self.gate, self._active
        zeroing = gate.should_zero() if gate is not None and active else False
        disarmed = (gate.disarmed or "") if gate is not None and active else ""
        flags = self.loop.board_flags if self.loop is not None else StatusFlags()
        return (self.state_label, bool(self.fault), zeroing, flags.amplifier_on, flags.faults(), disarmed)

    def _report_now(self) -> None:
        """Publish one DiagnosticArray now (any thread)."""
        self._last_reported = self._status_key()
        period = self.settings.diagnostics_period_s if self.settings is not None else PlantNodeOptions.diagnostics_period_s
        self._next_periodic_s = time.monotonic() + period
        nogil_publish.publish(self._diagnostics_pub, self.diagnostics())

    def diagnostics(self) -> DiagnosticArray:
        """The node's health as one DiagnosticStatus (name = node name, hardware_id = backend)."""
        state, faulted, zeroing, amplifier_on, board_faults, disarmed = self._status_key()
        status = DiagnosticStatus()
        status.name = self.get_name()
        status.hardware_id = self.settings.hardware_id if self.settings is not None else ""
        if self.fault or board_faults:
            status.level = DiagnosticStatus.ERROR
            status.message = self.fault or f"device reports {', '.join(board_faults)}"
        elif self.last_error:
            status.level = DiagnosticStatus.ERROR
            status.message = self.last_error
        elif disarmed:
            status.level = DiagnosticStatus.WARN
            status.message = f"disarmed ({disarmed}): writing 0 V until ~/arm"
        elif zeroing:
            status.level = DiagnosticStatus.WARN
            status.message = "no fresh commands: writing 0 V"
        else:
            status.level = DiagnosticStatus.OK
            status.message = state
        values: dict[str, Any] = {
            "lifecycle_state": state,
            "fault": self.fault,
            "last_error": self.last_error,
            "amplifier_on": amplifier_on,
            "board_faults": ",".join(board_faults),
            "zeroing": zeroing,
            "disarmed": disarmed,
            "commands_unauthenticated": self.commands_unauthenticated,
            "signed_commands": self.verifier is not None,
            "samples_published": self.samples_published,
            "commands_received": self.commands_received,
            "commands_ignored_inactive": self.commands_ignored_inactive,
            "commands_written": self.commands_written,
            "zeros_written": self.zeros_written,
            "samples_overwritten": self.loop.samples_overwritten if self.loop is not None else 0,
            "command_callback_failures": self._command_sub.callback_failures if self._command_sub is not None else 0,
        }
        if self.gate is not None:
            values.update({f"gate_{key}": value for key, value in self.gate.counters.as_dict().items()})
        device = self.device
        if device is not None:
            values.update({f"link_{key}": value for key, value in device.counters.as_dict().items()})
        status.values = [KeyValue(key=key, value=str(value)) for key, value in values.items()]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [status]
        return msg


def _parse_command_line(argv: list[str]) -> None:
    """``--help`` and ``--version`` (outside ``--ros-args``) answer without starting ROS."""
    from rclpy.utilities import remove_ros_args

    parser = argparse.ArgumentParser(
        prog=NODE_NAME,
        description="rl_hil plant node (lifecycle): the QUBE behind the HAL, joint_states out, voltage_command in. "
        "ROS arguments follow --ros-args (e.g. --params-file config/plant_node.yaml, -p backend:=slcan).",
    )
    parser.add_argument("--version", action="version", version=f"rl_hil {__version__} {NODE_NAME}")
    parser.parse_args(remove_ros_args(args=argv)[1:])


def main(args: list[str] | None = None) -> int:
    """``rl-hil-plant-node [--version] [--ros-args ...]``; ``args`` is a full argv (default sys.argv).

    The node starts unconfigured and runs until SIGINT/SIGTERM; on the way out the device is
    closed (0 V, amplifier off) whatever state the node is in.
    """
    argv = list(sys.argv if args is None else args)
    _parse_command_line(argv)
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

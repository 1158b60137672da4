"""The plant node in this process: lifecycle, joint_states, the command gate acting on the device,
faults ending at 0 V. The ``sim`` backend runs the virtual QUBE in the node (fast); one test runs the
``can`` backend against the virtual QUBE on python-can's virtual bus in a thread.

Voltages are checked on the device side: the board model's ``applied_voltage_v`` and amplifier.
"""

from __future__ import annotations

import math
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import pytest
from builtin_interfaces.msg import Time
from conftest import rclpy_context, wait_for
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.context import Context
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from rl_hil.board.virtual_qube import VirtualQube
from rl_hil.safety.command_auth import FLAG_CUTOFF, CommandSigner, read_key_file, write_key_file
from rl_hil_nodes.messages import (
    DIAGNOSTICS_TOPIC,
    JOINT_STATES_TOPIC,
    LOOP_QOS,
    RECORD_QOS,
    VOLTAGE_COMMAND_TOPIC,
    stamp_from_seconds,
    stamp_nanoseconds,
    voltage_command,
)
from rl_hil_nodes.plant_node import PlantNode
from rl_hil_sim_bridge.links import PythonCanLink
from rl_hil_sim_bridge.runner import RealTimeRunner

SUCCESS, FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE


class Harness:
    """A plant node and a probe node (subscribes joint_states and diagnostics, publishes commands,
    optionally answering every sample like a policy) spun by one executor in a thread."""

    def __init__(self, context: Context, signer: CommandSigner | None = None, **parameters):
        self.node = PlantNode(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in parameters.items()])
        self.signer = signer
        """Signs the probe's answers (a plant with ``command_key_file``), as the policy node does."""
        self.answer_flags = 0
        self.spoof_volts: float | None = None
        """When set, every sample is first answered with this voltage, unsigned (a foreign sender)."""
        self.probe = Node(f"probe_{uuid.uuid4().hex[:8]}", context=context)
        self.samples: list[JointState] = []
        self.diagnostics: list[DiagnosticStatus] = []
        self.answer_volts: float | None = None
        """When set, every joint_states sample is answered with this voltage (stamp copied)."""
        self.answer_once = None
        """When set, the next sample is answered with ``answer_once(stamp)`` instead (then cleared)."""
        self._lock = threading.Lock()
        self.probe.create_subscription(JointState, JOINT_STATES_TOPIC, self._on_sample, LOOP_QOS)
        self.probe.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, RECORD_QOS)
        self.commands = self.probe.create_publisher(JointState, VOLTAGE_COMMAND_TOPIC, LOOP_QOS)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_sample(self, msg: JointState) -> None:
        with self._lock:
            self.samples.append(msg)
        make, self.answer_once = self.answer_once, None
        if self.spoof_volts is not None:
            self.commands.publish(voltage_command(msg.header.stamp, self.spoof_volts))
            time.sleep(0.002)  # the loop topics keep one message: let the plant take the spoof first
        if make is not None:
            self.commands.publish(make(msg.header.stamp))
        elif self.answer_volts is not None:
            stamp, volts = msg.header.stamp, self.answer_volts
            tag = "" if self.signer is None else self.signer.sign(stamp_nanoseconds(stamp), volts, self.answer_flags)
            self.commands.publish(voltage_command(stamp, volts, tag=tag))

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        with self._lock:
            self.diagnostics.extend(s for s in msg.status if s.name == "plant_node")

    def configure_and_activate(self, arm: bool = True) -> None:
        """Configure and activate; ``arm``: then arm, as the supervisor does once the policy runs."""
        assert self.node.trigger_configure() == SUCCESS, self.node.last_error
        wait_for(lambda: self.commands.get_subscription_count() > 0, 10.0, "the command subscription to match")
        wait_for(lambda: self.node._joint_pub.get_subscription_count() > 0, 10.0, "the probe to match joint_states")
        assert self.node.trigger_activate() == SUCCESS, self.node.last_error
        if arm:
            assert self.node.arm()[0]

    def sample_count(self) -> int:
        with self._lock:
            return len(self.samples)

    def latest_sample(self) -> JointState:
        with self._lock:
            return self.samples[-1]

    def wait_samples(self, count: int, timeout_s: float = 10.0) -> None:
        start = self.sample_count()
        wait_for(lambda: self.sample_count() >= start + count, timeout_s, f"{count} joint_states")

    def close(self) -> None:
        self.node.shutdown_device()
        self.executor.shutdown(timeout_sec=2.0)
        self.thread.join(timeout=5.0)
        self.node.destroy_node()
        self.probe.destroy_node()


@pytest.fixture
def harness(context):
    made: list[Harness] = []

    def make(signer: CommandSigner | None = None, **parameters) -> Harness:
        h = Harness(context, signer, **parameters)
        made.append(h)
        return h

    yield make
    for h in made:
        h.close()


def board(h: Harness) -> VirtualQube:
    """The sim backend's board model (device side)."""
    return h.node.device.device


def gate_counts(h: Harness) -> dict[str, int]:
    return h.node.gate.counters.as_dict()


# -- configure ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("parameters", "named"),
    [
        ({"backend": "usb"}, "backend"),
        ({"backend": "slcan"}, "slcan_port"),
        ({"backend": "can", "can_interface": "udp_multicast"}, "udp_multicast"),
        ({"joint_names": ["arm_joint"]}, "joint_names"),
        ({"sim_initial_state": [0.0, 3.1]}, "sim_initial_state"),
        ({"sim_profile": "no_such_rig"}, "profile"),
        ({"voltage_limit_v": 0.0}, "voltage_limit_v"),
        ({"control_rate_hz": 300.0}, "state_rate_hz"),  # the sim board's rate must divide 1 kHz
        ({"backend": "slcan", "slcan_port_file": "/nonexistent/qube.port", "device_open_timeout_s": 0.2}, "slcan_port_file"),
        ({"backend": "slcan", "slcan_port": "/nonexistent/ttyQUBE"}, "cannot open"),
        ({"backend": "can", "can_channel": "no-board-here", "device_open_timeout_s": 0.3}, "no sample"),
    ],
)
def test_bad_parameters_or_an_unreachable_device_fail_configure_and_leave_it_unconfigured(harness, parameters, named):
    h = harness(**parameters)
    assert h.node.trigger_configure() == FAILURE
    assert named in h.node.last_error
    assert h.node.state_label == "unconfigured" and h.node.device is None
    assert h.node._state_machine.current_state[1] == "unconfigured"


def test_out_of_range_parameter_is_refused_when_declared(context):
    with pytest.raises(InvalidParameterValueException, match="voltage_limit_v"):
        PlantNode(context=context, parameter_overrides=[Parameter("voltage_limit_v", value=20.0)])


def test_control_rate_that_is_not_the_devices_fails_configure(harness):
    channel = f"plant-{uuid.uuid4().hex}"
    model = VirtualQube({"state_rate_hz": 200.0})
    runner = RealTimeRunner(model, PythonCanLink("virtual", channel))
    thread = runner.start_thread(20.0)
    try:
        h = harness(backend="can", can_channel=channel, control_rate_hz=100.0)
        assert h.node.trigger_configure() == FAILURE
        assert "control_rate_hz" in h.node.last_error and "200" in h.node.last_error
    finally:
        runner.stop.set()
        thread.join(timeout=5.0)
        runner.link.close()


def test_parameters_cannot_change_while_configured(harness):
    h = harness()
    assert h.node.trigger_configure() == SUCCESS
    result = h.node.set_parameters([Parameter("voltage_limit_v", value=5.0)])[0]
    assert not result.successful and "voltage_limit_v" in result.reason
    assert h.node.trigger_cleanup() == SUCCESS
    assert h.node.set_parameters([Parameter("voltage_limit_v", value=5.0)])[0].successful


# -- the loop ----------------------------------------------------------------------------------------


def test_active_node_publishes_the_hanging_pendulum_with_increasing_stamps(harness):
    h = harness()
    h.configure_and_activate()
    h.wait_samples(20)
    with h._lock:
        samples = list(h.samples)
    stamps = [stamp_nanoseconds(s.header.stamp) for s in samples]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert all(int(b.header.frame_id) > int(a.header.frame_id) for a, b in zip(samples, samples[1:]))
    last = samples[-1]
    assert list(last.name) == ["arm_joint", "pendulum_joint"]
    assert last.position[1] == pytest.approx(math.pi, abs=0.01) and abs(last.position[0]) < 0.01
    assert board(h).amplifier_on


def test_commands_answering_the_latest_sample_are_applied_on_the_device(harness):
    h = harness()
    h.configure_and_activate()
    h.answer_volts = 1.5
    wait_for(lambda: board(h).applied_voltage_v == pytest.approx(1.5), 5.0, "the board to apply 1.5 V")
    h.wait_samples(10)
    counts = gate_counts(h)
    assert counts["accepted"] >= 5 and counts["rejected"] == 0
    # The gate counts a command when it accepts it; the device thread counts it when the write
    # returns, a moment later: every accepted command is written, the last one just after.
    wait_for(lambda: h.node.commands_written >= counts["accepted"], 1.0, "the accepted commands to be written")
    assert board(h).amplifier_on


@pytest.mark.parametrize(
    ("make_command", "reason"),
    [
        (lambda latest: voltage_command(latest, math.nan), "non_finite"),
        (lambda latest: voltage_command(stamp_from_seconds(max(0.0, stamp_nanoseconds(latest) * 1e-9 - 0.5)), 1.0), "late"),
        (lambda latest: voltage_command(stamp_from_seconds(stamp_nanoseconds(latest) * 1e-9 + 60.0), 1.0), "unknown_stamp"),
        (lambda latest: voltage_command(latest, 20.0), "over_limit"),
        (lambda latest: JointState(header=voltage_command(latest, 1.0).header, name=["arm_joint"], effort=[1.0, 2.0]), "malformed"),
    ],
)
def test_stale_or_invalid_command_is_rejected_counted_and_zeroes_the_device(harness, make_command, reason):
    h = harness(voltage_limit_v=6.0)
    h.configure_and_activate()
    model = board(h)
    model.log_commands = True
    h.answer_volts = 2.0
    wait_for(lambda: model.applied_voltage_v == pytest.approx(2.0), 5.0, "the board to apply 2 V")
    h.answer_once = make_command  # one sample gets the bad command instead of its 2 V
    wait_for(lambda: gate_counts(h)[f"rejected_{reason}"] == 1, 5.0, f"a {reason} rejection")
    h.wait_samples(3)
    latched = [volts for _, _, volts in model.command_log]
    first = latched.index(2.0)
    assert 0.0 in latched[first:], "the rejection did not put 0 V on the board"
    if reason in ("non_finite", "over_limit"):
        # The armed sender itself is broken: 0 V until the supervisor arms again.
        assert h.node.gate.disarmed == "invalid_command" and model.applied_voltage_v == 0.0 and model.amplifier_on
        assert h.node.arm()[0]
        wait_for(lambda: model.applied_voltage_v == pytest.approx(2.0), 5.0, "2 V again after the arm")
        return
    assert gate_counts(h)["rejected"] == 1 and model.amplifier_on and model.applied_voltage_v == pytest.approx(2.0)


def test_without_commands_missing_samples_are_counted_and_the_node_feeds_the_board_zeros(harness):
    h = harness(missing_commands_to_zero=3)
    h.configure_and_activate()
    h.wait_samples(30)  # 300 ms of device time: six watchdog periods without a policy
    counts = gate_counts(h)
    assert counts["missing"] >= 25 and counts["consecutive_missing"] >= 25 and counts["accepted"] == 0
    assert h.node.zeros_written >= counts["missing"] - 3
    model = board(h)
    assert model.applied_voltage_v == 0.0
    assert model.amplifier_on and model.counters.watchdog_trips == 0  # the zeros kept the watchdog fed
    wait_for(lambda: any(s.level == DiagnosticStatus.WARN for s in h.diagnostics), 2.0, "a WARN diagnostic")


def test_activate_publishes_a_first_joint_state_before_enable_and_ignores_its_answer(harness):
    """Fast DDS may sleep 333 ms in the first message to a participant (its shared-memory port check):
    that message goes out before the amplifier is on. A policy's answer to it is a command for the
    inactive node (ignored and counted), never a rejection, and never reaches the board."""
    h = harness()
    assert h.node.trigger_configure() == SUCCESS, h.node.last_error
    model = board(h)
    model.log_commands = True
    device = h.node.device
    at_enable: list[tuple[int, bool]] = []
    enable = device.enable

    def recording_enable():
        at_enable.append((h.node.samples_published, model.amplifier_on))
        return enable()

    device.enable = recording_enable
    received: list[JointState] = []

    def answer_the_first(msg: JointState) -> None:  # a policy that answers only the first sample, with 1 V
        received.append(msg)
        if len(received) == 1:
            h.commands.publish(voltage_command(msg.header.stamp, 1.0))

    every_sample = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
    h.probe.create_subscription(JointState, JOINT_STATES_TOPIC, answer_the_first, every_sample)
    wait_for(lambda: h.commands.get_subscription_count() > 0, 10.0, "the command subscription to match")
    wait_for(lambda: h.node._joint_pub.get_subscription_count() > 1, 10.0, "both probes to match joint_states")
    assert h.node.trigger_activate() == SUCCESS, h.node.last_error
    assert at_enable == [(1, False)]  # one joint state out, amplifier still off, when enable began
    wait_for(lambda: h.node.intake.ignored_inactive >= 1, 5.0, "the answer to the first sample to be ignored")
    pre_enable = h.node.intake.pre_enable_stamp_ns
    assert stamp_nanoseconds(received[0].header.stamp) == pre_enable
    # The same answer arriving now, with the node active, is still ignored (not rejected).
    ignored = h.node.intake.ignored_inactive
    late_answer = voltage_command(Time(sec=pre_enable // 10**9, nanosec=pre_enable % 10**9), 1.0)
    h.node._on_command(late_answer)
    assert h.node.intake.ignored_inactive == ignored + 1
    h.wait_samples(10)
    assert gate_counts(h)["rejected"] == 0
    assert 1.0 not in [volts for _, _, volts in model.command_log] and model.amplifier_on


def test_deactivate_commands_zero_volts_and_turns_the_amplifier_off(harness):
    h = harness()
    h.configure_and_activate()
    h.answer_volts = 3.0
    wait_for(lambda: board(h).applied_voltage_v == pytest.approx(3.0), 5.0, "the board to apply 3 V")
    assert h.node.trigger_deactivate() == SUCCESS
    model = board(h)
    assert not model.amplifier_on
    count = h.sample_count()
    h.node.device.read()  # the board keeps running: its next physics step has 0 V
    assert model.applied_voltage_v == 0.0
    time.sleep(0.1)
    assert h.sample_count() <= count + 1  # no samples from an inactive node (one may be in flight)
    assert h.node.trigger_cleanup() == SUCCESS and h.node.device is None


def test_a_device_fault_ends_at_zero_volts_with_an_error_diagnostic_and_the_node_inactive(harness):
    h = harness()
    h.configure_and_activate()
    h.answer_volts = 2.0
    model = board(h)
    wait_for(lambda: model.applied_voltage_v == pytest.approx(2.0), 5.0, "the board to apply 2 V")
    model.advance = lambda now_s: []  # the board falls silent (bus-off): the next read times out
    wait_for(lambda: h.node.state_label == "inactive", 5.0, "the node to deactivate itself")
    assert "DeviceTimeoutError" in h.node.fault
    assert not model.amplifier_on and model._latched_voltage == 0.0
    wait_for(lambda: any(s.level == DiagnosticStatus.ERROR for s in h.diagnostics), 2.0, "an ERROR diagnostic")
    error = next(s for s in h.diagnostics if s.level == DiagnosticStatus.ERROR)
    assert "DeviceTimeoutError" in error.message
    # state_label is set inside on_deactivate; rclpy's state machine leaves "deactivating" only after
    # the callback returns, a moment later on a loaded machine
    wait_for(lambda: h.node._state_machine.current_state[1] == "inactive", 2.0, "the lifecycle to reach inactive")


def test_diagnostics_carry_the_gate_and_link_counters(harness):
    h = harness(diagnostics_period_s=0.1)
    h.configure_and_activate()
    h.answer_volts = 0.5
    h.wait_samples(20)
    wait_for(lambda: any(dict((v.key, v.value) for v in s.values).get("lifecycle_state") == "active"
                         and int(dict((v.key, v.value) for v in s.values)["gate_accepted"]) > 0 for s in h.diagnostics),
             3.0, "a diagnostic with accepted commands")  # fmt: skip
    status = h.diagnostics[-1]
    values = {v.key: v.value for v in status.values}
    assert status.hardware_id == "sim"
    for key in ("gate_rejected", "gate_late", "gate_missing", "link_commands_sent", "link_timeouts", "amplifier_on"):
        assert key in values


@pytest.mark.flaky(reruns=1)
@pytest.mark.realtime  # a wall-clock rate: out of `make test` (a loaded machine misses it), in `make test-realtime`
def test_the_loop_runs_near_1_khz_with_the_board_simulated_in_this_process(harness, stall_monitor):
    """The sim board's physics (about 0.25 ms per sample here) and the probe answering every sample
    share this process and its GIL with the node, on a machine that runs other jobs, so the bounds
    are loose; the node's own work per sample is a small part of the period."""
    h = harness(control_rate_hz=1000.0, command_max_age_s=0.005, missing_commands_to_zero=20)
    h.configure_and_activate()
    h.answer_volts = 0.2
    start, published = time.monotonic(), h.node.samples_published
    time.sleep(2.0)
    rate = (h.node.samples_published - published) / (time.monotonic() - start)
    counts = gate_counts(h)
    print(f"\n1 kHz: {rate:.0f} samples/s published, {counts['accepted']} of {counts['samples']} answered and applied")
    assert h.node.state_label == "active" and not h.node.fault
    assert rate > 600.0
    assert counts["accepted"] > 0.25 * counts["samples"] and counts["rejected"] == 0


# -- the can backend against the virtual QUBE in real time ---------------------------------------------


def test_can_backend_against_the_virtual_qube_applies_commands_and_deactivates_to_zero(harness):
    channel = f"plant-{uuid.uuid4().hex}"
    model = VirtualQube({"state_rate_hz": 250.0})
    runner = RealTimeRunner(model, PythonCanLink("virtual", channel))
    thread = runner.start_thread(30.0)
    try:
        h = harness(backend="can", can_interface="virtual", can_channel=channel, control_rate_hz=250.0)
        h.configure_and_activate()
        h.wait_samples(20)
        assert h.latest_sample().position[1] == pytest.approx(math.pi, abs=0.01)
        h.answer_volts = 1.0
        wait_for(lambda: model.applied_voltage_v == pytest.approx(1.0), 5.0, "the board to apply 1 V")
        assert model.amplifier_on and gate_counts(h)["accepted"] > 0
        assert h.node.trigger_deactivate() == SUCCESS
        wait_for(lambda: not model.amplifier_on and model.applied_voltage_v == 0.0, 1.0, "0 V, amplifier off")
        assert model.counters.watchdog_trips == 0
    finally:
        runner.stop.set()
        thread.join(timeout=5.0)
        runner.link.close()


# -- only the armed policy moves the motor -------------------------------------------------------


def keyed_harness(harness, tmp_path, **parameters):
    key_file = tmp_path / "command.key"
    write_key_file(key_file)
    return harness(CommandSigner(read_key_file(key_file)), command_key_file=str(key_file), **parameters)


def test_nothing_moves_the_motor_before_the_supervisor_arms(harness):
    h = harness()
    h.configure_and_activate(arm=False)
    h.answer_volts = 1.5
    h.wait_samples(20)
    counts = gate_counts(h)
    assert counts["accepted"] == 0 and counts["rejected_disarmed"] >= 10
    assert board(h).applied_voltage_v == 0.0
    assert h.node.arm()[0]
    wait_for(lambda: board(h).applied_voltage_v == pytest.approx(1.5), 5.0, "the board to apply 1.5 V once armed")


def test_a_foreign_sender_with_valid_stamps_never_moves_the_motor(harness, tmp_path):
    """The fault campaign's spoofer: +12 V answering every sample with the right stamp, first."""
    h = keyed_harness(harness, tmp_path, voltage_limit_v=12.0)
    h.configure_and_activate()
    model = board(h)
    model.log_commands = True
    h.answer_volts = 1.0  # the armed policy (signed)
    wait_for(lambda: model.applied_voltage_v == pytest.approx(1.0), 5.0, "the board to apply the policy's 1 V")
    accepted_before = gate_counts(h)["accepted"]
    h.spoof_volts = 12.0  # answers every sample before the policy does
    h.wait_samples(20)
    # A forged tag (another key) and a replay of a signed command are refused alike.
    forged = CommandSigner(bytes(32)).sign(stamp_nanoseconds(h.latest_sample().header.stamp), 12.0)
    h.commands.publish(voltage_command(h.latest_sample().header.stamp, 12.0, tag=forged))
    h.wait_samples(5)
    assert 12.0 not in [volts for _, _, volts in model.command_log]
    assert h.node.intake.unauthenticated >= 5
    counts = gate_counts(h)
    # ignored, not given to the gate: the policy's answers to the same samples still pass
    assert counts["rejected"] == 0 and counts["accepted"] >= accepted_before + 15
    assert model.applied_voltage_v == pytest.approx(1.0)


def test_a_policy_cutoff_reaches_the_plant_and_holds_until_the_supervisor_arms(harness, tmp_path):
    h = keyed_harness(harness, tmp_path)
    h.configure_and_activate()
    h.answer_volts = 2.0
    wait_for(lambda: board(h).applied_voltage_v == pytest.approx(2.0), 5.0, "the board to apply 2 V")
    h.answer_flags = FLAG_CUTOFF  # the policy latched: its (signed) commands say so
    wait_for(lambda: h.node.gate.disarmed == "policy_cutoff", 5.0, "the plant to disarm on the policy's cutoff")
    h.wait_samples(3)
    assert board(h).applied_voltage_v == 0.0
    assert not h.node.arm()[0]  # refused while the policy says it is latched
    h.answer_flags = 0  # the policy was re-armed; the plant is not yet
    h.wait_samples(10)
    assert board(h).applied_voltage_v == 0.0 and h.node.gate.disarmed == "policy_cutoff"
    assert h.node.arm()[0]
    wait_for(lambda: board(h).applied_voltage_v == pytest.approx(2.0), 5.0, "2 V again after the arm")


def test_a_command_stream_that_stopped_does_not_resume_by_itself(harness, tmp_path):
    """SIGSTOP of the policy: its commands stop for longer than max_command_gap_s, then resume."""
    h = keyed_harness(harness, tmp_path, max_command_gap_s=0.05)
    h.configure_and_activate()
    h.answer_volts = 2.0
    wait_for(lambda: board(h).applied_voltage_v == pytest.approx(2.0), 5.0, "the board to apply 2 V")
    h.answer_volts = None
    h.wait_samples(15)  # 150 ms of device time without a command
    assert h.node.gate.disarmed == "command_stream_gap" and board(h).applied_voltage_v == 0.0
    h.answer_volts = 2.0
    h.wait_samples(20)
    assert board(h).applied_voltage_v == 0.0 and gate_counts(h)["rejected_disarmed"] >= 10
    assert board(h).amplifier_on  # the node kept feeding the watchdog with its own 0 V
    assert h.node.arm()[0]
    wait_for(lambda: board(h).applied_voltage_v == pytest.approx(2.0), 5.0, "2 V again after the arm")


# -- tools joining the domain mid-run ---------------------------------------------------------------


def periods_without_a_command(command_log: list[tuple[int, float, float]], period_s: float) -> int:
    """Board periods in which no command latched, from the board's (counter, time, volts) log."""
    times = [t for _, t, _ in command_log]
    return sum(max(0, round((b - a) / period_s) - 1) for a, b in zip(times, times[1:]))


JOINS = 20


def join_and_leave(index: int) -> int:
    """One participant (a Context of its own, the domain and localhost discovery from the
    environment: conftest) subscribes to joint_states and voltage_command, spins 100 ms (up to
    0.5 s while nothing came), leaves.
    Returns how many messages it got."""
    with rclpy_context() as ctx:
        joiner = Node(f"joiner_{index}_{uuid.uuid4().hex[:6]}", context=ctx)
        got: list[JointState] = []
        joiner.create_subscription(JointState, JOINT_STATES_TOPIC, got.append, LOOP_QOS)
        joiner.create_subscription(JointState, VOLTAGE_COMMAND_TOPIC, got.append, LOOP_QOS)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(joiner)
        # ~100 ms, longer (up to 0.5 s) until the first message if discovery is slow (a loaded machine)
        start = time.monotonic()
        while time.monotonic() < start + (0.1 if got else 0.5):
            executor.spin_once(timeout_sec=0.01)
        executor.shutdown()
        joiner.destroy_node()
        return len(got)


JOINER_PROCESS = (
    "import sys, test_plant_node as t\n"
    "print(sum(t.join_and_leave(k) for k in range(int(sys.argv[1]))))\n"
)


# Wall-clock: the board runs in real time in this process, sharing its GIL with the node, and in
# the full suite on a loaded machine it missed its 250 Hz (a plant fault) with no join to blame; in
# `make test` the mechanism is tested on the simulated clock instead (tests/test_plant_loop.py: a
# publish blocked for 200 ms does not stop the device writes), and bench/fault_campaign.py case 7
# joins a live bringup.
@pytest.mark.realtime
@pytest.mark.parametrize("where", ["another process", "this process"])
def test_participants_joining_and_leaving_the_domain_do_not_disturb_the_loop(harness, stall_monitor, where):
    """Issue 18: a node joining mid-run (a foreign node, a subscriber to every topic) stalled the
    plant past the board's 50 ms watchdog in 2 of 6 runs. Here 20 participants, one after another,
    subscribe to joint_states and voltage_command, spin 100 ms and leave, while a policy answers
    every sample; the board runs in real time. In this process rclpy holds the GIL while it makes
    and deletes a participant (tens of ms), which stalls every thread here, the board's included
    (so its watchdog excuses it): periods without a command are then counted, not asserted."""
    rate = 250.0
    channel = f"plant-{uuid.uuid4().hex}"
    model = VirtualQube({"state_rate_hz": rate})
    runner = RealTimeRunner(model, PythonCanLink("virtual", channel))
    thread = runner.start_thread(60.0)
    try:
        h = harness(backend="can", can_interface="virtual", can_channel=channel, control_rate_hz=rate)
        h.configure_and_activate()
        h.answer_volts = 0.5
        wait_for(lambda: model.applied_voltage_v == pytest.approx(0.5), 5.0, "the board to apply 0.5 V")
        model.log_commands = True
        if where == "this process":
            received = sum(join_and_leave(k) for k in range(JOINS))
        else:
            result = subprocess.run([sys.executable, "-c", JOINER_PROCESS, str(JOINS)], cwd=Path(__file__).parent,
                                    capture_output=True, text=True, timeout=120)  # fmt: skip
            assert result.returncode == 0, result.stderr[-2000:]
            received = int(result.stdout.split()[-1])
        h.wait_samples(10)
        missed = periods_without_a_command(list(model.command_log), 1.0 / rate)
        print(f"\n{JOINS} joins from {where} at {rate:g} Hz: {missed} of {len(model.command_log)} board periods "
              f"without a command, {received} messages to the joiners, {h.node.loop.samples_overwritten} samples "
              f"overwritten, watchdog trips {model.counters.watchdog_trips}, worst stall here "
              f"{stall_monitor.worst_s * 1e3:.1f} ms")  # fmt: skip
        assert received > 0  # the joiners did match the loop's topics
        assert model.counters.watchdog_trips == 0 and model.amplifier_on
        assert h.node.state_label == "active" and not h.node.fault
        assert h.node.trigger_deactivate() == SUCCESS
    finally:
        runner.stop.set()
        thread.join(timeout=5.0)
        runner.link.close()

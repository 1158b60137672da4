"""End-to-end cutoffs across processes (issue 5): the virtual QUBE board, the plant node, the policy
node and the recorder each run as their own process, started and driven by ``Bringup``; one test per
cutoff. Each test triggers its cutoff while the shipped swing-up actor drives the board, and asserts
on **the board's own record** (``device.json``: every command it latched, and every change of its
amplifier state) that the voltage it applies reaches 0 V within a stated time of the trigger and
stays 0 V until the end of the run, or until the test re-arms the policy node.

Times are device time (the board's clock, which also stamps every sample): a host-time trigger (a
signal sent, a message published) is converted with ``start_monotonic_s``, the host's
``time.monotonic()`` at device time 0. "Applied" means latched by the board with the amplifier on; a
switch-off (command, watchdog) applies 0 V at once.

Each test takes 7–13 s of wall time (process start-up and discovery dominate) and has a ROS domain
of its own (170..177). Timing: every wait is bounded and generous; the stated times carry a 20 ms
margin for a loaded 2-core machine; the board's watchdog and the plant's HAL limits are 200 ms here
(``TOLERANT``) so that a scheduling stall does not fault the loop before the trigger. The loop is
still real time across processes: a longer stall can fail a test through the plant node faulting
(the failure names the fault); when the board's own loop or this process measurably stalled more
than 40 ms, conftest's ``stall_monitor`` reports such a failure as a skip with the stall in the
reason. The trigger sample of a policy cutoff is read from the policy node's cutoff diagnostic
(``last_stamp_s``), which Bringup's node receives reliably; the bag is not used, as a recorder that
matched the policy node's publishers late (measured: not within a 1.5 s run) misses the cutoff.

The plant node used to write nothing for 333 ms right after it enabled the amplifier, now and
then (about once in ten runs of one test), and the run ended in a board watchdog fault. Found: the
device thread's first joint_states publish slept in Fast DDS's health check of the subscriber's
shared-memory port (docs/ros2.md, plant node, activate). The plant now sends its first joint
state before enable; these tests ran 15 times in a row (120 tests) without a failure and are no
longer re-run.
"""

from __future__ import annotations

import json
import math
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from conftest import bringup_environment

rclpy = pytest.importorskip("rclpy")

from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from lifecycle_msgs.msg import State, Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from rl_hil_nodes.bringup import Bringup, BringupConfig, RunFailed  # noqa: E402
from rl_hil_nodes.messages import JOINT_STATES_TOPIC, LOOP_QOS, stamp_nanoseconds  # noqa: E402
from rl_hil_nodes.run_description import BOARD_PRIORITY  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RATE_HZ = 100.0
PERIOD_S = 1.0 / RATE_HZ
WAIT_S = 15.0
"""Bound on any wait for an event in a test (a healthy one takes milliseconds to a second)."""
OBSERVE_S = 1.0
"""How long a test watches after the cutoff that the voltage stays 0 [s]."""
RELAXED = {"deadline_s": 0.05, "max_sample_gap_s": 0.5}
"""Policy timing limits for the tests not about timing: a loaded machine must not trip
``missed_deadline`` or ``stale_sample`` before the cutoff under test (the defaults are 5 ms, 50 ms)."""
BOARD_WATCHDOG_S = 0.2
"""The board's watchdog in these tests (the QUBE's is 50 ms; tests/test_virtual_qube.py checks that
timing on an explicit clock)."""
TOLERANT = {
    "device": {"watchdog_timeout_s": BOARD_WATCHDOG_S},
    "plant_node": {"read_timeout_s": BOARD_WATCHDOG_S, "max_sample_age_s": BOARD_WATCHDOG_S},
}
"""The board's watchdog and the plant's HAL limits at 200 ms instead of 50 ms: with 50 ms, scheduling
stalls on the loaded machine (the board's loop measured 34 ms and 103 ms late; a plant write timing
out) faulted the loop before the cutoff under test in 5 of ~40 runs. The policy cutoffs' 0 V comes
by command and the plant gate's by its own writes, so their stated times do not depend on these
limits; the watchdog's stated time is derived from ``BOARD_WATCHDOG_S``."""

# -- stated times (device time from the trigger until the board applies 0 V for good) ----------
LOOP_CUTOFF_S = 2 * PERIOD_S + 0.020
"""A policy cutoff on a sample (arm limit, voltage band, non-finite, out of order): the answer to the
trigger sample is already 0 V, so the first command the board latches after it is 0 V. It arrives one
loop latency later (sample → policy → plant → board: ~3 ms measured); at worst the plant's device
thread is blocked in ``read()`` and writes it right after the next sample (one period). Two periods
plus 20 ms of scheduling margin."""
WATCHDOG_S = BOARD_WATCHDOG_S + 0.001 + 0.040
"""Nothing reaches the board any more (plant paused or killed): the last command was latched before
the trigger, and the board's watchdog (``BOARD_WATCHDOG_S`` without a valid command, checked every
1 ms physics tick) switches the amplifier off. The timeout + one tick + 40 ms for the board's own
tick lateness (SCHED_FIFO, yet measured up to 34 ms late here; a later one is a stall that conftest's
``stall_monitor`` reports)."""
PLANT_GATE_S = 2 * PERIOD_S + 0.020
"""The policy node is gone: the sample after the first unanswered one makes the plant write 0 V
itself (``missing_commands_to_zero`` = 1), within two periods of the last command; plus 20 ms."""


# -- the board's record -------------------------------------------------------------------------


@dataclass(frozen=True)
class BoardRecord:
    """What the virtual QUBE latched, from its ``device.json`` (device time [s], volts [V])."""

    start_monotonic_s: float
    commands: list[tuple[float, float]]
    """(device time latched, volts) of every valid command; 0 V while the amplifier was off."""
    amplifier: list[tuple[float, bool, str]]
    """(device time, on after, cause) of every change of the amplifier state."""

    @classmethod
    def load(cls, run_dir: Path) -> BoardRecord:
        data = json.loads((run_dir / "device.json").read_text())
        return cls(
            start_monotonic_s=float(data["start_monotonic_s"]),
            commands=[(float(t), float(v)) for _, t, v in data["commands"]],
            amplifier=[(float(t), bool(on), str(cause)) for t, on, cause in data["amplifier_events"]],
        )

    def device_time(self, host_monotonic_s: float) -> float:
        return host_monotonic_s - self.start_monotonic_s

    def applied(self) -> list[tuple[float, float]]:
        """(device time, volts applied from then on), in time order: the commands, and 0 V at each
        switch-off (a switch-off at the same instant as a command precedes it: the board runs its
        watchdog on the tick before it takes the command)."""
        events = [(t, 0, v) for t, v in self.commands] + [(t, -1, 0.0) for t, on, _ in self.amplifier if not on]
        return [(t, v) for t, _, v in sorted(events)]

    def nonzero(self, start_s: float, end_s: float = math.inf) -> list[tuple[float, float]]:
        return [(t, v) for t, v in self.applied() if start_s <= t <= end_s and v != 0.0]


def zero_for_good(record: BoardRecord, until_s: float = math.inf) -> float:
    """Device time from which the applied voltage is 0 V through ``until_s`` (-inf: never non-zero).
    Fails if it is still non-zero at ``until_s`` (or at the end of the record)."""
    applied = [(t, v) for t, v in record.applied() if t <= until_s]
    last = max((i for i, (_, v) in enumerate(applied) if v != 0.0), default=None)
    if last is None:
        return -math.inf
    assert last + 1 < len(applied), f"the board still applies {applied[last][1]:+.3f} V at the end ({applied[last]})"
    return applied[last + 1][0]


def assert_zero_within(
    record: BoardRecord, trigger_s: float, stated_s: float, label: str, until_s: float = math.inf
) -> float:
    """The applied voltage is 0 V from at most ``stated_s`` after ``trigger_s`` (device times) until
    ``until_s``; returns the measured time to 0 V [s] (0 if it already was)."""
    zero_s = zero_for_good(record, until_s)
    measured = max(0.0, zero_s - trigger_s)
    print(f"\n{label}: 0 V applied {measured * 1e3:.1f} ms after the trigger (stated {stated_s * 1e3:.0f} ms)")
    late = record.nonzero(trigger_s + stated_s, until_s)
    assert measured <= stated_s, f"{label}: 0 V {measured * 1e3:.1f} ms after the trigger; non-zero later: {late[:5]}"
    assert not late
    return measured


# -- driving a run ------------------------------------------------------------------------------


class Run:
    """One ``Bringup`` run for a test, plus the test's handles on the graph (via ``bringup.node``)."""

    def __init__(self, bringup: Bringup, stall_monitor, rig=None) -> None:
        self.bringup = bringup
        self.stall_monitor = stall_monitor
        self.rig = rig
        """The virtual QUBE-Servo 2 USB of a ``board="quanser"`` run (None: the virtual board's run)."""
        self.record: BoardRecord | None = None
        self.exit_codes: dict[str, int | None] = {}
        self.latest: JointState | None = None
        """The newest joint_states sample this process saw."""
        self.stopped_children: set[str] = set()
        self.cutoff_stamps: dict[str, float] = {}
        """Latched reason → the policy node's newest sample stamp [s] in the diagnostic that reported
        it: for a cutoff on a sample, that sample's stamp (device time)."""
        on_diagnostics = bringup._on_diagnostics  # bound by Bringup.start to its subscription

        self.plant_error_at: float | None = None
        """Host time (time.monotonic) this process received the plant node's first ERROR diagnostic."""

        def keep_cutoffs(msg) -> None:
            for status in msg.status:
                values = {kv.key: kv.value for kv in status.values}
                if status.name.endswith("plant_node") and status.level == DiagnosticStatus.ERROR:
                    if self.plant_error_at is None:
                        self.plant_error_at = time.monotonic()
                reason, stamp = values.get("latched_reason"), values.get("last_stamp_s")
                if status.name.endswith("policy_node") and reason and stamp and reason not in self.cutoff_stamps:
                    self.cutoff_stamps[reason] = float(stamp)
            on_diagnostics(msg)

        bringup._on_diagnostics = keep_cutoffs

    @property
    def node(self):
        return self.bringup.node

    def listen_to_samples(self) -> None:
        def keep(msg: JointState) -> None:
            self.latest = msg

        self.node.create_subscription(JointState, JOINT_STATES_TOPIC, keep, LOOP_QOS)
        self.wait_for(lambda: self.latest is not None, "a joint_states sample in the test")

    def until(self, condition: Callable[[], bool], timeout_s: float) -> bool:
        """Spin (watching the children) until ``condition()`` (True) or ``timeout_s`` (False)."""
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() >= deadline:
                return False
            self.watch(0.01)
        return True

    def wait_for(self, condition: Callable[[], bool], what: str, timeout_s: float = WAIT_S) -> None:
        assert self.until(condition, timeout_s), f"timed out after {timeout_s} s waiting for {what}"

    def watch(self, seconds: float) -> None:
        """Spin and watch the children for ``seconds``. A child dying or the plant node faulting is a
        RunFailed: the run is stopped first, so that the board's record tells whether the machine
        stalled (``stall_monitor``) before the failure is reported."""
        try:
            self.bringup.supervise(seconds)
        except RunFailed:
            self.stop()
            raise

    def call(self, service_type, name: str, request):
        client = self.node.create_client(service_type, name)
        try:
            self.wait_for(client.service_is_ready, name)
            future = client.call_async(request)
            self.wait_for(future.done, f"the answer of {name}")
            return future.result()
        finally:
            self.node.destroy_client(client)

    def rearm(self) -> Trigger.Response:
        """The supervisor's two steps: re-arm the policy node, then (if it took) arm the plant node,
        whose gate disarmed on the policy's cutoff. The plant refuses until the policy's first
        command after the rearm says it is no longer latched: retried for up to 1 s."""
        answer = self.call(Trigger, "/policy_node/rearm", Trigger.Request())
        if answer.success:
            deadline = time.monotonic() + 1.0
            while not (armed := self.call(Trigger, "/plant_node/arm", Trigger.Request())).success:
                assert time.monotonic() < deadline, f"the plant refused to arm: {armed.message}"
                time.sleep(0.02)
        return answer

    def lifecycle_state(self, node_name: str) -> int:
        return self.call(GetState, f"/{node_name}/get_state", GetState.Request()).current_state.id

    def signal_child(self, name: str, sig: int) -> float:
        """Send ``sig`` to a child; returns the host time (time.monotonic) just before."""
        process = self.bringup.children[name].process
        now = time.monotonic()
        os.kill(process.pid, sig)
        if sig == signal.SIGSTOP:
            self.stopped_children.add(name)
        elif sig == signal.SIGCONT:
            self.stopped_children.discard(name)
        return now

    def publisher_matched(self, publisher, topic: str) -> bool:
        """Every subscription of ``topic`` (the policy node's and the recorder's) matched ``publisher``."""
        wanted = self.node.count_subscribers(topic)
        return wanted >= 2 and publisher.get_subscription_count() >= wanted

    def stop(self) -> BoardRecord:
        """Stop the run (once) and read the board's record; its worst tick lateness goes to the
        stall monitor (a board stalled past its 50 ms watchdog fails the loop, not the cutoff)."""
        if self.record is not None:
            return self.record
        for name in list(self.stopped_children):
            self.signal_child(name, signal.SIGCONT)
        self.bringup.stop()
        if self.rig is not None:
            self.rig.stop()  # writes device.json, as the virtual board does when bringup stops it
        self.exit_codes = {name: child.process.returncode for name, child in self.bringup.children.items()}
        print(f"\nexit codes: {self.exit_codes}")
        stats = json.loads((self.bringup.run_dir / "device.json").read_text())
        self.stall_monitor.note(float(stats["run"]["jitter_max_us"]) * 1e-6)
        self.record = BoardRecord.load(self.bringup.run_dir)
        return self.record


@pytest.fixture
def start_run(tmp_path, monkeypatch, stall_monitor, quanser_board):
    """``start_run(domain_id, **BringupConfig fields)`` → a started :class:`Run` (or RunFailed);
    always stopped at teardown, the environment Bringup changes restored. ``board="quanser"``: the
    plant node drives the virtual QUBE-Servo 2 USB through the HIL SDK double (backend quanser)
    instead of the virtual board over slcan; ``device`` then configures that board (its
    ``watchdog_timeout_s`` becomes the HIL watchdog's, ``board_watchdog_timeout_s``), and it writes
    the same record (``device.json``) at the end."""
    runs: list[Run] = []

    def start(domain_id: int, *, start: bool = True, board: str = "virtual", **fields) -> Run:
        bringup_environment(monkeypatch)
        device = dict(fields.pop("device", {})) if board == "quanser" else None
        if device is not None:
            hil = {"backend": "quanser", "board_watchdog_timeout_s": device.pop("watchdog_timeout_s", 0.05)}
            fields["plant_node"] = {**fields.get("plant_node", {}), **hil}
        config = BringupConfig(
            duration_s=5.0, control_rate_hz=fields.pop("control_rate_hz", RATE_HZ), output_dir=str(tmp_path),
            startup_timeout_s=30.0, domain_id=domain_id, **fields,
        )  # fmt: skip
        bringup = Bringup(config)
        rig = None
        if device is not None:
            rig = quanser_board(config=device, stats_json=bringup.paths.device_json, realtime_priority=BOARD_PRIORITY)
        run = Run(bringup, stall_monitor, rig)
        runs.append(run)
        if start:
            try:
                run.bringup.start()
            except RunFailed:
                run.stop()  # the board's record, for the stall monitor, before the failure is reported
                raise
        return run

    yield start
    for run in runs:
        try:
            run.stop()
        except Exception:  # noqa: BLE001 - teardown: the test has already reported its result
            pass


def assert_clean_exits(run: Run) -> None:
    """The board, the recorder and the plant node left with 0. The policy node is not checked: after
    its 0 V, its process still dies now and then on the way out (SIGABRT "malloc_consolidate():
    unaligned fastbin chunk", SIGSEGV; about 1 run in 8, rclpy's EventsExecutor, cf. ros2/rclpy#1644)
    — a known open bug that this file's subject, the 0 V, does not depend on; its code is printed."""
    codes = {name: code for name, code in run.exit_codes.items() if name != "policy_node"}
    assert all(code == 0 for code in codes.values()), run.exit_codes


def log_of(run: Run, child: str) -> str:
    return run.bringup.children[child].log_path.read_text(errors="replace")


def crafted_sample(template: JointState, stamp_ns: int, position: list[float] | None = None) -> JointState:
    msg = JointState()
    msg.header.stamp = Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)
    msg.header.frame_id = "crafted by the test"
    msg.name = list(template.name)
    msg.position = list(template.position) if position is None else position
    msg.velocity = list(template.velocity)
    msg.effort = list(template.effort)
    return msg


CRAFTED_ATTEMPTS = 5
"""joint_states is best effort: a crafted sample can be lost (seen once in ~30 runs on the loaded
machine); it is sent again, at most this many times, until the policy node reports a cutoff."""


def publish_crafted(run: Run, make: Callable[[JointState], JointState]) -> float:
    """Publish ``make(newest sample)`` on joint_states once every subscription matched, right after a
    real sample, until the policy node reports a cutoff (within 1 s of a message: it takes ms);
    returns the host time just before the message that was answered by the cutoff."""
    publisher = run.node.create_publisher(JointState, JOINT_STATES_TOPIC, LOOP_QOS)
    run.wait_for(lambda: run.publisher_matched(publisher, "/" + JOINT_STATES_TOPIC), "joint_states to match")
    for _ in range(CRAFTED_ATTEMPTS):
        seen = run.latest
        run.wait_for(lambda seen=seen: run.latest is not seen, "a fresh sample")
        msg = make(run.latest)
        now = time.monotonic()
        publisher.publish(msg)
        if run.until(lambda: bool(run.bringup.cutoffs_seen), 1.0):
            return now
    raise AssertionError(f"no cutoff after {CRAFTED_ATTEMPTS} crafted samples on {JOINT_STATES_TOPIC}")


# -- one test per cutoff --------------------------------------------------------------------------


def test_arm_limit_cuts_off_within_two_periods_and_holds(start_run):
    run = start_run(170, **TOLERANT, policy_node={**RELAXED, "arm_limit_deg": 20.0})
    run.wait_for(lambda: "arm_limit" in run.cutoff_stamps, "the arm-limit cutoff")
    run.watch(OBSERVE_S)
    record = run.stop()
    assert_clean_exits(run)
    assert run.bringup.cutoffs_seen == ["arm_limit"]
    stamp_s = run.cutoff_stamps["arm_limit"]
    assert record.nonzero(0.0, stamp_s), "the swing-up applied no voltage before the cutoff"
    assert_zero_within(record, stamp_s, LOOP_CUTOFF_S, "arm_limit")
    assert record.commands[-1][0] > stamp_s + OBSERVE_S - 0.5, "the plant stopped writing (0 V) to the board"


def test_voltage_band_cuts_off_within_two_periods_and_holds(start_run):
    # The shipped swing-up's first pushes ask for about 11.9 V (its tanh output never quite reaches
    # 12 V): a band of 11.5 V trips within the first few samples, so the motor gets at most a few
    # commands of voltage first. (At 11.95 V the band was tuned to an earlier agent's 11.92-11.96 V.)
    run = start_run(171, **TOLERANT, policy_node={**RELAXED, "voltage_band_v": 11.5})
    run.wait_for(lambda: "voltage_band" in run.cutoff_stamps, "the voltage-band cutoff")
    run.watch(OBSERVE_S)
    record = run.stop()
    assert_clean_exits(run)
    assert run.bringup.cutoffs_seen == ["voltage_band"]
    stamp_s = run.cutoff_stamps["voltage_band"]
    print(f"\nvoltage_band: {len(record.nonzero(0.0, stamp_s))} non-zero commands applied before the cutoff")
    assert_zero_within(record, stamp_s, LOOP_CUTOFF_S, "voltage_band")
    assert record.commands[-1][0] > stamp_s + OBSERVE_S - 0.5


def test_non_finite_observation_cuts_off_and_rearm_restores_voltage(start_run):
    run = start_run(172, **TOLERANT, policy_node=RELAXED)
    run.listen_to_samples()
    run.watch(0.3)  # swinging: voltage applied
    # Stamped 1.5 periods after the newest sample this process saw, so it is newer than anything the
    # policy node has seen even if this process is one sample behind it.
    ahead_ns = int(1.5 * PERIOD_S * 1e9)
    sent = publish_crafted(
        run, lambda s: crafted_sample(s, stamp_nanoseconds(s.header.stamp) + ahead_ns, [math.nan, math.pi])
    )
    run.watch(0.5)
    rearm_sent = time.monotonic()
    answer = run.rearm()  # the condition is gone: the samples since are finite
    rearm_answered = time.monotonic()
    run.watch(1.0)
    record = run.stop()
    assert_clean_exits(run)
    assert run.bringup.cutoffs_seen == ["non_finite_observation"]
    trigger = record.device_time(sent)
    assert record.nonzero(0.0, trigger), "no voltage was applied before the trigger"
    assert_zero_within(record, trigger, LOOP_CUTOFF_S, "non_finite_observation", until_s=record.device_time(rearm_sent))
    assert answer.success, answer.message
    assert record.nonzero(record.device_time(rearm_answered)), "rearm did not restore non-zero commands"


def test_stale_sample_plant_paused_watchdog_zeroes_and_rearm_is_refused_while_stale(start_run):
    # max_sample_gap_s 0.1: a loaded machine must not trip it before the pause (0.6 s) does.
    run = start_run(173, **TOLERANT, policy_node={"deadline_s": 0.05, "max_sample_gap_s": 0.1})
    run.watch(0.3)
    paused = run.signal_child("plant_node", signal.SIGSTOP)
    run.wait_for(lambda: "stale_sample" in run.bringup.cutoffs_seen, "the stale-sample cutoff", timeout_s=5.0)
    refused = run.rearm()  # still no samples: the condition holds
    run.watch(max(0.0, paused + 0.6 - time.monotonic()))
    run.signal_child("plant_node", signal.SIGCONT)
    try:
        # The plant node resumes behind a board whose watchdog tripped (and with samples older than
        # its HAL accepts): it may fault and deactivate itself, which ends the supervision.
        run.watch(OBSERVE_S)
    except RunFailed as error:
        print(f"\nafter SIGCONT: {error}")
    record = run.stop()
    assert_clean_exits(run)
    assert run.bringup.cutoffs_seen[0] == "stale_sample"
    assert not refused.success and "stale_sample" in refused.message, refused.message
    trigger = record.device_time(paused)
    assert record.nonzero(0.0, trigger), "no voltage was applied before the pause"
    assert_zero_within(record, trigger, WATCHDOG_S, "stale_sample (plant paused)")
    trips = [t for t, on, cause in record.amplifier if cause == "watchdog"]
    assert trips and trigger < trips[0] <= trigger + WATCHDOG_S, (trigger, record.amplifier)


def test_out_of_order_sample_cuts_off_and_rearm_restores_voltage(start_run):
    run = start_run(174, **TOLERANT, policy_node=RELAXED)
    run.listen_to_samples()
    run.watch(0.3)
    # Finite, within the limits, but stamped three periods before the newest sample seen here (so
    # before the newest one the policy node has seen, whatever the delivery order).
    sent = publish_crafted(
        run, lambda s: crafted_sample(s, stamp_nanoseconds(s.header.stamp) - int(3 * PERIOD_S * 1e9))
    )
    run.watch(0.5)
    rearm_sent = time.monotonic()
    answer = run.rearm()
    rearm_answered = time.monotonic()
    run.watch(1.0)
    record = run.stop()
    assert_clean_exits(run)
    assert run.bringup.cutoffs_seen == ["out_of_order_sample"]
    trigger = record.device_time(sent)
    assert record.nonzero(0.0, trigger)
    assert_zero_within(record, trigger, LOOP_CUTOFF_S, "out_of_order_sample", until_s=record.device_time(rearm_sent))
    assert answer.success, answer.message
    assert record.nonzero(record.device_time(rearm_answered)), "rearm did not restore non-zero commands"


@pytest.mark.parametrize(("board", "domain_id"), [("virtual", 175), ("quanser", 178)])
def test_policy_node_sigkill_plant_gate_then_board_watchdog_take_it_to_zero(start_run, board, domain_id):
    """Commands stop (the policy node killed: the plant node's gate), then the plant node is killed
    (the board's own watchdog: the virtual board's, or the HIL watchdog of the Quanser board)."""
    run = start_run(domain_id, board=board, **TOLERANT, policy_node=RELAXED)
    run.watch(0.5)
    killed = run.signal_child("policy_node", signal.SIGKILL)
    with pytest.raises(RunFailed, match="policy_node exited with code -9"):
        run.bringup.supervise(5.0)  # bringup's supervision sees the dead child at once
    time.sleep(OBSERVE_S)  # the plant node writes 0 V on every sample meanwhile
    plant_killed = run.signal_child("plant_node", signal.SIGKILL)  # now nothing writes: the watchdog
    run.bringup.children["plant_node"].process.wait(5.0)
    time.sleep(BOARD_WATCHDOG_S + 0.3)
    record = run.stop()
    trigger = record.device_time(killed)
    assert record.nonzero(0.0, trigger), "no voltage was applied before the kill"
    assert_zero_within(record, trigger, PLANT_GATE_S, "policy_node SIGKILL (plant gate)")
    # The plant kept the board fed with 0 V until it was killed; then the watchdog switched it off.
    plant_trigger = record.device_time(plant_killed)
    zeros = [t for t, v in record.commands if trigger + PLANT_GATE_S < t <= plant_trigger]
    assert len(zeros) >= 0.8 * OBSERVE_S / PERIOD_S, f"the plant wrote {len(zeros)} commands after the kill"
    trips = [t for t, on, cause in record.amplifier if cause == "watchdog"]
    assert trips and plant_trigger < trips[0] <= plant_trigger + WATCHDOG_S, (plant_trigger, record.amplifier)
    after_ms = (trips[0] - plant_trigger) * 1e3
    print(f"plant_node SIGKILL: board watchdog off {after_ms:.1f} ms after (stated {WATCHDOG_S * 1e3:.0f} ms)")


def assert_never_enabled(record: BoardRecord) -> None:
    assert not [event for event in record.amplifier if event[1]], f"the amplifier was switched on: {record.amplifier}"
    assert not record.nonzero(-math.inf), "a voltage was applied"


def configure(run: Run, node_name: str) -> bool:
    request = ChangeState.Request(transition=Transition(id=Transition.TRANSITION_CONFIGURE))
    return run.call(ChangeState, f"/{node_name}/change_state", request).success


def set_parameters(run: Run, node_name: str, **values) -> None:
    request = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()])
    results = run.call(SetParameters, f"/{node_name}/set_parameters", request).results
    assert all(r.successful for r in results), [r.reason for r in results]


def test_policy_node_invalid_parameters_refuse_configure_and_stay_unconfigured(start_run):
    # The board, the plant and the policy node run at 50 Hz; the shipped actor was trained at 100 Hz.
    run = start_run(176, start=False, control_rate_hz=50.0)
    with pytest.raises(RunFailed, match="policy_node refused to configure") as failure:
        run.bringup.start()
    assert "control_rate_hz" in str(failure.value)  # the end of the node's log, in the failure
    assert run.lifecycle_state("policy_node") == State.PRIMARY_STATE_UNCONFIGURED
    # A second bad value, on the same live node: a policy file that does not exist.
    set_parameters(run, "policy_node", control_rate_hz=100.0, policy_file="/no/such/policy.npz")
    assert not configure(run, "policy_node")
    assert run.lifecycle_state("policy_node") == State.PRIMARY_STATE_UNCONFIGURED
    record = run.stop()
    assert_clean_exits(run)
    log = log_of(run, "policy_node")
    assert "configure failed" in log and "control_rate_hz" in log
    assert "parameter policy_file: '/no/such/policy.npz' does not exist" in log
    assert_never_enabled(record)


def test_plant_node_invalid_parameters_refuse_configure_and_stay_unconfigured(start_run):
    # voltage_limit_v 0.0 is within the declared range [0, 12] but refused at configure (> 0 needed).
    run = start_run(177, start=False, plant_node={"voltage_limit_v": 0.0})
    with pytest.raises(RunFailed, match="plant_node refused to configure") as failure:
        run.bringup.start()
    assert "voltage_limit_v" in str(failure.value)
    assert run.lifecycle_state("plant_node") == State.PRIMARY_STATE_UNCONFIGURED
    # The backend is wired by bringup (slcan to the board); set a nonsense one on the live node.
    set_parameters(run, "plant_node", voltage_limit_v=12.0, backend="nonsense")
    assert not configure(run, "plant_node")
    assert run.lifecycle_state("plant_node") == State.PRIMARY_STATE_UNCONFIGURED
    record = run.stop()
    assert_clean_exits(run)
    log = log_of(run, "plant_node")
    assert "parameter voltage_limit_v must be > 0" in log
    assert "parameter backend must be one of" in log and "'nonsense'" in log
    assert_never_enabled(record)
    assert not run.bringup.cutoffs_seen  # the policy node never ran

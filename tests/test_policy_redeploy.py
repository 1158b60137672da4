"""Redeploying a policy without restarting the plant (``Bringup.redeploy``): deactivate → cleanup →
set ``policy_file`` (and exploration parameters) → configure → activate on the policy node alone.

- across processes (board, plant node, policy node started by ``Bringup``; no recorder): the shipped
  actor A drives the virtual QUBE, then actor B (A with its last layer scaled, so every output
  differs) is deployed while the plant node process keeps running and publishing its sample
  sequence; then B with a band that latches at once, and A again from the inactive state (still
  latched) until ``rearm_policy_if_latched``. Asserted on content: each phase's details are that
  policy's actor outputs on the very samples they answer, the exploration parameters set with B took
  effect, the board applied 0 V from A's last command to B's first and from the latch to the
  rearm, and the plant's sequence numbers went on.
- in process: a cutoff latched under A is still latched after redeploying B (configure does not
  clear it, activate does not re-enable the motor); only ``~/rearm`` does.

The cross-process test takes ~15 s (start-up and discovery dominate) in ROS domain 181. Its timing
limits are loose (board watchdog and plant HAL limits 200 ms, policy deadline 50 ms) so that a loaded
2-core machine does not fault the loop; nothing asserted depends on tight timing.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import bringup_environment

rclpy = pytest.importorskip("rclpy")

from lifecycle_msgs.msg import State  # noqa: E402
from lifecycle_msgs.srv import GetState  # noqa: E402
from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402
from test_policy_node import Probe  # noqa: E402 - the policy node tests' in-thread probe

from rl_hil.runtime.policy_runtime import PolicyRuntime  # noqa: E402
from rl_hil.safety import cutoff_code  # noqa: E402
from rl_hil_nodes.bringup import Bringup, BringupConfig, RunFailed  # noqa: E402
from rl_hil_nodes.messages import (  # noqa: E402
    JOINT_NAMES,
    JOINT_STATES_TOPIC,
    POLICY_DETAIL_TOPIC,
    RECORD_QOS,
    stamp_from_seconds,
    stamp_nanoseconds,
)
from rl_hil_nodes.policy_node import PolicyNode  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
POLICY_A = REPO / "models" / "ddpg_qube" / "policy.npz"
DOMAIN_ID = 181
RATE_HZ = 100.0
PERIOD_S = 1.0 / RATE_HZ
WAIT_S = 15.0
TOLERANT = {
    "device": {"watchdog_timeout_s": 0.2},
    "plant_node": {"read_timeout_s": 0.2, "max_sample_age_s": 0.2},
    "policy_node": {"deadline_s": 0.05, "max_sample_gap_s": 0.5},
}
"""As in tests/test_e2e_cutoffs.py: 200 ms board watchdog and plant HAL limits, loose policy timing."""
EXPLORATION = {"exploration_std_v": 0.5, "exploration_max_v": 1.0, "exploration_seed": 3}
"""Deployed with B: noise up to 1 V (clamped with the actor's volts to ±12 V; the band judges the actor alone)."""


def make_policy_b(path: Path) -> Path:
    """Actor B: A with its output layer scaled by 0.3 (tanh(0.3 z) ≠ tanh(z) wherever z ≠ 0)."""
    with np.load(POLICY_A, allow_pickle=False) as npz:
        arrays = {name: npz[name] for name in npz.files}
    arrays["layer_8_weight"] = arrays["layer_8_weight"] * np.float32(0.3)
    arrays["layer_8_bias"] = arrays["layer_8_bias"] * np.float32(0.3)
    with open(path, "wb") as handle:
        np.savez(handle, **arrays)
    return path


def board_applied(run_dir: Path) -> list[tuple[float, float]]:
    """(device time, volts applied from then on) from the board's device.json, time-ordered: every
    latched command and a 0 V at each switch-off of the amplifier."""
    data = json.loads((run_dir / "device.json").read_text())
    events = [(float(t), 0, float(v)) for _, t, v in data["commands"]]
    events += [(float(t), -1, 0.0) for t, on, _ in data["amplifier_events"] if not on]
    return [(t, v) for t, _, v in sorted(events)]


def wait_for(bringup: Bringup, condition, what: str, timeout_s: float = WAIT_S) -> None:
    """Spin bringup's node (watching the children: a dead one is a RunFailed) until ``condition()``."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out after {timeout_s} s waiting for {what}"
        bringup.supervise(0.02)


def lifecycle_state(bringup: Bringup, target: str) -> int:
    client = bringup.node.create_client(GetState, f"/{target}/get_state")
    try:
        wait_for(bringup, client.service_is_ready, f"/{target}/get_state")
        future = client.call_async(GetState.Request())
        wait_for(bringup, future.done, f"the state of {target}")
        return future.result().current_state.id
    finally:
        bringup.node.destroy_client(client)


def split_at_gaps(details: list[list[float]], gap_s: float) -> list[list[list[float]]]:
    """Details (in stamp order) cut where consecutive stamps are more than ``gap_s`` apart."""
    groups = [[details[0]]]
    for previous, current in zip(details, details[1:]):
        if current[0] - previous[0] > gap_s:
            groups.append([])
        groups[-1].append(current)
    return groups


def test_redeploy_swaps_the_policy_while_the_plant_keeps_running(tmp_path, monkeypatch):
    """Four phases on one plant session: A; redeploy B with exploration (from active); redeploy B with
    a 0.1 V band (latches at once); deactivate, redeploy A (from inactive): still latched; rearm."""
    policy_b = make_policy_b(tmp_path / "policy_b.npz")
    bringup_environment(monkeypatch)
    config = BringupConfig(
        duration_s=5.0, control_rate_hz=RATE_HZ, policy_file=str(POLICY_A), output_dir=str(tmp_path / "out"),
        startup_timeout_s=30.0, domain_id=DOMAIN_ID, record=False, **TOLERANT,
    )  # fmt: skip
    bringup = Bringup(config)
    samples: dict[int, tuple[int, tuple[float, float, float, float]]] = {}
    details: list[list[float]] = []
    try:
        bringup.start()
        node = bringup.node
        deep = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)

        def keep_sample(msg: JointState) -> None:
            state = (msg.position[0], msg.position[1], msg.velocity[0], msg.velocity[1])
            samples[stamp_nanoseconds(msg.header.stamp)] = (int(msg.header.frame_id), state)

        node.create_subscription(JointState, JOINT_STATES_TOPIC, keep_sample, deep)
        node.create_subscription(
            Float64MultiArray, POLICY_DETAIL_TOPIC, lambda m: details.append(list(m.data)), RECORD_QOS
        )
        plant = bringup.children["plant_node"].process
        plant_pid = plant.pid
        wait_for(bringup, lambda: len(details) >= 50 and len(samples) >= 50, "A's details and samples")
        # phase 2: B with exploration, redeployed from active
        count = len(details)
        bringup.redeploy(policy_b, **EXPLORATION)
        wait_for(bringup, lambda: len(details) >= count + 80, "B's details")
        # phase 3: B with a 0.1 V band: its first answer latches voltage_band
        bringup.redeploy(policy_b, voltage_band_v=0.1)
        wait_for(bringup, lambda: bringup.policy_latched == "voltage_band", "the voltage_band cutoff on diagnostics")
        count = len(details)
        wait_for(bringup, lambda: len(details) >= count + 20, "B's latched answers")
        bringup.deactivate_policy()
        with pytest.raises(RunFailed, match="latched on voltage_band and not active"):
            bringup.rearm_policy_if_latched()  # an inactive node cannot be re-armed
        # phase 4: A again, redeployed from inactive, the band back: the latch holds until rearm
        bringup.redeploy(POLICY_A, voltage_band_v=12.0)
        count = len(details)
        wait_for(bringup, lambda: len(details) >= count + 20, "A's latched answers")
        bringup.rearm_policy_if_latched()
        count = len(details)
        wait_for(bringup, lambda: len(details) >= count + 50, "A's answers after the rearm")
        assert plant.poll() is None and plant.pid == plant_pid, "the plant node process did not keep running"
        assert lifecycle_state(bringup, "plant_node") == State.PRIMARY_STATE_ACTIVE
    finally:
        try:
            bringup.stop()
        except RunFailed:
            pass
    assert bringup.plant_fault is None, bringup.plant_fault
    runtime_a = PolicyRuntime.load(POLICY_A, control_rate_hz=RATE_HZ)
    runtime_b = PolicyRuntime.load(policy_b, control_rate_hz=RATE_HZ)

    # Stamps are device time, increasing; each redeploy leaves a pause (the node was down).
    stamps = [round(d[0] * 1e9) for d in details]
    assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
    groups = split_at_gaps(details, 5 * PERIOD_S)
    assert len(groups) == 4, [(g[0][0], g[-1][0], len(g)) for g in groups]
    a_run, b_run, b_latched, a_again = groups
    print("\nphases (device time s, details): " + ", ".join(f"{g[0][0]:.2f}-{g[-1][0]:.2f} ({len(g)})" for g in groups))

    def checked(group, runtime, other) -> tuple[int, int]:
        """(answers whose sample this process saw and whose raw action is ``runtime``'s, of those
        how many differ from ``other``'s)."""
        matched = differs = 0
        for stamp_s, raw, *_ in group:
            seen = samples.get(round(stamp_s * 1e9))
            if seen is None:
                continue  # joint_states is best effort: this process may have missed that sample
            assert raw == pytest.approx(runtime.act(*seen[1])[0], abs=1e-9)
            differs += abs(other.act(*seen[1])[0] - raw) > 1e-3
            matched += 1
        return matched, differs

    for group, runtime, other in ((a_run, runtime_a, runtime_b), (b_run, runtime_b, runtime_a),
                                  (b_latched, runtime_b, runtime_a), (a_again, runtime_a, runtime_b)):  # fmt: skip
        matched, differs = checked(group, runtime, other)
        assert matched >= 0.5 * len(group), (matched, len(group))
        if runtime is runtime_b:
            assert differs >= 0.9 * matched, "B's answers look like A's"
    # A: no exploration, no cutoff. B: the exploration set with it (|noise| <= 1 V, clamped with the actor).
    assert all(d[4] == 0 and d[2] == pytest.approx(12.0 * d[1], abs=1e-9) for d in a_run)
    noise = np.array([d[2] - 12.0 * d[1] for d in b_run])
    assert np.all(np.abs(noise) <= EXPLORATION["exploration_max_v"] + 1e-9) and np.std(noise) > 0.05
    assert all(d[4] == 0 and d[3] == pytest.approx(min(max(d[2], -12.0), 12.0), abs=1e-12) for d in b_run)
    # The latch: from B's first answer with the 0.1 V band, through the redeploy of A, until the rearm.
    band = cutoff_code("voltage_band")
    assert b_latched[0][4] == band and all(d[4] == band and d[3] == 0.0 for d in b_latched)
    rearmed = next(i for i, d in enumerate(a_again) if d[4] == 0)
    assert rearmed >= 20 and all(d[4] == band and d[3] == 0.0 for d in a_again[:rearmed])
    assert all(d[4] == 0 for d in a_again[rearmed:]) and any(d[3] != 0.0 for d in a_again[rearmed:])

    # The plant's sample sequence went on across every swap (no restart); samples kept coming meanwhile.
    by_stamp = sorted(samples.items())
    sequences = [seq for _, (seq, _) in by_stamp]
    assert sequences == sorted(sequences) and len(set(sequences)) == len(sequences)
    for before, after in zip(groups, groups[1:]):
        gap_s = after[0][0] - before[-1][0]
        during = [s for s, _ in by_stamp if before[-1][0] * 1e9 < s < after[0][0] * 1e9]
        assert len(during) >= 0.5 * gap_s / PERIOD_S - 2, "the plant stopped publishing during a swap"

    # On the board: 0 V from (shortly after) A's last answer to B's first, and from the latch to the rearm.
    applied = board_applied(bringup.run_dir)
    margin = 2 * PERIOD_S + 0.02  # a command reaches the board up to a period or two after its sample
    for label, start_s, end_s in (
        ("A -> B", a_run[-1][0] + margin, b_run[0][0]),
        ("latched", b_latched[0][0] + margin, a_again[rearmed][0]),
    ):
        window = [(t, v) for t, v in applied if start_s < t < end_s]
        expected = max(1, int(0.5 * (end_s - start_s) / PERIOD_S))  # the plant zeroes every sample
        assert len(window) >= expected, f"{label}: the board latched {len(window)} commands, expected {expected}+"
        assert all(v == 0.0 for _, v in window), (label, [w for w in window if w[1] != 0.0][:5])
    assert any(v != 0.0 for t, v in applied if t >= b_run[0][0] + margin and t < b_latched[0][0]), (
        "B never moved the motor"
    )
    assert any(v != 0.0 for t, v in applied if t >= a_again[rearmed][0]), "the rearm did not restore voltage"


# -- in process: the latch survives the redeploy ----------------------------------------------------


class LocalLoop(Probe):
    """The policy node tests' probe (publishes joint_states, takes the answers, one executor in this
    thread; transitions run between spins), answering by stamp: a redeploy re-creates the node's
    publishers, so answers are matched to their sample rather than taken as the newest."""

    def spin_until(self, condition, timeout_s: float = WAIT_S) -> bool:
        return super().spin_until(condition, timeout_s)

    def configure_and_activate(self) -> None:
        assert self.node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert self.spin_until(lambda: self.pub.get_subscription_count() > 0), "joint_states did not match"
        assert self.node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        assert self.spin_until(lambda: self.node._command_pub.get_subscription_count() > 0)
        assert self.spin_until(lambda: self.node._detail_pub.get_subscription_count() > 0)

    def answer(self, stamp_s: float, state) -> tuple[float, list[float]]:
        """One sample; (the commanded volts, its detail)."""
        msg = JointState(name=list(JOINT_NAMES), position=state[:2], velocity=state[2:], effort=[0.0, 0.0])
        msg.header.stamp = stamp_from_seconds(stamp_s)
        stamp_ns = stamp_nanoseconds(msg.header.stamp)

        def answered():
            command = next((c for c in self.commands if stamp_nanoseconds(c.header.stamp) == stamp_ns), None)
            detail = next((d for d in self.details if round(d[0] * 1e9) == stamp_ns), None)
            return None if command is None or detail is None else (command.effort[0], detail)

        self.pub.publish(msg)
        assert self.spin_until(lambda: answered() is not None), f"no answer to the sample at {stamp_s} s"
        return answered()


def test_a_latched_cutoff_survives_the_redeploy_until_rearm(tmp_path):
    policy_b = make_policy_b(tmp_path / "policy_b.npz")
    runtime_b = PolicyRuntime.load(policy_b, control_rate_hz=RATE_HZ)
    context = rclpy.Context()
    rclpy.init(context=context)
    params = {"policy_file": str(POLICY_A), "control_rate_hz": RATE_HZ, "diagnostics_period_s": 30.0,
              "max_sample_gap_s": 10.0, "deadline_s": 1.0, "hard_deadline_s": 1.0}  # fmt: skip
    node = PolicyNode(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    loop = LocalLoop(context, node)
    try:
        loop.configure_and_activate()
        state = (0.1, 3.0, 0.2, 0.1)
        volts, _ = loop.answer(1.00, state)
        assert volts != 0.0
        volts, detail = loop.answer(1.01, (math.radians(151.0), 3.0, 0.0, 0.0))
        assert volts == 0.0 and detail[4] == cutoff_code("arm_limit")
        # redeploy B, as Bringup.redeploy does it over the services
        assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
        node.set_parameters([Parameter("policy_file", value=str(policy_b)), Parameter("exploration_std_v", value=0.3)])
        loop.configure_and_activate()
        assert node.runtime.path == policy_b and node.exploration.std_v == 0.3
        assert node.monitor.latched == "arm_limit"
        for k in range(3):  # a healthy state, and the arm back in range: still 0 V, still latched
            volts, detail = loop.answer(2.0 + 0.01 * k, state)
            assert volts == 0.0 and detail[4] == cutoff_code("arm_limit")
            assert detail[1] == pytest.approx(runtime_b.act(*state)[0], abs=1e-12)  # B computed it
        ok, message = node.monitor.rearm(time.monotonic())
        assert ok, message
        volts, detail = loop.answer(2.1, state)
        assert detail[4] == 0 and volts == pytest.approx(min(max(detail[2], -12.0), 12.0)) and volts != 0.0
    finally:
        loop.close()
        context.try_shutdown()


def test_exploration_parameters_are_read_at_each_configure_and_the_seed_repeats_the_noise(tmp_path):
    from rclpy.exceptions import InvalidParameterValueException

    context = rclpy.Context()
    rclpy.init(context=context)
    params = {"policy_file": str(POLICY_A), "control_rate_hz": RATE_HZ, "diagnostics_period_s": 30.0,
              "max_sample_gap_s": 10.0, "deadline_s": 1.0, "hard_deadline_s": 1.0, "exploration_std_v": 0.5, "exploration_seed": 9}  # fmt: skip
    with pytest.raises(InvalidParameterValueException, match="exploration_std_v"):
        PolicyNode(context=context, parameter_overrides=[Parameter("exploration_std_v", value=4.0)])
    node = PolicyNode(context=context, parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    loop = LocalLoop(context, node)
    runtime = PolicyRuntime.load(POLICY_A, control_rate_hz=RATE_HZ)
    states = [(0.05 * k, 3.0 - 0.1 * k, 0.1, -0.2) for k in range(6)]

    def noise_of(first_stamp_s: float) -> list[float]:
        out = []
        for k, state in enumerate(states):
            volts, (_, raw, requested, commanded, code) = loop.answer(first_stamp_s + 0.01 * k, state)
            assert raw == runtime.act(*state)[0] and code == 0 and volts == commanded
            assert commanded == pytest.approx(min(max(requested, -12.0), 12.0), abs=1e-12)
            out.append(requested - runtime.act(*state)[1])
        return out

    try:
        loop.configure_and_activate()
        first = noise_of(1.0)
        assert all(n != 0.0 for n in first) and all(abs(n) <= 2.0 for n in first)
        for transition in (node.trigger_deactivate, node.trigger_cleanup):
            assert transition() == TransitionCallbackReturn.SUCCESS
        loop.configure_and_activate()
        assert noise_of(2.0) == first  # the same seed after a configure: the same noise
        for transition in (node.trigger_deactivate, node.trigger_cleanup):
            assert transition() == TransitionCallbackReturn.SUCCESS
        node.set_parameters([Parameter("exploration_std_v", value=0.0)])
        loop.configure_and_activate()
        assert noise_of(3.0) == [0.0] * len(states)  # off: exactly the actor's volts
    finally:
        loop.close()
        context.try_shutdown()

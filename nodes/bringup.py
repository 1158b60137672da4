"""``rl-hil bringup``: the closed loop on the virtual QUBE, each part its own process.

    rl-hil bringup [--config config/bringup.yaml] [--duration 20] [--out out/bringup]

Starts, in this order: the virtual QUBE board (``rl-hil-virtual-qube`` behind an emulated USB–CAN
adapter on a pseudo-terminal), the recorder, the plant node (slcan backend on that terminal) and the
policy node (the shipped swing-up actor unless the config names another). Every child runs with
localhost-only discovery and the same fresh ROS domain id, so the run sees no other ROS graph and
no other graph sees it. Then it drives the lifecycle — configure both managed nodes, activate the
plant node (samples flow, the plant gate holds 0 V), activate the policy node (the run starts) —
and supervises: a child that exits ends the run at once with its name, exit code and the end of
its log; the plant node then takes the motor to 0 V (no fresh commands), or the board's watchdog
does (no commands at all). At the end it deactivates and cleans up both nodes (0 V, amplifier
off), stops the recorder (which closes the bag) and the board, reads the bag back, checks that it
holds every sample and command the nodes counted, and writes a PNG of the run (angles, voltage,
cutoffs) and a JSON summary next to the bag (``bringup.json``, written for every run, with the error
if the bag could not be read). The summary also says whether the machine held the board's 1 kHz
(``machine_stalls``, from the board's ``device.json``): when too many of its ticks were late, or a
stall outlasted its watchdog, it says so and by how much. Each run has a directory of its own,
``run-<time>`` (``-2``, ``-3``, … for runs started in the same second).

What runs (the processes, their arguments and parameter files) is described once in
:mod:`rl_hil_nodes.run_description`, which ``resource/launch/loop.launch.py`` uses too; this module is
the supervision (start, lifecycle, arm, watch, safe shutdown); the record and the verdict of the run
are :mod:`rl_hil.loop.run_summary`.

Exit code: 0 when the run completed and the bag holds every sample and command; 1 otherwise (a
child died, a transition failed, counts differ); 2 for a bad configuration.
"""

from __future__ import annotations

import argparse
import math
import os
import secrets
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import yaml

from rl_hil.config.checks import ConfigError
from rl_hil.loop.run_summary import EXIT_MACHINE_STALLED, judge, make_run_dir, print_summary, summarize_run
from rl_hil_nodes.run_description import REPO, BringupConfig, RunPaths, load_config, prepare_run


def ros_environment(domain_id: int) -> dict[str, str]:
    """This process's environment with DDS kept on this host, in the run's own domain."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.pop("ROS_STATIC_PEERS", None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


class Child:
    """One supervised process, its output in ``<run>/logs/<name>.log``."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str], log_dir: Path) -> None:
        self.name = name
        self.log_path = log_dir / f"{name}.log"
        self._log = self.log_path.open("wb")
        self.process = subprocess.Popen(argv, env=env, stdout=self._log, stderr=subprocess.STDOUT)

    def exited(self) -> int | None:
        return self.process.poll()

    def tail(self, lines: int = 15) -> str:
        self._log.flush()
        text = self.log_path.read_text(errors="replace").splitlines()
        return "\n".join(f"    {line}" for line in text[-lines:])

    def stop(self, sig: int = signal.SIGINT, timeout_s: float = 10.0) -> int | None:
        """Send ``sig``, wait up to ``timeout_s``, then kill; returns the exit code."""
        if self.process.poll() is None:
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5.0)
        self._log.close()
        return self.process.returncode


class RunFailed(RuntimeError):
    pass


SHUTDOWN_STEP_TIMEOUT_S = 5.0
"""Longest wait for one lifecycle transition during shutdown [s] (a hung node must not hold 0 V up)."""

REARM_TIMEOUT_S = 5.0
"""How long :meth:`Bringup.rearm_policy` retries a refused rearm [s] (right after an activation the
node refuses until a sample has arrived; discovery can take a second or two under load)."""


class Bringup:
    """Starts, drives and supervises one run; ``run()`` returns the summary dict."""

    def __init__(self, config: BringupConfig) -> None:
        self.config = config
        self.domain_id = config.domain_id if config.domain_id is not None else 1 + secrets.randbelow(100)
        self.run_dir = make_run_dir(Path(config.output_dir))
        self.paths = RunPaths(self.run_dir)
        self.bag_path = self.paths.bag
        self.children: dict[str, Child] = {}
        self.stop_requested = False
        self.node: Any = None
        self.started_s = math.nan
        self.plant_fault: str | None = None
        """The first ERROR the plant node reported on diagnostics."""
        self.cutoffs_seen: list[str] = []
        self.policy_latched: str | None = None
        """The cutoff the policy node's latest diagnostics report as latched (None: none, or not heard)."""
        self.first_command_s: float | None = None
        """time.monotonic() when the first voltage_command was seen."""

    # -- processes -------------------------------------------------------------------------------
    def _start_children(self) -> None:
        """The run's processes (rl_hil_nodes.run_description), the board first: the others start
        once its terminal exists."""
        logs = self.run_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        env = ros_environment(self.domain_id)
        for process in prepare_run(self.config, self.run_dir):
            self.children[process.name] = Child(process.name, process.argv(), env, logs)
            if process.name == "virtual_qube":
                self._wait_for(self.paths.port_file.is_file, "the virtual QUBE's terminal")

    def _on_command(self, msg: Any) -> None:
        if self.first_command_s is None:
            self.first_command_s = time.monotonic()

    def _on_diagnostics(self, msg: Any) -> None:
        """A plant node fault (its device loop stopped: 0 V, amplifier off) ends the run; a policy
        cutoff does not (the motor is at 0 V by design and the run goes on to show it), but is told."""
        from diagnostic_msgs.msg import DiagnosticStatus

        for status in msg.status:
            name = status.name.rsplit("/", 1)[-1]
            values = {kv.key: kv.value for kv in status.values}
            # An ERROR from an unconfigured plant node is a refused configure (the transition's
            # failure reports it, and nothing is open to fault), not a fault of a running loop.
            unconfigured = values.get("lifecycle_state") == "unconfigured"
            if name == "plant_node" and status.level == DiagnosticStatus.ERROR and not unconfigured:
                if self.plant_fault is None:
                    self.plant_fault = status.message
            reason = values.get("latched_reason")
            if name == "policy_node" and reason is not None:
                self.policy_latched = reason or None
            if name == "policy_node" and reason and reason not in self.cutoffs_seen:
                self.cutoffs_seen.append(reason)
                print(f"bringup: policy_node cut off: {reason} (0 V until ~/rearm)", flush=True)

    def _other_nodes(self, listen_s: float = 0.5) -> list[str]:
        """Nodes other than this one seen in the domain within ``listen_s`` (discovery's first round)."""
        end = time.monotonic() + listen_s
        others: list[str] = []
        while time.monotonic() < end and not others:
            self._spin(0.05)
            others = [name for name in self.node.get_node_names() if name != "bringup"]
        return others

    def _check_children(self) -> None:
        if self.plant_fault is not None:
            raise RunFailed(f"plant_node reports a fault (0 V, amplifier off): {self.plant_fault}")
        for child in self.children.values():
            code = child.exited()
            if code is not None:
                raise RunFailed(f"{child.name} exited with code {code}; the end of {child.log_path}:\n{child.tail()}")

    def _wait_for(self, condition: Any, what: str, timeout_s: float | None = None, supervise: bool = True) -> None:
        """Spin until ``condition()``; RunFailed on timeout, or (``supervise``) a dead child or a stop."""
        deadline = time.monotonic() + (timeout_s or self.config.startup_timeout_s)
        while not condition():
            if supervise:
                self._check_children()
                if self.stop_requested:
                    raise RunFailed(f"stopped while waiting for {what}")
            if time.monotonic() > deadline:
                raise RunFailed(f"timed out waiting for {what}")
            self._spin(0.05)

    def _spin(self, seconds: float) -> None:
        if self.node is None:
            time.sleep(seconds)
            return
        import rclpy

        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            rclpy.spin_once(self.node, timeout_sec=min(left, 0.05))

    # -- lifecycle -------------------------------------------------------------------------------
    def _transition(self, target: str, transition_id: int, label: str, supervise: bool = True) -> None:
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState

        timeout = None if supervise else SHUTDOWN_STEP_TIMEOUT_S
        client = self.node.create_client(ChangeState, f"/{target}/change_state")
        try:
            self._wait_for(client.service_is_ready, f"/{target}/change_state", timeout, supervise)
            future = client.call_async(ChangeState.Request(transition=Transition(id=transition_id)))
            self._wait_for(future.done, f"{target} to {label}", timeout, supervise)
            if not future.result().success:
                child = self.children[target]
                raise RunFailed(f"{target} refused to {label}; the end of {child.log_path}:\n{child.tail()}")
        finally:
            self.node.destroy_client(client)
        print(f"  {target}: {label} ok", flush=True)

    def set_parameters(self, target: str, **values: Any) -> None:
        """Set parameters of the running node ``target`` all at once (its
        ``~/set_parameters_atomically`` service): every value or none. Values carry the node's
        declared types (a double as a float: ``1.0``, not ``1``); a refused value raises RunFailed
        with the node's reason. The policy and plant nodes read parameters at configure."""
        from rcl_interfaces.srv import SetParametersAtomically
        from rclpy.parameter import Parameter

        request = SetParametersAtomically.Request(
            parameters=[Parameter(name, value=value).to_parameter_msg() for name, value in values.items()]
        )
        client = self.node.create_client(SetParametersAtomically, f"/{target}/set_parameters_atomically")
        try:
            self._wait_for(client.service_is_ready, f"/{target}/set_parameters_atomically")
            future = client.call_async(request)
            self._wait_for(future.done, f"{target} to set {', '.join(values)}")
            result = future.result().result
        finally:
            self.node.destroy_client(client)
        if not result.successful:
            raise RunFailed(f"{target} refused the parameters {values}: {result.reason}")

    def redeploy(self, policy_file: str | Path, *, rearm: bool = False, **params: Any) -> None:
        """Swap the policy without restarting anything else: the plant node, its device session (and
        the board, and the recorder) keep running, so the bag and the sample sequence go on.

        Steps, through the same lifecycle services as :meth:`start`: set ``policy_file`` (resolved
        to an absolute path) and ``params`` (any policy node parameter, e.g. ``exploration_std_v``)
        on the running node — only read at configure, so a refused value stops nothing — then, from
        the state the policy node is in, deactivate (the node publishes 0 V once), clean up,
        configure (the new file and parameters are loaded and checked), activate. From deactivate to
        the first command of the new policy no command reaches the plant, whose gate then writes
        0 V on every sample (its ``missing_commands_to_zero``): the motor is at 0 V during the swap.

        A cutoff latched before stays latched through it (the policy node carries it over cleanup
        and configure), so the new policy answers 0 V until ``~/rearm``; ``rearm=True`` asks for
        that rearm once the new policy is active (:meth:`rearm_policy`: refused, and RunFailed, while
        the condition is still visible). RunFailed if a step fails; after a refused configure the
        policy node is left unconfigured and the motor at 0 V.
        """
        from lifecycle_msgs.msg import Transition

        path = Path(policy_file).resolve()
        if not path.is_file():
            raise RunFailed(f"redeploy: policy file {str(path)!r} does not exist")
        self.set_parameters("policy_node", policy_file=str(path), **params)
        steps = [
            ("active", Transition.TRANSITION_DEACTIVATE, "deactivate"),
            ("inactive", Transition.TRANSITION_CLEANUP, "clean up"),
            ("unconfigured", Transition.TRANSITION_CONFIGURE, "configure"),
            ("inactive", Transition.TRANSITION_ACTIVATE, "activate"),
        ]
        state = self._state_label("policy_node")
        starts = [i for i, (from_state, *_) in enumerate(steps) if from_state == state]
        if not starts:
            raise RunFailed(f"redeploy: policy_node is {state or 'not answering get_state'}: cannot redeploy")
        for _, transition, label in steps[starts[0] :]:
            self._transition("policy_node", transition, label)
        print(f"bringup: policy_node redeployed with {path}", flush=True)
        if rearm:
            self.rearm_policy()  # arms the plant too
        elif self.policy_latched is None:
            self.arm_plant()  # the swap stopped the command stream: the plant disarmed

    def deactivate_policy(self) -> None:
        """Deactivate the policy node if it is active (it publishes 0 V once; the plant gate then
        writes 0 V on every sample). The plant keeps running; :meth:`redeploy` starts it again."""
        from lifecycle_msgs.msg import Transition

        if self._state_label("policy_node") == "active":
            self._transition("policy_node", Transition.TRANSITION_DEACTIVATE, "deactivate")

    def rearm_policy(self, timeout_s: float = REARM_TIMEOUT_S) -> str:
        """Clear a latched cutoff of the **active** policy node through its ``~/rearm``, then arm the
        plant (:meth:`arm_plant`); returns the policy node's answer. The node refuses while the
        condition is visible on its latest sample, before a sample arrived since the latch (right
        after an activation), or while samples are stale; refusals are retried every 0.1 s for
        ``timeout_s``, then RunFailed with the node's reason."""
        message = self._trigger("policy_node", "rearm", "is the policy node active?", timeout_s)
        self.policy_latched = None
        self.arm_plant()
        return message

    def arm_plant(self, timeout_s: float = REARM_TIMEOUT_S) -> str:
        """The supervisor's ``/plant_node/arm``: the policy's (signed) commands may move the motor
        from now on, until the plant's gate disarms itself (a stopped command stream, a policy
        cutoff). Refusals (the policy's latest command still says it is latched) are retried every
        0.1 s for ``timeout_s``, then RunFailed with the plant's reason."""
        return self._trigger("plant_node", "arm", "is the plant node up?", timeout_s)

    def _trigger(self, target: str, service: str, hint: str, timeout_s: float) -> str:
        """Call ``/<target>/<service>`` (std_srvs/Trigger) until it succeeds; its message, printed.
        A refusal is retried every 0.1 s for ``timeout_s``, then RunFailed with the node's reason."""
        from std_srvs.srv import Trigger

        client = self.node.create_client(Trigger, f"/{target}/{service}")
        try:
            self._wait_for(client.service_is_ready, f"/{target}/{service} ({hint})")
            deadline = time.monotonic() + timeout_s
            for _ in range(1000):  # bounded; the deadline ends it first
                future = client.call_async(Trigger.Request())
                self._wait_for(future.done, f"the {target}'s answer to {service}")
                answer = future.result()
                if answer.success:
                    print(f"bringup: {target} {answer.message}", flush=True)
                    return answer.message
                if time.monotonic() > deadline:
                    break
                self._spin(0.1)
            raise RunFailed(f"{target} refused to {service} for {timeout_s:g} s: {answer.message}")
        finally:
            self.node.destroy_client(client)

    def rearm_policy_if_latched(self) -> None:
        """Rearm the policy node if it is active (a no-op when nothing is latched). An inactive node
        cannot be re-armed — rearm needs live samples after the latch — so, when the node's latest
        diagnostics report a latched cutoff and it is not active, RunFailed saying so: pass
        ``rearm=True`` to :meth:`redeploy` instead (never deferred silently: activation alone must
        not re-enable the motor)."""
        if self._state_label("policy_node") == "active":
            self.rearm_policy()
        elif self.policy_latched is not None:
            raise RunFailed(
                f"policy_node is latched on {self.policy_latched} and not active: ~/rearm needs live samples; "
                "redeploy(..., rearm=True) re-arms it once the policy is active"
            )

    def _subscribed(self, topic: str, node_name: str) -> bool:
        return any(info.node_name == node_name for info in self.node.get_subscriptions_info_by_topic(topic))

    # -- the run ---------------------------------------------------------------------------------
    def start(self) -> None:
        """Children up, both managed nodes configured and active (the policy last): the run starts."""
        import rclpy
        from lifecycle_msgs.msg import Transition
        from rclpy.signals import SignalHandlerOptions

        # bringup handles SIGINT/SIGTERM itself (a stop request): with rclpy's handlers the context
        # would be shut down at once and the safe shutdown below could no longer drive the nodes.
        for _ in range(5):  # bounded: a few fresh domain ids
            os.environ.update(ros_environment(self.domain_id))  # before rclpy.init: this process too
            if not rclpy.ok():
                rclpy.init(domain_id=self.domain_id, signal_handler_options=SignalHandlerOptions.NO)
            self.node = rclpy.create_node("bringup")
            if self.config.domain_id is not None:
                break
            others = self._other_nodes()
            if not others:
                break
            print(f"bringup: ROS domain {self.domain_id} is in use ({', '.join(others)}); drawing another")
            self.node.destroy_node()
            self.node = None
            rclpy.try_shutdown()
            self.domain_id = 1 + secrets.randbelow(100)
        else:
            raise RunFailed("found no free ROS domain id in 5 draws; pass --domain-id")
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState

        from rl_hil_nodes.messages import DIAGNOSTICS_TOPIC, LOOP_QOS, RECORD_QOS, VOLTAGE_COMMAND_TOPIC

        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, RECORD_QOS)
        first_command = self.node.create_subscription(JointState, VOLTAGE_COMMAND_TOPIC, self._on_command, LOOP_QOS)
        self._start_children()
        for target in ("plant_node", "policy_node"):
            self._transition(target, Transition.TRANSITION_CONFIGURE, "configure")
        for topic in ("/joint_states", "/voltage_command", "/diagnostics", "/policy/detail"):
            if self.config.record:
                self._wait_for(lambda t=topic: self._subscribed(t, "recorder"), f"the recorder on {topic}")
        self._transition("plant_node", Transition.TRANSITION_ACTIVATE, "activate")
        self._transition("policy_node", Transition.TRANSITION_ACTIVATE, "activate")
        self.arm_plant()
        # The run's clock starts at the first command (the policy's first answered sample), which
        # can come a second or two after activation while discovery matches the loop's topics.
        self._wait_for(lambda: self.first_command_s is not None, "the policy's first command")
        self.started_s = time.monotonic()
        # Only the first command is wanted here. Left subscribed, this process deserialized every
        # command (measured at 1 kHz: 28 % of a core, on a machine whose two cores the loop needs).
        self.node.destroy_subscription(first_command)

    def supervise(self, seconds: float) -> None:
        """Spin and watch the children for ``seconds`` (or until a stop is requested); RunFailed if one exits."""
        end = time.monotonic() + seconds
        while time.monotonic() < end and not self.stop_requested:
            self._check_children()
            self._spin(0.05)

    def stop(self) -> None:
        """The safe shutdown (:meth:`_shut_down`), then rclpy down."""
        import rclpy

        try:
            self._shut_down()
        finally:
            if self.node is not None:
                self.node.destroy_node()
            self.node = None
            rclpy.try_shutdown()

    def run(self) -> dict[str, Any]:
        """start, supervise for ``duration_s``, stop, report."""
        print(f"bringup: run directory {self.run_dir}, ROS_DOMAIN_ID={self.domain_id}, localhost-only discovery")
        failure: str | None = None
        try:
            self.start()
            print(f"bringup: running for {self.config.duration_s:g} s (Ctrl-C stops early)", flush=True)
            self.supervise(self.config.duration_s)
        except RunFailed as error:
            failure = str(error)
            print(f"bringup: {failure}", file=sys.stderr, flush=True)
        except Exception as error:  # noqa: BLE001 - whatever broke, the children are stopped and it is reported
            failure = f"{type(error).__name__}: {error}"
            print(f"bringup: unexpected error: {failure}", file=sys.stderr, flush=True)
        finally:
            self.stop()
        return self.report(failure)

    def _shut_down(self) -> None:
        """0 V first: deactivate the policy, then the plant (0 V, amplifier off), clean both up; then
        stop the processes in the same order, the recorder (which closes the bag) and the board last.
        Runs to the end whatever failed before or fails here (a dead child, a refused transition)."""
        from lifecycle_msgs.msg import Transition

        # (node, transition, label, the state it starts from)
        steps = [
            ("policy_node", Transition.TRANSITION_DEACTIVATE, "deactivate", "active"),
            ("plant_node", Transition.TRANSITION_DEACTIVATE, "deactivate", "active"),
            ("policy_node", Transition.TRANSITION_CLEANUP, "clean up", "inactive"),
            ("plant_node", Transition.TRANSITION_CLEANUP, "clean up", "inactive"),
        ]
        try:
            for target, transition, label, start_state in steps:
                child = self.children.get(target)
                if self.node is None or child is None or child.exited() is not None:
                    continue
                # rclpy's change_state service does not answer a transition the current state lacks
                # (the callback raises RCLError; measured: a plant node that deactivated itself after
                # a fault), so such a step would only wait out its timeout.
                state = self._state_label(target)
                if state is not None and state != start_state:
                    continue
                try:
                    self._transition(target, transition, label, supervise=False)
                except Exception as error:  # noqa: BLE001 - shutdown goes on: the next layer still acts
                    print(f"bringup: during shutdown, {target} {label}: {error}", file=sys.stderr)
            if self.node is not None:
                self._spin(0.5)  # the nodes' last diagnostics reach the recorder before it stops
        finally:
            for name, sig in (("policy_node", signal.SIGINT), ("plant_node", signal.SIGINT),
                              ("recorder", signal.SIGINT), ("virtual_qube", signal.SIGTERM)):  # fmt: skip
                if name in self.children:
                    self.children[name].stop(sig)

    def _state_label(self, target: str) -> str | None:
        """``target``'s lifecycle state label (``active``, ``inactive``, …), or None if it does not answer."""
        from lifecycle_msgs.srv import GetState

        client = self.node.create_client(GetState, f"/{target}/get_state")
        try:
            self._wait_for(client.service_is_ready, f"/{target}/get_state", SHUTDOWN_STEP_TIMEOUT_S, supervise=False)
            future = client.call_async(GetState.Request())
            self._wait_for(future.done, f"the state of {target}", SHUTDOWN_STEP_TIMEOUT_S, supervise=False)
            return future.result().current_state.label
        except RunFailed:
            return None
        finally:
            self.node.destroy_client(client)

    # -- after the run ---------------------------------------------------------------------------
    def report(self, failure: str | None) -> dict[str, Any]:
        """Read the bag back and the board's record, write ``bringup.json`` whatever failed
        (:func:`rl_hil.loop.run_summary.summarize_run`); the summary."""
        # The run's command key is worth nothing after the run and must not outlive it on disk.
        self.paths.key_file.unlink(missing_ok=True)
        head = {
            "run_dir": str(self.run_dir),
            "bag": str(self.bag_path),
            "domain_id": self.domain_id,
            "config": asdict(self.config),
            "failure": failure,
            "exit_codes": {name: child.process.returncode for name, child in self.children.items()},
        }
        device_json = None if self.config.real_board else self.paths.device_json
        return summarize_run(self.run_dir, self.bag_path, device_json, head)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rl-hil bringup",
        description=__doc__,
        epilog="example:\n  rl-hil bringup --duration 20 --out out/bringup --expect-upright",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--config", type=Path, help="YAML of BringupConfig fields (default: config/bringup.yaml)")
    parser.add_argument("--duration", type=float, metavar="S", help="controlled run length [s] (default 20)")
    parser.add_argument("--out", metavar="DIR", help="directory of the run directories (default out/bringup)")
    parser.add_argument("--policy", metavar="EXPORT.npz", help="exported actor (default: the shipped swing-up actor)")
    parser.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: a fresh one)")
    parser.add_argument(
        "--expect-upright",
        action="store_true",
        help="the run is a swing-up: exit 1 unless the pendulum reached upright and was held to the end with no "
        f"cutoff (exit {EXIT_MACHINE_STALLED} instead when the machine could not hold the rate: the run judges nothing)",
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    config_path = args.config
    if config_path is None and (REPO / "config/bringup.yaml").is_file():
        config_path = REPO / "config/bringup.yaml"
    try:
        config = load_config(
            config_path,
            {"duration_s": args.duration, "output_dir": args.out, "policy_file": args.policy, "domain_id": args.domain_id},
        )
    except (ConfigError, OSError, yaml.YAMLError) as error:
        print(f"rl-hil bringup: bad configuration: {error}", file=sys.stderr)
        return 2
    bringup = Bringup(config)

    def request_stop(*_: Any) -> None:
        bringup.stop_requested = True

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    summary = bringup.run()
    print_summary(summary)
    code, message = judge(summary, args.expect_upright)
    print(message, file=sys.stderr if code else sys.stdout)
    return code


if __name__ == "__main__":
    sys.exit(main())

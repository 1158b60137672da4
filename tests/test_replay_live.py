"""``python -m rl_hil_nodes.replay_live``: a lockstep bag replayed live into a policy node process
makes it compute the very actor outputs the bag logged (the bytes of every sample arrive as recorded,
and the node runs the same actor on them); bad bags and an unset network environment are refused
before anything is published.

The cross-process test runs a policy node and the replay as processes in ROS domain 182 (~10 s,
start-up and discovery dominate). The policy node's timing limits are relaxed: replay timing is
host-driven, so a loaded machine could trip ``missed_deadline`` or ``stale_sample`` otherwise. Best
effort may drop a few samples; most must be answered.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import spin_until_true

from rl_hil.config.checks import from_mapping
from rl_hil.loop.lockstep import LockstepConfig, run_episodes
from rl_hil_nodes import replay_live

REPO = Path(__file__).resolve().parents[1]
POLICY = REPO / "models" / "ddpg_qube" / "policy.npz"
DOMAIN_ID = 182
ROS_ENV = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_DOMAIN_ID": str(DOMAIN_ID)}
WAIT_S = 30.0


@pytest.fixture(scope="module")
def lockstep_bag(tmp_path_factory) -> Path:
    """A 2 s lockstep run of the shipped actor with exploration on (the logged raw action is still the
    actor's own output, which is what a replay must reproduce)."""
    bag = tmp_path_factory.mktemp("replay") / "bag"
    config = from_mapping(
        LockstepConfig,
        {"policy_file": str(POLICY), "exploration_std_v": 0.5},
    )
    (result,) = run_episodes(config, episodes=1, episode_s=2.0, seed=3, bag_path=bag)
    assert result.cutoff is None and result.steps == 200
    return bag


def test_replayed_samples_make_a_policy_node_compute_the_logged_actions(lockstep_bag, tmp_path):
    rclpy = pytest.importorskip("rclpy")
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    from std_msgs.msg import Float64MultiArray

    from rl_hil.data.loop_bag import read_loop_bag
    from rl_hil_nodes.messages import POLICY_DETAIL_TOPIC, RECORD_QOS
    from rl_hil_nodes.policy_node import make_executor

    log = read_loop_bag(lockstep_bag)
    logged = dict(zip(log.detail_sample_stamps_ns().tolist(), log.detail_raw_action.tolist(), strict=True))
    env = dict(os.environ, PYTHONUNBUFFERED="1", **ROS_ENV)
    env.pop("ROS_STATIC_PEERS", None)
    node_code = "import sys\nfrom rl_hil_nodes.policy_node import main\nsys.exit(main(sys.argv[1:]))\n"
    node_args = ["--ros-args", "-p", f"policy_file:={POLICY}", "-p", "max_sample_gap_s:=10.0", "-p", "deadline_s:=1.0", "-p", "hard_deadline_s:=1.0"]
    node_log = (tmp_path / "policy_node.log").open("w")
    policy = subprocess.Popen(
        [sys.executable, "-c", node_code, *node_args], env=env, stdout=node_log, stderr=subprocess.STDOUT
    )
    replay = None
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    probe = rclpy.create_node("replay_live_probe", context=context)
    try:
        executor = make_executor(context=context)
        executor.add_node(probe)
        details: list[list[float]] = []
        probe.create_subscription(
            Float64MultiArray, POLICY_DETAIL_TOPIC, lambda m: details.append(list(m.data)), RECORD_QOS
        )
        change = probe.create_client(ChangeState, "/policy_node/change_state")

        def policy_alive() -> bool:
            assert policy.poll() is None, f"the policy node exited: {(tmp_path / 'policy_node.log').read_text()}"
            return True

        def spin_until(condition, timeout_s=WAIT_S) -> bool:
            return spin_until_true(executor, condition, timeout_s, alive=policy_alive, spin_s=0.02)

        assert spin_until(change.service_is_ready), "the policy node's change_state never appeared"
        for transition in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
            future = change.call_async(ChangeState.Request(transition=Transition(id=transition)))
            assert spin_until(future.done) and future.result().success, f"transition {transition} failed"
        started = time.monotonic()
        replay = subprocess.Popen(
            [sys.executable, "-m", "rl_hil_nodes.replay_live", str(lockstep_bag), "--speed", "1", "--wait-s", "20"],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        assert spin_until(lambda: replay.poll() is not None, 60.0), "the replay did not finish"
        output = replay.stdout.read()
        assert replay.returncode == 0, output
        assert "published 200 messages" in output, output
        spin_until(lambda: len(details) >= len(logged), 2.0)  # the last answers may still be in flight
        print(f"\n{output.strip()} (wall {time.monotonic() - started:.1f} s); {len(details)} answered")
    finally:
        for process in (replay, policy):
            if process is not None and process.poll() is None:
                process.terminate()
                try:
                    process.wait(timeout=10.0)
                except subprocess.TimeoutExpired:
                    process.kill()
                    process.wait(timeout=5.0)
        node_log.close()
        probe.destroy_node()
        context.try_shutdown()

    answered = {round(d[0] * 1e9): d for d in details}
    assert set(answered) <= set(logged), "the node answered a stamp the bag does not hold"
    assert len(answered) >= 0.8 * len(logged), f"only {len(answered)} of {len(logged)} samples answered"
    errors = np.array([abs(d[1] - logged[stamp]) for stamp, d in answered.items()])
    assert errors.max() <= 1e-6, errors.max()
    assert all(d[4] == 0 for d in details), "the policy node cut off during the replay"


# -- refusals (in this process: nothing gets as far as rclpy) ------------------------------------


@pytest.fixture
def ros_env(monkeypatch):
    for key, value in ROS_ENV.items():
        monkeypatch.setenv(key, value)


def test_refuses_to_start_without_localhost_discovery_and_a_domain(lockstep_bag, monkeypatch, capsys):
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE", raising=False)
    monkeypatch.setenv("ROS_DOMAIN_ID", "7")
    assert replay_live.main([str(lockstep_bag)]) == replay_live.EXIT_USAGE
    err = capsys.readouterr().err
    assert "ROS_AUTOMATIC_DISCOVERY_RANGE" in err and "export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST" in err
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.delenv("ROS_DOMAIN_ID")
    assert replay_live.main([str(lockstep_bag)]) == replay_live.EXIT_USAGE
    assert "ROS_DOMAIN_ID" in capsys.readouterr().err


def test_bad_bags_are_refused_with_the_reason(lockstep_bag, tmp_path, ros_env, capsys):
    not_a_bag = tmp_path / "empty_dir"
    not_a_bag.mkdir()
    truncated = tmp_path / "truncated"
    shutil.copytree(lockstep_bag, truncated)
    mcap = next(truncated.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    cases = [
        ([str(tmp_path / "missing")], "does not exist"),
        ([str(not_a_bag)], "is not a rosbag2 bag"),
        ([str(lockstep_bag), "--topic", "no_such_topic"], "has no topic /no_such_topic"),
        ([str(lockstep_bag), "--topic", "policy/detail"], "std_msgs/msg/Float64MultiArray"),
        ([str(truncated)], "cannot be read"),
        ([str(lockstep_bag), str(tmp_path / "missing")], "does not exist"),  # every bag is checked first
    ]
    for argv, message in cases:
        assert replay_live.main(argv) == replay_live.EXIT_BAD_BAG, argv
        err = capsys.readouterr().err
        assert message in err, (argv, err)


def test_bad_arguments_are_refused(lockstep_bag, ros_env, capsys):
    assert replay_live.main([str(lockstep_bag), "--speed", "-1"]) == replay_live.EXIT_USAGE
    assert "--speed" in capsys.readouterr().err
    assert replay_live.main([str(lockstep_bag), "--wait-s", "0"]) == replay_live.EXIT_USAGE
    assert replay_live.main([]) == replay_live.EXIT_USAGE

"""rl_hil.sim2real.replay: the export that produced a bag reproduces its actions and cutoffs exactly, another
one shows where and how much it differs, a critic scores both, re-arms and stale gaps replay as
they happened, and the command line writes its report (or hands over to the live replay node)."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_loop_bag import POLICY, REPO, lockstep_bag, message_stamp_ns, policy_copy, rewrite_bag

from rl_hil.cli import main
from rl_hil.data.loop_bag import read_loop_bag
from rl_hil.data.transitions import DatasetError
from rl_hil.safety.cutoffs import SafetyLimits, cutoff_code
from rl_hil.sim2real.replay import REPORT_JSON, REPORT_PNG, ReplayError, replay

ARM_LIMITS = SafetyLimits(arm_limit_deg=math.degrees(0.5))
CHECKPOINT = REPO / "models" / "ddpg_qube" / "agent.pt"


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bags")
    lockstep_bag(root / "swing", episode_s=2.5, seed=1)
    results = lockstep_bag(root / "arm", episodes=2, episode_s=1.0, seed=2, safety=ARM_LIMITS)
    assert [r.cutoff for r in results] == ["arm_limit", "arm_limit"]
    return {"swing": root / "swing", "arm": root / "arm"}


def test_the_producing_policy_replays_exactly(bags: dict[str, Path]) -> None:
    for name, limits in (("swing", SafetyLimits()), ("arm", ARM_LIMITS)):  # the limits each bag ran with
        report = replay([bags[name]], POLICY, safety_limits=limits)
        log = read_loop_bag(bags[name])
        assert len(report) == log.samples
        summary = report.summary()
        assert summary["samples_compared"] == len(report)
        assert summary["raw_action_abs_diff"]["max"] <= 1e-6
        np.testing.assert_array_equal(report.candidate_raw_action, log.detail_raw_action)  # in fact exact
        assert summary["clamped_requested_v_abs_diff"]["max"] == 0.0
        assert summary["command_v_abs_diff"]["max"] == 0.0
        assert summary["candidate_cutoffs"] == summary["logged_cutoffs"] and summary["same_cutoffs"]
    assert [e["reason"] for e in summary["logged_cutoffs"]] == ["arm_limit", "arm_limit"], "a monitor per episode"


def test_the_limits_given_judge_every_bag(bags: dict[str, Path]) -> None:
    report = replay([bags["swing"], bags["arm"]], POLICY, safety_limits=ARM_LIMITS)
    summary = report.summary()
    swing = [e for e in summary["candidate_cutoffs"] if e["bag"] == str(bags["swing"])]
    assert [e["reason"] for e in swing] == ["arm_limit"], "the swing-up passes 0.5 rad; it ran with 150°"
    assert not any(e["bag"] == str(bags["swing"]) for e in summary["logged_cutoffs"])
    assert not summary["same_cutoffs"]
    assert report.bag_index.tolist() == sorted(report.bag_index.tolist())


def test_another_policy_shows_where_it_differs(bags: dict[str, Path], tmp_path: Path) -> None:
    timid = policy_copy(tmp_path / "timid.npz", output_scale=0.25)
    report = replay([bags["arm"]], timid, safety_limits=ARM_LIMITS)
    summary = report.summary()
    assert summary["raw_action_abs_diff"]["max"] > 0.1
    assert summary["clamped_requested_v_abs_diff"]["p99"] > 1.0
    logged = np.clip(report.logged_requested_v, -12.0, 12.0)
    np.testing.assert_allclose(
        np.max(np.abs(np.clip(report.candidate_requested_v, -12, 12) - logged)),
        summary["clamped_requested_v_abs_diff"]["max"],
    )
    json_path, png_path = report.write(tmp_path / "out")
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [REPORT_JSON, REPORT_PNG]
    assert png_path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    written = json.loads(json_path.read_text())
    assert written["raw_action_abs_diff"]["max"] == pytest.approx(summary["raw_action_abs_diff"]["max"])
    assert written["logged_cutoffs"] == summary["logged_cutoffs"]


def test_stale_gap_and_rearm_replay_where_they_happened(bags: dict[str, Path], tmp_path: Path) -> None:
    """The recorder saw no sample for 100 ms before sample 60 (the node latched stale_sample there,
    0 V on samples 60–69) and the operator re-armed before sample 70."""
    first = read_loop_bag(bags["swing"]).sample_stamp_ns[0]
    stale = cutoff_code("stale_sample")

    def edit(topic, bag_ns, msg):
        k = (message_stamp_ns(topic, msg) - first) // 10_000_000
        shifted = bag_ns + (100_000_000 if k >= 60 else 0)
        if 60 <= k < 70 and topic == "/voltage_command":
            msg = dataclasses.replace(msg, effort=np.array([0.0]))
        if 60 <= k < 70 and topic == "/policy/detail":
            msg = dataclasses.replace(msg, data=np.r_[msg.data[:3], 0.0, float(stale)])
        return [(topic, shifted, msg)]

    bag = rewrite_bag(bags["swing"], tmp_path / "stale", edit)
    report = replay([bag], POLICY)
    summary = report.summary()
    assert [e["reason"] for e in summary["logged_cutoffs"]] == ["stale_sample"]
    assert summary["candidate_cutoffs"] == summary["logged_cutoffs"] and summary["same_cutoffs"]
    assert [r["accepted"] for r in summary["rearms"]] == [True]
    np.testing.assert_array_equal(report.candidate_command_v, report.logged_command_v)


def test_critic_scores_logged_and_candidate_actions(bags: dict[str, Path], tmp_path: Path) -> None:
    report = replay([bags["arm"]], POLICY, checkpoint=CHECKPOINT, safety_limits=ARM_LIMITS)
    assert report.q_logged is not None and report.q_candidate is not None
    answered = report.logged_cutoff_code == 0
    assert np.all(np.isfinite(report.q_candidate)) and np.all(np.isfinite(report.q_logged))
    # where the logged command is the actor's own (no cutoff), a_logged = π(s): the same Q
    np.testing.assert_allclose(report.q_logged[answered], report.q_candidate[answered], atol=1e-4)
    assert not np.allclose(report.q_logged[~answered], report.q_candidate[~answered], atol=1e-3)
    critic = report.summary()["critic"]
    assert critic["samples"] == len(report)
    _, png = report.write(tmp_path / "out")
    assert png.stat().st_size > 0
    with pytest.raises(ReplayError, match="trained on rl_hil/DCMotorDQN-v0"):
        replay([bags["arm"]], POLICY, checkpoint=REPO / "models" / "dqn_motor" / "agent.pt")
    with pytest.raises(ReplayError, match="does not exist"):
        replay([bags["arm"]], POLICY, checkpoint=tmp_path / "none.pt")


def test_bad_bags_are_dataset_errors(bags: dict[str, Path], tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="not a rosbag2 bag"):
        replay([tmp_path], POLICY)
    unanswered = rewrite_bag(
        bags["arm"], tmp_path / "unanswered", lambda t, b, m: [(t, b, m)] if t == "/joint_states" else []
    )
    with pytest.raises(DatasetError, match="nothing to replay"):
        replay([unanswered], POLICY)
    with pytest.raises(ReplayError, match="saturation_v 13.0 V exceeds"):
        replay([bags["arm"]], POLICY, safety_limits=SafetyLimits(saturation_v=13.0))


def test_cli_offline(bags: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "out"
    assert main(["replay", str(bags["arm"]), "--policy", str(POLICY), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "|Δ raw action|" in printed and "candidate cutoffs" in printed
    assert sorted(p.name for p in out.iterdir()) == [REPORT_JSON, REPORT_PNG]
    bad_out = tmp_path / "bad"
    assert main(["replay", str(tmp_path / "nowhere"), "--policy", str(POLICY), "--out", str(bad_out)]) == 2
    assert "does not exist" in capsys.readouterr().err and not bad_out.exists()
    assert main(["replay", str(bags["arm"])]) == 2
    assert "--policy EXPORT is required" in capsys.readouterr().err


def test_cli_live_hands_over_on_localhost(
    bags: dict[str, Path], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    calls = []

    def fake_run(argv, env, check):
        calls.append((argv, env))
        return subprocess.CompletedProcess(argv, 3)

    monkeypatch.setattr(subprocess, "run", fake_run)
    monkeypatch.setenv("ROS_DOMAIN_ID", "57")
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    assert main(["replay", str(bags["arm"]), "--live", "--speed", "2.5"]) == 3, "the live replay's exit code"
    ((argv, env),) = calls
    assert argv == [sys.executable, "-m", "rl_hil_nodes.replay_live", str(bags["arm"]), "--speed", "2.5"]
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST" and env["ROS_DOMAIN_ID"] == "57"
    monkeypatch.delenv("ROS_DOMAIN_ID")
    assert main(["replay", str(bags["arm"]), "--live"]) == 2
    assert "ROS_DOMAIN_ID" in capsys.readouterr().err and len(calls) == 1
    assert main(["replay", str(bags["arm"]), "--speed", "2"]) == 2
    assert os.environ.get("ROS_DOMAIN_ID") is None

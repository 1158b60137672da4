"""bench/finetune_loop.py: the logged-data budget, the boards, the verdict of a row, the episode cutter of the ROS
loop, and one short lockstep run of the whole workflow (deploy with exploration, record, identify, retrain, measure)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import load_bench

REPO = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def bench():
    yield from load_bench("finetune_loop.py")


def test_more_than_ten_minutes_of_logged_data_is_refused(bench, capsys):
    with pytest.raises(SystemExit):
        bench.parse_args(["--rounds", "3", "--collect-s", "220"])
    assert "budget is 600 s" in capsys.readouterr().err


def test_the_default_boards_are_the_feasible_real_style_ones(bench):
    names = {path.stem for path in bench.parse_args([]).devices}
    assert names == {
        "virtual_qube_tutorial_30ms", "virtual_qube_weak_unit", "virtual_qube_strong_unit", "virtual_qube_courseware_rig",
    }  # fmt: skip


def _row(sim, before, after, wall_s=600.0):
    perf = lambda successes, upright: {"successes": successes, "episodes": 10, "upright_fraction": upright}  # noqa: E731
    return {"sim": perf(*sim), "before": perf(*before), "after": perf(*after), "loop_wall_s": wall_s}


@pytest.mark.parametrize(
    ("sim", "before", "after", "degraded", "met"),
    [
        ((10, 0.92), (0, 0.0), (10, 0.75), True, True),  # 82 % of the gap
        ((10, 0.92), (0, 0.0), (10, 0.70), True, False),  # 76 %
        ((10, 0.92), (9, 0.91), (10, 0.91), True, False),  # a start lost is a degradation; none of the gap back
        ((10, 0.92), (10, 0.91), (10, 0.90), False, True),  # not degraded: no harm within 0.02
        ((10, 0.92), (10, 0.91), (9, 0.90), False, False),  # a success lost is harm
    ],
)
def test_each_row_is_held_to_recovery_or_to_no_harm(bench, sim, before, after, degraded, met):
    verdict = bench.verdict(_row(sim, before, after))
    assert (verdict["degraded"], verdict["met"]) == (degraded, met)
    assert not bench.verdict(_row((10, 0.92), (0, 0.0), (10, 0.92), wall_s=21 * 60))["met"]  # over 20 minutes


@pytest.mark.slow  # a few minutes end to end: out of make test (under 6 min), in make test-realtime
def test_a_short_lockstep_loop_runs_end_to_end(bench, tmp_path):
    out = tmp_path / "bench"
    code = bench.main(
        ["--devices", str(REPO / "config" / "devices" / "virtual_qube_courseware_rig.yaml"), "--seeds", "0",
         "--rounds", "2", "--collect-s", "20", "--eval-starts", "2", "--eval-episode-s", "8",
         "--sim-env-steps", "16384", "--out", str(out)]
    )  # fmt: skip
    payload = json.loads((out / "bench_finetune_loop.json").read_text())
    (row,) = payload["rows"]
    assert code == (0 if payload["target_met"] else 1)
    # the policy trained on the tutorial's plant swings up in its simulation, not on the courseware rig
    assert row["sim"]["upright_fraction"] > row["before"]["upright_fraction"] + 0.2 and row["degraded"]
    assert [r["round"] for r in row["rounds"]] == [0, 1]
    # the second round's dataset holds both rounds' bags; the noise never tripped the band cutoff
    assert row["rounds"][1]["transitions"] > row["rounds"][0]["transitions"] > 1500
    assert "voltage_band" not in row["rounds"][0]["collect"]["cutoffs"]
    final = Path(row["final_policy"])
    assert final.is_file() and final.parent.name == "round1"
    assert math.isfinite(row["after"]["upright_fraction"])
    # the logs show the rig's 5 ms delay and its courseware motor; the retraining ran on them
    identified = row["rounds"][1]["identified"]
    assert identified["transport_delay_s"] == pytest.approx(0.005, abs=2e-3)
    assert row["rounds"][1]["env_steps"] == 16384 and set(row["phases_s"]) == {"before", "log", "finetune", "after"}


def test_the_ros_loop_cuts_episodes_at_the_gaps_between_answered_samples(bench, tmp_path):
    from rl_hil.data.loop_bag import read_loop_bag
    from rl_hil.loop.lockstep import LockstepConfig, run_episodes

    sys.path.insert(0, str(REPO))
    from bench._finetune_ros import episodes_from_log

    bag = tmp_path / "bag"
    config = LockstepConfig(policy_file=str(REPO / "models/ddpg_qube/policy.npz"))
    logged = run_episodes(config, 2, 2.5, seed=3, bag_path=bag)
    cut = episodes_from_log(read_loop_bag(bag))
    assert len(cut) == 2
    for mine, theirs in zip(cut, logged, strict=True):
        assert mine.steps == theirs.steps
        assert mine.upright_fraction == pytest.approx(theirs.upright_fraction)
        assert np.isclose(mine.episode_return, theirs.episode_return, rtol=1e-6)

"""bench/finetune_loop.py: the logged-data budget, the episode cutter of the ROS loop, and one short
lockstep run of the whole workflow (deploy with exploration, record, rebuild, fine-tune, measure)."""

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
        bench.parse_args(["--rounds", "11", "--collect-episodes", "6", "--episode-s", "10"])
    assert "budget is 600 s" in capsys.readouterr().err


@pytest.mark.slow  # a minute of training end to end: out of make test (under 6 min), in make test-realtime
def test_a_short_lockstep_loop_runs_end_to_end(bench, tmp_path):
    out = tmp_path / "bench"
    code = bench.main(
        ["--seeds", "0", "--rounds", "2", "--collect-episodes", "1", "--episode-s", "3", "--eval-episodes", "1",
         "--updates", "40", "--identify", "--out", str(out)]
    )  # fmt: skip
    payload = json.loads((out / "bench_finetune_loop.json").read_text())
    (row,) = payload["rows"]
    assert code == (0 if payload["target_met"] else 1)
    # the simulation the policy trained in swings up; the real-style board does not (issue 6's gap)
    assert row["sim"]["upright_fraction"] > row["before"]["upright_fraction"] + 0.2
    assert [r["round"] for r in row["rounds"]] == [0, 1]
    # the second round's dataset holds both rounds' bags; the noise never tripped the band cutoff
    assert row["rounds"][1]["transitions"] > row["rounds"][0]["transitions"] > 250
    assert "voltage_band" not in row["rounds"][0]["collect"]["cutoffs"]
    final = Path(row["final_policy"])
    assert final.is_file() and final.parent.name == "round1"
    assert math.isfinite(row["after"]["upright_fraction"])
    # --identify: the logs show the real-style board's delay and its courseware motor, 2.5x the sim's torque per volt
    identified = row["identified"]
    assert identified["transport_delay_s"] == pytest.approx(0.02, abs=2e-3)
    assert identified["constants_vs_sim"]["torque_per_volt"] == pytest.approx(2.52, rel=0.1)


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


@pytest.mark.slow  # a minute of training end to end: out of make test (under 6 min), in make test-realtime
def test_the_identified_simulation_method_fits_the_rig_and_trains_in_it(bench, tmp_path):
    out = tmp_path / "bench"
    code = bench.main(
        ["--device", str(REPO / "config" / "devices" / "virtual_qube_tutorial_30ms.yaml"), "--seeds", "0",
         "--rounds", "1", "--collect-episodes", "2", "--episode-s", "5", "--eval-episodes", "1",
         "--method", "identified-sim", "--sim-episodes", "1", "--sim-eval-episodes", "1", "--out", str(out)]
    )  # fmt: skip
    payload = json.loads((out / "bench_finetune_loop.json").read_text())
    (row,) = payload["rows"]
    assert code == (0 if payload["target_met"] else 1)
    (round0,) = row["rounds"]
    # the board's 30 ms delay, dead zone and friction, found in 10 s of logs, are the simulation's
    assert round0["identified_env_config"]["transport_delay_s"] == pytest.approx(0.03, abs=2e-3)
    assert round0["identified_env_config"]["dead_zone_v"] == pytest.approx(0.3, abs=0.1)
    assert [e["episode"] for e in round0["sim_evaluations"]] == [60, 61]  # the start agent, then the trained one
    assert Path(row["final_policy"]).is_file()

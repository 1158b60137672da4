"""Stop/save criteria of the training options and the Episode Manager files (no agent needed)."""

from __future__ import annotations

import json
import math

import pytest

from rl_hil.training.episode_manager import EpisodeManager, EpisodeRecord
from rl_hil.training.trainer import CRITERIA, criterion_met, criterion_value

REWARDS = [-10.0, -5.0, 0.0, 5.0, 20.0]
STEPS = [100, 200, 300, 400, 500]


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("AverageSteps", (300 + 400 + 500) / 3),
        ("AverageReward", (0.0 + 5.0 + 20.0) / 3),
        ("EpisodeReward", 20.0),
        ("GlobalStepCount", 1500.0),
        ("EpisodeCount", 5.0),
    ],
)
def test_criterion_values_follow_the_toolbox_definitions(name, expected):
    assert criterion_value(name, REWARDS, STEPS, window=3, total_steps=1500) == pytest.approx(expected)


def test_criteria_are_met_at_or_above_the_value_and_never_for_none():
    assert criterion_met("EpisodeReward", 0.0, 0.0) and criterion_met("EpisodeReward", 1.0, 0.0)
    assert not criterion_met("EpisodeReward", -0.1, 0.0)
    assert not criterion_met("None", math.inf, -math.inf)
    assert criterion_value("None", REWARDS, STEPS, 3, 0) == -math.inf
    assert set(CRITERIA) >= {"AverageSteps", "AverageReward", "EpisodeReward", "GlobalStepCount", "EpisodeCount"}
    with pytest.raises(ValueError, match="unknown criterion"):
        criterion_value("BestReward", REWARDS, STEPS, 3, 0)


def record(k: int) -> EpisodeRecord:
    return EpisodeRecord(k, float(k), float(k) / 2, float(k) - 1, 10, 10.0, 10 * k, 0.5 * k)


def test_past_a_thousand_episodes_the_figure_draws_bins_with_the_reward_s_band():
    from rl_hil.training.episode_manager import PLOTTED_POINTS, plotted_curves

    few = plotted_curves([record(k) for k in range(1, 11)])
    assert list(few["reward"]) == [float(k) for k in range(1, 11)] and "reward_low" not in few
    many = plotted_curves([record(k) for k in range(1, 3 * PLOTTED_POINTS + 1)])  # three episodes a bin
    assert len(many["episode"]) == PLOTTED_POINTS
    assert (many["episode"][0], many["reward_low"][0], many["reward_high"][0]) == (2.0, 1.0, 3.0)
    assert many["average"][-1] == pytest.approx((2998 + 2999 + 3000) / 6) and many["q0"][-1] == 2998.0


def test_redraws_wait_twenty_draw_times_when_drawing_is_slow(tmp_path, monkeypatch):
    import rl_hil.training.episode_manager as episode_manager

    clock = [0.0]
    monkeypatch.setattr(episode_manager.time, "monotonic", lambda: clock[0])
    manager = EpisodeManager(tmp_path, "test", plots=True, refresh_s=1.0)
    drawn = []

    def slow_draw():  # a draw that takes 0.2 s of the clock
        drawn.append(clock[0])
        manager._last_draw, manager._draw_s = clock[0] + 0.2, 0.2

    monkeypatch.setattr(manager, "draw", slow_draw)
    for k in range(1, 60):
        clock[0] = 0.1 * k
        manager.add(record(k))
    # the first at once, then 4 s after each draw ended (20 x 0.2 s), not every refresh_s (1 s)
    assert drawn == pytest.approx([0.1, 4.3])


def test_episode_manager_writes_jsonl_csv_and_png(tmp_path):
    manager = EpisodeManager(tmp_path, "test", plots=True, refresh_s=0.0)
    for k in range(1, 6):
        manager.add(record(k))
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert [json.loads(line)["EpisodeReward"] for line in lines] == [1.0, 2.0, 3.0, 4.0, 5.0]
    csv_lines = (tmp_path / "episodes.csv").read_text().splitlines()
    assert csv_lines[0].split(",")[:4] == ["episode", "EpisodeReward", "AverageReward", "EpisodeQ0"]
    assert len(csv_lines) == 6
    assert (tmp_path / "training.png").stat().st_size > 5_000
    again = EpisodeManager(tmp_path, "test")
    again.load_existing()
    assert again.records == manager.records

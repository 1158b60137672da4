"""The toolbox's Episode Manager as files: an episode log (JSONL and CSV) and a PNG of the curves.

Per episode: EpisodeReward, AverageReward (running mean over ScoreAveragingWindowLength),
EpisodeQ0 (the critic's estimate of the discounted return from the first observation), steps,
global steps, wall time and, after the episodes that ran an evaluation, EvaluationStatistic. The
figure shows the three curves the toolbox plots; it is redrawn every ``refresh_s`` seconds during
training (or, when drawing takes longer than 1/20 of that, every 20 draw times: drawing never takes
more than 5 % of a run) and once at the end, written atomically so a viewer never reads half a PNG.
Beyond :data:`PLOTTED_POINTS` episodes (256 envs end tens of thousands) each curve is drawn over
that many bins of consecutive episodes: the episode reward as the band from each bin's lowest to its
highest with its mean, the other two as their bin means; every point was 3.5 s a draw at 22,000.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

PLOTTED_POINTS = 1000
"""Episodes drawn one by one up to this many; beyond, curves of this many bins."""
DRAW_SHARE = 0.05
"""At most this share of a run's wall time goes to redrawing the figure."""


@dataclass(frozen=True)
class EpisodeRecord:
    episode: int
    EpisodeReward: float
    AverageReward: float
    EpisodeQ0: float
    EpisodeSteps: int
    AverageSteps: float
    TotalAgentSteps: int
    WallTime_s: float
    EvaluationStatistic: float | None = None
    """The evaluator's statistic of the greedy episodes run after this episode (None: none ran)."""


def plotted_curves(records: list[EpisodeRecord]) -> dict[str, np.ndarray]:
    """The figure's curves: ``episode``, ``reward``, ``average``, ``q0`` per record, or beyond
    :data:`PLOTTED_POINTS` records their means over that many bins of consecutive episodes, with
    ``reward_low`` and ``reward_high``, each bin's lowest and highest episode reward."""
    columns = np.array([(r.episode, r.EpisodeReward, r.AverageReward, r.EpisodeQ0) for r in records], float)
    names = ("episode", "reward", "average", "q0")
    if len(columns) <= PLOTTED_POINTS:
        return dict(zip(names, columns.T))
    bins = np.array_split(columns, PLOTTED_POINTS)
    curves = dict(zip(names, np.array([b.mean(axis=0) for b in bins]).T))
    curves["reward_low"] = np.array([b[:, 1].min() for b in bins])
    curves["reward_high"] = np.array([b[:, 1].max() for b in bins])
    return curves


class EpisodeManager:
    """Appends episode records to ``episodes.jsonl`` and ``episodes.csv`` and draws ``training.png``."""

    def __init__(self, directory: Path, title: str, plots: bool = True, refresh_s: float = 10.0):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.title = title
        self.plots = plots
        self.refresh_s = refresh_s
        self.records: list[EpisodeRecord] = []
        self._last_draw = -math.inf
        self._draw_s = 0.0  # how long the last draw took [s]
        self.jsonl_path = self.directory / "episodes.jsonl"
        self.csv_path = self.directory / "episodes.csv"
        self.png_path = self.directory / "training.png"

    def load_existing(self) -> None:
        """Re-read the log of an interrupted run (resume appends to it)."""
        if self.jsonl_path.exists():
            for line in self.jsonl_path.read_text().splitlines():
                if line.strip():
                    self.records.append(EpisodeRecord(**json.loads(line)))

    def rewrite(self, records: list[EpisodeRecord]) -> None:
        """Replace the log files with ``records`` (resume cuts a log that ran ahead of its checkpoint)."""
        self.records = []
        for path in (self.jsonl_path, self.csv_path):
            path.unlink(missing_ok=True)
        plots, self.plots = self.plots, False
        for record in records:
            self.add(record)
        self.plots = plots

    def add(self, record: EpisodeRecord) -> None:
        self.records.append(record)
        row = asdict(record)
        with self.jsonl_path.open("a") as f:
            f.write(json.dumps(row) + "\n")
        new_csv = not self.csv_path.exists()
        with self.csv_path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(row))
            if new_csv:
                writer.writeheader()
            writer.writerow(row)
        if self.plots and time.monotonic() - self._last_draw >= max(self.refresh_s, self._draw_s / DRAW_SHARE):
            self.draw()

    def draw(self) -> Path | None:
        if not self.records:
            return None
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        started = time.monotonic()
        curves = plotted_curves(self.records)
        episodes, reward, average, q0 = curves["episode"], curves["reward"], curves["average"], curves["q0"]
        fig, ax = plt.subplots(figsize=(9, 4.5))
        if "reward_low" not in curves:
            ax.plot(episodes, reward, lw=0.8, marker=".", ms=3, color="C0", label="Episode reward")
        else:
            low, high = curves["reward_low"], curves["reward_high"]
            ax.fill_between(episodes, low, high, color="C0", alpha=0.25, lw=0, label="Episode reward (lowest–highest)")
            ax.plot(episodes, reward, lw=0.8, color="C0", label="Episode reward (mean)")
        ax.plot(episodes, average, lw=1.6, color="C1", label="Average reward")
        ax.plot(episodes, q0, lw=1.0, ls="--", color="C2", label="Episode Q0")
        evaluated = [r for r in self.records if r.EvaluationStatistic is not None]
        if evaluated:
            ax.plot(
                [r.episode for r in evaluated],
                [r.EvaluationStatistic for r in evaluated],
                ls="none", marker="D", ms=4, color="C3", label="Evaluation statistic",
            )  # fmt: skip
        ax.set_xlabel("Episode number")
        ax.set_ylabel("Episode reward")
        last = self.records[-1]
        ax.set_title(f"{self.title} — episode {last.episode}, {last.TotalAgentSteps} steps, {last.WallTime_s:.0f} s")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        fig.tight_layout()
        tmp = self.png_path.with_name(self.png_path.stem + ".tmp.png")
        fig.savefig(tmp, dpi=100)
        plt.close(fig)
        os.replace(tmp, self.png_path)
        self._last_draw = time.monotonic()
        self._draw_s = self._last_draw - started
        return self.png_path

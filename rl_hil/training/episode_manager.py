"""The toolbox's Episode Manager as files: an episode log (JSONL and CSV) and a PNG of the curves.

Per episode: EpisodeReward, AverageReward (running mean over ScoreAveragingWindowLength),
EpisodeQ0 (the critic's estimate of the discounted return from the first observation), steps,
global steps, wall time and, after the episodes that ran an evaluation, EvaluationStatistic. The figure shows the three curves the toolbox plots; it is redrawn
every ``refresh_s`` seconds during training and once at the end, written atomically so a viewer
never reads half a PNG.
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path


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
        if self.plots and time.monotonic() - self._last_draw >= self.refresh_s:
            self.draw()

    def draw(self) -> Path | None:
        if not self.records:
            return None
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        episodes = [r.episode for r in self.records]
        fig, ax = plt.subplots(figsize=(9, 4.5))
        ax.plot(episodes, [r.EpisodeReward for r in self.records], lw=0.8, marker=".", ms=3, label="Episode reward")
        ax.plot(episodes, [r.AverageReward for r in self.records], lw=1.6, label="Average reward")
        ax.plot(episodes, [r.EpisodeQ0 for r in self.records], lw=1.0, ls="--", label="Episode Q0")
        evaluated = [r for r in self.records if r.EvaluationStatistic is not None]
        if evaluated:
            ax.plot(
                [r.episode for r in evaluated],
                [r.EvaluationStatistic for r in evaluated],
                ls="none", marker="D", ms=4, label="Evaluation statistic",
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
        return self.png_path

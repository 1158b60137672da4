"""The training loop behind ``rl-hil train CONFIG.yaml`` (the toolbox's ``train(agent, env, opts)``).

Per step: act (with exploration) → env.step → observe → one update (N environments together, and
every PPO run: :mod:`rl_hil.training.vector_training`). Per episode: the Episode Manager record and
figure, the stop and save criteria of the training options, a checkpoint.
A checkpoint holds everything to resume or deploy: the agent's full state (networks, targets,
optimizers, noise, epsilon, counters, RNG states), the config as loaded, the env id, the episode
and step counts, and the library versions. Ctrl-C or SIGTERM finishes the current step,
saves, and returns; the interrupted episode is not recorded and resume starts it again, so a resume
is exact (the same as an uninterrupted run) from a checkpoint taken at an episode boundary, which
every periodic and final checkpoint is.

Reproducibility: episode k resets the env with seed ``seed + k`` and the agent draws from
generators seeded by ``seed``, so the same config trains the same agent, and a resumed run does
the same next update as an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import math
import os
import platform
import signal
import threading
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import rl_hil
import rl_hil.envs  # noqa: F401  (registers the env ids)
from rl_hil.config.checks import ConfigError
from rl_hil.training.episode_manager import EpisodeManager, EpisodeRecord
from rl_hil.training.options import STOP_TRAINING_CRITERIA

CHECKPOINT_FORMAT = 1
CRITERIA = STOP_TRAINING_CRITERIA


def criterion_value(
    name: str,
    rewards: Sequence[float],
    steps: Sequence[int],
    window: int,
    total_steps: int,
    evaluation: float | None = None,
) -> float:
    """The quantity a StopTrainingCriteria / SaveAgentCriteria name compares with its value.

    ``evaluation`` is the EvaluationStatistic of an evaluation run after this episode, None when
    none ran: the EvaluationStatistic criteria are then never met (the toolbox checks them only
    when an evaluation happens).
    """
    if name == "EvaluationStatistic":
        return -math.inf if evaluation is None else float(evaluation)
    if name == "AverageSteps":
        return float(np.mean(steps[-window:]))
    if name == "AverageReward":
        return float(np.mean(rewards[-window:]))
    if name == "EpisodeReward":
        return float(rewards[-1])
    if name == "GlobalStepCount":
        return float(total_steps)
    if name == "EpisodeCount":
        return float(len(rewards))
    if name == "None":
        return -math.inf
    raise ValueError(f"unknown criterion {name!r}; known: {CRITERIA}")


def criterion_met(name: str, value: float, threshold: float) -> bool:
    """The toolbox's rule: met when the value equals or exceeds the threshold (never for None)."""
    return name != "None" and value >= threshold


@dataclass
class TrainResult:
    status: str
    """``stopped`` (StopTrainingCriteria met), ``max_episodes``, ``max_wall_time`` (the training option
    ``max_wall_time_s`` passed at an episode end), or ``interrupted`` (Ctrl-C)."""
    episodes: int
    total_steps: int
    wall_time_s: float
    checkpoint: Path
    best_checkpoint: Path | None
    records: list[EpisodeRecord]


def cpu_model() -> str:
    """The CPU's model name (Linux /proc/cpuinfo; else what :mod:`platform` knows)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def versions() -> dict[str, str]:
    """Library versions and the CPU a run trained on.

    The CPU is recorded because a seed fixes a run only on one kind of CPU: torch's and MKL's kernels
    are chosen per CPU (``cpu_capability``; MKL's branch, ``MKL_CBWR`` when set), and their float
    results differ in the last bits, which a chaotic task such as the swing-up grows into another run
    (docs/training.md).
    """
    import torch

    return {
        "rl_hil": rl_hil.__version__,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "gymnasium": gym.__version__,
        "cpu": cpu_model(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "mkl_cbwr": os.environ.get("MKL_CBWR", "auto"),
    }


def save_checkpoint(
    path: Path,
    agent: Any,
    config: Any,
    raw_config: dict,
    episode: int,
    total_steps: int,
    wall: float,
    include_buffer: bool = True,
) -> Path:
    """Write a checkpoint atomically; ``include_buffer`` keeps the replay memory (needed to resume
    exactly; not needed to deploy)."""
    import torch

    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "agent_kind": config.agent,
        "agent_state": agent.state_dict(include_buffer=include_buffer),
        "config": raw_config,
        "env_id": config.env_id,
        "env_config_resolved": resolved_env_config(config),
        "episode": episode,
        "total_steps": total_steps,
        "wall_time_s": wall,
        "versions": versions(),
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)  # atomic: an interrupted save never leaves half a checkpoint
    return path


def resolved_env_config(config: Any) -> dict:
    """The env's full configuration (every default filled in: observation scales, reward weights,
    plant parameters), as plain data."""
    env = gym.make(config.env_id, config=config.env_config).unwrapped
    return _plain(dataclasses.asdict(env.config))


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def load_checkpoint(path: Path) -> dict:
    import torch

    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as error:  # noqa: BLE001 - any failure to read is the same thing to the user
        raise ValueError(f"{path}: not a readable rl_hil checkpoint ({error})") from error
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not an rl_hil checkpoint of format {CHECKPOINT_FORMAT}")
    return payload


class Trainer:
    """Train ``config`` (a TrainConfig); ``raw_config`` is the mapping it was loaded from (saved as is)."""

    def __init__(
        self,
        config: Any,
        raw_config: dict,
        output_dir: Path | None = None,
        progress: bool = True,
        checkpoint_every: int = 10,
    ):
        import torch

        from rl_hil.agents import make_agent

        # One intra-op thread: the same config then trains the same agent on any machine (a reduction
        # split over threads sums in another order), and at these network sizes two threads were
        # no faster here (4.9 vs 5.1 ms per DDPG update).
        torch.set_num_threads(1)
        self.config = config
        self.raw_config = raw_config
        self.output_dir = Path(output_dir or config.output_dir)
        self.progress = progress
        self.checkpoint_every = max(1, int(checkpoint_every))
        """Episodes between full checkpoints (with the replay memory); the last one is always saved."""
        self.env = gym.make(config.env_id, config=config.env_config).unwrapped
        self.evaluator = config.evaluator
        self.eval_env = (
            None
            if self.evaluator is None
            else gym.make(config.env_id, config={**config.env_config, **self.evaluator.env_config}).unwrapped
        )
        self.agent = make_agent(
            config.agent, config.agent_options, self.env.observation_space, self.env.action_space, config.seed
        )
        opts = config.training_options
        env_ts = float(self.env.config.sample_time_s)
        if abs(float(config.agent_options.sample_time) - env_ts) > 1e-12:
            # The OU law uses the agent's Ts; the plant runs at the env's. They must agree.
            raise ConfigError(
                f"agent_options.SampleTime {config.agent_options.sample_time} differs from the env's sample "
                f"time {env_ts} s; set SampleTime: {env_ts}"
            )
        self.manager = EpisodeManager(
            self.output_dir, f"{config.agent.upper()} on {config.env_id}", plots=opts.plots != "none"
        )
        self.episode = 0
        self.total_steps = 0
        self._evaluated_at_steps = 0  # env steps at the last evaluation (evaluation_every_steps counts from it)
        self._evaluations: list[float] = []  # this run's evaluation statistics (consecutive_evaluations)
        self.wall_offset_s = 0.0
        self._interrupt = False
        self._resumed = False
        self._last_evaluation: float | None = None
        self.last_trials: dict[str, Any] | None = None
        """The last SwingUpSuccesses evaluation's figures (rl_hil.evaluation.swingup_trials.TrialReport.summary)."""

    def resume(self, checkpoint: Path) -> None:
        payload = load_checkpoint(checkpoint)
        if payload["env_id"] != self.config.env_id or payload["agent_kind"] != self.config.agent:
            raise ValueError(
                f"{checkpoint} holds a {payload['agent_kind']} agent for {payload['env_id']}, "
                f"the config a {self.config.agent} agent for {self.config.env_id}"
            )
        if payload["agent_state"].get("buffer") is None:
            warnings.warn(
                f"{checkpoint} was saved without its replay memory (a saved agent, not a training checkpoint): "
                "training continues from an empty buffer, so it is not the run it came from",
                stacklevel=2,
            )
        self.agent.load_state_dict(payload["agent_state"])
        if getattr(self.config.agent_options, "reset_experience_buffer_before_training", False):
            self.agent.buffer.clear()
        self.episode = int(payload["episode"])
        self.total_steps = int(payload["total_steps"])
        self._evaluated_at_steps = self.total_steps
        self.wall_offset_s = float(payload["wall_time_s"])
        # The log may run ahead of the checkpoint (full checkpoints come every few episodes): cut it back.
        self.manager.load_existing()
        self.manager.rewrite(self.manager.records[: self.episode])
        self._resumed = True

    def run(self, on_episode: Callable[[EpisodeRecord], None] | None = None) -> TrainResult:
        """Train until a stop criterion, MaxEpisodes, max_wall_time_s or Ctrl-C; subnormal floats flushed meanwhile."""
        from rl_hil.agents.base import flush_denormal

        if not self._resumed:
            # A new run into a directory that holds an earlier run's log replaces that log: appended
            # to it, the episodes of two runs would read as one (episode numbers restarting at 1).
            self.manager.rewrite([])
        with flush_denormal():
            if self.vectorized:
                from rl_hil.training.vector_training import run_vector

                return run_vector(self, on_episode)
            return self._run(on_episode)

    @property
    def vectorized(self) -> bool:
        """Whether training steps N environments together (NumEnvironments > 1, and always for PPO,
        which learns from rollouts): :mod:`rl_hil.training.vector_training`."""
        return self.config.training_options.num_environments > 1 or self.config.agent == "ppo"

    def _run(self, on_episode: Callable[[EpisodeRecord], None] | None) -> TrainResult:
        opts = self.config.training_options
        start = time.monotonic() - self.wall_offset_s
        rewards = [r.EpisodeReward for r in self.manager.records]
        steps = [r.EpisodeSteps for r in self.manager.records]
        checkpoint = self.output_dir / "checkpoint.pt"
        best: Path | None = None
        status = "max_episodes"
        bar = self._progress_bar(opts.max_episodes)
        writer = tensorboard_writer(self.output_dir)
        previous_handler = self._catch_ctrl_c()
        try:
            while self.episode < opts.max_episodes:
                episode_reward, episode_steps, q0, diagnostics = self._train_episode()
                if self._interrupt:
                    status = "interrupted"  # the partial episode is not recorded; the agent state is
                    break
                self.episode += 1
                rewards.append(episode_reward)
                steps.append(episode_steps)
                evaluation = self.evaluate() if self._evaluation_due() else None
                record = self._record(rewards, steps, q0, evaluation, time.monotonic() - start)
                self._report(record, diagnostics, writer, bar)
                if on_episode is not None:
                    on_episode(record)
                saved, stop = self._apply_criteria(rewards, steps, evaluation, checkpoint, record.WallTime_s)
                best = saved or best
                if stop is not None:
                    status = stop
                    break
        finally:
            if status == "interrupted":
                self._save(checkpoint, time.monotonic() - start)
            self._close(previous_handler, bar, writer)
        return TrainResult(
            status, self.episode, self.total_steps, time.monotonic() - start, checkpoint, best, self.manager.records
        )

    def _train_episode(self) -> tuple[float, int, float, dict[str, float]]:
        """One episode with exploration and an update per step, cut at MaxStepsPerEpisode or by
        Ctrl-C (``self._interrupt``): (reward, steps, Q0 at the start, the last update's diagnostics)."""
        opts, env, agent = self.config.training_options, self.env, self.agent
        obs, _ = env.reset(seed=self.config.seed + self.episode)
        agent.reset_episode()
        q0 = float(agent.q0(obs))
        episode_reward = 0.0
        diagnostics: dict[str, float] = {}
        t = 0
        for t in range(1, opts.max_steps_per_episode + 1):
            action = agent.act(obs, explore=True)
            next_obs, reward, terminated, truncated, _ = env.step(action)
            truncated = truncated or t == opts.max_steps_per_episode
            agent.observe(obs, action, reward, next_obs, terminated, truncated)
            diagnostics = agent.update()
            self.total_steps += 1
            episode_reward += float(reward)
            obs = next_obs
            if terminated or truncated or self._interrupt:
                break
        return episode_reward, t, q0, diagnostics

    def _record(
        self, rewards: list[float], steps: list[int], q0: float, evaluation: float | None, wall: float
    ) -> EpisodeRecord:
        """The Episode Manager's record of the episode just ended (the last of ``rewards``/``steps``)."""
        window = self.config.training_options.score_averaging_window_length
        record = EpisodeRecord(
            episode=self.episode,
            EpisodeReward=rewards[-1],
            AverageReward=float(np.mean(rewards[-window:])),
            EpisodeQ0=q0,
            EpisodeSteps=steps[-1],
            AverageSteps=float(np.mean(steps[-window:])),
            TotalAgentSteps=self.total_steps,
            WallTime_s=wall,
            EvaluationStatistic=evaluation,
        )
        self.manager.add(record)
        return record

    def _report(self, record: EpisodeRecord, diagnostics: dict[str, float], writer: Any, bar: Any) -> None:
        """The episode on TensorBoard (when installed), the progress bar, or a printed line (Verbose)."""
        evaluation, wall = record.EvaluationStatistic, record.WallTime_s
        if writer is not None:
            for key in ("EpisodeReward", "AverageReward", "EpisodeQ0", "EpisodeSteps"):
                writer.add_scalar(key, getattr(record, key), self.episode)
            if evaluation is not None:
                writer.add_scalar("EvaluationStatistic", evaluation, self.episode)
            for key, value in diagnostics.items():
                writer.add_scalar(f"update/{key}", value, self.total_steps)
        if bar is not None:
            bar.update(1)
            self._last_evaluation = evaluation if evaluation is not None else self._last_evaluation
            bar.set_postfix(
                reward=f"{record.EpisodeReward:.1f}", avg=f"{record.AverageReward:.1f}", Q0=f"{record.EpisodeQ0:.1f}",
                steps_per_s=f"{self.total_steps / max(wall, 1e-9):.0f}",
                **({} if self._last_evaluation is None else {"eval": f"{self._last_evaluation:.1f}"}),
            )  # fmt: skip
        elif self.config.training_options.verbose:
            shown = "" if evaluation is None else f" evaluation {evaluation:.2f}"
            print(f"episode {self.episode}: reward {record.EpisodeReward:.2f} average {record.AverageReward:.2f} "
                  f"Q0 {record.EpisodeQ0:.2f} steps {record.EpisodeSteps}{shown} "
                  f"({self.total_steps / max(wall, 1e-9):.0f} steps/s)")  # fmt: skip

    def _apply_criteria(
        self,
        rewards: list[float],
        steps: list[int],
        evaluation: float | None,
        checkpoint: Path,
        wall: float,
        periodic: bool | None = None,
    ) -> tuple[Path | None, str | None]:
        """After an episode: save the agent when SaveAgentCriteria is met, write the checkpoint when
        stopping, at MaxEpisodes or when ``periodic`` (default: every ``checkpoint_every`` episodes);
        returns (the agent saved or None, why training stops: ``"stopped"`` when StopTrainingCriteria
        is met, else ``"max_wall_time"`` when ``wall`` [s] reached max_wall_time_s, else None)."""
        opts = self.config.training_options
        window = opts.score_averaging_window_length
        evaluation = self._held_evaluation(evaluation)
        saved = None
        save_value = criterion_value(opts.save_agent_criteria, rewards, steps, window, self.total_steps, evaluation)
        if criterion_met(opts.save_agent_criteria, save_value, opts.save_agent_value):
            saved = self._save(
                self.output_dir / opts.save_agent_directory / f"agent_episode_{self.episode}.pt",
                wall,
                include_buffer=False,
            )
        stop_value = criterion_value(opts.stop_training_criteria, rewards, steps, window, self.total_steps, evaluation)
        stop = None
        if criterion_met(opts.stop_training_criteria, stop_value, opts.stop_training_value):
            stop = "stopped"
        elif opts.max_wall_time_s is not None and wall >= opts.max_wall_time_s:
            stop = "max_wall_time"
        if periodic is None:
            periodic = self.episode % self.checkpoint_every == 0
        if stop is not None or self.episode >= opts.max_episodes or periodic:
            self._save(checkpoint, wall)
        return saved, stop

    def _held_evaluation(self, evaluation: float | None) -> float | None:
        """What the EvaluationStatistic criteria compare after an episode: None when no evaluation ran,
        else the lowest of the last ``consecutive_evaluations`` statistics (−∞ before there are that
        many; counted from this run's start or resume)."""
        if evaluation is None or self.evaluator is None:
            return evaluation
        self._evaluations.append(float(evaluation))
        needed = self.evaluator.consecutive_evaluations
        return min(self._evaluations[-needed:]) if len(self._evaluations) >= needed else -math.inf

    def _save(self, path: Path, wall: float, include_buffer: bool = True) -> Path:
        return save_checkpoint(
            path, self.agent, self.config, self.raw_config, self.episode, self.total_steps, wall, include_buffer
        )

    def _close(self, previous_handler: Any, bar: Any, writer: Any) -> None:
        """Give the signals back, close the bar and the TensorBoard writer, draw the figure."""
        if previous_handler is not None:
            signal.signal(signal.SIGINT, previous_handler)
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
        self.manager.draw()

    def _evaluation_due(self) -> bool:
        """At an episode end: the evaluator's EvaluationFrequency-th episode, or the first end past a
        multiple of its evaluation_every_steps."""
        if self.evaluator is None:
            return False
        every_steps = self.evaluator.evaluation_every_steps
        if every_steps is None:
            return self.episode % self.evaluator.evaluation_frequency == 0
        return self.total_steps // every_steps > self._evaluated_at_steps // every_steps

    def evaluate(self) -> float:
        """The evaluator's greedy episodes (rlEvaluator): no noise, nothing stored, no update, and no
        draw from the agent's generators, so training continues exactly as without them."""
        ev, agent, env = self.evaluator, self.agent, self.eval_env
        assert ev is not None and env is not None
        self._evaluated_at_steps = self.total_steps
        if ev.evaluation_statistic_type == "SwingUpSuccesses":
            from rl_hil.evaluation.swingup_trials import swingup_trials

            trial_config = {**self.config.env_config, **ev.env_config}
            if ev.max_steps_per_episode is not None:
                trial_config["episode_steps"] = ev.max_steps_per_episode
            report = swingup_trials(
                lambda obs: agent.act_batch(obs, explore=False),
                trial_config,
                ev.upright_within_s,
                seeds=range(ev.random_seeds, ev.random_seeds + ev.num_episodes),
            )
            self.last_trials = report.summary()
            return float(report.successes)
        max_steps = ev.max_steps_per_episode or self.config.training_options.max_steps_per_episode
        rewards = []
        for i in range(ev.num_episodes):
            obs, _ = env.reset(seed=ev.random_seeds + i)
            total = 0.0
            for _ in range(max_steps):
                obs, reward, terminated, truncated, _ = env.step(agent.act(obs, explore=False))
                total += float(reward)
                if terminated or truncated:
                    break
            rewards.append(total)
        return ev.statistic(rewards)

    def _catch_ctrl_c(self):
        """Ctrl-C (or SIGTERM from a supervisor) sets a flag the loop checks after each step, so no
        update is cut in half; a second one falls back to the default handler (abort the save)."""
        if threading.current_thread() is not threading.main_thread():
            return None
        previous_term = signal.getsignal(signal.SIGTERM)

        def on_signal(signum, frame):
            self._interrupt = True
            signal.signal(signal.SIGINT, signal.default_int_handler)
            signal.signal(signal.SIGTERM, previous_term)

        signal.signal(signal.SIGTERM, on_signal)
        return signal.signal(signal.SIGINT, on_signal)

    def _progress_bar(self, total: int):
        if not self.progress:
            return None
        from tqdm import tqdm

        return tqdm(total=total, initial=self.episode, desc="train", unit="episode", dynamic_ncols=True)


def tensorboard_writer(directory: Path):
    """A SummaryWriter if tensorboard is installed, else None (it is optional)."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(log_dir=str(directory / "tensorboard"))

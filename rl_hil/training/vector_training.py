"""Training on N environments stepped together (``training_options.NumEnvironments``, and always for PPO).

Per step of the vector env: one batched forward pass for the N actions (``agent.act_batch``), one
``env.step``, the N transitions to the agent (``observe_batch``; a sub-env whose episode ended
passes that episode's last observation, not the next one's first), then ``agent.learn()`` — the
algorithm decides how much to learn from it (PPO: an update per full rollout; DDPG/TD3/SAC/DQN:
their update-to-data ratio).

Episodes: every sub-env runs its own; each one that ends is an Episode Manager record (reward,
steps, the critic's Q0 at its first observation), numbered in the order they end. MaxEpisodes,
the save and stop criteria count those records as the single-env loop counts its episodes; the
periodic checkpoint comes every ``checkpoint_every`` × N records (one every 10 of 256 envs'
episodes took 6 % of a profiled PPO run). An evaluation runs after a step in which the episode count
reached a multiple of EvaluationFrequency, or the env steps passed a multiple of the evaluator's
``evaluation_every_steps`` (at most one per step, recorded on that step's last episode). The episode
length is the env's, cut to MaxStepsPerEpisode.

Environments: an env id with a numpy batch version (:data:`rl_hil.envs.VECTOR_ENTRY_POINTS`, the
QUBE swing-up) runs it; any other is vectorized by gymnasium's ``SyncVectorEnv``. Both reset each
ended sub-env in the same step. The vector env is reset once, with seed ``seed + episode``.

Resume is not exact here (unlike the single-env loop): a checkpoint falls between episodes of some
sub-envs, and a resumed run starts every sub-env on a fresh episode, PPO on a fresh rollout.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from rl_hil.envs import VECTOR_ENTRY_POINTS
from rl_hil.training.episode_manager import EpisodeRecord

if TYPE_CHECKING:
    from collections.abc import Callable

    from rl_hil.training.trainer import Trainer, TrainResult


def make_vector_env(env_id: str, env_config: dict[str, Any], num_envs: int, max_steps: int) -> gym.vector.VectorEnv:
    """N copies of ``env_id`` stepped together, episodes at most ``max_steps`` long, reset in the same step."""
    if env_id in VECTOR_ENTRY_POINTS:
        config = dict(env_config)
        resolved = gym.make(env_id, config=config).unwrapped.config  # the env's defaults filled in
        config["episode_steps"] = min(int(resolved.episode_steps), max_steps)
        return gym.make_vec(env_id, num_envs, vectorization_mode="vector_entry_point", config=config)
    return gym.make_vec(
        env_id,
        num_envs,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
        wrappers=[lambda env: gym.wrappers.TimeLimit(env, max_steps)],
        config=env_config,
    )


def final_observations(next_obs: np.ndarray, done: np.ndarray, info: dict[str, Any]) -> np.ndarray:
    """``next_obs`` with each ended sub-env's row replaced by its episode's last observation."""
    if not np.any(done):
        return next_obs
    final = np.array(next_obs, copy=True)
    for i in np.flatnonzero(done):
        final[i] = info["final_obs"][i]
    return final


def run_vector(trainer: Trainer, on_episode: Callable[[EpisodeRecord], None] | None) -> TrainResult:
    """Train ``trainer``'s agent on ``NumEnvironments`` envs until a stop criterion, MaxEpisodes,
    max_wall_time_s (checked when an episode ends, as the criteria are) or Ctrl-C."""
    from rl_hil.training.trainer import TrainResult, tensorboard_writer

    config, agent = trainer.config, trainer.agent
    opts = config.training_options
    n = int(opts.num_environments)
    env = make_vector_env(config.env_id, config.env_config, n, int(opts.max_steps_per_episode))
    start = time.monotonic() - trainer.wall_offset_s
    rewards = [r.EpisodeReward for r in trainer.manager.records]
    steps = [r.EpisodeSteps for r in trainer.manager.records]
    checkpoint = trainer.output_dir / "checkpoint.pt"
    best = None
    status = "max_episodes"
    bar = trainer._progress_bar(opts.max_episodes)
    writer = tensorboard_writer(trainer.output_dir)
    previous_handler = trainer._catch_ctrl_c()
    obs, _ = env.reset(seed=config.seed + trainer.episode)
    episode_reward = np.zeros(n)
    episode_steps = np.zeros(n, dtype=np.int64)
    q0 = np.array([agent.q0(o) for o in obs])
    diagnostics: dict[str, float] = {}
    try:
        while trainer.episode < opts.max_episodes and status == "max_episodes":
            actions = agent.act_batch(obs, explore=True)
            next_obs, reward, terminated, truncated, info = env.step(actions)
            terminated, truncated = np.asarray(terminated, bool), np.asarray(truncated, bool)
            done = terminated | truncated
            agent.observe_batch(obs, actions, reward, final_observations(next_obs, done, info), terminated, truncated)
            diagnostics = agent.learn() or diagnostics
            trainer.total_steps += n
            episode_reward += reward
            episode_steps += 1
            obs = next_obs
            if trainer._interrupt:
                status = "interrupted"
                break
            ended = np.flatnonzero(done)
            if ended.size == 0:
                continue
            first, evaluation_due = trainer.episode, False
            every = trainer.checkpoint_every * n  # rounds of all N envs: 256 envs end ~30 episodes a second
            for count, i in enumerate(ended, start=1):
                trainer.episode += 1
                rewards.append(float(episode_reward[i]))
                steps.append(int(episode_steps[i]))
                last = count == ended.size or trainer.episode >= opts.max_episodes
                evaluation_due = evaluation_due or trainer._evaluation_due()
                evaluation = trainer.evaluate() if last and evaluation_due else None
                record = trainer._record(rewards, steps, float(q0[i]), evaluation, time.monotonic() - start)
                trainer._report(record, diagnostics, writer, bar)
                if on_episode is not None:
                    on_episode(record)
                # One periodic checkpoint per step at most (a replay memory is slow to write).
                periodic = last and trainer.episode // every > first // every
                saved, stop = trainer._apply_criteria(
                    rewards, steps, evaluation, checkpoint, record.WallTime_s, periodic=periodic
                )
                best = saved or best
                if stop is not None:
                    status = stop
                if stop is not None or last:
                    break
            episode_reward[ended], episode_steps[ended] = 0.0, 0
            agent.reset_episode_batch(done)
            q0[ended] = [agent.q0(o) for o in obs[ended]]
    finally:
        if status == "interrupted":
            trainer._save(checkpoint, time.monotonic() - start)
        env.close()
        trainer._close(previous_handler, bar, writer)
    return TrainResult(
        status, trainer.episode, trainer.total_steps, time.monotonic() - start, checkpoint, best,
        trainer.manager.records,
    )  # fmt: skip

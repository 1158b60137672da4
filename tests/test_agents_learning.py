"""Tiny learning smoke runs (seconds, CPU, fixed seeds): each algorithm improves on a task with a known optimum."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from rl_hil.agents import make_agent

torch.set_num_threads(1)


class SignBandit(gym.Env):
    """One-step task: observe x ~ U(−1, 1); action 1 pays 1 if x > 0, action 0 pays 1 if x ≤ 0."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-1, 1, 1).astype(np.float32)
        return self.x, {}

    def step(self, action):
        reward = float(int(action) == int(self.x[0] > 0))
        return self.x, reward, True, False, {}


class MoveToTarget(gym.Env):
    """One-step task: observe a target x ~ U(−1, 1); reward −(a − x)²; the optimal action is a = x."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-1, 1, 1).astype(np.float32)
        return self.x, {}

    def step(self, action):
        return self.x, -float((action[0] - self.x[0]) ** 2), True, False, {}


def train(agent, env: gym.Env, steps: int) -> None:
    obs, _ = env.reset(seed=0)
    agent.reset_episode()
    for _ in range(steps):
        action = agent.act(obs, explore=True)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        agent.observe(obs, action, reward, next_obs, terminated, truncated)
        agent.update()
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
            agent.reset_episode()


GRID = np.linspace(-0.95, 0.95, 39, dtype=np.float32).reshape(-1, 1)


def test_dqn_learns_sign_bandit():
    env = SignBandit()
    options = {
        "MiniBatchSize": 32,
        "critic": [{"fc": 16}, {"relu": None}],
        "CriticOptimizerOptions": {"LearnRate": 1e-2},
        "EpsilonGreedyExploration": {"Epsilon": 1.0, "EpsilonDecay": 0.01, "EpsilonMin": 0.1},
        "TargetSmoothFactor": 0.05,
    }
    agent = make_agent("dqn", options, env.observation_space, env.action_space, seed=0)
    accuracy = lambda: np.mean([agent.act(x) == int(x[0] > 0) for x in GRID])  # noqa: E731
    train(agent, env, 400)
    assert accuracy() >= 0.9
    # Q of the right action ≈ 1 (one-step episodes: no bootstrap)
    assert agent.q0(np.array([0.7], np.float32)) == pytest.approx(1.0, abs=0.25)


CONTINUOUS = {
    "MiniBatchSize": 32,
    "actor": [{"fc": 32}, {"relu": None}],
    "critic": {
        "observation_path": [{"fc": 32}],
        "action_path": [{"fc": 32}],
        "common_path": [{"relu": None}, {"fc": 32}, {"relu": None}],
    },
    "ActorOptimizerOptions": {"LearnRate": 3e-3},
    "CriticOptimizerOptions": {"LearnRate": 1e-2},
    "TargetSmoothFactor": 0.05,
}
EXTRA = {
    "ddpg": {"SampleTime": 0.1, "NoiseOptions": {"StandardDeviation": 1.0, "MeanAttractionConstant": 5.0}},
    "td3": {"TargetUpdateFrequency": 1, "ExplorationModel": {"StandardDeviation": 0.3}},
    "sac": {"EntropyWeightOptions": {"EntropyWeight": 0.05}},
}


@pytest.mark.parametrize("kind", ["ddpg", "td3", "sac"])
def test_actor_critic_learns_move_to_target(kind):
    env = MoveToTarget()
    agent = make_agent(kind, CONTINUOUS | EXTRA[kind], env.observation_space, env.action_space, seed=0)
    error = lambda: float(np.mean([abs(agent.act(x)[0] - x[0]) for x in GRID]))  # noqa: E731
    before = error()
    train(agent, env, 600)
    after = error()
    assert after < 0.15
    assert after < 0.5 * before

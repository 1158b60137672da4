"""TD3 (the toolbox's ``rlTD3AgentOptions``): DDPG with twin critics, target policy smoothing and
delayed actor updates (Fujimoto et al. 2018).

Per training step k, on a mini-batch (s, a, R, s', d) with d = γⁿ or 0 where terminated:

    ε  = clip(N(0, σ_s), LowerLimit, UpperLimit)           (TargetPolicySmoothModel: σ_s 0.2, ±0.5)
    ã' = clip(μ'(s') + ε, low, high)
    y  = R + d · min(Q₁'(s', ã'), Q₂'(s', ã'))
    L_Q = mean (y − Q₁(s, a))² + mean (y − Q₂(s, a))²       → a step of each critic's optimizer
    every PolicyUpdateFrequency steps:  L_μ = −mean Q₁(s, μ(s)) → one actor step
    every TargetUpdateFrequency steps:  μ', Q₁', Q₂' ← τ·online + (1 − τ)·target

Acting: a = clip(μ(s) + x, low, high), x from the ExplorationModel (Gaussian, σ 0.1 by default).
The smoothing noise is drawn from the agent's torch generator, the exploration noise from its numpy one.
"""

from __future__ import annotations

import copy
from typing import Any

import gymnasium as gym
import torch
from torch.nn import functional as F

from rl_hil.agents.base import ApproximatorOptimizer, gradient_step
from rl_hil.agents.buffer import Batch
from rl_hil.agents.ddpg import DDPGAgent, build_critic


class TD3Agent(DDPGAgent):
    kind = "td3"
    noise_field = "exploration_model"

    def __init__(self, options: Any, observation_space: gym.Space, action_space: gym.Space, seed: int) -> None:
        super().__init__(options, observation_space, action_space, seed)
        self.critic_2 = build_critic(self.obs_dim, self.action_dim, options.critic, self.torch_generator)
        self.critic_2_target = copy.deepcopy(self.critic_2).requires_grad_(False)
        self.critic_2_optimizer = ApproximatorOptimizer(self.critic_2, options.critic_optimizer_options)
        self.policy_update_frequency = int(options.policy_update_frequency)
        smoothing = options.target_policy_smooth_model
        self.smoothing_std = float(smoothing.standard_deviation)
        self.smoothing_low = float(smoothing.lower_limit)
        self.smoothing_high = float(smoothing.upper_limit)
        self._low = torch.from_numpy(self.action_low)
        self._high = torch.from_numpy(self.action_high)
        self.networks |= {"critic_2": self.critic_2, "critic_2_target": self.critic_2_target}
        self.optimizers["critic_2"] = self.critic_2_optimizer
        self.target_pairs.append((self.critic_2, self.critic_2_target))
        self._last_actor_loss = float("nan")

    def _target_action(self, next_observations: torch.Tensor) -> torch.Tensor:
        """ã' = clip(μ'(s') + clip(N(0, σ_s), LowerLimit, UpperLimit), low, high)."""
        action = self.actor_target(next_observations)
        noise = torch.randn(action.shape, generator=self.torch_generator) * self.smoothing_std
        noise = noise.clamp(self.smoothing_low, self.smoothing_high)
        return torch.max(torch.min(action + noise, self._high), self._low)

    def _update(self, batch: Batch) -> dict[str, float]:
        with torch.no_grad():
            next_action = self._target_action(batch.next_observations)
            next_q = torch.min(
                self.critic_target(batch.next_observations, next_action),
                self.critic_2_target(batch.next_observations, next_action),
            )
            target = batch.rewards + batch.discounts * next_q
        q1 = self.critic(batch.observations, batch.actions)
        q2 = self.critic_2(batch.observations, batch.actions)
        critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        gradient_step(critic_loss, self.critic_optimizer, self.critic_2_optimizer)

        if (self.num_updates + 1) % self.policy_update_frequency == 0:
            actor_loss = -self.critic(batch.observations, self.actor(batch.observations)).mean()
            gradient_step(actor_loss, self.actor_optimizer)
            self._last_actor_loss = actor_loss.item()
        return {
            "critic_loss": critic_loss.item(),
            "actor_loss": self._last_actor_loss,
            "q_mean": q1.detach().mean().item(),
            "noise_std": self.noise.std,
        }

    def _q0(self, obs: torch.Tensor) -> float:
        action = self.actor(obs)
        return float(torch.min(self.critic(obs, action), self.critic_2(obs, action))[0])

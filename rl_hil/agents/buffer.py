"""Experience replay with n-step returns (the toolbox's ExperienceBufferLength, NumStepsToLookAhead).

Each stored experience is already aggregated over up to n steps of one episode:

    R = Σ_{k=0}^{m−1} γᵏ r_{t+k},   next_obs = s_{t+m},   discount = γᵐ  (0 if the episode terminated
                                                                           within those m steps)

with m = n, or fewer at the end of an episode. A TD target is then ``R + discount · V(next_obs)``
for every algorithm, so termination versus truncation is decided here once:

- ``terminated`` (a true end state, e.g. the pendulum fell): no bootstrap, discount 0;
- ``truncated`` (time limit): the pending experiences are flushed with the truncated step's
  ``next_obs`` as bootstrap state and discount γᵐ.

Storage is preallocated numpy in a ring of ``capacity``; ``sample`` draws indices with the
passed-in ``numpy.random.Generator`` and returns torch tensors made with ``torch.from_numpy`` (no
copy, no Python loop over the batch).
"""

from __future__ import annotations

from collections import deque
from typing import Any, NamedTuple

import numpy as np
import torch

from rl_hil.config.checks import ConfigError


class Batch(NamedTuple):
    """A mini-batch of n-step experiences (torch tensors, first axis the batch)."""

    observations: torch.Tensor  # (B, obs_dim) float32
    actions: torch.Tensor  # (B, *action_shape): float32 for continuous, int64 for discrete
    rewards: torch.Tensor  # (B,) float32, the n-step discounted reward sum
    next_observations: torch.Tensor  # (B, obs_dim) float32, s_{t+m}
    discounts: torch.Tensor  # (B,) float32, γᵐ or 0 where terminated


class ReplayBuffer:
    """Ring buffer of n-step experiences; see the module docstring for what is stored."""

    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        action_shape: tuple[int, ...],
        rng: np.random.Generator,
        n_step: int = 1,
        gamma: float = 0.99,
        action_dtype: Any = None,
    ) -> None:
        if isinstance(capacity, bool) or int(capacity) != capacity or capacity < 1:
            raise ConfigError(f"ExperienceBufferLength must be a positive integer, got {capacity!r}")
        if isinstance(n_step, bool) or int(n_step) != n_step or n_step < 1:
            raise ConfigError(f"NumStepsToLookAhead must be a positive integer, got {n_step!r}")
        if not 0.0 <= gamma <= 1.0:
            raise ConfigError(f"DiscountFactor must lie in [0, 1], got {gamma!r}")
        self.capacity = int(capacity)
        self.obs_dim = int(obs_dim)
        self.action_shape = tuple(action_shape)
        self.action_dtype = np.dtype(action_dtype or (np.int64 if self.action_shape == () else np.float32))
        self.rng = rng
        self.n_step = int(n_step)
        self.gamma = float(gamma)
        # np.zeros maps pages lazily, so a 2e6 buffer costs memory only as it fills.
        self.observations = np.zeros((self.capacity, self.obs_dim), dtype=np.float32)
        self.next_observations = np.zeros((self.capacity, self.obs_dim), dtype=np.float32)
        self.actions = np.zeros((self.capacity, *self.action_shape), dtype=self.action_dtype)
        self.rewards = np.zeros(self.capacity, dtype=np.float32)
        self.discounts = np.zeros(self.capacity, dtype=np.float32)
        self.position = 0
        self.size = 0
        # Steps of the current episode not yet written: (obs, action, reward), at most n − 1 of them
        # between calls, plus the latest next_obs for a flush at an unmarked episode end.
        self._pending: deque[tuple[np.ndarray, Any, float]] = deque()
        self._last_next_obs: np.ndarray | None = None
        self._gamma_powers = self.gamma ** np.arange(self.n_step + 1)

    def __len__(self) -> int:
        return self.size

    def clear(self) -> None:
        """Empty the buffer (ResetExperienceBufferBeforeTraining)."""
        self.position = 0
        self.size = 0
        self._pending.clear()
        self._last_next_obs = None

    def add(
        self,
        obs: np.ndarray,
        action: Any,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
    ) -> None:
        """Record one env step; writes the experiences whose n-step window is complete."""
        if self.n_step == 1:
            self._write(obs, action, float(reward), next_obs, 0.0 if terminated else self.gamma)
            return
        self._pending.append((np.array(obs, dtype=np.float32), action, float(reward)))
        self._last_next_obs = np.array(next_obs, dtype=np.float32)
        if terminated or truncated:
            self._flush(terminated)
        elif len(self._pending) == self.n_step:
            self._write_first(self._last_next_obs, self._gamma_powers[self.n_step])
            self._pending.popleft()

    def end_episode(self) -> None:
        """Flush pending steps as truncated (the caller ended the episode without marking it)."""
        if self._pending:
            self._flush(terminated=False)

    def _flush(self, terminated: bool) -> None:
        assert self._last_next_obs is not None
        while self._pending:
            m = len(self._pending)
            self._write_first(self._last_next_obs, 0.0 if terminated else self._gamma_powers[m])
            self._pending.popleft()
        self._last_next_obs = None

    def _write_first(self, next_obs: np.ndarray, discount: float) -> None:
        """Write the oldest pending step with the discounted sum of all pending rewards."""
        rewards = np.fromiter((step[2] for step in self._pending), dtype=np.float64, count=len(self._pending))
        n_step_return = float(rewards @ self._gamma_powers[: len(rewards)])
        obs, action, _ = self._pending[0]
        self._write(obs, action, n_step_return, next_obs, discount)

    def _write(self, obs: np.ndarray, action: Any, reward: float, next_obs: np.ndarray, discount: float) -> None:
        i = self.position
        self.observations[i] = obs
        self.actions[i] = action
        self.rewards[i] = reward
        self.next_observations[i] = next_obs
        self.discounts[i] = discount
        self.position = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int) -> Batch:
        """``batch_size`` experiences drawn uniformly with replacement (the toolbox's mini-batch)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        index = self.rng.integers(0, self.size, size=batch_size)
        return Batch(
            observations=torch.from_numpy(self.observations[index]),
            actions=torch.from_numpy(self.actions[index]),
            rewards=torch.from_numpy(self.rewards[index]),
            next_observations=torch.from_numpy(self.next_observations[index]),
            discounts=torch.from_numpy(self.discounts[index]),
        )

    def state_dict(self) -> dict[str, Any]:
        """Contents and write position (copies of the filled part), for checkpoints."""
        return {
            "capacity": self.capacity,
            "position": self.position,
            "size": self.size,
            "observations": self.observations[: self.size].copy(),
            "actions": self.actions[: self.size].copy(),
            "rewards": self.rewards[: self.size].copy(),
            "next_observations": self.next_observations[: self.size].copy(),
            "discounts": self.discounts[: self.size].copy(),
            "pending": [(o.copy(), a, r) for o, a, r in self._pending],
            "last_next_obs": None if self._last_next_obs is None else self._last_next_obs.copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(f"buffer capacity {self.capacity} differs from the saved {state['capacity']}")
        size = int(state["size"])
        for name in ("observations", "actions", "rewards", "next_observations", "discounts"):
            getattr(self, name)[:size] = state[name]
        self.size = size
        self.position = int(state["position"])
        self._pending = deque((np.array(o, dtype=np.float32), a, float(r)) for o, a, r in state["pending"])
        last = state["last_next_obs"]
        self._last_next_obs = None if last is None else np.array(last, dtype=np.float32)

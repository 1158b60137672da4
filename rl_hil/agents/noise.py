"""Exploration noise models: the toolbox's Ornstein–Uhlenbeck and Gaussian action noise.

Ornstein–Uhlenbeck (``rlDDPGAgentOptions.NoiseOptions``, toolbox ``OrnsteinUhlenbeckActionNoise``),
per action element, at each sample step of length Ts:

    x ← x + θ·(μ − x)·Ts + σ·√Ts·N(0, 1)          θ = MeanAttractionConstant, μ = Mean

Its stationary variance is σ²·Ts / (1 − (1 − θTs)²) = σ² / (θ(2 − θTs)), which tends to the
continuous process's σ²/(2θ) as θTs → 0. The toolbox's older option names ``Variance``,
``VarianceDecayRate``, ``VarianceMin`` meant this σ (a standard deviation); the options module maps
them onto the ``standard_deviation*`` fields.

Gaussian (``GaussianActionNoise``, TD3's exploration model): x = μ + σ·N(0, 1), independent per step,
clipped to [LowerLimit, UpperLimit] when the options carry limits.

Both decay σ after each sample step, as the toolbox documents:
σ ← max(σ·(1 − StandardDeviationDecayRate), StandardDeviationMin) while σ > StandardDeviationMin.
Random numbers come from the passed-in ``numpy.random.Generator`` only.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


class _DecayingNoise:
    """σ, its decay law and the shared state plumbing."""

    def __init__(self, opts: Any, action_dim: int, rng: np.random.Generator) -> None:
        self.action_dim = int(action_dim)
        self.rng = rng
        self.mean = float(getattr(opts, "mean", 0.0))
        self.initial_std = float(opts.standard_deviation)
        self.std = self.initial_std
        self.decay_rate = float(getattr(opts, "standard_deviation_decay_rate", 0.0))
        self.std_min = float(getattr(opts, "standard_deviation_min", 0.0))
        self.lower_limit = float(getattr(opts, "lower_limit", -math.inf))
        self.upper_limit = float(getattr(opts, "upper_limit", math.inf))

    def step_decay(self) -> None:
        """σ ← max(σ(1 − decay), σ_min) if σ > σ_min; called after each sample step."""
        if self.std > self.std_min:
            self.std = max(self.std * (1.0 - self.decay_rate), self.std_min)

    def _limit(self, x: np.ndarray) -> np.ndarray:
        if self.lower_limit == -math.inf and self.upper_limit == math.inf:
            return x
        return np.clip(x, self.lower_limit, self.upper_limit)

    def state_dict(self) -> dict[str, Any]:
        return {"std": self.std}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.std = float(state["std"])


class OUNoise(_DecayingNoise):
    """Ornstein–Uhlenbeck action noise; ``reset()`` at each episode start returns x to its start value."""

    def __init__(self, opts: Any, action_dim: int, sample_time: float, rng: np.random.Generator) -> None:
        super().__init__(opts, action_dim, rng)
        if not sample_time > 0:
            raise ValueError(f"sample_time must be > 0, got {sample_time!r}")
        self.theta = float(opts.mean_attraction_constant)
        self.sample_time = float(sample_time)
        self.initial_value = float(getattr(opts, "initial_action", 0.0))
        self.state = np.full(self.action_dim, self.initial_value)

    def reset(self) -> None:
        self.state = np.full(self.action_dim, self.initial_value)

    def sample(self) -> np.ndarray:
        """Advance one sample step and return the new noise value (float64, shape (action_dim,))."""
        ts = self.sample_time
        self.state = (
            self.state
            + self.theta * (self.mean - self.state) * ts
            + self.std * math.sqrt(ts) * self.rng.standard_normal(self.action_dim)
        )
        return self._limit(self.state)

    def state_dict(self) -> dict[str, Any]:
        return {"std": self.std, "state": self.state.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.std = float(state["std"])
        self.state = np.array(state["state"], dtype=np.float64)


class GaussianNoise(_DecayingNoise):
    """Independent Gaussian action noise μ + σ·N(0, 1) (stateless apart from σ)."""

    def __init__(self, opts: Any, action_dim: int, sample_time: float, rng: np.random.Generator) -> None:
        del sample_time  # same signature as OUNoise; independent samples do not depend on Ts
        super().__init__(opts, action_dim, rng)

    def reset(self) -> None:
        """Nothing to reset: samples are independent."""

    def sample(self) -> np.ndarray:
        return self._limit(self.mean + self.std * self.rng.standard_normal(self.action_dim))

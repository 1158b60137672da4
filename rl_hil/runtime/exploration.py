"""Bounded exploration noise on the deployed action: volts added to the actor's voltage in the loop
(policy node, lockstep) inside the safety decision (:meth:`rl_hil.safety.cutoffs.SafetyMonitor.finish_sample`
with ``exploration_v``): the voltage band judges the actor's own request, the clamp bounds actor +
noise, and a latched cutoff sends 0 V whatever the noise.

The noise is an Ornstein–Uhlenbeck process n(t) with stationary standard deviation σ = ``std_v`` and
time constant τ = ``correlation_time_s``, dn = −n/τ dt + σ·√(2/τ) dW, sampled once per control
period Ts = ``sample_time_s`` with its exact discretization (no Euler error, whatever Ts/τ):

    n_{k+1} = a·n_k + σ·√(1 − a²)·ε_k,   a = exp(−Ts/τ),   ε_k ~ N(0, 1)

so Var(n_k) → σ² and Corr(n_k, n_{k+j}) = a^j. τ = 0 gives independent Gaussian samples (a = 0).
The process starts at n_0 = 0 (the first sample after :meth:`ExplorationNoise.reset` is
a·0 + σ√(1 − a²)ε: the noise fades in over about τ instead of starting with a full-size kick).

What :meth:`ExplorationNoise.sample` returns is n_k hard-clipped to ±``max_v``; the clip acts on the
output only, the process itself stays Gaussian (a long clipped stretch does not pile the state up at
the bound). σ = 0 (or ``max_v`` = 0) returns exactly 0.0 and draws no random numbers: exploration
off changes nothing, bit for bit.

This differs from :class:`rl_hil.agents.noise.OUNoise`, the training-time noise in action units with
the toolbox's Euler update and σ decay: here the parameters are physical (volts, seconds) and fixed
for a deployment, and the bound is hard.

Random numbers come only from the generator made from ``seed`` (an int, or a
``numpy.random.Generator`` passed in), so a run is reproducible per seed.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

from rl_hil.config.checks import ConfigError, require_non_negative, require_positive
from rl_hil.config.parameters import check_range, parameter


class ExplorationNoise:
    """Seeded, bounded OU exploration noise in volts; one :meth:`sample` per control period.

    ``std_v`` σ ≥ 0 [V] stationary standard deviation; ``max_v`` ≥ 0 [V] hard bound on |sample|;
    ``correlation_time_s`` τ ≥ 0 [s] (0: white); ``sample_time_s`` Ts > 0 [s] the control period;
    ``seed`` an int ≥ 0 or a ``numpy.random.Generator``. Bad values raise
    :class:`~rl_hil.config.checks.ConfigError` naming the argument.
    """

    def __init__(
        self,
        std_v: float,
        max_v: float,
        correlation_time_s: float,
        sample_time_s: float,
        seed: int | np.random.Generator,
    ) -> None:
        self.std_v = std_v
        self.max_v = max_v
        self.correlation_time_s = correlation_time_s
        self.sample_time_s = sample_time_s
        require_non_negative(self, "std_v", "max_v", "correlation_time_s")
        require_positive(self, "sample_time_s")
        self.std_v, self.max_v = float(std_v), float(max_v)
        self.correlation_time_s, self.sample_time_s = float(correlation_time_s), float(sample_time_s)
        if isinstance(seed, np.random.Generator):
            self._rng = seed
        elif isinstance(seed, numbers.Integral) and not isinstance(seed, bool) and seed >= 0:
            self._rng = np.random.default_rng(int(seed))
        else:
            raise ConfigError(f"ExplorationNoise.seed must be an integer >= 0 or a numpy Generator, got {seed!r}")
        tau = self.correlation_time_s
        self.coefficient = math.exp(-self.sample_time_s / tau) if tau > 0.0 else 0.0
        """a = exp(−Ts/τ): the correlation of consecutive samples (0 when τ = 0)."""
        self._innovation_std_v = self.std_v * math.sqrt(1.0 - self.coefficient**2)
        self._state_v = 0.0

    @property
    def enabled(self) -> bool:
        """False when every sample is exactly 0.0 (σ = 0 or ``max_v`` = 0)."""
        return self.std_v > 0.0 and self.max_v > 0.0

    def reset(self) -> None:
        """Back to n = 0 (an episode or an activation starts); the random stream goes on."""
        self._state_v = 0.0

    def sample(self) -> float:
        """Advance one control period; the noise to add to the requested voltage [V], |·| ≤ max_v."""
        if not self.enabled:
            return 0.0
        self._state_v = self.coefficient * self._state_v + self._innovation_std_v * float(self._rng.standard_normal())
        return min(max(self._state_v, -self.max_v), self.max_v)

    def __repr__(self) -> str:
        return (
            f"ExplorationNoise(std_v={self.std_v:g}, max_v={self.max_v:g}, "
            f"correlation_time_s={self.correlation_time_s:g}, sample_time_s={self.sample_time_s:g})"
        )


@dataclass(frozen=True)
class ExplorationOptions:
    """The exploration noise of a deployment: the policy node's parameters of the same names
    (docs/parameters.md); :meth:`noise` makes the :class:`ExplorationNoise` for one control period."""

    exploration_std_v: float = parameter(
        0.0, "stationary std σ of the exploration noise on the actor's volts; 0 = off", unit="V", low=0.0, high=3.0
    )
    exploration_max_v: float = parameter(2.0, "hard bound on |exploration noise|", unit="V", low=0.0, high=6.0)
    exploration_correlation_s: float = parameter(
        0.05, "time constant τ of the exploration noise; 0 = white", unit="s", low=0.0, high=10.0
    )
    exploration_seed: int = parameter(
        0, "seed of the exploration noise: the same noise after each configure", low=0, high=2**31 - 1
    )

    def __post_init__(self) -> None:
        check_range(self)

    def noise(self, sample_time_s: float) -> ExplorationNoise:
        """The noise these options describe, sampled every ``sample_time_s`` [s]."""
        return ExplorationNoise(
            std_v=self.exploration_std_v,
            max_v=self.exploration_max_v,
            correlation_time_s=self.exploration_correlation_s,
            sample_time_s=sample_time_s,
            seed=self.exploration_seed,
        )


__all__ = ["ExplorationNoise", "ExplorationOptions"]

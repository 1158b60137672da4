"""Min–max normalization, the tutorial's scaling of observations and actions.

    x_n = lo_n + (x − x_min)(hi_n − lo_n) / (x_max − x_min),  here [lo_n, hi_n] = [−1, 1]

One implementation, used by the envs when they build observations and map actions, by the policy
node when it rebuilds observations, and by the dataset builder.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rl_hil.config.checks import ConfigError


@dataclass(frozen=True)
class MinMax:
    """Affine map of the physical range [``low``, ``high``] onto [−1, 1]."""

    low: float
    high: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.low) and np.isfinite(self.high)) or not self.low < self.high:
            raise ConfigError(f"MinMax needs finite low < high, got [{self.low}, {self.high}]")

    def normalize(self, x):
        """Physical → [−1, 1] (not clipped)."""
        return (x - self.low) * (2.0 / (self.high - self.low)) - 1.0

    def denormalize(self, x_n):
        """[−1, 1] → physical."""
        return self.low + (x_n + 1.0) * (0.5 * (self.high - self.low))

    @classmethod
    def symmetric(cls, limit: float) -> MinMax:
        return cls(-limit, limit)

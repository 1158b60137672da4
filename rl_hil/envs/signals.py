"""Reference signals for tracking tasks: step, random steps, sine, ramp.

Every signal is a frozen dataclass evaluated at times ``t`` [s] (scalar or array) and returns the
reference in the plant's output unit (rad/s for the motor). Randomness is drawn once, when a signal
is built by :func:`build_reference` from a :class:`ReferenceConfig` and a ``numpy.random.Generator``,
so the same seed gives the same signal and evaluation is deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from rl_hil.config.checks import (
    ConfigError,
    require_choice,
    require_finite,
    require_non_negative,
    require_positive,
)


class Reference(Protocol):
    def __call__(self, t: np.ndarray | float) -> np.ndarray: ...


@dataclass(frozen=True)
class Step:
    """``initial`` before ``time_s``, ``amplitude`` from then on."""

    amplitude: float
    time_s: float = 0.0
    initial: float = 0.0

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        return np.where(np.asarray(t) >= self.time_s, self.amplitude, self.initial)


@dataclass(frozen=True)
class PiecewiseConstant:
    """Value ``levels[j]`` on [``switch_times_s[j]``, ``switch_times_s[j+1]``); the last level holds on."""

    switch_times_s: tuple[float, ...]
    levels: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.switch_times_s) != len(self.levels) or not self.levels:
            raise ConfigError("PiecewiseConstant needs one level per switch time, at least one")
        if self.switch_times_s[0] != 0.0 or any(
            b <= a for a, b in zip(self.switch_times_s[:-1], self.switch_times_s[1:], strict=True)
        ):
            raise ConfigError("PiecewiseConstant.switch_times_s must start at 0 and increase")

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        index = np.searchsorted(np.asarray(self.switch_times_s), np.asarray(t), side="right") - 1
        return np.asarray(self.levels)[np.clip(index, 0, len(self.levels) - 1)]


@dataclass(frozen=True)
class Sine:
    """offset + amplitude · sin(2π f t + phase)."""

    amplitude: float
    frequency_hz: float
    offset: float = 0.0
    phase_rad: float = 0.0

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        return self.offset + self.amplitude * np.sin(2 * math.pi * self.frequency_hz * t + self.phase_rad)


@dataclass(frozen=True)
class Ramp:
    """``initial`` until ``time_s``, then rising at ``slope`` per second until it reaches ``final``."""

    slope: float
    final: float
    time_s: float = 0.0
    initial: float = 0.0

    def __call__(self, t: np.ndarray | float) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        value = self.initial + self.slope * np.maximum(t - self.time_s, 0.0)
        low, high = sorted((self.initial, self.final))
        return np.clip(value, low, high)


def random_steps(
    rng: np.random.Generator,
    duration_s: float = 60.0,
    amplitude_range: tuple[float, float] = (0.1, 1.1),
    hold_range_s: tuple[float, float] = (1.0, 3.0),
) -> PiecewiseConstant:
    """The tutorial's DDPG training signal: steps of random amplitude held for random durations.

    Amplitudes are uniform on ``amplitude_range``; each is held for a time uniform on
    ``hold_range_s``; switches stop at ``duration_s`` (the tutorial uses 60 s).
    """
    times: list[float] = []
    levels: list[float] = []
    t = 0.0
    while t < duration_s:
        times.append(t)
        levels.append(float(rng.uniform(*amplitude_range)))
        t += float(rng.uniform(*hold_range_s))
    return PiecewiseConstant(tuple(times), tuple(levels))


REFERENCE_KINDS = ("step", "random_steps", "sine", "ramp")


@dataclass(frozen=True)
class ReferenceConfig:
    """Which reference a tracking env follows and its parameters (units of the plant output).

    ``step``: ``amplitude`` at ``time_s``. ``random_steps``: amplitudes in
    [``amplitude_min``, ``amplitude_max``] held [``hold_min_s``, ``hold_max_s``] over ``duration_s``.
    ``sine``: ``offset`` + ``amplitude`` sin(2π ``frequency_hz`` t). ``ramp``: from ``offset`` at
    ``slope`` per second up to ``amplitude``.
    """

    kind: str = "step"
    amplitude: float = 1.0
    time_s: float = 0.0
    amplitude_min: float = 0.1
    amplitude_max: float = 1.1
    hold_min_s: float = 1.0
    hold_max_s: float = 3.0
    duration_s: float = 60.0
    frequency_hz: float = 0.2
    offset: float = 0.0
    slope: float = 0.5

    def __post_init__(self) -> None:
        require_choice(self, "kind", REFERENCE_KINDS)
        for name in ("amplitude", "amplitude_min", "amplitude_max", "offset", "slope"):
            require_finite(self, name)
        require_non_negative(self, "time_s")
        require_positive(self, "hold_min_s", "hold_max_s", "duration_s", "frequency_hz")
        if self.amplitude_min > self.amplitude_max:
            raise ConfigError("ReferenceConfig.amplitude_min must be <= amplitude_max")
        if self.hold_min_s > self.hold_max_s:
            raise ConfigError("ReferenceConfig.hold_min_s must be <= hold_max_s")


def build_reference(config: ReferenceConfig, rng: np.random.Generator) -> Reference:
    """Instantiate the configured signal; ``rng`` supplies any random draws (seeded by the caller)."""
    if config.kind == "step":
        return Step(config.amplitude, config.time_s)
    if config.kind == "random_steps":
        return random_steps(
            rng,
            config.duration_s,
            (config.amplitude_min, config.amplitude_max),
            (config.hold_min_s, config.hold_max_s),
        )
    if config.kind == "sine":
        return Sine(config.amplitude, config.frequency_hz, config.offset)
    return Ramp(config.slope, config.amplitude, config.time_s, config.offset)


__all__ = [
    "PiecewiseConstant",
    "REFERENCE_KINDS",
    "Ramp",
    "Reference",
    "ReferenceConfig",
    "Sine",
    "Step",
    "build_reference",
    "random_steps",
]

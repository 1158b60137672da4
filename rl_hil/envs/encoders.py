"""The rig's sensing as an observation model: encoder counts, and the rates the HAL makes of them.

A policy on the rig does not see the plant's state. It sees what the HAL reports
(:mod:`rl_hil.hal.sample`, :mod:`rl_hil.hal.velocity`) of the board's two encoders: angles at the
encoders' resolution (N = 2048 counts per revolution, 3.07 mrad a count; the board reads
floor(angle · N / 2π), plus its encoder noise, rounded to whole counts), and rates that are the
difference of those angles over the velocity window — at the loop's 100 Hz sample stream, the
last two samples' difference over the sample time: the average rate over the last period, half a
period (5 ms) late, in steps of 0.31 rad/s. A policy trained on the exact state and deployed behind
a transport delay may lean on rates it will not get; with ``QubeEnvConfig.encoder_observation`` the
env observes the state as the HAL does (:class:`EncoderSensor`).

Conventions as the board's, in one place (:func:`rl_hil.wire.protocol.encoder_counts` and
:func:`~rl_hil.wire.protocol.encoder_angles`): the arm counts from θ = 0, the pendulum from hanging
(α = π), both continuous over turns (no wrap); the angles are rebuilt as counts · 2π/N (the
pendulum's plus π).
"""

from __future__ import annotations

import math

import numpy as np

from rl_hil.wire.protocol import encoder_angles, encoder_counts


class EncoderSensor:
    """Angles and rates of ``size`` QUBEs as the HAL reports them (module docstring).

    ``reset(state, mask)`` starts the sensors of the QUBEs in ``mask`` (all if None) at ``state``
    (4, n) as if the sample before had been taken one period earlier at the state's rates (so the
    first rates read are the state's, to the counts' resolution); ``measure(state)`` reads the
    counts of every QUBE and returns the measured (4, size) [θ, α, θ̇, α̇], the rates the counts'
    difference from the last reading over ``sample_time_s``."""

    def __init__(self, size: int, sample_time_s: float, counts_per_rev: int, noise_counts: float) -> None:
        self.sample_time_s = float(sample_time_s)
        self.counts_per_rev = int(counts_per_rev)
        self.rad_per_count = 2.0 * math.pi / counts_per_rev
        self.noise_counts = float(noise_counts)
        self._previous = np.zeros((2, size))

    def _read(self, theta: np.ndarray, alpha: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        counts = np.stack(encoder_counts(theta, alpha, self.counts_per_rev))
        if self.noise_counts > 0.0:
            counts += np.rint(rng.normal(0.0, self.noise_counts, size=counts.shape))
        return counts

    def reset(self, state: np.ndarray, rng: np.random.Generator, mask: np.ndarray | None = None) -> None:
        earlier = self._read(state[0] - state[2] * self.sample_time_s, state[1] - state[3] * self.sample_time_s, rng)
        if mask is None:
            self._previous = earlier
        else:
            self._previous[:, mask] = earlier

    def measure(self, state: np.ndarray, rng: np.random.Generator, mask: np.ndarray | None = None) -> np.ndarray:
        """The measured [θ, α, θ̇, α̇] (4, n) of ``state`` (4, n): every QUBE's, or those in ``mask``'s."""
        counts = self._read(state[0], state[1], rng)
        previous = self._previous if mask is None else self._previous[:, mask]
        rates = (counts - previous) * (self.rad_per_count / self.sample_time_s)
        if mask is None:
            self._previous = counts
        else:
            self._previous[:, mask] = counts
        return np.stack([*encoder_angles(counts[0], counts[1], self.counts_per_rev), rates[0], rates[1]])

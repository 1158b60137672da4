"""Exploration noise (rl_hil.runtime.exploration): bounded, the stationary statistics of its OU process,
reproducible per seed, exactly zero when off, and bad arguments refused by name."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rl_hil.config.checks import ConfigError
from rl_hil.runtime.exploration import ExplorationNoise, ExplorationOptions


@settings(max_examples=60, deadline=None)
@given(
    std_v=st.floats(0.0, 3.0),
    max_v=st.floats(0.0, 6.0),
    correlation_time_s=st.floats(0.0, 1.0),
    sample_time_s=st.floats(1e-4, 0.1),
    seed=st.integers(0, 2**32 - 1),
)
def test_bound_is_never_exceeded(std_v, max_v, correlation_time_s, sample_time_s, seed):
    noise = ExplorationNoise(std_v, max_v, correlation_time_s, sample_time_s, seed)
    samples = np.array([noise.sample() for _ in range(300)])
    assert np.all(np.isfinite(samples))
    assert np.all(np.abs(samples) <= max_v)


def test_a_tight_bound_clips_often_and_holds():
    noise = ExplorationNoise(std_v=3.0, max_v=0.5, correlation_time_s=0.05, sample_time_s=0.01, seed=3)
    samples = np.array([noise.sample() for _ in range(5000)])
    assert np.max(np.abs(samples)) == 0.5
    assert np.mean(np.abs(samples) == 0.5) > 0.5  # the bound is hit most of the time, never passed


@pytest.mark.parametrize("correlation_time_s", [0.0, 0.02, 0.05, 0.2])
def test_stationary_std_and_correlation_match_the_exact_discretization(correlation_time_s):
    std_v, ts, count = 0.8, 0.01, 200_000
    noise = ExplorationNoise(std_v, max_v=10 * std_v, correlation_time_s=correlation_time_s, sample_time_s=ts, seed=7)
    x = np.array([noise.sample() for _ in range(count)])
    a = math.exp(-ts / correlation_time_s) if correlation_time_s > 0 else 0.0
    tail = x[1000:]  # past the start from 0 (a^1000 is negligible for every τ here)
    # Samples are correlated: the variance estimate has about count·(1 − a)/(1 + a) independent terms
    # (≥ 5,000 here: a relative error of ~2 % on σ at most); 6 % is three of those.
    assert np.std(tail) == pytest.approx(std_v, rel=0.06)
    assert abs(np.mean(tail)) < 0.1 * std_v
    lag1 = np.corrcoef(tail[:-1], tail[1:])[0, 1]
    assert lag1 == pytest.approx(a, abs=0.02)


def test_same_seed_same_sequence_and_reset_starts_from_zero():
    def run(seed):
        noise = ExplorationNoise(0.5, 2.0, 0.05, 0.01, seed)
        return [noise.sample() for _ in range(100)]

    assert run(11) == run(11)
    assert run(11) != run(12)
    noise = ExplorationNoise(0.5, 2.0, 0.05, 0.01, np.random.default_rng(11))
    assert [noise.sample() for _ in range(100)] == run(11)  # a Generator seeded alike draws alike
    # reset: the state goes back to 0, the random stream continues (the next episode differs)
    noise.reset()
    first = noise.sample()
    fresh = ExplorationNoise(0.5, 2.0, 0.05, 0.01, 11)
    assert abs(first) < 0.5 * 3 and first != fresh.sample()


def test_off_is_exactly_zero_and_draws_nothing():
    rng = np.random.default_rng(5)
    before = rng.bit_generator.state
    for std_v, max_v in ((0.0, 2.0), (1.0, 0.0)):
        noise = ExplorationNoise(std_v, max_v, 0.05, 0.01, rng)
        assert not noise.enabled
        assert all(noise.sample() == 0.0 for _ in range(1000))
    assert rng.bit_generator.state == before
    assert ExplorationNoise(0.1, 1.0, 0.05, 0.01, 0).enabled


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"std_v": -0.1}, "ExplorationNoise.std_v must be >= 0"),
        ({"std_v": math.nan}, "ExplorationNoise.std_v must be finite"),
        ({"max_v": -1.0}, "ExplorationNoise.max_v must be >= 0"),
        ({"correlation_time_s": -0.01}, "ExplorationNoise.correlation_time_s must be >= 0"),
        ({"sample_time_s": 0.0}, "ExplorationNoise.sample_time_s must be > 0"),
        ({"std_v": "1"}, "ExplorationNoise.std_v must be a number"),
        ({"seed": -1}, "ExplorationNoise.seed must be an integer >= 0"),
        ({"seed": 1.5}, "ExplorationNoise.seed must be an integer >= 0"),
        ({"seed": True}, "ExplorationNoise.seed must be an integer >= 0"),
    ],
)
def test_bad_arguments_are_refused_by_name(kwargs, message):
    args = {"std_v": 0.5, "max_v": 2.0, "correlation_time_s": 0.05, "sample_time_s": 0.01, "seed": 0, **kwargs}
    with pytest.raises(ConfigError, match=message):
        ExplorationNoise(**args)


def test_options_make_the_same_noise_as_the_arguments_and_check_their_ranges():
    options = ExplorationOptions(exploration_std_v=0.5, exploration_max_v=1.0, exploration_correlation_s=0.02, exploration_seed=7)
    made = options.noise(0.01)
    direct = ExplorationNoise(std_v=0.5, max_v=1.0, correlation_time_s=0.02, sample_time_s=0.01, seed=7)
    assert [made.sample() for _ in range(50)] == [direct.sample() for _ in range(50)]
    assert not ExplorationOptions().noise(0.01).enabled  # off by default
    with pytest.raises(ConfigError, match=r"ExplorationOptions.exploration_std_v must lie in \[0, 3\]"):
        ExplorationOptions(exploration_std_v=4.0)

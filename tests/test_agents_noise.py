"""Exploration noise: OU stationary statistics, σ decay to its minimum, Gaussian noise."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from rl_hil.agents.noise import GaussianNoise, OUNoise


def ou_opts(**kw):
    base = {
        "mean": 0.0,
        "mean_attraction_constant": 1.0,
        "standard_deviation": 0.3,
        "standard_deviation_decay_rate": 0.0,
        "standard_deviation_min": 0.0,
    }
    return SimpleNamespace(**(base | kw))


def test_ou_stationary_variance_matches_theory():
    theta, sigma, ts = 1.0, 0.3, 0.01
    # 2000 independent processes side by side: 10 time constants burn-in, then 20 of samples
    noise = OUNoise(
        ou_opts(mean_attraction_constant=theta, standard_deviation=sigma), 2000, ts, np.random.default_rng(1)
    )
    for _ in range(1000):
        noise.sample()
    samples = np.stack([noise.sample() for _ in range(2000)])
    discrete_theory = sigma**2 / (theta * (2 - theta * ts))
    continuous_theory = sigma**2 / (2 * theta)
    assert samples.var() == pytest.approx(discrete_theory, rel=0.03)
    assert samples.var() == pytest.approx(continuous_theory, rel=0.03)
    assert abs(samples.mean()) < 0.01
    # lag-1 autocorrelation of the discretized process is 1 − θTs
    x = samples - samples.mean()
    rho = (x[1:] * x[:-1]).mean() / x.var()
    assert rho == pytest.approx(1 - theta * ts, abs=2e-3)


def test_ou_reverts_to_mean_and_resets():
    noise = OUNoise(
        ou_opts(mean=2.0, standard_deviation=0.0, mean_attraction_constant=0.5), 1, 0.1, np.random.default_rng(0)
    )
    x = [noise.sample()[0] for _ in range(3)]
    # x_{k+1} = x_k + θ(μ − x_k)Ts with no noise
    assert x == pytest.approx([0.1, 0.1 + 0.05 * 1.9, 0.195 + 0.05 * (2 - 0.195)])
    noise.reset()
    assert noise.state[0] == 0.0


def test_std_decays_to_minimum_and_stays():
    noise = OUNoise(
        ou_opts(standard_deviation=1.0, standard_deviation_decay_rate=0.1, standard_deviation_min=0.5),
        1,
        0.01,
        np.random.default_rng(0),
    )
    stds = []
    for _ in range(10):
        noise.step_decay()
        stds.append(noise.std)
    assert stds[:6] == pytest.approx([0.9**k for k in range(1, 7)])  # 0.9⁶ = 0.531 > 0.5
    assert stds[6:] == [0.5] * 4


def test_gaussian_noise_statistics_and_limits():
    opts = SimpleNamespace(
        mean=0.1, standard_deviation=0.2, standard_deviation_decay_rate=0.0, standard_deviation_min=0.0
    )
    noise = GaussianNoise(opts, 50000, 0.01, np.random.default_rng(0))
    x = noise.sample()
    assert x.mean() == pytest.approx(0.1, abs=0.005)
    assert x.std() == pytest.approx(0.2, rel=0.02)
    limited = GaussianNoise(
        SimpleNamespace(**vars(opts), lower_limit=-0.1, upper_limit=0.1), 1000, 0.01, np.random.default_rng(0)
    )
    y = limited.sample()
    assert y.min() >= -0.1 and y.max() <= 0.1


def test_noise_state_round_trip():
    rng = np.random.default_rng(3)
    noise = OUNoise(ou_opts(standard_deviation_decay_rate=0.01), 2, 0.01, rng)
    for _ in range(5):
        noise.sample()
        noise.step_decay()
    state = noise.state_dict()
    other = OUNoise(ou_opts(standard_deviation_decay_rate=0.01), 2, 0.01, np.random.default_rng(3))
    other.load_state_dict(state)
    other.rng.bit_generator.state = rng.bit_generator.state
    np.testing.assert_array_equal(noise.sample(), other.sample())
    assert noise.std == other.std

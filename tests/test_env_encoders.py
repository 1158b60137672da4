"""The env's encoder observation (rl_hil.envs.encoders): what the HAL reports of the board's encoders, the
angles at 2048 counts a revolution and the rates the HAL's windowed difference makes of them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rl_hil.config.checks import ConfigError
from rl_hil.envs.encoders import EncoderSensor
from rl_hil.envs.qube import QubeSwingUpEnv, QubeSwingUpVectorEnv
from rl_hil.hal.velocity import WindowedVelocity
from rl_hil.wire.protocol import encoder_counts

Q = 2 * math.pi / 2048


def test_the_rates_are_the_hals_windowed_difference_at_the_loops_sample_rate():
    rng = np.random.default_rng(0)
    t = np.arange(200) * 0.01
    theta = 1.5 * np.sin(2.0 * t) + 0.01 * rng.standard_normal(200)
    alpha = math.pi + 2.0 * np.sin(3.0 * t)
    sensor = EncoderSensor(1, 0.01, 2048, 0.0)
    sensor.reset(np.array([[theta[0]], [alpha[0]], [0.0], [0.0]]), rng)
    hal = {name: WindowedVelocity(2048, 0.01) for name in ("arm", "pendulum")}
    arm_counts, pendulum_counts = encoder_counts(theta, alpha, 2048)
    for k in range(200):
        measured = sensor.measure(np.array([[theta[k]], [alpha[k]], [0.0], [0.0]]), rng)[:, 0]
        arm_rate, _ = hal["arm"].update(t[k], int(arm_counts[k]))
        pendulum_rate, _ = hal["pendulum"].update(t[k], int(pendulum_counts[k]))
        assert measured[0] == pytest.approx(arm_counts[k] * Q) and measured[1] == pytest.approx(
            math.pi + pendulum_counts[k] * Q
        )
        if k:  # the HAL's first reading has no difference yet
            assert measured[2] == pytest.approx(arm_rate) and measured[3] == pytest.approx(pendulum_rate)


def test_the_env_observes_the_state_through_its_encoders():
    exact = QubeSwingUpEnv({"initial_noise": 0.3})
    sensed = QubeSwingUpEnv({"initial_noise": 0.3, "encoder_observation": True})
    first, _ = exact.reset(seed=4)
    seen, _ = sensed.reset(seed=4)
    # the first rates are the start's, to the counts' resolution (0.31 rad/s over the 30 and 40 rad/s scales)
    assert np.abs(seen - first)[4:] == pytest.approx([0, 0], abs=0.32 / 30)
    for k in range(200):
        action = [0.6 * math.sin(k / 8)]
        obs_exact, reward_exact, *_ = exact.step(action)
        obs_seen, reward_seen, *_ = sensed.step(action)
        assert reward_seen == reward_exact  # the reward judges the plant, not what the encoders say
    assert np.abs(obs_seen - obs_exact)[:4].max() < 2 * Q  # angles within a count
    assert not np.array_equal(obs_seen, obs_exact)


def test_the_vector_env_senses_as_the_single_env_does():
    config = {"initial_noise": 0.3, "encoder_observation": True, "episode_steps": 30}
    vector = QubeSwingUpVectorEnv(3, config)
    vector.reset(seed=1)
    singles = []
    for i in range(3):
        env = QubeSwingUpEnv(config)
        env.reset(options={"state": vector.state[:, i]})
        singles.append(env)
    for k in range(40):  # past an episode's end: reset sub-envs sense from their new start
        actions = np.full((3, 1), 0.4)
        obs, *_, info = vector.step(actions)
        if k < 29:
            for i, env in enumerate(singles):
                single_obs, *_ = env.step(actions[i])
                np.testing.assert_allclose(obs[i], single_obs, atol=1e-6)
    assert np.all(np.isfinite(obs))


def test_encoder_noise_moves_the_readings_by_whole_counts():
    sensor = EncoderSensor(1000, 0.01, 2048, 0.5)
    state = np.zeros((4, 1000))
    rng = np.random.default_rng(3)
    sensor.reset(state, rng)
    measured = sensor.measure(state, rng)
    counts = measured[0] / Q
    assert np.allclose(counts, np.round(counts)) and 0.3 < np.std(counts) < 0.7


def test_a_negative_encoder_noise_is_refused():
    with pytest.raises(ConfigError, match="encoder_noise_counts"):
        QubeSwingUpEnv({"encoder_observation": True, "encoder_noise_counts": -1.0})

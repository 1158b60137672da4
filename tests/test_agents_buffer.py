"""Replay buffer: n-step returns, termination vs truncation, ring wrap-around, sampling, resume."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rl_hil.agents.buffer import ReplayBuffer
from rl_hil.config.checks import ConfigError

GAMMA = 0.9


def make(n_step: int = 1, capacity: int = 100, action_shape=(1,)) -> ReplayBuffer:
    return ReplayBuffer(capacity, 2, action_shape, np.random.default_rng(0), n_step=n_step, gamma=GAMMA)


def obs(t: float) -> np.ndarray:
    return np.array([t, -t], dtype=np.float32)


def run_episode(buf: ReplayBuffer, rewards, terminated_at_end: bool, truncated_at_end: bool, start: int = 0):
    n = len(rewards)
    for k, r in enumerate(rewards):
        last = k == n - 1
        buf.add(
            obs(start + k), [start + k], r, obs(start + k + 1), last and terminated_at_end, last and truncated_at_end
        )


def rows(buf: ReplayBuffer):
    return [
        (buf.observations[i, 0], buf.rewards[i], buf.next_observations[i, 0], buf.discounts[i], buf.actions[i, 0])
        for i in range(len(buf))
    ]


def test_one_step_termination_zeroes_discount_truncation_keeps_it():
    buf = make(1)
    run_episode(buf, [1.0, 2.0], terminated_at_end=True, truncated_at_end=False)
    run_episode(buf, [3.0, 4.0], terminated_at_end=False, truncated_at_end=True, start=10)
    r = rows(buf)
    assert [x[3] for x in r] == pytest.approx([GAMMA, 0.0, GAMMA, GAMMA])
    # the truncated step bootstraps from its own next observation
    assert r[3][2] == 12.0


def test_n_step_sums_three_steps_and_bootstraps_gamma_cubed():
    buf = make(3)
    run_episode(buf, [1.0, 2.0, 4.0, 8.0, 16.0], terminated_at_end=False, truncated_at_end=False)
    # two windows complete: t=0 (r0..r2), t=1 (r1..r3), t=2 (r2..r4); the last two steps still pending
    r = rows(buf)
    assert len(r) == 3
    assert r[0][1] == pytest.approx(1 + GAMMA * 2 + GAMMA**2 * 4)
    assert r[1][1] == pytest.approx(2 + GAMMA * 4 + GAMMA**2 * 8)
    assert [x[2] for x in r] == [3.0, 4.0, 5.0]  # next obs is s_{t+3}
    assert [x[3] for x in r] == pytest.approx([GAMMA**3] * 3)
    assert [x[4] for x in r] == [0.0, 1.0, 2.0]


def test_n_step_termination_flushes_without_bootstrap():
    buf = make(3)
    run_episode(buf, [1.0, 2.0, 4.0, 8.0], terminated_at_end=True, truncated_at_end=False)
    r = rows(buf)
    assert len(r) == 4  # episode end flushes every pending step
    assert [x[1] for x in r] == pytest.approx(
        [1 + GAMMA * 2 + GAMMA**2 * 4, 2 + GAMMA * 4 + GAMMA**2 * 8, 4 + GAMMA * 8, 8.0]
    )
    assert [x[3] for x in r] == pytest.approx([GAMMA**3, 0.0, 0.0, 0.0])
    assert [x[2] for x in r] == [3.0, 4.0, 4.0, 4.0]


def test_n_step_truncation_flushes_with_shorter_bootstrap_from_truncated_obs():
    buf = make(3)
    run_episode(buf, [1.0, 2.0, 4.0, 8.0], terminated_at_end=False, truncated_at_end=True)
    r = rows(buf)
    assert [x[3] for x in r] == pytest.approx([GAMMA**3, GAMMA**3, GAMMA**2, GAMMA])
    assert [x[2] for x in r] == [3.0, 4.0, 4.0, 4.0]


def test_short_episode_and_no_mixing_across_episodes():
    buf = make(3)
    run_episode(buf, [1.0], terminated_at_end=True, truncated_at_end=False)
    run_episode(buf, [5.0, 6.0, 7.0], terminated_at_end=False, truncated_at_end=True, start=100)
    r = rows(buf)
    assert r[0][1:4] == pytest.approx((1.0, 1.0, 0.0))
    assert r[1][1] == pytest.approx(5 + GAMMA * 6 + GAMMA**2 * 7)  # nothing from episode 1


def test_end_episode_flushes_unmarked_end_as_truncation():
    buf = make(2)
    run_episode(buf, [1.0, 2.0, 3.0], terminated_at_end=False, truncated_at_end=False)
    assert len(buf) == 2
    buf.end_episode()
    assert len(buf) == 3
    assert buf.discounts[2] == pytest.approx(GAMMA)
    assert buf.next_observations[2, 0] == 3.0


def test_ring_wraps_and_sample_shapes_dtypes():
    buf = make(1, capacity=5)
    run_episode(buf, [float(k) for k in range(8)], terminated_at_end=False, truncated_at_end=False)
    assert len(buf) == 5
    assert sorted(buf.rewards.tolist()) == [3.0, 4.0, 5.0, 6.0, 7.0]
    batch = buf.sample(16)
    assert batch.observations.shape == (16, 2) and batch.observations.dtype == torch.float32
    assert batch.actions.shape == (16, 1) and batch.actions.dtype == torch.float32
    assert batch.rewards.shape == (16,) and batch.discounts.shape == (16,)
    # each sampled row is a consistent experience
    torch.testing.assert_close(batch.next_observations[:, 0], batch.observations[:, 0] + 1)


def test_discrete_actions_stored_as_int64():
    buf = make(1, action_shape=())
    buf.add(obs(0), 7, 1.0, obs(1), False, False)
    batch = buf.sample(3)
    assert batch.actions.dtype == torch.int64 and batch.actions.shape == (3,)
    assert torch.all(batch.actions == 7)


def test_sampling_uses_passed_generator():
    a, b = make(1), make(1)
    for buf in (a, b):
        run_episode(buf, [float(k) for k in range(50)], False, False)
    torch.testing.assert_close(a.sample(32).rewards, b.sample(32).rewards)


def test_state_dict_round_trip_including_pending():
    buf = make(3, capacity=7)
    run_episode(buf, [float(k) for k in range(9)], False, False)
    state = buf.state_dict()
    other = make(3, capacity=7)
    other.load_state_dict(state)
    buf.add(obs(9), [9], 9.0, obs(10), True, False)
    other.add(obs(9), [9], 9.0, obs(10), True, False)
    for name in ("observations", "actions", "rewards", "next_observations", "discounts"):
        np.testing.assert_array_equal(getattr(buf, name), getattr(other, name))
    assert (buf.position, buf.size) == (other.position, other.size)


@pytest.mark.parametrize("kwargs", [{"capacity": 0}, {"n_step": 0}, {"gamma": 1.5}])
def test_bad_arguments_raise(kwargs):
    args = {"capacity": 10, "obs_dim": 2, "action_shape": (1,), "rng": np.random.default_rng(0)} | kwargs
    with pytest.raises(ConfigError):
        ReplayBuffer(**args)

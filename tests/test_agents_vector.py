"""Off-policy agents on N environments stepped together: batched acting, per-env noise and n-step
streams, the update-to-data ratio, warm-up per row, and a short learning run on the QUBE balance task."""

from __future__ import annotations

import math
from collections import Counter

import gymnasium as gym
import numpy as np
import pytest
import torch

from rl_hil.agents import make_agent
from rl_hil.agents.buffer import ReplayBuffer
from rl_hil.agents.noise import OUNoise
from rl_hil.agents.options import OUNoiseOptions
from rl_hil.envs.qube import QubeSwingUpVectorEnv

torch.set_num_threads(1)

OBS = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
BOX = gym.spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 0.5], np.float32))
DISCRETE = gym.spaces.Discrete(5, start=-2)
ACTOR_CRITIC = {
    "MiniBatchSize": 8,
    "actor": [{"fc": 16}, {"relu": None}],
    "critic": {"observation_path": [{"fc": 16}], "action_path": [{"fc": 16}], "common_path": [{"relu": None}]},
}
OPTIONS = {
    "dqn": {"MiniBatchSize": 8, "critic": [{"fc": 16}, {"relu": None}]},
    "ddpg": ACTOR_CRITIC,
    "td3": ACTOR_CRITIC,
    "sac": ACTOR_CRITIC,
}
KINDS = tuple(OPTIONS)


def make(kind: str, seed: int = 0, **options):
    action_space = DISCRETE if kind == "dqn" else BOX
    return make_agent(kind, OPTIONS[kind] | options, OBS, action_space, seed=seed)


def observations(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (n, 3)).astype(np.float32)


def random_step(agent, data: np.random.Generator, obs: np.ndarray, done_probability: float = 0.1):
    """One batched step of a made-up vector env: act, observe, learn; returns the next obs."""
    n = len(obs)
    actions = agent.act_batch(obs, explore=True)
    next_obs = data.uniform(-1, 1, (n, 3)).astype(np.float32)
    terminated = data.random(n) < done_probability / 2
    truncated = ~terminated & (data.random(n) < done_probability / 2)
    agent.observe_batch(obs, actions, data.normal(size=n), next_obs, terminated, truncated)
    info = agent.learn()
    done = terminated | truncated
    if done.any():
        agent.reset_episode_batch(done)
    return next_obs, actions, info


# --- acting ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("explore", [False, True])
def test_act_batch_gives_one_action_per_row_inside_the_action_space(kind, explore):
    agent = make(kind)
    actions = agent.act_batch(observations(7), explore=explore)
    space = agent.action_space
    if kind == "dqn":
        assert actions.shape == (7,) and np.issubdtype(actions.dtype, np.integer)
        assert all(space.contains(int(a)) for a in actions)
    else:
        assert actions.shape == (7, 2) and actions.dtype == np.float32
        assert np.all(actions >= space.low) and np.all(actions <= space.high)


@pytest.mark.parametrize("kind", KINDS)
def test_greedy_act_batch_rows_are_the_single_env_actions(kind):
    agent = make(kind)
    obs = observations(6)
    batch = agent.act_batch(obs)
    for i, row in enumerate(obs):
        np.testing.assert_allclose(batch[i], agent.act(row), rtol=0, atol=1e-6)


def test_dqn_explores_each_row_with_its_own_epsilon_draw():
    agent = make("dqn", EpsilonGreedyExploration={"Epsilon": 0.5, "EpsilonMin": 0.5})
    obs = np.repeat(observations(1), 4000, axis=0)  # one state: greedy rows all take the same action
    greedy = int(agent.act(obs[0]))
    actions = agent.act_batch(obs, explore=True)
    counts = Counter(actions.tolist())
    # P(greedy) = 0.5 + 0.5/5 = 0.6, each other action 0.1
    assert counts[greedy] / len(obs) == pytest.approx(0.6, abs=0.03)
    assert set(counts) == set(range(-2, 3))


def test_sac_explores_each_row_with_its_own_sample():
    agent = make("sac")
    actions = agent.act_batch(np.repeat(observations(1), 64, axis=0), explore=True)
    assert len(np.unique(actions[:, 0])) == 64


# --- per-env exploration noise --------------------------------------------------------------------


def test_ou_noise_runs_one_process_per_env_with_the_single_process_law():
    options = OUNoiseOptions(initial_action=0.3, mean=0.1, mean_attraction_constant=2.0, standard_deviation=0.5)
    noise = OUNoise(options, action_dim=2, sample_time=0.05, rng=np.random.default_rng(7))
    twin = np.random.default_rng(7)  # the same draws, replayed to run each env's recursion alone
    x = np.full((3, 2), 0.3)
    for _ in range(20):
        sample = noise.sample_batch(3)
        x = x + 2.0 * (0.1 - x) * 0.05 + 0.5 * math.sqrt(0.05) * twin.standard_normal((3, 2))
        np.testing.assert_allclose(sample, x, rtol=1e-12)
    assert np.all(np.abs(np.diff(x, axis=0)) > 1e-6)  # independent: the envs' processes have drifted apart
    noise.reset_batch(np.array([False, True, False]))
    np.testing.assert_array_equal(noise.batch_state[1], [0.3, 0.3])
    np.testing.assert_array_equal(noise.batch_state[[0, 2]], x[[0, 2]])


def test_ddpg_resets_the_noise_of_the_envs_that_start_an_episode():
    agent = make("ddpg", NoiseOptions={"InitialAction": 0.0, "StandardDeviation": 1.0})
    obs = observations(4)
    for _ in range(5):
        agent.act_batch(obs, explore=True)
    before = agent.noise.batch_state.copy()
    assert np.all(before != 0.0)
    agent.reset_episode_batch(np.array([True, False, False, True]))
    np.testing.assert_array_equal(agent.noise.batch_state[[0, 3]], 0.0)
    np.testing.assert_array_equal(agent.noise.batch_state[[1, 2]], before[[1, 2]])


@pytest.mark.parametrize("kind", ["ddpg", "td3"])
def test_noise_std_decays_once_per_env_step_of_every_env(kind):
    noise_field = "NoiseOptions" if kind == "ddpg" else "ExplorationModel"
    decaying = {noise_field: {"StandardDeviation": 0.5, "StandardDeviationDecayRate": 0.01}}
    batched, single = make(kind, **decaying), make(kind, **decaying)
    obs = observations(8)
    for _ in range(3):
        batched.act_batch(obs, explore=True)
    for _ in range(24):
        single.act(obs[0], explore=True)
    assert batched.noise.std == pytest.approx(0.5 * 0.99**24, rel=1e-12)
    assert batched.noise.std == pytest.approx(single.noise.std, rel=1e-12)


# --- n-step streams -------------------------------------------------------------------------------


def stream_episodes(rng: np.random.Generator, num_envs: int, steps: int):
    """Per step: (obs, actions, rewards, next_obs, terminated, truncated) of ``num_envs`` envs whose
    episodes end at different times, obs made unique so every experience can be told apart."""
    for t in range(steps):
        env_index = np.arange(num_envs, dtype=np.float32)
        obs = np.stack([env_index, np.full(num_envs, t, np.float32)], axis=1)
        next_obs = obs + np.array([0.0, 0.5], np.float32)
        ends = rng.random(num_envs)
        yield obs, obs[:, :1] * 10 + t, rng.normal(size=num_envs), next_obs, ends < 0.08, (ends >= 0.08) & (ends < 0.16)


def experiences(buf: ReplayBuffer) -> list[tuple]:
    n = len(buf)
    rows = zip(buf.observations[:n], buf.actions[:n], buf.rewards[:n], buf.next_observations[:n], buf.discounts[:n])
    return sorted((tuple(o), tuple(a), float(r), tuple(s), float(d)) for o, a, r, s, d in rows)


@pytest.mark.parametrize("n_step", [1, 4])
def test_each_stream_writes_the_experiences_its_env_alone_would_write(n_step):
    num_envs, steps = 5, 60
    batched = ReplayBuffer(1000, 2, (1,), np.random.default_rng(0), n_step=n_step, gamma=0.9)
    alone = [ReplayBuffer(1000, 2, (1,), np.random.default_rng(0), n_step=n_step, gamma=0.9) for _ in range(num_envs)]
    for obs, actions, rewards, next_obs, terminated, truncated in stream_episodes(
        np.random.default_rng(3), num_envs, steps
    ):
        batched.add_batch(obs, actions, rewards, next_obs, terminated, truncated)
        for i, buf in enumerate(alone):
            buf.add(obs[i], actions[i], rewards[i], next_obs[i], terminated[i], truncated[i])
    batched.end_episode()  # every stream's pending steps, as each env's own end_episode()
    for buf in alone:
        buf.end_episode()
    expected = sorted(row for buf in alone for row in experiences(buf))
    assert len(batched) == num_envs * steps
    assert experiences(batched) == expected


def test_ending_one_stream_flushes_only_that_stream():
    buf = ReplayBuffer(100, 2, (1,), np.random.default_rng(0), n_step=3, gamma=0.9)
    obs = np.array([[0.0, 0.0], [1.0, 0.0]], np.float32)
    no = np.zeros(2, bool)
    buf.add_batch(obs, np.zeros((2, 1)), np.array([1.0, 2.0]), obs + 1, no, no)
    buf.add_batch(obs + 1, np.zeros((2, 1)), np.array([1.0, 2.0]), obs + 2, no, no)
    assert len(buf) == 0
    buf.end_episode(1)
    assert len(buf) == 2 and np.all(buf.observations[:2, 0] >= 1.0)  # env 1's two steps only
    np.testing.assert_allclose(buf.rewards[:2], [2.0 + 0.9 * 2.0, 2.0])
    np.testing.assert_allclose(buf.next_observations[:2], [[3.0, 2.0], [3.0, 2.0]])


def test_one_step_batches_wrap_around_the_ring_like_single_adds():
    batched = ReplayBuffer(7, 2, (1,), np.random.default_rng(0))
    single = ReplayBuffer(7, 2, (1,), np.random.default_rng(0))
    for obs, actions, rewards, next_obs, terminated, truncated in stream_episodes(np.random.default_rng(1), 3, 6):
        batched.add_batch(obs, actions, rewards, next_obs, terminated, truncated)
        for i in range(3):
            single.add(obs[i], actions[i], rewards[i], next_obs[i], terminated[i], truncated[i])
    assert (batched.position, batched.size) == (single.position, single.size) == (18 % 7, 7)
    for name in ("observations", "actions", "rewards", "next_observations", "discounts"):
        np.testing.assert_array_equal(getattr(batched, name), getattr(single, name))


def test_buffer_streams_survive_a_checkpoint():
    buf = ReplayBuffer(100, 2, (1,), np.random.default_rng(0), n_step=3, gamma=0.9)
    steps = list(stream_episodes(np.random.default_rng(5), 4, 8))
    for step in steps[:5]:
        buf.add_batch(*step)
    restored = ReplayBuffer(100, 2, (1,), np.random.default_rng(0), n_step=3, gamma=0.9)
    restored.load_state_dict(buf.state_dict())
    for step in steps[5:]:
        buf.add_batch(*step)
        restored.add_batch(*step)
    buf.end_episode()
    restored.end_episode()
    assert experiences(restored) == experiences(buf)


# --- update-to-data ratio -------------------------------------------------------------------------


def ready_agent(kind: str = "ddpg", **options):
    """An agent whose buffer is past MiniBatchSize, so every learn() call may update."""
    agent = make(kind, **options)
    data = np.random.default_rng(0)
    obs = observations(16)
    agent.observe_batch(obs, agent.act_batch(obs), data.normal(size=16), obs, np.zeros(16, bool), np.zeros(16, bool))
    agent.learn()
    return agent, data


def test_a_quarter_update_per_env_step_on_8_envs_is_2_updates_per_learn():
    agent, data = ready_agent(gradient_steps_per_env_step=0.25)
    obs = observations(8)
    counts = []
    for _ in range(5):
        before = agent.num_updates
        obs, _, info = random_step(agent, data, obs)
        counts.append(agent.num_updates - before)
        assert "critic_loss" in info
    assert counts == [2] * 5


@pytest.mark.parametrize(("ratio", "num_envs"), [(0.3, 1), (0.3, 3), (1.5, 1), (1.0, 4), (0.1, 8)])
def test_fractions_of_an_update_are_carried_to_the_next_learn(ratio, num_envs):
    agent, data = ready_agent(gradient_steps_per_env_step=ratio)  # its 16 steps earned ⌊16·r⌋ updates
    obs = observations(num_envs)
    for calls in range(1, 31):
        obs, _, _ = random_step(agent, data, obs)
        assert agent.num_updates == math.floor(ratio * (16 + num_envs * calls) + 1e-9)


def test_steps_seen_before_the_buffer_is_ready_earn_no_updates():
    agent = make("ddpg", gradient_steps_per_env_step=2.0, MiniBatchSize=8)
    data = np.random.default_rng(0)
    obs = observations(3)
    obs, _, info = random_step(agent, data, obs, done_probability=0)
    obs, _, info = random_step(agent, data, obs, done_probability=0)
    assert (info, agent.num_updates) == ({}, 0)  # 6 experiences < MiniBatchSize 8
    random_step(agent, data, obs, done_probability=0)
    assert agent.num_updates == 2 * 3  # only the 3 steps of the call that found it ready


@pytest.mark.parametrize("kind", KINDS)
def test_learn_on_one_env_is_update_per_step(kind):
    """r = 1, N = 1: learn() after each observe is the single-env loop's update() (same draws, same weights)."""
    via_update, via_learn = make(kind), make(kind)
    data_a, data_b = np.random.default_rng(1), np.random.default_rng(1)
    obs = observations(1)[0]
    for _ in range(30):
        for agent, data, learn in ((via_update, data_a, False), (via_learn, data_b, True)):
            action = agent.act(obs, explore=True)
            agent.observe(obs, action, float(data.normal()), data.uniform(-1, 1, 3).astype(np.float32), False, False)
            agent.learn() if learn else agent.update()
        obs = data_a.uniform(-1, 1, 3).astype(np.float32)
        data_b.uniform(-1, 1, 3)
    assert via_learn.num_updates == via_update.num_updates > 0
    for name, net in via_update.networks.items():
        for p, q in zip(net.parameters(), via_learn.networks[name].parameters()):
            assert torch.equal(p, q), name


@pytest.mark.parametrize("kind", KINDS)
def test_batched_training_resumes_exactly_from_a_checkpoint(kind):
    agent, data = ready_agent(kind, gradient_steps_per_env_step=0.3, NumStepsToLookAhead=3)
    obs = observations(4)
    for _ in range(7):
        obs, _, _ = random_step(agent, data, obs)
    resumed = make(kind, seed=99, gradient_steps_per_env_step=0.3, NumStepsToLookAhead=3)
    resumed.load_state_dict(agent.state_dict())
    data_copy = np.random.default_rng()
    data_copy.bit_generator.state = data.bit_generator.state
    obs_b = obs
    for _ in range(5):
        obs, act_a, _ = random_step(agent, data, obs)
        obs_b, act_b, _ = random_step(resumed, data_copy, obs_b)
        np.testing.assert_array_equal(act_a, act_b)
    assert resumed.num_updates == agent.num_updates
    for name, net in agent.networks.items():
        for p, q in zip(net.parameters(), resumed.networks[name].parameters()):
            assert torch.equal(p, q), name


# --- warm-up --------------------------------------------------------------------------------------


def test_warm_up_is_counted_row_by_row():
    # No noise: policy rows are μ(s) exactly, warm-up rows are uniform random.
    agent = make("ddpg", warmup_steps=10, NoiseOptions={"StandardDeviation": 0.0})
    obs = observations(4)
    greedy = agent.act_batch(obs)
    warm = []
    for _ in range(3):  # env steps 0-3, 4-7, 8-11
        actions = agent.act_batch(obs, explore=True)
        warm.append(np.all(actions != greedy, axis=1))
        agent.observe_batch(obs, actions, np.zeros(4), obs, np.zeros(4, bool), np.zeros(4, bool))
    assert [w.tolist() for w in warm] == [[True] * 4, [True] * 4, [True, True, False, False]]
    np.testing.assert_allclose(actions[2:], greedy[2:], atol=1e-6)
    np.testing.assert_array_equal(agent.act_batch(obs, explore=True), greedy)  # past warm-up, σ = 0
    assert agent.num_env_steps == 12


@pytest.mark.parametrize("kind", KINDS)
def test_warm_up_actions_are_uniform_over_the_action_space(kind):
    agent = make(kind, warmup_steps=10_000)
    actions = agent.act_batch(observations(2000), explore=True)
    if kind == "dqn":
        assert set(actions.tolist()) == set(range(-2, 3))
    else:
        assert np.all(np.abs(actions.mean(axis=0) - (BOX.low + BOX.high) / 2) < 0.05 * (BOX.high - BOX.low))
        assert np.all(actions >= BOX.low) and np.all(actions <= BOX.high)


# --- learning on N envs ---------------------------------------------------------------------------

BALANCE = {"initial_alpha_rad": 0.0, "initial_noise": 0.1, "episode_steps": 200}
VECTOR_STEPS = 700  # of 8 envs: 5600 env steps, 2304 updates (about 9 s of CPU on this 2-core machine)
# The untrained actor scores about 10 (the pendulum falls within half a second); this run reaches
# about 150 with seed 0 (200 is upright throughout). Seeds 0-7 all gained 52-282 (τ 0.01 needed
# 1000 steps for as much: the faster-following targets learn the balance in fewer updates).
LEARNED_MARGIN = 40.0


def balance_return(agent) -> float:
    """Mean greedy return of 16 balance episodes from fixed starts (at most 200: upright every step)."""
    env = QubeSwingUpVectorEnv(16, BALANCE)
    obs, _ = env.reset(seed=123)
    total = np.zeros(16)
    for _ in range(BALANCE["episode_steps"]):
        obs, reward, _, _, _ = env.step(agent.act_batch(obs))
        total += reward
    return float(total.mean())


def test_ddpg_on_8_qube_envs_learns_to_balance():
    """The trainer's loop over the batched interface, by hand: 8 QUBEs started upright, half an update
    per env step, the last observation of an ended episode from ``info["final_obs"]``."""
    env = QubeSwingUpVectorEnv(8, BALANCE)
    options = {
        "SampleTime": 0.01,
        "DiscountFactor": 0.95,
        "MiniBatchSize": 64,
        "TargetSmoothFactor": 0.1,
        "warmup_steps": 1000,
        "gradient_steps_per_env_step": 0.5,
        "NoiseOptions": {"MeanAttractionConstant": 5.0, "StandardDeviation": 0.3},
        "ActorOptimizerOptions": {"LearnRate": 1e-3},
        "CriticOptimizerOptions": {"LearnRate": 3e-3},
        "actor": [{"fc": 64}, {"relu": None}, {"fc": 64}, {"relu": None}],
        "critic": {
            "observation_path": [{"fc": 64}],
            "action_path": [{"fc": 64}],
            "common_path": [{"relu": None}, {"fc": 64}, {"relu": None}],
        },
    }
    agent = make_agent("ddpg", options, env.single_observation_space, env.single_action_space, seed=0)
    before = balance_return(agent)
    obs, _ = env.reset(seed=0)
    for _ in range(VECTOR_STEPS):
        actions = agent.act_batch(obs, explore=True)
        next_obs, rewards, terminated, truncated, info = env.step(actions)
        done = terminated | truncated
        final_obs = np.where(done[:, None], info["final_obs"], next_obs) if done.any() else next_obs
        agent.observe_batch(obs, actions, rewards, final_obs, terminated, truncated)
        agent.learn()
        if done.any():
            agent.reset_episode_batch(done)
        obs = next_obs
    assert agent.num_env_steps == 8 * VECTOR_STEPS
    assert agent.num_updates == (8 * VECTOR_STEPS - 1000) // 2 + 4  # ready at 1000 experiences
    assert balance_return(agent) > before + LEARNED_MARGIN

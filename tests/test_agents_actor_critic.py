"""DDPG, TD3 and SAC updates: TD targets through the target nets, actor losses, delays, entropy weight."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from rl_hil.agents import make_agent
from rl_hil.agents.buffer import Batch
from rl_hil.agents.networks import GaussianActor

torch.set_num_threads(1)

OBS = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
ACTIONS = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
SMALL = {
    "MiniBatchSize": 8,
    "actor": [{"fc": 16}, {"relu": None}],
    "critic": {"observation_path": [{"fc": 16}], "action_path": [{"fc": 16}], "common_path": [{"relu": None}]},
    "ActorOptimizerOptions": {"LearnRate": 1e-2},
    "CriticOptimizerOptions": {"LearnRate": 1e-2},
}


def agent(kind: str, **options):
    return make_agent(kind, SMALL | options, OBS, ACTIONS, seed=0)


def batch(seed: int = 0, n: int = 8) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(
        observations=torch.rand(n, 3, generator=g) * 2 - 1,
        actions=torch.rand(n, 1, generator=g) * 4 - 2,
        rewards=torch.randn(n, generator=g),
        next_observations=torch.rand(n, 3, generator=g) * 2 - 1,
        discounts=torch.where(torch.arange(n) % 3 == 0, 0.0, 0.99),
    )


def perturb(module, amount=0.2):
    with torch.no_grad():
        for p in module.parameters():
            p.add_(amount)


def clone(module):
    return [p.detach().clone() for p in module.parameters()]


def changed(module, before):
    return any(not torch.equal(p, b) for p, b in zip(module.parameters(), before))


def test_ddpg_critic_target_uses_target_actor_and_critic():
    a = agent("ddpg")
    perturb(a.actor_target)
    perturb(a.critic_target, 0.1)
    b = batch()
    with torch.no_grad():
        y = b.rewards + b.discounts * a.critic_target(b.next_observations, a.actor_target(b.next_observations))
        expected = float(((y - a.critic(b.observations, b.actions)) ** 2).mean())
    info = a._update(b)
    assert info["critic_loss"] == pytest.approx(expected, rel=1e-6)


def test_ddpg_actor_loss_is_minus_q_of_actor_action_and_raises_q():
    a = agent("ddpg", CriticOptimizerOptions={"LearnRate": 1e-9})  # critic nearly fixed
    b = batch()
    with torch.no_grad():
        q_before = float(a.critic(b.observations, a.actor(b.observations)).mean())
    critic_before = clone(a.critic)
    info = a._update(b)
    assert info["actor_loss"] == pytest.approx(-q_before, rel=1e-4, abs=1e-6)
    with torch.no_grad():
        q_after = float(a.critic(b.observations, a.actor(b.observations)).mean())
    assert q_after > q_before
    # the actor loss moved only the actor: the critic moved by its own (tiny) step only
    for p, q in zip(a.critic.parameters(), critic_before):
        torch.testing.assert_close(p, q, rtol=0, atol=1e-6)


def test_ddpg_smooths_both_targets():
    tau = 0.2
    a = agent("ddpg", TargetSmoothFactor=tau)
    rng = np.random.default_rng(0)
    for _ in range(10):
        a.observe(
            rng.uniform(-1, 1, 3).astype(np.float32),
            rng.uniform(-2, 2, 1).astype(np.float32),
            1.0,
            rng.uniform(-1, 1, 3).astype(np.float32),
            False,
            False,
        )
    actor_t, critic_t = clone(a.actor_target), clone(a.critic_target)
    a.update()
    for net, target, old in ((a.actor, a.actor_target, actor_t), (a.critic, a.critic_target, critic_t)):
        for p, t, o in zip(net.parameters(), target.parameters(), old):
            torch.testing.assert_close(t, tau * p + (1 - tau) * o, rtol=0, atol=1e-6)


def test_ddpg_act_adds_decaying_noise_within_bounds():
    a = agent(
        "ddpg",
        SampleTime=0.01,
        NoiseOptions={"StandardDeviation": 50.0, "StandardDeviationDecayRate": 0.5, "StandardDeviationMin": 1.0},
    )
    obs = np.zeros(3, np.float32)
    greedy = a.act(obs, explore=False)
    np.testing.assert_allclose(greedy, a.actor(torch.zeros(1, 3)).detach().numpy()[0])
    noisy = np.array([a.act(obs, explore=True) for _ in range(5)])
    assert np.all(np.abs(noisy) <= 2.0) and noisy.dtype == np.float32
    assert a.noise.std == 50.0 * 0.5**5  # σ decays once per exploring step
    a.act(obs, explore=True)
    a.act(obs, explore=True)
    assert a.noise.std == 1.0  # 0.78 would be below the minimum: floored
    a.reset_episode()
    assert np.all(a.noise.state == 0.0)


def test_td3_delays_actor_and_clips_smoothing_noise():
    a = agent("td3", TargetPolicySmoothModel={"StandardDeviation": 100.0, "LowerLimit": -0.5, "UpperLimit": 0.5})
    actor_before = clone(a.actor)
    critic_before = clone(a.critic_2)
    b = batch()
    a._update(b)
    a.num_updates += 1
    assert not changed(a.actor, actor_before)  # update 1 of PolicyUpdateFrequency 2: critics only
    assert changed(a.critic_2, critic_before)
    a._update(b)
    assert changed(a.actor, actor_before)
    # smoothing: ã' = clip(μ'(s') + clip(ε, −0.5, 0.5), low, high); ε huge, so |ã' − μ'| = 0.5 unless bounded
    with torch.no_grad():
        mu = a.actor_target(b.next_observations)
        smoothed = a._target_action(b.next_observations)
    delta = (smoothed - mu).abs()
    assert torch.all(delta <= 0.5 + 1e-6)
    assert torch.all(smoothed.abs() <= 2.0)
    assert torch.all((delta - 0.5).abs() < 1e-5)  # μ' ≈ 0 here, so no bound is hit


def test_td3_target_is_min_of_twin_targets():
    a = agent("td3", TargetPolicySmoothModel={"StandardDeviation": 1e-12})
    perturb(a.critic_2_target, 0.5)
    b = batch()
    with torch.no_grad():
        na = a.actor_target(b.next_observations)
        q = torch.min(a.critic_target(b.next_observations, na), a.critic_2_target(b.next_observations, na))
        y = b.rewards + b.discounts * q
        expected = float(
            ((y - a.critic(b.observations, b.actions)) ** 2).mean()
            + ((y - a.critic_2(b.observations, b.actions)) ** 2).mean()
        )
    assert a._update(b)["critic_loss"] == pytest.approx(expected, rel=1e-5)


@pytest.mark.parametrize("target_entropy, direction", [(-10.0, -1), (0.6, +1)])
def test_sac_entropy_weight_moves_toward_target_entropy(target_entropy, direction):
    a = agent("sac", EntropyWeightOptions={"TargetEntropy": target_entropy, "LearnRate": 0.05})
    b = batch()
    for _ in range(10):
        info = a._update(b)
        a.num_updates += 1
    assert np.sign(info["entropy_weight"] - 1.0) == direction


def test_sac_fixed_entropy_weight_and_stochastic_act():
    a = agent("sac", EntropyWeightOptions={"LearnRate": 0.0, "EntropyWeight": 0.2})
    a._update(batch())
    assert a.entropy_weight == pytest.approx(0.2)
    obs = np.zeros(3, np.float32)
    samples = np.array([a.act(obs, explore=True) for _ in range(20)])
    assert samples.std() > 0.05 and np.all(np.abs(samples) < 2.0)
    assert a.act(obs) == pytest.approx(a.act(obs))


def test_sac_critic_target_includes_entropy_term():
    a = agent("sac", EntropyWeightOptions={"LearnRate": 0.0, "EntropyWeight": 0.5})
    b = batch()
    generator_state = a.torch_generator.get_state()
    with torch.no_grad():
        na, logp = a.actor.sample(b.next_observations, a.torch_generator)
        q = torch.min(a.critic_target(b.next_observations, na), a.critic_2_target(b.next_observations, na))
        y = b.rewards + b.discounts * (q - 0.5 * logp)
        expected = float(
            ((y - a.critic(b.observations, b.actions)) ** 2).mean()
            + ((y - a.critic_2(b.observations, b.actions)) ** 2).mean()
        )
    a.torch_generator.set_state(generator_state)
    assert a._update(b)["critic_loss"] == pytest.approx(expected, rel=1e-5)
    assert isinstance(a.actor, GaussianActor)

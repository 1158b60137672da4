"""TD3+BC fine-tuning (rl_hil.sim2real.td3bc): normalization folding, the update's pieces, files, errors."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from rl_hil.agents.export import load_policy
from rl_hil.sim2real.td3bc import (
    TD3BC,
    FinetuneError,
    FinetuneOptions,
    StateNormalization,
    Transitions,
    finetune,
    first_linear,
    fold_normalization,
    unfold_normalization,
)
from rl_hil.training.deploy import agent_from_checkpoint

ROOT = Path(__file__).resolve().parents[1]
SAVED_AGENT = ROOT / "models" / "ddpg_qube" / "agent.pt"
from rl_hil.envs.qube import OBSERVATION_NAMES as OBS_NAMES  # noqa: E402


def _dataset(n: int = 256, seed: int = 0, **overrides) -> SimpleNamespace:
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-1, 1, n)
    alpha = rng.uniform(-math.pi, math.pi, n)
    obs = np.stack(
        [np.sin(theta), np.cos(theta), np.sin(alpha), np.cos(alpha), rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)], -1
    )
    values = dict(
        observations=obs.astype(np.float32),
        actions=rng.uniform(-1, 1, (n, 1)).astype(np.float32),
        rewards=rng.normal(0, 0.1, n).astype(np.float32),
        next_observations=np.roll(obs, 1, axis=0).astype(np.float32),
        terminated=np.zeros(n, bool),
        truncated=np.zeros(n, bool),
        observation_names=OBS_NAMES,
        env_id="rl_hil/QubeSwingUp-v0",
        bag_paths=(),
    )
    values.update(overrides)
    return SimpleNamespace(**values)


@pytest.fixture(scope="module")
def agent():
    agent, *_ = agent_from_checkpoint(SAVED_AGENT)
    return agent


def test_folded_normalization_is_the_same_function_and_unfolds_exactly(agent):
    data = _dataset()
    norm = StateNormalization.from_observations(data.observations)
    obs = torch.from_numpy(data.observations)
    actor = agent.actor
    with torch.no_grad():
        before = actor(obs).clone()
        original = {k: v.clone() for k, v in actor.state_dict().items()}
        fold_normalization(first_linear(actor), norm)
        folded = actor(torch.from_numpy(norm.apply(data.observations)))
        unfold_normalization(first_linear(actor), norm)
        after = actor(obs)
    np.testing.assert_allclose(folded.numpy(), before.numpy(), atol=1e-5)
    np.testing.assert_allclose(after.numpy(), before.numpy(), atol=1e-6)
    for key, value in actor.state_dict().items():
        np.testing.assert_allclose(value.numpy(), original[key].numpy(), atol=1e-6)


def test_normalization_floors_a_constant_entry():
    obs = np.ones((10, 3), np.float32)
    norm = StateNormalization.from_observations(obs)
    assert np.all(norm.std == StateNormalization.STD_FLOOR)
    assert np.all(np.isfinite(norm.apply(obs)))


def test_terminated_transitions_do_not_bootstrap():
    data = _dataset(n=4, terminated=np.array([False, True, False, True]))
    t = Transitions.from_dataset(data, gamma=0.99)
    np.testing.assert_allclose(t.discounts, [0.99, 0.0, 0.99, 0.0])


def test_critic_target_uses_smoothed_target_action_and_discount(agent):
    learner = TD3BC(agent, FinetuneOptions(target_noise_std=0.0, policy_delay=10**6))
    data = Transitions.from_dataset(_dataset(n=8), gamma=0.99)
    tensors = [
        torch.from_numpy(getattr(data, f))
        for f in ("observations", "actions", "rewards", "next_observations", "discounts")
    ]
    with torch.no_grad():
        expected_target = tensors[2] + tensors[4] * learner.critic_targets[0](
            tensors[3], learner.actor_target(tensors[3])
        )
        expected_loss = torch.mean((learner.critics[0](tensors[0], tensors[1]) - expected_target) ** 2).item()
    info = learner.update(*tensors)
    assert info["critic_loss"] == pytest.approx(expected_loss, rel=1e-5)
    assert "actor_loss" not in info  # the actor waits for policy_delay


def test_lambda_is_alpha_over_mean_abs_q(agent):
    learner = TD3BC(agent, FinetuneOptions(alpha=2.5, policy_delay=1))
    data = Transitions.from_dataset(_dataset(n=64), gamma=0.99)
    tensors = [
        torch.from_numpy(getattr(data, f))
        for f in ("observations", "actions", "rewards", "next_observations", "discounts")
    ]
    info = learner.update(*tensors)
    # λ is computed after the critic step, on the updated critic
    with torch.no_grad():
        q = learner.critics[0](tensors[0], learner.actor(tensors[0]))
    assert info["lambda"] == pytest.approx(2.5 / q.abs().mean().item(), rel=0.05)


def test_alpha_zero_is_behaviour_cloning(tmp_path):
    data = _dataset(n=512, seed=3)
    data.actions = np.clip(0.5 * data.observations[:, 2:3], -1, 1).astype(
        np.float32
    )  # a simple, learnable logged policy
    # 150 updates take the actions' mean gap from 1.02 to 0.02 (600 took it to 0.005).
    result = finetune(
        SAVED_AGENT, data, tmp_path, {"alpha": 0.0, "updates": 150, "policy_delay": 1, "actor_learn_rate": 1e-3}
    )
    gap = result.summary["action_gap_to_logged"]["mean"]
    policy = load_policy(result.export)
    before = np.abs(load_policy(ROOT / "models" / "ddpg_qube" / "policy.npz")(data.observations) - data.actions).mean()
    after = np.abs(policy(data.observations) - data.actions).mean()
    assert after == pytest.approx(gap, abs=1e-4)
    assert after < 0.25 * before


def test_outputs_load_and_carry_provenance(tmp_path):
    result = finetune(SAVED_AGENT, _dataset(), tmp_path, {"updates": 20})
    agent, config, env, payload = agent_from_checkpoint(result.checkpoint)
    assert payload["finetuned"][-1]["from_checkpoint"] == str(SAVED_AGENT)
    assert payload["agent_state"]["buffer"] is None
    policy = load_policy(result.export)
    assert tuple(policy.observation_names) == OBS_NAMES
    obs = _dataset(n=5).observations
    np.testing.assert_allclose(policy(obs), agent.actor(torch.from_numpy(obs)).detach().numpy(), atol=1e-6)
    assert result.report.is_file()


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (
            {
                "observations": np.zeros((0, 6), np.float32),
                "actions": np.zeros((0, 1), np.float32),
                "rewards": np.zeros(0, np.float32),
                "next_observations": np.zeros((0, 6), np.float32),
                "terminated": np.zeros(0, bool),
            },
            "no transitions",
        ),
        ({"observation_names": ("a", "b", "c", "d", "e", "f")}, "observation layout"),
        ({"env_id": "rl_hil/DCMotorTracking-v0"}, "built for"),
        ({"rewards": np.full(256, np.nan, np.float32)}, "non-finite"),
        ({"actions": np.full((256, 1), 3.0, np.float32)}, "outside"),
    ],
)
def test_bad_datasets_are_refused_and_nothing_is_written(tmp_path, overrides, message):
    out = tmp_path / "out"
    with pytest.raises(FinetuneError, match=message):
        finetune(SAVED_AGENT, _dataset(**overrides), out, {"updates": 5})
    assert not out.exists()


def test_sim_replay_needs_a_replay_memory(tmp_path):
    with pytest.raises(FinetuneError, match="no replay"):
        finetune(SAVED_AGENT, _dataset(), tmp_path / "out", {"updates": 5, "sim_replay_fraction": 0.5})
    assert not (tmp_path / "out").exists()


def test_sim_replay_is_mixed_into_each_batch(tmp_path):
    sim = Transitions.from_dataset(_dataset(n=100, seed=9), gamma=0.99)
    result = finetune(SAVED_AGENT, _dataset(), tmp_path, {"updates": 10, "sim_replay_fraction": 0.25}, sim_replay=sim)
    assert result.summary["sim_replay_transitions"] == 100


@pytest.mark.parametrize(
    "field", [{"alpha": -1.0}, {"updates": 0}, {"sim_replay_fraction": 1.0}, {"target_smooth_factor": 2.0}]
)
def test_options_are_validated(field):
    from rl_hil.config.checks import ConfigError

    with pytest.raises(ConfigError):
        FinetuneOptions(**field)

"""Checkpoint resume: a fresh agent loaded from a save makes exactly the next update an uninterrupted run makes."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from rl_hil.agents import make_agent

torch.set_num_threads(1)

OBS = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
BOX = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)
SPACES = {"dqn": gym.spaces.Discrete(4), "ddpg": BOX, "td3": BOX, "sac": BOX}
NETS = {
    "dqn": {"critic": [{"fc": 16}, {"leaky_relu": 0.1}]},
    "ddpg": {
        "actor": [{"fc": 16}, {"relu": None}],
        "critic": {"observation_path": [{"fc": 8}], "action_path": [{"fc": 8}], "common_path": [{"tanh": None}]},
    },
}
NETS["td3"] = NETS["sac"] = NETS["ddpg"]


def make(kind: str, seed: int = 0):
    options = {"MiniBatchSize": 8, "NumStepsToLookAhead": 2, "SampleTime": 0.05} | NETS[kind]
    if kind != "dqn":
        options["ActorOptimizerOptions"] = {"LearnRate": 1e-2, "GradientThreshold": 1.0}
    options["CriticOptimizerOptions"] = {"LearnRate": 1e-2, "Algorithm": "rmsprop" if kind == "td3" else "adam"}
    return make_agent(kind, options, OBS, SPACES[kind], seed=seed)


def step(agent, data: np.random.Generator, obs: np.ndarray, t: int) -> tuple[np.ndarray, object, dict]:
    action = agent.act(obs, explore=True)
    next_obs = data.uniform(-1, 1, 3).astype(np.float32)
    agent.observe(obs, action, float(data.normal()), next_obs, t % 7 == 6, t % 11 == 10)
    if t % 7 == 6 or t % 11 == 10:
        agent.reset_episode()
    return next_obs, action, agent.update()


def all_tensors(agent):
    out = {}
    for name, net in agent.networks.items():
        for key, value in net.state_dict().items():
            out[f"{name}.{key}"] = value
    for name, opt in agent.optimizers.items():
        for index, state in opt.optimizer.state_dict()["state"].items():
            for key, value in state.items():
                out[f"opt.{name}.{index}.{key}"] = value
    return out


@pytest.mark.parametrize("kind", ["dqn", "ddpg", "td3", "sac"])
def test_resume_gives_identical_next_update(kind):
    agent = make(kind)
    data = np.random.default_rng(7)
    obs = data.uniform(-1, 1, 3).astype(np.float32)
    for t in range(25):  # k ≈ 18 updates
        obs, _, _ = step(agent, data, obs, t)
    assert agent.num_updates > 10
    saved = agent.state_dict()
    data_state = data.bit_generator.state

    resumed = make(kind, seed=12345)  # different seed: everything must come from the save
    resumed.load_state_dict(saved)
    data_copy = np.random.default_rng()
    data_copy.bit_generator.state = data_state

    obs_a, act_a, info_a = step(agent, data, obs, 25)
    obs_b, act_b, info_b = step(resumed, data_copy, obs, 25)
    np.testing.assert_array_equal(np.asarray(act_a), np.asarray(act_b))
    assert info_a == pytest.approx(info_b, rel=0, abs=0, nan_ok=True)
    ta, tb = all_tensors(agent), all_tensors(resumed)
    assert ta.keys() == tb.keys()
    for key in ta:
        assert torch.equal(ta[key], tb[key]), key
    assert agent.rng.bit_generator.state == resumed.rng.bit_generator.state
    assert torch.equal(agent.torch_generator.get_state(), resumed.torch_generator.get_state())


def test_state_dict_is_a_snapshot_and_checks_kind():
    agent = make("ddpg")
    saved = agent.state_dict(include_buffer=False)
    assert saved["buffer"] is None
    with torch.no_grad():
        agent.actor.head.weight.add_(1.0)
    assert not torch.equal(saved["networks"]["actor"]["head.weight"], agent.actor.head.weight)
    with pytest.raises(ValueError, match="'ddpg' agent, not 'td3'"):
        make("td3").load_state_dict(saved)

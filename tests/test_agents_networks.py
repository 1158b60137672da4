"""Networks from layer lists: the tutorial's architectures build, critics add paths, actors scale."""

from __future__ import annotations

import pytest
import torch

from rl_hil.agents.networks import Actor, GaussianActor, QCritic, VectorQNetwork, build_mlp
from rl_hil.config.checks import ConfigError

torch.set_num_threads(1)

DQN_HIDDEN = [{"fc": 32}, {"leaky_relu": 0.01}, {"fc": 32}, {"leaky_relu": 0.01}, {"fc": 32}, {"leaky_relu": 0.01}]
QUBE_ACTOR = [{"fc": 200}, {"relu": None}] * 4
QUBE_OBS_PATH = [{"fc": 100}, {"leaky_relu": 0.5}, {"fc": 100}]
QUBE_ACT_PATH = [{"fc": 100}]
QUBE_COMMON = [{"leaky_relu": 0.5}, {"fc": 100}, {"leaky_relu": 0.5}]


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_build_mlp_layers_and_width():
    module, width = build_mlp(DQN_HIDDEN, 2)
    assert width == 32
    kinds = [type(m).__name__ for m in module]
    assert kinds == ["Linear", "LeakyReLU"] * 3
    assert module[1].negative_slope == 0.01
    assert module[0].in_features == 2


@pytest.mark.parametrize(
    "layers, match",
    [
        ([{"conv": 3}], "unknown layer type 'conv'"),
        ([{"fc": 0}], "positive integer"),
        ([{"fc": -3}], "positive integer"),
        ([{"fc": 2.5}], "positive integer"),
        ([{"fc": 3, "relu": None}], "one-key mapping"),
        ([{"relu": 0.3}], "takes no parameter"),
        ([{"leaky_relu": "x"}], "slope"),
        ("fc", "list of one-key mappings"),
    ],
)
def test_build_mlp_rejects_bad_config(layers, match):
    with pytest.raises(ConfigError, match=match):
        build_mlp(layers, 3)


def test_tutorial_dqn_critic_builds():
    net = VectorQNetwork(2, 1201, DQN_HIDDEN, gen())
    assert net(torch.zeros(5, 2)).shape == (5, 1201)
    # 2→32→32→32→1201
    assert sum(p.numel() for p in net.parameters()) == (2 * 32 + 32) + 2 * (32 * 32 + 32) + (32 * 1201 + 1201)


def test_tutorial_qube_actor_scales_into_bounds():
    actor = Actor(6, [-12.0], [12.0], QUBE_ACTOR, gen())
    out = actor(100.0 * torch.randn(256, 6, generator=gen(1)))
    assert out.shape == (256, 1)
    assert torch.all(out.abs() <= 12.0)
    assert out.abs().max() > 6.0  # saturating inputs reach well into the range
    # scale and bias are buffers, saved with the weights
    state = actor.state_dict()
    assert torch.equal(state["action_scale"], torch.tensor([12.0]))
    assert torch.equal(state["action_bias"], torch.tensor([0.0]))
    assert "action_scale" not in dict(actor.named_parameters())


def test_actor_asymmetric_bounds_map_tanh_range():
    actor = Actor(1, [0.0, -1.0], [12.0, 3.0], [{"fc": 4}], gen())
    with torch.no_grad():
        actor.head.weight.zero_()
        actor.head.bias.copy_(torch.tensor([50.0, -50.0]))  # tanh → +1, −1
    out = actor(torch.zeros(1, 1))
    torch.testing.assert_close(out, torch.tensor([[12.0, -1.0]]))


def test_actor_rejects_bad_bounds():
    with pytest.raises(ConfigError, match="low < high"):
        Actor(2, [1.0], [1.0], [], gen())


def test_qcritic_joins_paths_by_addition():
    critic = QCritic(6, 1, QUBE_OBS_PATH, QUBE_ACT_PATH, QUBE_COMMON, gen())
    obs = torch.randn(7, 6, generator=gen(2))
    act = torch.randn(7, 1, generator=gen(3))
    q = critic(obs, act)
    assert q.shape == (7,)
    expected = critic.head(critic.common_path(critic.observation_path(obs) + critic.action_path(act))).squeeze(-1)
    torch.testing.assert_close(q, expected)
    # the action path is a single fc: changing the action changes Q through it only additively
    # before the common path, so with an identity-like common path Q is additive in the two inputs
    lin = QCritic(2, 1, [{"fc": 3}], [{"fc": 3}], [], gen())
    a0, a1 = torch.zeros(1, 1), torch.ones(1, 1)
    s0, s1 = torch.zeros(1, 2), torch.ones(1, 2)
    torch.testing.assert_close(lin(s1, a1) - lin(s1, a0), lin(s0, a1) - lin(s0, a0))


def test_qcritic_path_widths_must_match():
    with pytest.raises(ConfigError, match="same width"):
        QCritic(8, 1, [{"fc": 100}], [{"fc": 300}], [], gen())


def test_glorot_init_zero_bias_and_seeded():
    a = Actor(6, [-1.0], [1.0], QUBE_ACTOR, gen(5))
    b = Actor(6, [-1.0], [1.0], QUBE_ACTOR, gen(5))
    c = Actor(6, [-1.0], [1.0], QUBE_ACTOR, gen(6))
    for pa, pb in zip(a.parameters(), b.parameters()):
        assert torch.equal(pa, pb)
    assert not torch.equal(a.body[0].weight, c.body[0].weight)
    assert torch.all(a.body[0].bias == 0)
    w = a.body[2].weight  # 200×200 glorot-uniform bound sqrt(6/400)
    assert w.abs().max() <= (6 / 400) ** 0.5


def test_gaussian_actor_log_prob_matches_change_of_variables():
    actor = GaussianActor(3, [-2.0], [2.0], [{"fc": 16}, {"tanh": None}], gen(7))
    obs = torch.randn(4096, 3, generator=gen(8))
    action, log_prob = actor.sample(obs, gen(9))
    assert action.shape == (4096, 1) and log_prob.shape == (4096,)
    assert torch.all(action.abs() < 2.0)
    # reference: Normal log-density of u minus log(1 − tanh²u), y = a/scale
    feats = actor.body(obs)
    mean = actor.mean_head(feats)
    std = actor.log_std_head(feats).clamp(-20, 2).exp()
    y = (action / 2.0).clamp(-1 + 1e-6, 1 - 1e-6)
    u = torch.atanh(y)
    ref = torch.distributions.Normal(mean, std).log_prob(u) - torch.log(1 - y.pow(2))
    torch.testing.assert_close(log_prob, ref.sum(-1), atol=2e-3, rtol=1e-3)
    det = actor.deterministic(obs)
    torch.testing.assert_close(det, torch.tanh(mean) * 2.0)

"""Shared agent machinery: polyak update, optimizer mapping, gradient clipping, L2 in the loss."""

from __future__ import annotations

import math

import pytest
import torch
from torch import nn

from rl_hil.agents.base import ApproximatorOptimizer, clip_gradients, gradient_step, make_optimizer, polyak_update
from rl_hil.agents.options import OptimizerOptions
from rl_hil.config.checks import ConfigError

torch.set_num_threads(1)


def net(seed: int = 0) -> nn.Module:
    torch.manual_seed(seed)  # test-only: build two distinct reference nets
    return nn.Sequential(nn.Linear(3, 4), nn.Tanh(), nn.Linear(4, 2))


def test_polyak_tau_one_copies_zero_keeps_and_mixes():
    online, target = net(0), net(1)
    before = [p.clone() for p in target.parameters()]
    polyak_update(online.parameters(), target.parameters(), 0.0)
    for p, b in zip(target.parameters(), before):
        assert torch.equal(p, b)
    polyak_update(online.parameters(), target.parameters(), 0.25)
    for p, b, o in zip(target.parameters(), before, online.parameters()):
        torch.testing.assert_close(p, 0.25 * o + 0.75 * b, rtol=0, atol=1e-7)
    polyak_update(online.parameters(), target.parameters(), 1.0)
    for p, o in zip(target.parameters(), online.parameters()):
        assert torch.equal(p, o)


def test_polyak_repeated_smoothing_converges_geometrically():
    online, target = net(0), net(1)
    gap0 = [(o - t).clone() for o, t in zip(online.parameters(), target.parameters())]
    for _ in range(10):
        polyak_update(online.parameters(), target.parameters(), 0.1)
    for o, t, g in zip(online.parameters(), target.parameters(), gap0):
        torch.testing.assert_close(o - t, g * 0.9**10, rtol=1e-4, atol=1e-6)


def test_polyak_rejects_mismatch_and_bad_tau():
    with pytest.raises(ValueError, match="target parameters"):
        polyak_update(net().parameters(), list(net().parameters())[:1], 0.5)
    with pytest.raises(ValueError, match="tau"):
        polyak_update(net().parameters(), net().parameters(), 1.5)


@pytest.mark.parametrize(
    "algorithm, cls, check",
    [
        ("adam", torch.optim.Adam, lambda g: g["betas"] == (0.8, 0.95) and g["eps"] == 1e-7),
        ("sgdm", torch.optim.SGD, lambda g: g["momentum"] == 0.7),
        ("rmsprop", torch.optim.RMSprop, lambda g: g["alpha"] == 0.95 and g["eps"] == 1e-7),
    ],
)
def test_make_optimizer_maps_toolbox_fields(algorithm, cls, check):
    opts = OptimizerOptions(
        learn_rate=3e-3,
        algorithm=algorithm,
        momentum=0.7,
        epsilon=1e-7,
        gradient_decay_factor=0.8,
        squared_gradient_decay_factor=0.95,
    )
    opt = make_optimizer(net().parameters(), opts)
    assert isinstance(opt, cls)
    group = opt.param_groups[0]
    assert group["lr"] == 3e-3 and group["weight_decay"] == 0
    assert check(group)


def huge_loss(model: nn.Module) -> torch.Tensor:
    return 1e6 * model(torch.ones(5, 3)).pow(2).sum()


def test_gradient_threshold_l2norm_clips_each_parameter():
    model = net()
    huge_loss(model).backward()
    assert max(p.grad.norm() for p in model.parameters()) > 1e3
    clip_gradients(list(model.parameters()), 1.0, "l2norm")
    norms = [float(p.grad.norm()) for p in model.parameters()]
    assert norms == pytest.approx([1.0] * 4, rel=1e-5)


def test_gradient_threshold_global_norm_clips_all_together():
    model = net()
    huge_loss(model).backward()
    raw = [p.grad.clone() for p in model.parameters()]
    clip_gradients(list(model.parameters()), 2.0, "global-l2norm")
    grads = [p.grad for p in model.parameters()]
    total = math.sqrt(sum(float(g.pow(2).sum()) for g in grads))
    assert total == pytest.approx(2.0, rel=1e-5)
    # direction kept: every tensor scaled by the same factor
    ratios = [float(g.norm() / r.norm()) for g, r in zip(grads, raw)]
    assert ratios == pytest.approx([ratios[0]] * 4, rel=1e-5)


def test_small_gradients_and_infinite_threshold_untouched():
    model = net()
    (1e-6 * model(torch.ones(1, 3)).sum()).backward()
    raw = [p.grad.clone() for p in model.parameters()]
    clip_gradients(list(model.parameters()), 1.0, "l2norm")
    clip_gradients(list(model.parameters()), math.inf, "global-l2norm")
    for p, r in zip(model.parameters(), raw):
        assert torch.equal(p.grad, r)
    with pytest.raises(ConfigError, match="method"):
        clip_gradients(list(model.parameters()), 1.0, "max")


def test_optimizer_step_applies_clipped_gradient():
    model = net()
    before = [p.detach().clone() for p in model.parameters()]
    opt = ApproximatorOptimizer(
        model,
        OptimizerOptions(
            learn_rate=0.1, algorithm="sgdm", momentum=0.0, gradient_threshold=1.0, l2_regularization_factor=0.0
        ),
    )
    gradient_step(huge_loss(model), opt)
    steps = [float((b - p.detach()).norm()) for p, b in zip(model.parameters(), before)]
    assert steps == pytest.approx([0.1] * 4, rel=1e-4)  # lr · clipped norm 1


def test_l2_regularization_adds_lambda_w_to_weight_gradients_only():
    model = net()
    lam = 0.5
    opt = ApproximatorOptimizer(
        model, OptimizerOptions(learn_rate=1.0, algorithm="sgdm", momentum=0.0, l2_regularization_factor=lam)
    )
    x = torch.ones(2, 3)
    loss = model(x).sum()
    plain = torch.autograd.grad(loss, list(model.parameters()))
    seen = {}
    opt.optimizer.step = lambda: seen.update({n: p.grad.clone() for n, p in model.named_parameters()})
    gradient_step(model(x).sum(), opt)
    for (name, p), g in zip(model.named_parameters(), plain):
        expected = g + lam * p.detach() if name.endswith("weight") else g
        torch.testing.assert_close(seen[name], expected)
    # i.e. the gradient of loss + λ/2·Σ‖W‖² over the weight matrices
    penalised = model(x).sum() + lam / 2 * sum(
        p.pow(2).sum() for n, p in model.named_parameters() if n.endswith("weight")
    )
    for (name, _), g in zip(model.named_parameters(), torch.autograd.grad(penalised, list(model.parameters()))):
        torch.testing.assert_close(seen[name], g)


def test_gradient_step_only_touches_its_parameters():
    a, b = net(0), net(1)
    opt_a = ApproximatorOptimizer(a, OptimizerOptions(learn_rate=0.1))
    b_before = [p.clone() for p in b.parameters()]
    gradient_step(b(a(torch.ones(1, 3))[:, :1].repeat(1, 3)).sum(), opt_a)
    assert all(p.grad is None for p in b.parameters())
    for p, q in zip(b.parameters(), b_before):
        assert torch.equal(p, q)


def _resident_mb() -> float:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * 4096 / 1e6


@pytest.mark.skipif(not __import__("os").path.exists("/proc/self/statm"), reason="needs /proc (Linux)")
def test_clipped_l2_adam_steps_do_not_grow_memory() -> None:
    # Regression: scaling the gradients with torch._foreach_mul_ over list(scales.unbind()) leaked
    # up to 0.7 MB per step once clipping, L2 and fused Adam ran together (a swing-up run reached
    # 10 GB in 60 episodes). Here 1000 steps grew ~33 MB that way; ~14 MB is normal.
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(6, 200), nn.ReLU(), nn.Linear(200, 200), nn.ReLU(), nn.Linear(200, 1))
    opt = ApproximatorOptimizer(
        net, OptimizerOptions(learn_rate=1e-4, gradient_threshold=1.0, l2_regularization_factor=1e-4)
    )
    x = torch.randn(128, 6)
    before = _resident_mb()
    for _ in range(1000):
        gradient_step((net(x) ** 2).mean() * 100.0, opt)  # gradients far above the threshold: clipping on
    assert _resident_mb() - before < 25.0

"""experiments/peer_rl.py: settings come from the DDPG config, targets are computed, every agent runs.

The runs use a copy of ``config/train/ddpg_qube.yaml`` shrunk to tiny networks and 50-step
episodes, a 200-step budget: they check the plumbing, not learning.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml
from conftest import load_bench

from rl_hil.training.config import load_train_config, load_yaml

REPO = Path(__file__).resolve().parent.parent
QUBE_CONFIG = REPO / "config/train/ddpg_qube.yaml"


@pytest.fixture(scope="module")
def peer():
    yield from load_bench("../experiments/peer_rl.py")  # a research script: experiments/, next to bench/


def tiny_config(tmp_path: Path) -> Path:
    raw = load_yaml(QUBE_CONFIG)
    options = raw["agent_options"]
    options["actor"] = [{"fc": 8}, {"relu": None}]
    options["critic"] = {"observation_path": [{"fc": 8}], "action_path": [{"fc": 8}], "common_path": [{"relu": None}]}
    options["MiniBatchSize"] = 16
    options["ExperienceBufferLength"] = 1000
    raw["env_config"] = {**(raw.get("env_config") or {}), "episode_steps": 50}
    raw["training_options"]["MaxStepsPerEpisode"] = 50
    path = tmp_path / "tiny_ddpg_qube.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_sb3_settings_are_read_from_the_ddpg_config(peer):
    config = load_train_config(QUBE_CONFIG)
    ddpg = config.agent_options
    settings = peer.derive_settings(QUBE_CONFIG)
    shared = settings.sb3_shared()
    assert shared["batch_size"] == ddpg.mini_batch_size == settings.learning_starts
    assert shared["gamma"] == ddpg.discount_factor and shared["tau"] == ddpg.target_smooth_factor
    assert shared["buffer_size"] == ddpg.experience_buffer_length
    assert shared["learning_rate"] == ddpg.critic_optimizer_options.learn_rate
    assert shared["net_arch"]["pi"] == [e["fc"] for e in ddpg.actor.layers if "fc" in e]
    critic = ddpg.critic
    depth = max(sum("fc" in e for e in critic.observation_path), sum("fc" in e for e in critic.action_path))
    depth += sum("fc" in e for e in critic.common_path)
    paths = (critic.observation_path, critic.action_path, critic.common_path)
    widths = [e["fc"] for path in paths for e in path if "fc" in e]
    assert shared["net_arch"]["qf"] == [max(widths)] * depth
    ou = settings.sb3_specific("ddpg")
    assert (ou["sigma"], ou["theta"], ou["dt"]) == (
        ddpg.noise_options.standard_deviation,
        ddpg.noise_options.mean_attraction_constant,
        ddpg.sample_time,
    )


def test_our_td3_is_the_ddpg_config_with_td3_noise(peer):
    settings = peer.derive_settings(QUBE_CONFIG)
    ddpg, td3 = settings.ddpg, settings.td3
    for name in ("actor", "critic", "actor_optimizer_options", "critic_optimizer_options", "discount_factor",
                 "target_smooth_factor", "mini_batch_size", "experience_buffer_length", "sample_time"):  # fmt: skip
        assert getattr(td3, name) == getattr(ddpg, name), name
    defaults = type(td3)()
    assert td3.exploration_model == defaults.exploration_model
    assert td3.target_policy_smooth_model == defaults.target_policy_smooth_model
    assert settings.sb3_specific("td3")["sigma"] == td3.exploration_model.standard_deviation


def row(agent, variant="as shipped", steps=None, rate=None, throughput=100.0):
    return {"agent": agent, "variant": variant, "seed": 0, "steps_to_success": steps, "wall_to_success_s": None,
            "final_success_rate": rate, "throughput_steps_s": throughput}  # fmt: skip


def test_targets_are_computed_against_the_best_sb3_agent(peer):
    rows = [
        row("ours-ddpg", steps=50_000, rate=1.0, throughput=900.0),
        row("ours-td3", steps=None, rate=0.2, throughput=2000.0),
        row("sb3-td3", steps=60_000, rate=1.0, throughput=200.0),
        row("sb3-td3", "+flush-denormal", steps=80_000, rate=1.0, throughput=300.0),
        row("sb3-sac", steps=None, rate=0.5, throughput=1000.0),
    ]
    report = peer.check_targets(peer.summarize(rows), evaluated=True)
    assert (report["best_ours"], report["best_sb3"]) == ("ours-ddpg", "sb3-td3")
    efficiency, throughput = report["targets"]
    assert efficiency["passed"] is True
    # SB3 is credited with its faster variant: 900 / 300 = 3.0
    assert throughput["passed"] is True and math.isclose(throughput["ratio"], 3.0)

    slower = [dict(r, throughput_steps_s=r["throughput_steps_s"] * (2 if "sb3" in r["agent"] else 1)) for r in rows]
    assert peer.check_targets(peer.summarize(slower), evaluated=True)["targets"][1]["passed"] is False
    unreached = [dict(r, steps_to_success=None) for r in rows]
    assert peer.check_targets(peer.summarize(unreached), evaluated=True)["targets"][0]["passed"] is False
    not_evaluated = [dict(r, steps_to_success=None, final_success_rate=None) for r in rows]
    only_throughput = peer.check_targets(peer.summarize(not_evaluated), evaluated=False)
    assert only_throughput["targets"][0]["passed"] is None
    assert only_throughput["best_sb3"] == "sb3-sac"  # with nothing learned, the fastest


def test_every_agent_trains_evaluates_and_is_timed(peer, tmp_path):
    pytest.importorskip("stable_baselines3")
    config = tiny_config(tmp_path)
    budget, batch = 200, 16
    for agent in peer.AGENTS:
        result = peer.run_agent(peer.RunSpec(agent, 0, "as shipped", budget, 100, str(config)))
        assert result["steps"] == budget, agent
        assert [e["step"] for e in result["evals"]] == [100, 200], agent
        assert result["final_starts"] == 10 and 0 <= result["final_success_rate"] <= 1, agent
        # counted from the first update: ours after step 16, SB3 (learning_starts = 16) after step 17
        assert result["updating_steps"] == budget - (batch - 1 if agent.startswith("ours") else batch), agent
        assert result["throughput_steps_s"] > 0 and result["eval_wall_s"] > 0, agent
        assert result["torch_threads"] == 1


@pytest.mark.slow
def test_command_runs_each_agent_in_its_own_process(peer, tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "peer.json"
    argv = ["--config", str(tiny_config(tmp_path)), "--throughput-only", "--budget", "100",
            "--agents", "ours-ddpg", "sb3-ddpg", "--json", str(out)]  # fmt: skip
    assert peer.main(argv) in (0, 1)
    payload = json.loads(out.read_text())
    flushed = {(r["agent"], r["variant"]): r["denormals_flushed"] for r in payload["rows"]}
    # ours flush denormals themselves; SB3 as shipped does not, even when run after ours
    assert flushed == {
        ("ours-ddpg", "as shipped"): True,
        ("sb3-ddpg", "as shipped"): False,
        ("sb3-ddpg", "+flush-denormal"): True,
    }
    assert [t["name"] for t in payload["targets"]] == ["sample_efficiency", "throughput"]


def test_compute_floor_is_a_lower_bound_of_a_real_learning_step(peer, tmp_path):
    """gemm_floor replays only the step's matrix products: never more than the whole step costs."""
    import time

    import gymnasium as gym
    import torch

    from rl_hil.agents import make_agent

    config = tiny_config(tmp_path)
    floor = peer.gemm_floor("ddpg", str(config), steps=20, repeats=5)
    torch.set_flush_denormal(False)  # gemm_floor sets the process-wide flag; hypothesis needs it cleared
    assert floor["products_per_step"] >= 6  # at least forward and backward of actor and critic
    assert (
        0
        < floor["gemm_s_per_step"]
        < floor["floor_s_per_step"]
        == pytest.approx(floor["gemm_s_per_step"] + floor["env_step_s"])
    )
    settings = peer.derive_settings(config)
    env = gym.make(settings.train.env_id, config=settings.train.env_config).unwrapped
    agent = make_agent("ddpg", settings.ddpg, env.observation_space, env.action_space, 0)
    obs, _ = env.reset(seed=0)
    started = None
    for step in range(settings.learning_starts + 120):
        if step == settings.learning_starts + 20:
            started = time.perf_counter()
        action = agent.act(obs, explore=True)
        obs, reward, terminated, truncated, _ = env.step(action)
        agent.observe(obs, action, reward, obs, terminated, truncated)
        agent.update()
    per_step = (time.perf_counter() - started) / 100
    assert floor["floor_s_per_step"] < per_step

"""``experiments/peer_rl.py``'s runs: the evaluation and timing of one agent's training, our agents
and SB3's trained under it, one run as a worker process does it, and the compute floor of a learning step."""

from __future__ import annotations

import dataclasses
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

import gymnasium as gym
import numpy as np

import rl_hil.envs  # noqa: F401  (registers rl_hil/QubeSwingUp-v0)
from experiments._peer_settings import PeerSettings, derive_settings
from rl_hil.config.checks import ConfigError
from rl_hil.evaluation.compare import UPRIGHT_WITHIN_S, is_success, scenarios
from rl_hil.evaluation.response import pendulum_metrics, simulate

EVAL_SCENARIO = "randomized starts"
"""Validation scenario whose env config and seeds are the evaluation starts."""
PERIODIC_STARTS = 3
"""Starts (the scenario's first seeds) evaluated every ``--eval-every`` steps; the final one uses all."""
SB3_VARIANTS = {"kept": "as shipped", "flushed": "+flush-denormal"}
"""SB3's rows: as it ships, and with torch's flush-denormal flag set as our trainer sets it."""


# --------------------------------------------------------------------------------------------
# Evaluation and timing


class Evaluator:
    """Greedy runs from validation's randomized starts, scored by validation's success rule."""

    def __init__(self, env_id: str, env_config: dict[str, Any]) -> None:
        found = [s for s in scenarios(env_id, env_config) if s.name == EVAL_SCENARIO]
        if not found:
            raise ConfigError(f"rl_hil.evaluation.compare has no {EVAL_SCENARIO!r} scenario for {env_id}")
        self.env = gym.make(env_id, config=found[0].env_config).unwrapped
        self.final_seeds = tuple(found[0].seeds)
        self.periodic_seeds = self.final_seeds[:PERIODIC_STARTS]

    def successes(self, policy: Callable[[np.ndarray], Any], seeds: Sequence[int]) -> int:
        count = 0
        for seed in seeds:
            metrics = pendulum_metrics(simulate(self.env, policy, seed=seed))
            count += is_success(metrics, UPRIGHT_WITHIN_S)
        return count


@dataclass
class Tracker:
    """Training clock with evaluation cut out: time to success, updating-phase throughput."""

    evaluator: Evaluator | None
    eval_every: int
    t_start: float = 0.0
    t_end: float = 0.0
    eval_s: float = 0.0
    steps: int = 0
    update_start: tuple[float, float, int] | None = None
    """(time, eval seconds so far, env steps before the first update)."""
    last_eval_step: int = -1
    evals: list[dict[str, Any]] = field(default_factory=list)
    success_step: int | None = None
    success_wall_s: float | None = None

    def start(self) -> None:
        self.t_start = time.perf_counter()

    def mark_updating(self, steps_before: int) -> None:
        """Called after the env step that precedes the first update, before that update."""
        if self.update_start is None:
            self.update_start = (time.perf_counter(), self.eval_s, steps_before)

    def after_step(self, step: int, policy: Callable[[np.ndarray], Any]) -> None:
        """Called after step ``step``'s update; evaluates every ``eval_every`` steps."""
        if self.evaluator is None or self.eval_every <= 0 or step % self.eval_every or step == self.last_eval_step:
            return
        self.last_eval_step = step
        began = time.perf_counter()
        train_wall = began - self.t_start - self.eval_s
        seeds = self.evaluator.periodic_seeds
        successes = self.evaluator.successes(policy, seeds)
        self.eval_s += time.perf_counter() - began
        self.evals.append({"step": step, "successes": successes, "starts": len(seeds), "train_wall_s": train_wall})
        if successes == len(seeds) and self.success_step is None:
            self.success_step, self.success_wall_s = step, train_wall

    def finish(self, steps: int) -> None:
        self.t_end = time.perf_counter()
        self.steps = steps

    def result(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "steps": self.steps,
            "train_wall_s": self.t_end - self.t_start - self.eval_s,
            "eval_wall_s": self.eval_s,
            "steps_to_success": self.success_step,
            "wall_to_success_s": self.success_wall_s,
            "evals": self.evals,
            "updating_steps": None,
            "updating_wall_s": None,
            "throughput_steps_s": None,
        }
        if self.update_start is not None:
            t0, eval0, steps0 = self.update_start
            wall = (self.t_end - t0) - (self.eval_s - eval0)
            out["updating_steps"] = self.steps - steps0
            out["updating_wall_s"] = wall
            out["throughput_steps_s"] = (self.steps - steps0) / wall if wall > 0 else None
        return out


# --------------------------------------------------------------------------------------------
# The two sides


def train_ours(kind: str, settings: PeerSettings, seed: int, budget: int, tracker: Tracker) -> Callable:
    """Trainer.run's loop, bounded by ``budget`` env steps; returns the greedy policy."""
    from rl_hil.agents import make_agent

    cfg = settings.train
    options = settings.ddpg if kind == "ddpg" else settings.td3
    env = gym.make(cfg.env_id, config=cfg.env_config).unwrapped
    if abs(float(options.sample_time) - float(env.config.sample_time_s)) > 1e-12:
        raise ConfigError(f"SampleTime {options.sample_time} differs from the env's {env.config.sample_time_s} s")
    agent = make_agent(kind, options, env.observation_space, env.action_space, seed)

    def policy(obs: np.ndarray) -> np.ndarray:
        return agent.act(obs, explore=False)

    max_steps = settings.max_steps_per_episode
    total = episode = 0
    tracker.start()
    while total < budget:
        obs, _ = env.reset(seed=seed + episode)
        agent.reset_episode()
        for t in range(1, max_steps + 1):
            action = agent.act(obs, explore=True)
            next_obs, reward, terminated, truncated, _ = env.step(action)
            truncated = truncated or t == max_steps
            agent.observe(obs, action, reward, next_obs, terminated, truncated)
            total += 1
            if tracker.update_start is None and agent.ready():
                tracker.mark_updating(total - 1)
            agent.update()
            tracker.after_step(total, policy)
            obs = next_obs
            if terminated or truncated or total >= budget:
                break
        episode += 1
    tracker.finish(total)
    return policy


class EpisodeSeeds(gym.Wrapper):
    """Resets episode k with seed ``base + k`` whatever the caller passes, as Trainer.run seeds ours."""

    def __init__(self, env: gym.Env, base: int) -> None:
        super().__init__(env)
        self.base = int(base)
        self.episodes = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        del seed  # SB3's VecEnv seeds only its first reset; ours seeds every episode
        seed = self.base + self.episodes
        self.episodes += 1
        return self.env.reset(seed=seed, options=options)


def _activation_fn(name: str, value: Any) -> Any:
    from torch import nn

    if name == "leaky_relu":
        return partial(nn.LeakyReLU, negative_slope=float(value))
    return {"relu": nn.ReLU, "tanh": nn.Tanh}[name]


def build_sb3(algorithm: str, settings: PeerSettings, seed: int) -> Any:
    import stable_baselines3 as sb3
    from stable_baselines3.common.noise import NormalActionNoise, OrnsteinUhlenbeckActionNoise

    cfg = settings.train
    env = gym.make(cfg.env_id, config=cfg.env_config).unwrapped
    env = EpisodeSeeds(gym.wrappers.TimeLimit(env, max_episode_steps=settings.max_steps_per_episode), seed)
    dim = int(env.action_space.shape[0])
    kwargs = settings.sb3_shared()
    policy_kwargs = {"net_arch": kwargs.pop("net_arch"), "activation_fn": _activation_fn(*kwargs.pop("activation"))}
    extra = settings.sb3_specific(algorithm)
    noise = extra.pop("action_noise", None)
    if noise == "OrnsteinUhlenbeckActionNoise":
        kwargs["action_noise"] = OrnsteinUhlenbeckActionNoise(
            mean=np.full(dim, extra.pop("mean")),
            sigma=np.full(dim, extra.pop("sigma")),
            theta=extra.pop("theta"),
            dt=extra.pop("dt"),
            initial_noise=np.full(dim, extra.pop("initial_noise")),
        )
    elif noise == "NormalActionNoise":
        kwargs["action_noise"] = NormalActionNoise(
            mean=np.full(dim, extra.pop("mean")), sigma=np.full(dim, extra.pop("sigma"))
        )
    kwargs.update(extra)
    cls = {"ddpg": sb3.DDPG, "td3": sb3.TD3, "sac": sb3.SAC}[algorithm]
    return cls("MlpPolicy", env, policy_kwargs=policy_kwargs, seed=seed, device="cpu", verbose=0, **kwargs)


def train_sb3(algorithm: str, settings: PeerSettings, seed: int, budget: int, tracker: Tracker) -> Callable:
    from stable_baselines3.common.callbacks import BaseCallback

    model = build_sb3(algorithm, settings, seed)
    starts = int(model.learning_starts)

    def policy(obs: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]

    class Clock(BaseCallback):
        # With train_freq=1 a rollout is one env step: on_step comes after the env step and before
        # its update, the next on_rollout_start after that update.
        def _on_training_start(self) -> None:
            tracker.start()

        def _on_step(self) -> bool:
            if self.model.num_timesteps == starts + 1:
                tracker.mark_updating(starts)
            return True

        def _on_rollout_start(self) -> None:
            if self.model.num_timesteps > 0:
                tracker.after_step(self.model.num_timesteps, policy)

        def _on_training_end(self) -> None:
            tracker.after_step(self.model.num_timesteps, policy)
            tracker.finish(self.model.num_timesteps)

    model.learn(total_timesteps=budget, callback=Clock(), log_interval=None)
    return policy


# --------------------------------------------------------------------------------------------
# One run (a worker process), and the sequence of runs


@dataclass(frozen=True)
class RunSpec:
    agent: str
    seed: int
    variant: str
    """"as shipped" (ours flush denormals themselves) or SB3 "as shipped" / "+flush-denormal"."""
    budget: int
    eval_every: int
    """0: no evaluation (throughput only)."""
    config: str


def denormals_flushed() -> bool:
    """Probe the process-wide flag: is a subnormal product flushed to zero?"""
    import torch

    return bool((torch.tensor([1e-38], dtype=torch.float32) * 0.5).item() == 0.0)


def run_agent(spec: RunSpec) -> dict[str, Any]:
    """Train one agent for ``spec.budget`` steps and measure it (in this process)."""
    import torch

    torch.set_num_threads(1)
    side, algorithm = spec.agent.split("-", 1)
    if side == "ours" or spec.variant == SB3_VARIANTS["flushed"]:
        torch.set_flush_denormal(True)  # ours: what Trainer.run does while it trains
    settings = derive_settings(Path(spec.config))
    evaluator = Evaluator(settings.train.env_id, settings.train.env_config) if spec.eval_every > 0 else None
    tracker = Tracker(evaluator, spec.eval_every)
    load_before = os.getloadavg()[0]
    train = train_ours if side == "ours" else train_sb3
    policy = train(algorithm, settings, spec.seed, spec.budget, tracker)
    result = {**dataclasses.asdict(spec), **tracker.result()}
    result["denormals_flushed"] = denormals_flushed()
    result["torch_threads"] = torch.get_num_threads()
    result["loadavg_1min"] = [load_before, os.getloadavg()[0]]
    result["final_successes"] = result["final_starts"] = result["final_success_rate"] = None
    if evaluator is not None:
        successes = evaluator.successes(policy, evaluator.final_seeds)
        result |= {
            "final_successes": successes,
            "final_starts": len(evaluator.final_seeds),
            "final_success_rate": successes / len(evaluator.final_seeds),
        }
    return result


GEMM_OPS = ("aten::addmm", "aten::mm", "aten::bmm", "aten::addmv", "aten::mv")
"""The matrix-product kernels; every other op of an update is overhead some implementation could remove."""


def gemm_floor(kind: str, config: str, steps: int = 100, repeats: int = 50) -> dict[str, Any]:
    """The least time any implementation needs per learning step of our ``kind`` at these settings.

    One learning step (act with exploration, env step, store, one update) is profiled with its
    tensor shapes; every matrix product it ran (GEMM_OPS, with their shapes) is then replayed alone
    on preallocated contiguous float32 tensors, warm, on one thread, ``repeats`` times, and the
    fastest replay counts. Its time plus the bare env step is a floor: whatever else an
    implementation does (autograd, optimizer, Python) only adds to it, and SB3 at the same networks
    and batch runs the same products. ``ceiling_steps_s`` = 1 / floor is then an upper bound on the
    learning throughput of any float32, one-thread implementation, ours and SB3's alike.
    """
    import collections

    import torch
    from torch.profiler import ProfilerActivity, profile

    from rl_hil.agents import make_agent

    torch.set_num_threads(1)
    torch.set_flush_denormal(True)
    settings = derive_settings(Path(config))
    cfg = settings.train
    options = settings.ddpg if kind == "ddpg" else settings.td3
    env = gym.make(cfg.env_id, config=cfg.env_config).unwrapped
    agent = make_agent(kind, options, env.observation_space, env.action_space, 0)
    obs, _ = env.reset(seed=0)

    def learning_step(obs: np.ndarray) -> np.ndarray:
        action = agent.act(obs, explore=True)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        agent.observe(obs, action, reward, next_obs, terminated, truncated)
        agent.update()
        return env.reset()[0] if terminated or truncated else next_obs

    for _ in range(settings.learning_starts + 50):  # fill past learning_starts, then warm up
        obs = learning_step(obs)
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        for _ in range(steps):
            obs = learning_step(obs)
    products: collections.Counter = collections.Counter()
    for event in prof.events():
        if event.name in GEMM_OPS:
            products[(event.name, tuple(tuple(s) for s in event.input_shapes if s))] += 1
    replay_s = 0.0
    for (name, shapes), count in products.items():
        tensors = [torch.randn(*shape) for shape in shapes]
        op = {"aten::addmm": torch.addmm, "aten::mm": torch.mm, "aten::bmm": torch.bmm,
              "aten::addmv": torch.addmv, "aten::mv": torch.mv}[name]  # fmt: skip
        op(*tensors)
        best = math.inf
        for _ in range(repeats):
            t0 = time.perf_counter()
            op(*tensors)
            best = min(best, time.perf_counter() - t0)
        replay_s += best * count / steps
    env.reset(seed=0)
    t0 = time.perf_counter()
    for _ in range(1000):
        env.step(env.action_space.sample())
    env_step_s = (time.perf_counter() - t0) / 1000
    floor_s = replay_s + env_step_s
    return {
        "agent": f"ours-{kind}",
        "gemm_s_per_step": replay_s,
        "env_step_s": env_step_s,
        "floor_s_per_step": floor_s,
        "ceiling_steps_s": 1.0 / floor_s,
        "products_per_step": sum(products.values()) / steps,
    }

"""Peer comparison on the QUBE swing-up env: our DDPG and TD3 against stable-baselines3's DDPG, TD3, SAC.

    python bench/peer_rl.py [--budget N] [--seeds S ...] [--agents A ...] [--eval-every N]
                            [--sb3-denormals kept|flushed|both] [--throughput-only] [--config YAML] [--json PATH]

Every agent trains for ``--budget`` env steps (default 300,000) with one update per env step, from
the same seeds, one run at a time, each in a fresh subprocess (so one run's process-wide torch state
— threads, the flush-denormal flag — never leaks into the next), with ``torch.set_num_threads(1)``.

| agent       | what runs                                                                       |
| ----------- | ------------------------------------------------------------------------------- |
| ours-ddpg   | ``make_agent("ddpg", …)`` with ``config/train/ddpg_qube.yaml`` as it is          |
| ours-td3    | ``make_agent("td3", …)``: the same ``agent_options`` minus ``NoiseOptions``, so  |
|             | ExplorationModel, TargetPolicySmoothModel, PolicyUpdateFrequency and             |
|             | TargetUpdateFrequency keep TD3's defaults; both critics are the DDPG critic      |
| sb3-ddpg    | ``stable_baselines3.DDPG`` with OrnsteinUhlenbeckActionNoise(theta =             |
|             | MeanAttractionConstant, sigma = StandardDeviation, dt = SampleTime): its law is  |
|             | ours, x += θ(μ − x)·dt + σ·√dt·N(0, 1), without our σ decay                       |
| sb3-td3     | ``stable_baselines3.TD3`` with NormalActionNoise(σ of our TD3 ExplorationModel), |
|             | policy_delay = PolicyUpdateFrequency, target_policy_noise and target_noise_clip  |
|             | = TargetPolicySmoothModel's σ and limit                                          |
| sb3-sac     | ``stable_baselines3.SAC`` with its defaults apart from the shared settings       |

Every number is read from the config at run time (it is still being tuned). Shared settings, ours →
SB3: MiniBatchSize → batch_size, DiscountFactor → gamma, TargetSmoothFactor → tau,
ExperienceBufferLength → buffer_size, NumStepsToLookAhead → n_steps, train_freq = gradient_steps = 1,
learning_starts = max(MiniBatchSize, warmup_steps) (ours update once the buffer holds one batch),
the env's own seeds (episode k resets with seed + k in both, through :class:`EpisodeSeeds` for SB3),
model seed = our agent seed. SB3 has one ``learning_rate`` for actor and critic: it gets the
*critic's* LearnRate.

Networks. ``pi`` = the fc sizes of our actor (SB3 adds the output layer and tanh as we do). Our
critic is Q = common(obs_path(s) + action_path(a)) → fc(1); SB3's is one MLP on concat(s, a). We
map it to ``qf = [width] × depth`` with depth = fc layers on the longest input route (max(fc in
obs_path, fc in action_path) + fc in common_path) and width = the widest fc of the critic: for the
tutorial's critic (obs fc100-fc100, action fc100, common fc100) that is qf = [100, 100, 100]. SB3 uses
one activation for actor and critics: the actor's.

Measures per (agent, seed): env steps and training wall time until the greedy policy succeeds from
every one of the periodic evaluation starts (evaluated every ``--eval-every`` env steps), the final
success rate over all starts of validation's "randomized starts" scenario, and learning throughput =
env steps/s from the first update to the end (evaluation excluded). Evaluation runs
``rl_hil.evaluation.response.simulate`` with greedy actions on the "randomized starts" env config and seeds of
``rl_hil.evaluation.compare`` (the first three during training), scored by validation's success rule
(held upright to the end, |θ| < 150°, upright within 5 s). Evaluation time is excluded from every
wall time and throughput.

Denormals: our trainer sets ``torch.set_flush_denormal(True)`` while it trains (subnormals made training 7×
slower here). SB3 runs as it ships ("kept") and with the flag set ("flushed"), as two rows. SB3 is
credited with the better of its two rows in each target.

Targets (computed from the rows): (1) sample efficiency — the best of our agents reaches success in
no more env steps (median over seeds, "not reached" = ∞) than the best SB3 agent; (2) throughput —
that same agent of ours runs at ≥ 3× the learning throughput of that best SB3 agent. "Best" ranks
by median steps to success, then mean final success rate, then throughput, so with
``--throughput-only`` (no evaluation, default budget 3000 steps) it is the fastest, and target (1)
is not evaluated. Short runs never reach the late-training phase where denormals appear.

Compute floor (``gemm_floor``, printed after the targets): the matrix products of one learning step
of ours, replayed alone, plus the bare env step. No float32 one-thread implementation doing these
updates (SB3 runs the same products) can learn faster than its inverse, so it tells how far from
the limit each side is, and whether a throughput ratio is reachable at all.

Settings that cannot be equal are listed at run time (``notes`` in the printout and the JSON).
The JSON is written before the exit code: 1 if an evaluated target fails, 0 otherwise (also when
the agents chosen leave nothing to compare).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

try:  # run as `python bench/peer_rl.py` from the repo root without an install
    import rl_hil  # noqa: F401
except ImportError:  # pragma: no cover - depends on how it is launched
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import gymnasium as gym
import numpy as np

import rl_hil.envs  # noqa: F401  (registers rl_hil/QubeSwingUp-v0)
from rl_hil.agents.option_fields import load_options, to_mapping
from rl_hil.agents.options import DDPGAgentOptions, TD3AgentOptions
from rl_hil.config.checks import ConfigError
from rl_hil.evaluation.compare import UPRIGHT_WITHIN_S, is_success, scenarios
from rl_hil.evaluation.response import pendulum_metrics, simulate
from rl_hil.training.config import TrainConfig, load_train_config, load_yaml

REPO = Path(__file__).resolve().parent.parent
DEFAULT_CONFIG = REPO / "config/train/ddpg_qube.yaml"
DEFAULT_JSON = Path("out/bench_peer_rl.json")
AGENTS = ("ours-ddpg", "ours-td3", "sb3-ddpg", "sb3-td3", "sb3-sac")
DEFAULT_BUDGET = 300_000
THROUGHPUT_ONLY_BUDGET = 3_000
DEFAULT_EVAL_EVERY = 10_000
EVAL_SCENARIO = "randomized starts"
"""Validation scenario whose env config and seeds are the evaluation starts."""
PERIODIC_STARTS = 3
"""Starts (the scenario's first seeds) evaluated every ``--eval-every`` steps; the final one uses all."""
THROUGHPUT_RATIO_TARGET = 3.0
SB3_VARIANTS = {"kept": "as shipped", "flushed": "+flush-denormal"}


# --------------------------------------------------------------------------------------------
# Settings, derived from the training config


def fc_sizes(layers: Sequence[dict[str, Any]]) -> list[int]:
    return [int(entry["fc"]) for entry in layers if "fc" in entry]


def activations(layers: Sequence[dict[str, Any]]) -> list[tuple[str, Any]]:
    return [next(iter(entry.items())) for entry in layers if "fc" not in entry]


def critic_qf(critic: Any) -> list[int]:
    """SB3 ``qf`` for our two-path critic: [widest fc] × (fc layers on the longest route)."""
    depth = max(len(fc_sizes(critic.observation_path)), len(fc_sizes(critic.action_path)))
    depth += len(fc_sizes(critic.common_path))
    width = max(fc_sizes(critic.observation_path) + fc_sizes(critic.action_path) + fc_sizes(critic.common_path))
    return [width] * depth


def td3_options(config_path: Path) -> TD3AgentOptions:
    """Our TD3: the config's ``agent_options`` as written, without the DDPG-only NoiseOptions."""
    raw = dict((load_yaml(config_path) or {}).get("agent_options") or {})
    noise = next(f for f in dataclasses.fields(DDPGAgentOptions) if f.name == "noise_options")
    for key in (noise.name, noise.metadata["toolbox"]):
        raw.pop(key, None)
    return load_options(TD3AgentOptions, raw, where=f"{config_path}: TD3 options")


@dataclass(frozen=True)
class PeerSettings:
    """Everything both sides train with, read from one training config."""

    config_path: str
    train: TrainConfig
    td3: TD3AgentOptions
    notes: tuple[str, ...]

    @property
    def ddpg(self) -> DDPGAgentOptions:
        return self.train.agent_options

    @property
    def max_steps_per_episode(self) -> int:
        return int(self.train.training_options.max_steps_per_episode)

    @property
    def learning_starts(self) -> int:
        return max(int(self.ddpg.mini_batch_size), int(self.ddpg.warmup_steps))

    def sb3_shared(self) -> dict[str, Any]:
        """Keyword arguments every SB3 algorithm gets (JSON-able; the activation is named, built later)."""
        o = self.ddpg
        return {
            "learning_rate": float(o.critic_optimizer_options.learn_rate),
            "buffer_size": int(o.experience_buffer_length),
            "learning_starts": self.learning_starts,
            "batch_size": int(o.mini_batch_size),
            "tau": float(o.target_smooth_factor),
            "gamma": float(o.discount_factor),
            "train_freq": 1,
            "gradient_steps": 1,
            "n_steps": int(o.num_steps_to_look_ahead),
            "net_arch": {"pi": fc_sizes(o.actor.layers), "qf": critic_qf(o.critic)},
            "activation": list(activations(o.actor.layers)[0]) if activations(o.actor.layers) else ["relu", None],
        }

    def sb3_specific(self, algorithm: str) -> dict[str, Any]:
        if algorithm == "ddpg":
            n = self.ddpg.noise_options
            return {
                "action_noise": "OrnsteinUhlenbeckActionNoise",
                "mean": n.mean,
                "sigma": n.standard_deviation,
                "theta": n.mean_attraction_constant,
                "dt": float(self.ddpg.sample_time),
                "initial_noise": n.initial_action,
            }
        if algorithm == "td3":
            t = self.td3
            return {
                "action_noise": "NormalActionNoise",
                "mean": t.exploration_model.mean,
                "sigma": t.exploration_model.standard_deviation,
                "policy_delay": int(t.policy_update_frequency),
                "target_policy_noise": t.target_policy_smooth_model.standard_deviation,
                "target_noise_clip": t.target_policy_smooth_model.upper_limit,
                "tau": float(t.target_smooth_factor),
            }
        return {}

    def summary(self) -> dict[str, Any]:
        return {
            "config": self.config_path,
            "env_id": self.train.env_id,
            "env_config": self.train.env_config,
            "max_steps_per_episode": self.max_steps_per_episode,
            "ours-ddpg": to_mapping(self.ddpg, toolbox_names=True),
            "ours-td3": to_mapping(self.td3, toolbox_names=True),
            "sb3-shared": self.sb3_shared(),
            "sb3-ddpg": self.sb3_specific("ddpg"),
            "sb3-td3": self.sb3_specific("td3"),
            "sb3-sac": {"note": "SB3 SAC defaults (ent_coef auto, target_entropy -dim(A)) beyond the shared settings"},
            "notes": list(self.notes),
        }


def inequality_notes(ddpg: DDPGAgentOptions, td3: TD3AgentOptions, learning_starts: int) -> list[str]:
    """Where SB3 at 'equal settings' still differs from ours, from the options actually used."""
    notes = [
        f"critic: ours sums an observation path and an action path; SB3 concatenates (s, a) into one MLP, "
        f"qf={critic_qf(ddpg.critic)} (same depth and width as our longest/widest route)",
        "initialization: ours Glorot-uniform weights and zero biases; SB3 torch's default Linear init",
        f"warm-up: SB3 takes uniform random actions for the first {learning_starts} steps and first updates after "
        f"step {learning_starts + 1}; ours act with the policy plus noise"
        + (" (random during warmup_steps)" if ddpg.warmup_steps else "")
        + f" and first update after step {learning_starts}",
        "random streams: same seed values and the same training-episode starts (episode k resets with seed + k), "
        "but SB3 draws from the global numpy/torch RNGs, ours from per-agent generators: different random numbers",
        "loop overhead: SB3 steps through Monitor + DummyVecEnv and its callback machinery (as it ships); ours "
        "step the unwrapped env",
    ]
    acts = {kind for kind, _ in activations(ddpg.actor.layers)}
    critic_acts = {
        (kind, value)
        for path in (ddpg.critic.observation_path, ddpg.critic.action_path, ddpg.critic.common_path)
        for kind, value in activations(path)
    }
    actor_acts = set(activations(ddpg.actor.layers))
    if len(acts) > 1:
        notes.append(f"actor activations {sorted(acts)} are mixed; SB3 takes one activation for all layers (the first)")
    if critic_acts != actor_acts:
        notes.append(
            f"critic activation: ours {sorted(critic_acts)}, SB3 uses the actor's {sorted(actor_acts)} for its qf"
        )
    actor_opt, critic_opt = ddpg.actor_optimizer_options, ddpg.critic_optimizer_options
    if actor_opt.learn_rate != critic_opt.learn_rate:
        notes.append(
            f"learning rate: ours actor {actor_opt.learn_rate:g}, critic {critic_opt.learn_rate:g}; "
            f"SB3 has one learning_rate: the critic's, {critic_opt.learn_rate:g}"
        )
    for name, opt in (("actor", actor_opt), ("critic", critic_opt)):
        if opt.l2_regularization_factor:
            factor = opt.l2_regularization_factor
            notes.append(f"L2: ours adds {factor:g}·w to the {name}'s weight gradients; SB3 none")
        if math.isfinite(opt.gradient_threshold):
            notes.append(
                f"gradient clipping: ours clips the {name}'s gradients at {opt.gradient_threshold:g} "
                f"({opt.gradient_threshold_method}); SB3 none"
            )
        if opt.algorithm != "adam":
            notes.append(f"optimizer: ours {name} uses {opt.algorithm}; SB3 Adam")
        elif (opt.epsilon, opt.gradient_decay_factor, opt.squared_gradient_decay_factor) != (1e-8, 0.9, 0.999):
            notes.append(f"Adam: ours {name} eps/β differ from torch's defaults that SB3 uses")
    noise = ddpg.noise_options
    if noise.standard_deviation_decay_rate:
        notes.append(
            f"OU noise: ours decays σ = {noise.standard_deviation:g} by {noise.standard_deviation_decay_rate:g} "
            f"per step (min {noise.standard_deviation_min:g}); SB3's OrnsteinUhlenbeckActionNoise has no decay"
        )
    explore = td3.exploration_model
    if explore.standard_deviation_decay_rate:
        notes.append("TD3 exploration: ours decays σ; SB3's NormalActionNoise has no decay")
    if math.isfinite(explore.lower_limit) or math.isfinite(explore.upper_limit):
        notes.append("TD3 exploration: ours clips the noise to its limits; SB3's NormalActionNoise is unclipped")
    smooth = td3.target_policy_smooth_model
    if smooth.lower_limit != -smooth.upper_limit or smooth.mean != 0.0:
        notes.append("TD3 target smoothing: SB3 clips symmetrically at ±target_noise_clip with zero mean")
    if ddpg.target_update_frequency != 1:
        notes.append(f"DDPG targets: ours every {ddpg.target_update_frequency} updates; SB3 DDPG every update")
    if td3.target_update_frequency != td3.policy_update_frequency:
        notes.append(
            f"TD3 targets: ours every {td3.target_update_frequency} updates, SB3 with each actor step "
            f"(policy_delay {td3.policy_update_frequency})"
        )
    return notes


def derive_settings(config_path: Path) -> PeerSettings:
    train = load_train_config(config_path)
    if train.agent != "ddpg":
        raise ConfigError(f"{config_path}: the peer bench starts from a DDPG config, got agent {train.agent!r}")
    td3 = td3_options(config_path)
    ddpg = train.agent_options
    notes = inequality_notes(ddpg, td3, max(int(ddpg.mini_batch_size), int(ddpg.warmup_steps)))
    return PeerSettings(str(config_path), train, td3, tuple(notes))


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


def run_in_subprocess(spec: RunSpec) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="peer_rl_") as tmp:
        out = Path(tmp) / "result.json"
        cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(dataclasses.asdict(spec))]
        subprocess.run([*cmd, "--worker-out", str(out)], check=True)
        return json.loads(out.read_text())


def run_specs(args: argparse.Namespace, budget: int, eval_every: int) -> list[RunSpec]:
    specs = []
    for seed in args.seeds:
        for agent in args.agents:
            kinds = ("kept", "flushed") if args.sb3_denormals == "both" else (args.sb3_denormals,)
            variants = ["as shipped"] if agent.startswith("ours-") else [SB3_VARIANTS[k] for k in kinds]
            specs += [RunSpec(agent, seed, v, budget, eval_every, str(args.config)) for v in variants]
    return specs


# --------------------------------------------------------------------------------------------
# Summary and targets


def _median(values: Sequence[float]) -> float:
    return float(statistics.median(values)) if values else math.nan


@dataclass
class AgentSummary:
    agent: str
    variant: str
    steps_to_success: float
    """Median over seeds; ∞ where a seed did not reach success (or was not evaluated)."""
    wall_to_success_s: float
    final_success_rate: float | None
    throughput_steps_s: float

    @property
    def rank_key(self) -> tuple[float, float, float]:
        return (self.steps_to_success, -(self.final_success_rate or 0.0), -self.throughput_steps_s)


def summarize(rows: Sequence[dict[str, Any]]) -> list[AgentSummary]:
    """One summary per (agent, variant), medians over seeds."""
    out = []
    keys = dict.fromkeys((r["agent"], r["variant"]) for r in rows)
    for agent, variant in keys:
        mine = [r for r in rows if r["agent"] == agent and r["variant"] == variant]
        steps = [math.inf if r["steps_to_success"] is None else float(r["steps_to_success"]) for r in mine]
        walls = [math.inf if r["wall_to_success_s"] is None else float(r["wall_to_success_s"]) for r in mine]
        rates = [r["final_success_rate"] for r in mine if r["final_success_rate"] is not None]
        speeds = [float(r["throughput_steps_s"]) for r in mine if r["throughput_steps_s"] is not None]
        out.append(
            AgentSummary(
                agent, variant, _median(steps), _median(walls), sum(rates) / len(rates) if rates else None,
                _median(speeds) if speeds else 0.0,
            )
        )  # fmt: skip
    return out


def _best_per_agent(summaries: Sequence[AgentSummary], side: str) -> dict[str, AgentSummary]:
    """Each agent of ``side`` credited with its better variant in each measure."""
    best: dict[str, AgentSummary] = {}
    for s in summaries:
        if not s.agent.startswith(side):
            continue
        if s.agent not in best:
            best[s.agent] = dataclasses.replace(s)
            continue
        b = best[s.agent]
        if (s.steps_to_success, s.wall_to_success_s) < (b.steps_to_success, b.wall_to_success_s):
            b.steps_to_success, b.wall_to_success_s = s.steps_to_success, s.wall_to_success_s
        if s.final_success_rate is not None and s.final_success_rate > (b.final_success_rate or 0.0):
            b.final_success_rate = s.final_success_rate
        if s.throughput_steps_s > b.throughput_steps_s:
            b.throughput_steps_s, b.variant = s.throughput_steps_s, s.variant
    return best


def check_targets(summaries: Sequence[AgentSummary], evaluated: bool) -> dict[str, Any]:
    ours = _best_per_agent(summaries, "ours-")
    theirs = _best_per_agent(summaries, "sb3-")
    report: dict[str, Any] = {"targets": [], "like_for_like": []}
    if not ours or not theirs:
        report["targets"].append({"name": "comparison", "passed": None, "text": "needs one of ours and one SB3 agent"})
        return report
    us = min(ours.values(), key=lambda s: s.rank_key)
    them = min(theirs.values(), key=lambda s: s.rank_key)
    report["best_ours"], report["best_sb3"] = us.agent, them.agent
    if evaluated:
        passed = math.isfinite(us.steps_to_success) and us.steps_to_success <= them.steps_to_success
        text = (
            f"sample efficiency: env steps to success, {us.agent} {_fmt_steps(us.steps_to_success)} <= "
            f"best SB3 {them.agent} {_fmt_steps(them.steps_to_success)}"
        )
        report["targets"].append({"name": "sample_efficiency", "passed": passed, "text": text,
                                  "ours": us.steps_to_success, "sb3": them.steps_to_success})  # fmt: skip
    else:
        text = "sample efficiency: not evaluated (--throughput-only)"
        report["targets"].append({"name": "sample_efficiency", "passed": None, "text": text})
    ratio = us.throughput_steps_s / them.throughput_steps_s if them.throughput_steps_s > 0 else math.inf
    text = (
        f"throughput: {us.agent} {us.throughput_steps_s:,.0f} / {them.agent} ({them.variant}) "
        f"{them.throughput_steps_s:,.0f} steps/s = {ratio:.2f}x >= {THROUGHPUT_RATIO_TARGET:g}x"
    )
    report["targets"].append({
        "name": "throughput", "passed": ratio >= THROUGHPUT_RATIO_TARGET, "text": text,
        "ratio": ratio, "ours": us.throughput_steps_s, "sb3": them.throughput_steps_s,
    })  # fmt: skip
    for algorithm in ("ddpg", "td3"):
        mine = [s for s in summaries if s.agent == f"ours-{algorithm}"]
        for peer in (s for s in summaries if s.agent == f"sb3-{algorithm}"):
            if mine and peer.throughput_steps_s > 0:
                report["like_for_like"].append({
                    "ours": mine[0].agent, "sb3": peer.agent, "sb3_variant": peer.variant,
                    "ratio": mine[0].throughput_steps_s / peer.throughput_steps_s,
                })  # fmt: skip
    return report


# --------------------------------------------------------------------------------------------
# Report


def _fmt_steps(value: float | None) -> str:
    if value is None or not math.isfinite(value):
        return "not reached"
    return f"{value:,.0f}"


def _fmt_s(value: float | None) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:,.1f}"


def format_table(rows: Sequence[dict[str, Any]], evaluated: bool) -> str:
    header = ["agent", "variant", "seed", "steps to success", "wall to success s", "final success",
              "throughput steps/s", "denormals", "train wall s", "load 1m"]  # fmt: skip
    body = []
    for r in rows:
        final = "-" if r["final_success_rate"] is None else f"{r['final_successes']}/{r['final_starts']}"
        body.append([
            r["agent"], r["variant"], str(r["seed"]),
            _fmt_steps(r["steps_to_success"]) if evaluated else "-",
            _fmt_s(r["wall_to_success_s"]) if evaluated else "-",
            final,
            "-" if r["throughput_steps_s"] is None else f"{r['throughput_steps_s']:,.0f}",
            "flushed" if r["denormals_flushed"] else "kept",
            _fmt_s(r["train_wall_s"]),
            "/".join(f"{x:.1f}" for x in r["loadavg_1min"]),
        ])  # fmt: skip
    widths = [max(len(line[c]) for line in [header, *body]) for c in range(len(header))]

    def line(cells: list[str]) -> str:
        return "  ".join(cell.ljust(w) if c < 2 else cell.rjust(w) for c, (cell, w) in enumerate(zip(cells, widths)))

    return "\n".join([line(header), "  ".join("-" * w for w in widths), *(line(b) for b in body)])


def format_targets(report: dict[str, Any]) -> str:
    out = []
    for t in report["targets"]:
        verdict = {True: "PASS", False: "FAIL", None: "n/a "}[t["passed"]]
        out.append(f"{verdict}  {t['text']}")
    for item in report["like_for_like"]:
        pair = f"{item['ours']} / {item['sb3']} ({item['sb3_variant']})"
        out.append(f"      like for like: {pair} = {item['ratio']:.2f}x")
    return "\n".join(out)


def plain_json(value: Any) -> Any:
    """Strict JSON: numpy scalars as numbers, ±inf/nan as the strings "inf", "-inf", "nan"."""
    if isinstance(value, dict):
        return {str(k): plain_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain_json(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return value


def machine_info() -> dict[str, Any]:
    import torch

    info = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "nice": os.nice(0),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "gymnasium": gym.__version__,
    }
    try:
        import stable_baselines3

        info["stable_baselines3"] = stable_baselines3.__version__
    except ImportError:
        info["stable_baselines3"] = None
    return info


# --------------------------------------------------------------------------------------------
# Command


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="Our DDPG/TD3 against stable-baselines3 on the QUBE swing-up.")
    p.add_argument("--budget", type=_positive_int, default=None,
                   help=f"env steps per agent (default {DEFAULT_BUDGET:,}; "
                        f"{THROUGHPUT_ONLY_BUDGET:,} with --throughput-only)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds (default 0)")
    p.add_argument("--agents", nargs="+", choices=AGENTS, default=list(AGENTS), help="agents (default all five)")
    p.add_argument("--eval-every", type=_positive_int, default=DEFAULT_EVAL_EVERY,
                   help=f"env steps between evaluations (default {DEFAULT_EVAL_EVERY:,})")
    p.add_argument("--sb3-denormals", choices=("kept", "flushed", "both"), default="both",
                   help="SB3 as shipped (kept), with torch.set_flush_denormal(True) (flushed), or both rows (default)")
    p.add_argument("--throughput-only", action="store_true", help="no evaluation: learning throughput only")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="DDPG training config (default ddpg_qube.yaml)")
    p.add_argument("--json", type=Path, default=DEFAULT_JSON, help=f"JSON output (default {DEFAULT_JSON})")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    p.add_argument("--worker-out", type=Path, help=argparse.SUPPRESS)
    return p.parse_args(argv)  # fmt: skip


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if args.worker:
        result = run_agent(RunSpec(**json.loads(args.worker)))
        args.worker_out.write_text(json.dumps(plain_json(result)))
        return 0
    if any(a.startswith("sb3-") for a in args.agents):
        try:
            import stable_baselines3  # noqa: F401
        except ImportError:
            print("stable_baselines3 is not installed: run `make bench-peer`, or "
                  'pip install -c requirements/constraints.txt -e ".[bench]"', file=sys.stderr)  # fmt: skip
            return 2
    budget = args.budget or (THROUGHPUT_ONLY_BUDGET if args.throughput_only else DEFAULT_BUDGET)
    eval_every = 0 if args.throughput_only else args.eval_every
    settings = derive_settings(args.config)
    if budget <= settings.learning_starts:
        print(f"note: budget {budget} <= learning_starts {settings.learning_starts}: no updates, no throughput")
    info = machine_info()
    print(f"rl_hil peer_rl: {info['platform']}, Python {info['python']}, torch {info['torch']}, "
          f"stable-baselines3 {info['stable_baselines3']}, {info['cpu_count']} CPUs, nice {info['nice']}")  # fmt: skip
    shared = settings.sb3_shared()
    print(f"config {args.config}: budget {budget:,} env steps per agent, seeds {args.seeds}, "
          f"evaluation {f'every {eval_every:,} steps' if eval_every else 'off'}; "
          "one subprocess per run, one at a time, 1 torch thread")
    print(f"shared: pi={shared['net_arch']['pi']} qf={shared['net_arch']['qf']} batch={shared['batch_size']} "
          f"gamma={shared['gamma']:g} tau={shared['tau']:g} lr={shared['learning_rate']:g} "
          f"buffer={shared['buffer_size']:,} learning_starts={shared['learning_starts']}\n")  # fmt: skip
    rows = []
    for spec in run_specs(args, budget, eval_every):
        print(f"running {spec.agent} ({spec.variant}) seed {spec.seed} ...", flush=True)
        rows.append(run_in_subprocess(spec))
    evaluated = eval_every > 0
    report = check_targets(summarize(rows), evaluated)
    print()
    print(format_table(rows, evaluated))
    print("\nnot equal at equal settings:")
    print("\n".join(f"  - {n}" for n in settings.notes))
    print()
    print(format_targets(report))
    floors = [gemm_floor(a.split("-", 1)[1], str(args.config)) for a in args.agents if a.startswith("ours-")]
    best_sb3 = max((r["throughput_steps_s"] or 0.0 for r in rows if r["agent"].startswith("sb3-")), default=0.0)
    if floors:
        print("\ncompute floor (matrix products of one learning step replayed alone, plus the env step; gemm_floor):")
    for f in floors:
        f["ceiling_over_best_sb3"] = f["ceiling_steps_s"] / best_sb3 if best_sb3 > 0 else None
        versus = "" if not best_sb3 else f" = {f['ceiling_over_best_sb3']:.2f}x the best SB3 row"
        print(f"  {f['agent']}: {f['products_per_step']:.0f} products {f['gemm_s_per_step'] * 1e3:.2f} ms + env step "
              f"{f['env_step_s'] * 1e3:.2f} ms per step: no 1-thread float32 implementation exceeds "
              f"{f['ceiling_steps_s']:,.0f} steps/s{versus}")
    decided = [t["passed"] for t in report["targets"] if t["passed"] is not None]
    passed = all(decided) if decided else None
    args.json.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "benchmark": "rl_hil peer_rl",
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "machine": info,
        "settings": {**settings.summary(), "budget": budget, "seeds": args.seeds, "eval_every": eval_every,
                     "throughput_only": args.throughput_only, "periodic_starts": PERIODIC_STARTS,
                     "eval_scenario": EVAL_SCENARIO},
        "rows": rows,
        "summary": [dataclasses.asdict(s) for s in summarize(rows)],
        **report,
        "compute_floor": floors,
        "passed": passed,
    }  # fmt: skip
    args.json.write_text(json.dumps(plain_json(payload), indent=2, allow_nan=False) + "\n")
    print(f"\nwrote {args.json}")
    return 1 if passed is False else 0


if __name__ == "__main__":
    sys.exit(main())

"""Offline fine-tuning of a trained actor–critic from logged transitions (the toolbox's
``trainFromData`` with a behaviour-cloning regularizer; TD3+BC, Fujimoto & Gu 2021).

Per update, on a mini-batch (s, a, r, s', d) of logged transitions (d = 1 where terminated), with
states normalized by the data's statistics (see below):

    ã' = clip(μ'(s') + clip(N(0, σ_t²), ±c), −1, 1)                 target policy smoothing
    y  = r + γ (1 − d) · min_i Q'_i(s', ã')                            (one critic: Q')
    L_Q = mean (y − Q_i(s, a))²                                        every update
    λ  = α / mean |Q_1(s, μ(s))|      (no gradient through λ)
    L_μ = −λ · mean Q_1(s, μ(s)) + mean (μ(s) − a)²                    every ``policy_delay`` updates
    θ' ← τθ + (1 − τ)θ'                                                after each actor update

α (``alpha``, default 2.5, the paper's) trades the critic's advice against staying with the logged
actions: α → 0 is behaviour cloning, large α is plain off-policy DDPG/TD3 on a fixed batch.
Actions are in the env's normalized units ([−1, 1] ↦ ±12 V), rewards are the env's reward rebuilt
from the log (:mod:`rl_hil.data.dataset`), γ is the agent's DiscountFactor. A DDPG checkpoint has
one critic; a TD3 checkpoint brings two and the target takes their minimum.

State normalization from the data: TD3+BC feeds (s − mean) / std to both networks. The networks of a
checkpoint take raw observations, so the normalization is folded into their first layers
(W ← W·diag(std), b ← b + W·mean: the same function of the normalized input, exactly) before the
updates and unfolded afterwards. The fine-tuned checkpoint and its export therefore take raw
observations, as every node and the policy runtime expect; only the optimizer saw normalized ones.

Mixing simulated replay (``sim_replay_fraction`` > 0): that share of every mini-batch is drawn from a
second transition set — the checkpoint's own replay memory (what it trained on in simulation), or
any dataset passed in — so the critic keeps its values of states the logged runs never visited.

Pure torch and numpy: the update function takes a batch and returns scalar diagnostics; files are
written only by :func:`finetune`, each atomically, after the updates succeeded.
"""

from __future__ import annotations

import copy
import json
import math
import pickle
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rl_hil.config.checks import ConfigError, from_mapping, require_int, require_non_negative, require_positive


class FinetuneError(ValueError):
    """Fine-tuning cannot start or finish: the message says why (nothing was written)."""


@dataclass(frozen=True)
class FinetuneOptions:
    """Options of :func:`finetune` (TD3+BC; defaults are the paper's where it has one)."""

    alpha: float = 2.5
    """α of λ = α / mean|Q(s, μ(s))| (0 = pure behaviour cloning)."""
    updates: int = 5000
    """Gradient steps of the critic (the actor takes one every ``policy_delay``)."""
    mini_batch_size: int = 0
    """Transitions per update; 0 = the checkpoint's MiniBatchSize."""
    actor_learn_rate: float = 0.0
    """0 = the checkpoint's ActorOptimizerOptions.LearnRate."""
    critic_learn_rate: float = 0.0
    """0 = the checkpoint's CriticOptimizerOptions.LearnRate."""
    gradient_threshold: float = 1.0
    """L2-norm gradient clipping of both networks (the tutorial's GradientThreshold)."""
    target_smooth_factor: float = 5e-3
    """τ of the target networks' Polyak update."""
    policy_delay: int = 2
    target_noise_std: float = 0.2
    """σ_t of the target policy smoothing, in normalized action units."""
    target_noise_clip: float = 0.5
    normalize_states: bool = True
    sim_replay_fraction: float = 0.0
    """Share of each mini-batch drawn from simulated replay (0 = logged data only)."""
    seed: int = 0

    def __post_init__(self) -> None:
        require_non_negative(
            self, "alpha", "actor_learn_rate", "critic_learn_rate", "target_noise_std", "target_noise_clip"
        )
        require_positive(self, "gradient_threshold", "target_smooth_factor")
        require_int(self, "updates", minimum=1)
        require_int(self, "mini_batch_size", minimum=0)
        require_int(self, "policy_delay", minimum=1)
        require_int(self, "seed", minimum=0)
        if not self.target_smooth_factor <= 1.0:
            raise ConfigError(
                f"FinetuneOptions.target_smooth_factor must be in (0, 1], got {self.target_smooth_factor}"
            )
        if not 0.0 <= self.sim_replay_fraction < 1.0:
            raise ConfigError(f"FinetuneOptions.sim_replay_fraction must be in [0, 1), got {self.sim_replay_fraction}")
        if not isinstance(self.normalize_states, bool):
            raise ConfigError(f"FinetuneOptions.normalize_states must be true or false, got {self.normalize_states!r}")


def _column(actions: Any) -> np.ndarray:
    """Actions as (N, action_dim) float32 (a flat array is one action entry per transition)."""
    actions = np.asarray(actions, dtype=np.float32)
    return actions[:, None] if actions.ndim == 1 else actions


@dataclass
class Transitions:
    """Transitions as arrays (first axis N): what the updates sample from."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    discounts: np.ndarray
    """γ where the episode continues or was truncated, 0 where it terminated (n-step replay: γᵐ)."""

    def __len__(self) -> int:
        return int(self.rewards.shape[0])

    @classmethod
    def from_dataset(cls, dataset: Any, gamma: float) -> Transitions:
        """From a :class:`rl_hil.data.transitions.TransitionDataset` (terminated → discount 0)."""
        terminated = np.asarray(dataset.terminated, dtype=bool)
        return cls(
            observations=np.asarray(dataset.observations, dtype=np.float32),
            actions=_column(dataset.actions),
            rewards=np.asarray(dataset.rewards, dtype=np.float32),
            next_observations=np.asarray(dataset.next_observations, dtype=np.float32),
            discounts=np.where(terminated, 0.0, gamma).astype(np.float32),
        )

    @classmethod
    def from_replay_state(cls, state: dict) -> Transitions:
        """From a replay buffer's ``state_dict`` (a training checkpoint's simulated experience)."""
        return cls(
            observations=np.asarray(state["observations"], dtype=np.float32),
            actions=_column(state["actions"]),
            rewards=np.asarray(state["rewards"], dtype=np.float32),
            next_observations=np.asarray(state["next_observations"], dtype=np.float32),
            discounts=np.asarray(state["discounts"], dtype=np.float32),
        )

    def check(self, obs_dim: int, action_dim: int, what: str) -> None:
        n = len(self)
        if n == 0:
            raise FinetuneError(f"{what}: no transitions")
        shapes = {
            "observations": (self.observations.shape, (n, obs_dim)),
            "actions": (self.actions.shape, (n, action_dim)),
            "next_observations": (self.next_observations.shape, (n, obs_dim)),
            "discounts": (self.discounts.shape, (n,)),
        }
        for name, (got, want) in shapes.items():
            if tuple(got) != want:
                raise FinetuneError(f"{what}: {name} has shape {tuple(got)}, the agent needs {want}")
        for name in ("observations", "actions", "rewards", "next_observations", "discounts"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise FinetuneError(f"{what}: {name} holds non-finite values")
        if np.any(np.abs(self.actions) > 1.0 + 1e-6):
            raise FinetuneError(f"{what}: actions outside the normalized range [-1, 1]")


@dataclass(frozen=True)
class StateNormalization:
    """s_n = (s − mean) / std per observation entry; std floored so constant entries stay finite."""

    mean: np.ndarray
    std: np.ndarray

    STD_FLOOR = 1e-3

    @classmethod
    def from_observations(cls, observations: np.ndarray) -> StateNormalization:
        obs = np.asarray(observations, dtype=np.float64)
        return cls(mean=obs.mean(axis=0), std=np.maximum(obs.std(axis=0), cls.STD_FLOOR))

    @classmethod
    def identity(cls, obs_dim: int) -> StateNormalization:
        return cls(mean=np.zeros(obs_dim), std=np.ones(obs_dim))

    def apply(self, observations: np.ndarray) -> np.ndarray:
        return ((np.asarray(observations, dtype=np.float64) - self.mean) / self.std).astype(np.float32)


def fold_normalization(linear: Any, norm: StateNormalization) -> None:
    """Rewrite a first ``nn.Linear`` so that ``linear(norm.apply(s))`` equals the old ``linear(s)``."""
    import torch

    with torch.no_grad():
        weight = linear.weight.double()
        mean = torch.as_tensor(norm.mean, dtype=torch.float64)
        std = torch.as_tensor(norm.std, dtype=torch.float64)
        linear.bias.copy_((linear.bias.double() + weight @ mean).to(linear.bias.dtype))
        linear.weight.copy_((weight * std).to(linear.weight.dtype))


def unfold_normalization(linear: Any, norm: StateNormalization) -> None:
    """Inverse of :func:`fold_normalization`: the layer takes raw observations again."""
    import torch

    with torch.no_grad():
        mean = torch.as_tensor(norm.mean, dtype=torch.float64)
        std = torch.as_tensor(norm.std, dtype=torch.float64)
        weight = linear.weight.double() / std
        linear.weight.copy_(weight.to(linear.weight.dtype))
        linear.bias.copy_((linear.bias.double() - weight @ mean).to(linear.bias.dtype))


def first_linear(module: Any) -> Any:
    """The first ``nn.Linear`` a module applies to its observation input."""
    import torch.nn as nn

    path = getattr(module, "observation_path", None) or getattr(module, "body", None)
    for layer in path.modules():
        if isinstance(layer, nn.Linear):
            return layer
    raise FinetuneError(f"{type(module).__name__} has no linear layer on its observation input")


class TD3BC:
    """The networks and optimizers of one fine-tuning run; :meth:`update` is one TD3+BC step."""

    def __init__(self, agent: Any, options: FinetuneOptions) -> None:
        import torch

        self.options = options
        self.gamma = float(agent.gamma)
        self.actor = agent.actor
        self.critics = [agent.critic] + ([agent.critic_2] if hasattr(agent, "critic_2") else [])
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_targets = [copy.deepcopy(c).requires_grad_(False) for c in self.critics]
        agent_options = agent.options
        actor_lr = options.actor_learn_rate or float(agent_options.actor_optimizer_options.learn_rate)
        critic_lr = options.critic_learn_rate or float(agent_options.critic_optimizer_options.learn_rate)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=actor_lr)
        self.critic_optimizer = torch.optim.Adam([p for c in self.critics for p in c.parameters()], lr=critic_lr)
        self.generator = torch.Generator().manual_seed(options.seed)
        self.updates = 0
        self.last_actor_info: dict[str, float] = {}

    def update(self, observations, actions, rewards, next_observations, discounts) -> dict[str, float]:
        """One critic step (and every ``policy_delay``-th an actor step) on a batch of tensors."""
        import torch
        from torch.nn import functional as F

        opts = self.options
        with torch.no_grad():
            noise = torch.randn(actions.shape, generator=self.generator) * opts.target_noise_std
            noise = noise.clamp(-opts.target_noise_clip, opts.target_noise_clip)
            next_actions = (self.actor_target(next_observations) + noise).clamp(-1.0, 1.0)
            next_q = torch.min(
                torch.stack([t(next_observations, next_actions) for t in self.critic_targets]), dim=0
            ).values
            target = rewards + discounts * next_q
        q_values = [critic(observations, actions) for critic in self.critics]
        critic_loss = sum(F.mse_loss(q, target) for q in q_values)
        self.critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        for critic in self.critics:
            torch.nn.utils.clip_grad_norm_(critic.parameters(), opts.gradient_threshold)
        self.critic_optimizer.step()
        self.updates += 1
        info = {"critic_loss": float(critic_loss.item()), "q_mean": float(q_values[0].detach().mean().item())}

        if self.updates % opts.policy_delay == 0:
            policy_actions = self.actor(observations)
            q_policy = self.critics[0](observations, policy_actions)
            lam = opts.alpha / q_policy.abs().mean().detach().clamp_min(1e-6)
            bc_loss = F.mse_loss(policy_actions, actions)
            actor_loss = -lam * q_policy.mean() + bc_loss
            self.actor_optimizer.zero_grad(set_to_none=True)
            actor_loss.backward()
            torch.nn.utils.clip_grad_norm_(self.actor.parameters(), opts.gradient_threshold)
            self.actor_optimizer.step()
            tau = opts.target_smooth_factor
            with torch.no_grad():
                pairs = [(self.actor, self.actor_target), *zip(self.critics, self.critic_targets, strict=True)]
                for online, target_net in pairs:
                    for p, p_target in zip(online.parameters(), target_net.parameters(), strict=True):
                        p_target.mul_(1.0 - tau).add_(p, alpha=tau)
            self.last_actor_info = {
                "actor_loss": float(actor_loss.item()),
                "bc_loss": float(bc_loss.item()),
                "lambda": float(lam.item()),
                "q_policy_mean": float(q_policy.detach().mean().item()),
            }
        info.update(self.last_actor_info)
        return info

    def networks(self) -> list[Any]:
        """Every network whose first layer sees observations: actor, critics and their targets."""
        return [self.actor, self.actor_target, *self.critics, *self.critic_targets]

    def copy_targets_to(self, agent: Any) -> None:
        """Load this run's target networks into the agent's own target copies."""
        agent.actor_target.load_state_dict(self.actor_target.state_dict())
        agent.critic_target.load_state_dict(self.critic_targets[0].state_dict())
        if len(self.critic_targets) > 1:
            agent.critic_2_target.load_state_dict(self.critic_targets[1].state_dict())


class _Sampler:
    """Mini-batches from logged transitions, a ``sim_fraction`` share from simulated replay."""

    def __init__(self, logged: Transitions, sim: Transitions | None, sim_fraction: float, batch: int, rng) -> None:
        import torch

        self.rng = rng
        self.sets = [logged] + ([sim] if sim is not None else [])
        n_sim = int(round(batch * sim_fraction)) if sim is not None else 0
        self.counts = [batch - n_sim] + ([n_sim] if sim is not None else [])
        self.tensors = [
            [torch.from_numpy(np.ascontiguousarray(getattr(s, name))) for name in _FIELDS] for s in self.sets
        ]

    def sample(self):
        import torch

        parts = []
        for tensors, count, source in zip(self.tensors, self.counts, self.sets, strict=True):
            if count:
                index = torch.from_numpy(self.rng.integers(0, len(source), size=count))
                parts.append([t[index] for t in tensors])
        return [torch.cat(column) for column in zip(*parts, strict=True)]


_FIELDS = ("observations", "actions", "rewards", "next_observations", "discounts")


def check_dataset_fits(dataset: Any, config: Any, env: Any) -> None:
    """Refuse a dataset built for another env or observation layout than the checkpoint's
    (``config`` its TrainConfig, ``env`` an env of it)."""
    names = tuple(getattr(dataset, "observation_names", ()) or ())
    if names and names != tuple(env.observation_names):
        raise FinetuneError(
            f"the dataset's observation layout {list(names)} differs from the checkpoint's {list(env.observation_names)}"
        )
    dataset_env = getattr(dataset, "env_id", None)
    if dataset_env and dataset_env != config.env_id:
        raise FinetuneError(f"the dataset was built for {dataset_env}, the checkpoint trained on {config.env_id}")


@dataclass
class FinetuneResult:
    checkpoint: Path
    export: Path
    report: Path
    summary: dict[str, Any] = field(default_factory=dict)


def _normalized(t: Transitions, norm: StateNormalization) -> Transitions:
    return Transitions(norm.apply(t.observations), t.actions, t.rewards, norm.apply(t.next_observations), t.discounts)


def finetune(
    checkpoint: str | Path,
    dataset: Any,
    out_dir: str | Path,
    options: FinetuneOptions | dict | None = None,
    *,
    sim_replay: Transitions | None = None,
    log_every: int = 100,
    progress: Any = None,
) -> FinetuneResult:
    """Fine-tune the agent of ``checkpoint`` on ``dataset`` (a TransitionDataset) and write, into
    ``out_dir``: ``checkpoint.pt`` (the trainer's format, replay memory left out, with the
    provenance), ``policy.npz`` (the export a policy node loads) and ``finetune_report.json``.

    ``sim_replay``: simulated transitions to mix in; ``None`` with ``sim_replay_fraction`` > 0 takes the
    checkpoint's replay memory (a training checkpoint, not a saved agent, has one).
    """
    import torch

    options = from_mapping(FinetuneOptions, options or {})
    checkpoint = Path(checkpoint)
    out_dir = Path(out_dir)
    agent, payload, logged = _load_actor_critic(checkpoint, dataset)
    sim_replay = _simulated_replay(checkpoint, agent, payload, sim_replay, options)
    norm = (
        StateNormalization.from_observations(logged.observations)
        if options.normalize_states
        else StateNormalization.identity(agent.obs_dim)
    )
    batch = options.mini_batch_size or int(agent.batch_size)
    rng = np.random.default_rng(options.seed)
    torch.manual_seed(options.seed)
    learner = TD3BC(agent, options)
    logged_observations = torch.from_numpy(logged.observations)
    with torch.no_grad():
        actions_before = learner.actor(logged_observations).numpy().copy()
    for net in learner.networks():
        fold_normalization(first_linear(net), norm)
    sampler = _Sampler(
        _normalized(logged, norm),
        None if sim_replay is None else _normalized(sim_replay, norm),
        options.sim_replay_fraction,
        batch,
        rng,
    )
    started = time.perf_counter()
    history = _run_updates(learner, sampler, options.updates, log_every, progress)
    wall_s = time.perf_counter() - started
    for net in learner.networks():
        unfold_normalization(first_linear(net), norm)
    learner.copy_targets_to(agent)  # a later online run continues from the fine-tuned targets
    summary = {
        "checkpoint_in": str(checkpoint),
        "options": asdict(options),
        "logged_transitions": len(logged),
        "sim_replay_transitions": 0 if sim_replay is None else len(sim_replay),
        "mini_batch_size": batch,
        "wall_time_s": wall_s,
        "state_normalization": {"mean": norm.mean.tolist(), "std": norm.std.tolist()},
        **_action_statistics(learner, logged, actions_before),
        "history": history,
        "bags": [str(p) for p in getattr(dataset, "bag_paths", ()) or ()],
    }
    provenance = {
        "from_checkpoint": str(checkpoint),
        "updates": options.updates,
        "logged_transitions": len(logged),
        "bags": summary["bags"],
    }
    new_payload = {
        **{k: v for k, v in payload.items() if k != "agent_state"},
        "agent_state": agent.state_dict(include_buffer=False),
        "finetuned": list(payload.get("finetuned", [])) + [provenance],
    }
    return write_outputs(new_payload, summary, out_dir, plot=plot_report)


def _load_actor_critic(checkpoint: Path, dataset: Any) -> tuple[Any, dict[str, Any], Transitions]:
    """(the checkpoint's agent, its payload, the dataset's transitions checked against the agent);
    refused unless the agent is a deterministic actor–critic the dataset fits."""
    from rl_hil.training.deploy import agent_from_checkpoint

    try:
        agent, config, env, payload = agent_from_checkpoint(checkpoint)
    except (OSError, ValueError, KeyError, RuntimeError, pickle.UnpicklingError) as error:
        raise FinetuneError(f"{checkpoint}: cannot load the agent to fine-tune ({error})") from None
    if config.agent not in ("ddpg", "td3"):
        raise FinetuneError(
            f"{checkpoint}: fine-tuning needs a deterministic actor-critic (ddpg, td3), not {config.agent}"
        )
    check_dataset_fits(dataset, config, env)
    logged = Transitions.from_dataset(dataset, agent.gamma)
    logged.check(agent.obs_dim, agent.action_dim, "logged dataset")
    return agent, payload, logged


def _simulated_replay(
    checkpoint: Path, agent: Any, payload: dict[str, Any], sim_replay: Transitions | None, options: FinetuneOptions
) -> Transitions | None:
    """The simulated transitions to mix in: ``sim_replay``, else the checkpoint's replay memory when
    ``sim_replay_fraction`` > 0; checked either way, None when the fraction is 0."""
    if options.sim_replay_fraction > 0 and sim_replay is None:
        state = payload["agent_state"].get("buffer")
        if not state or not state.get("size"):
            raise FinetuneError(
                f"sim_replay_fraction {options.sim_replay_fraction} needs simulated replay, and {checkpoint} holds no replay "
                "memory (a saved agent): pass a training checkpoint or sim_replay_fraction 0"
            )
        sim_replay = Transitions.from_replay_state(state)
    if sim_replay is not None:
        sim_replay.check(agent.obs_dim, agent.action_dim, "simulated replay")
    return None if options.sim_replay_fraction == 0 else sim_replay


def _run_updates(learner: TD3BC, sampler: _Sampler, updates: int, log_every: int, progress: Any) -> list[dict]:
    """``updates`` TD3+BC steps; the diagnostics of every ``log_every``-th and the last
    (``progress(step, updates, info)`` with each). FinetuneError on a non-finite loss."""
    from rl_hil.agents.base import flush_denormal

    history: list[dict[str, float]] = []
    with flush_denormal():
        for step in range(1, updates + 1):
            info = learner.update(*sampler.sample())
            if not all(math.isfinite(v) for v in info.values()):
                raise FinetuneError(f"update {step} diverged: {info}")
            if step % log_every == 0 or step == updates:
                history.append({"update": step, **info})
                if progress is not None:
                    progress(step, updates, info)
    return history


def _action_statistics(learner: TD3BC, logged: Transitions, actions_before: np.ndarray) -> dict[str, Any]:
    """How far the fine-tuned actor moved from the original and from the logged actions, and the
    critic's values of both, on the logged observations."""
    import torch

    observations = torch.from_numpy(logged.observations)
    with torch.no_grad():
        actions_after = learner.actor(observations).numpy()
        q_logged = learner.critics[0](observations, torch.from_numpy(logged.actions)).numpy()
        q_policy = learner.critics[0](observations, learner.actor(observations)).numpy()
    shift = np.abs(actions_after - actions_before)[:, 0]
    logged_gap = np.abs(actions_after - logged.actions)[:, 0]
    return {
        "action_shift_vs_original_policy": {
            "mean": float(shift.mean()),
            "p95": float(np.percentile(shift, 95)),
            "max": float(shift.max()),
        },
        "action_gap_to_logged": {"mean": float(logged_gap.mean()), "p95": float(np.percentile(logged_gap, 95))},
        "q_logged_actions_mean": float(q_logged.mean()),
        "q_policy_actions_mean": float(q_policy.mean()),
    }


OUTPUT_FILES = ("checkpoint.pt", "policy.npz", "finetune_report.json", "finetune.png")
"""What a fine-tuning writes into its ``out_dir``, all or nothing."""


def write_outputs(payload: dict, summary: dict, out_dir: Path, *, plot: Any, check: Any = None) -> FinetuneResult:
    """Write a fine-tuned agent: ``payload`` (a checkpoint in the trainer's format) as
    ``checkpoint.pt``, its export ``policy.npz``, ``summary`` as ``finetune_report.json`` and
    ``plot(summary, path)``'s figure. ``check(policy_path, summary)``, if given, runs on the staged
    export first and may add to the summary (a replay of the logs through it). Staged in a fresh
    directory next to ``out_dir`` and moved in file by file at the end, so a failure (an export that
    refuses, a check that raises, a full disk) leaves ``out_dir`` as it was."""
    import shutil
    import tempfile

    import torch

    from rl_hil.training.deploy import export_checkpoint

    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        staged_checkpoint = staging / "checkpoint.pt"
        torch.save(payload, staged_checkpoint)
        export_checkpoint(staged_checkpoint, staging / "policy.npz", checkpoint_name=out_dir / "checkpoint.pt")
        if check is not None:
            check(staging / "policy.npz", summary)
        (staging / "finetune_report.json").write_text(json.dumps(summary, indent=2, default=str))
        plot(summary, staging / "finetune.png")
        out_dir.mkdir(parents=True, exist_ok=True)
        for name in OUTPUT_FILES:
            (staging / name).replace(out_dir / name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return FinetuneResult(out_dir / "checkpoint.pt", out_dir / "policy.npz", out_dir / "finetune_report.json", summary)


def plot_report(report: dict, out: Path) -> Path:
    """PNG of the fine-tuning history: critic loss, Q estimates, BC loss and λ."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    history = report["history"]
    steps = [h["update"] for h in history]
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    axes[0].semilogy(steps, [h["critic_loss"] for h in history])
    axes[0].set_ylabel("critic loss")
    axes[1].plot(steps, [h["q_mean"] for h in history], label="Q(s, a logged)")
    axes[1].plot(steps, [h.get("q_policy_mean", math.nan) for h in history], label="Q(s, μ(s))")
    axes[1].set_ylabel("Q")
    axes[1].legend()
    axes[2].plot(steps, [h.get("bc_loss", math.nan) for h in history], label="BC loss (μ(s) − a)²")
    axes[2].set_ylabel("BC loss")
    axes[2].set_xlabel("update")
    fig.tight_layout()
    tmp = out.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=100)
    plt.close(fig)
    tmp.replace(out)
    return out


__all__ = [
    "FinetuneError",
    "FinetuneOptions",
    "FinetuneResult",
    "StateNormalization",
    "TD3BC",
    "Transitions",
    "finetune",
    "fold_normalization",
    "plot_report",
    "unfold_normalization",
]

"""``experiments/peer_rl.py``'s settings: both sides' options derived from our DDPG training config,
the SB3 arguments they map to, and the settings that cannot be made equal (see that module's docstring)."""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install


import rl_hil.envs  # noqa: F401  (registers rl_hil/QubeSwingUp-v0)
from rl_hil.agents.option_fields import load_options, to_mapping
from rl_hil.agents.options import DDPGAgentOptions, TD3AgentOptions
from rl_hil.config.checks import ConfigError
from rl_hil.training.config import TrainConfig, load_train_config, load_yaml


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

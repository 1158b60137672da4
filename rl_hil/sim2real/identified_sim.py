"""Fine-tuning in a simulation of the identified rig: the model-based half of sim-to-real.

Offline TD3+BC (:mod:`rl_hil.sim2real.td3bc`) can only move a policy toward what the logged runs show. When
the logs show *why* the policy fails — a delay, a dead zone, friction, other plant coefficients —
the stronger move is to fit that rig (:mod:`rl_hil.sim2real.identification`, from the same logged samples),
and continue the agent's own training online in a simulation of it: no hour on the motor, and the
agent meets every state of the task, not only those the logged runs visited.

:func:`finetune_in_simulation`, per call:

1. **Identify** the rig from the dataset (unless an env config is passed): plant parameters,
   Coulomb friction, dead zone and transport delay; the env config of that simulation
   (:meth:`rl_hil.sim2real.identification.Identification.env_config`) goes over the checkpoint's own
   env config (reward, observation scales and the rest stay the training's).
2. **Replay memory**: cleared of the checkpoint's simulated experience (another plant's dynamics),
   then filled with the logged transitions, rebuilt with the training's observation and reward
   (:mod:`rl_hil.data.dataset`): the first updates already see the rig's own data.
3. **Train** with the trainer that trained the checkpoint (:class:`rl_hil.training.trainer.Trainer`,
   the checkpoint's agent options, evaluator and stop criteria) for ``episodes`` episodes in the
   identified simulation; exploration restarts at ``exploration_std``.
4. **Keep the best**: the agent whose evaluation (the checkpoint's evaluator, in the identified
   simulation; every ``evaluation_every`` episodes, and the last) scored highest, not merely the
   last — greedy quality swings between episodes. The start agent is evaluated first, and kept if
   nothing trained beats it.
5. **Write** ``checkpoint.pt``, ``policy.npz``, ``finetune_report.json`` and ``finetune.png`` into
   ``out_dir`` all or nothing (:func:`rl_hil.sim2real.td3bc.write_outputs`), and the training log
   (episodes, figure) under ``out_dir/sim_training``.

The rig's data enters twice — through the identified model and in the replay memory — and nowhere
does the policy act on the rig itself during fine-tuning.
"""

from __future__ import annotations

import copy
import math
import pickle
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rl_hil.config.checks import ConfigError, from_mapping, require_int, require_non_negative
from rl_hil.sim2real.td3bc import FinetuneError, FinetuneResult, check_dataset_fits, write_outputs


@dataclass(frozen=True)
class SimFinetuneOptions:
    """Options of :func:`finetune_in_simulation`."""

    episodes: int = 60
    """Online training episodes in the identified simulation."""
    episode_steps: int = 1000
    """Steps per training episode (1000 = 10 s at 100 Hz)."""
    exploration_std: float = 0.3
    """Exploration noise standard deviation the fine-tuning starts from, in the agent's normalized
    action units (the checkpoint's own noise options otherwise: its decay and floor). A policy that
    already works needs less than training from scratch did."""
    actor_learn_rate: float = 0.0
    """0 = the checkpoint's ActorOptimizerOptions.LearnRate."""
    critic_learn_rate: float = 0.0
    """0 = the checkpoint's CriticOptimizerOptions.LearnRate."""
    critic_warmup_episodes: int = 0
    """Episodes at the start in which only the critic learns (the actor's learn rate held at 0): the
    critic first learns the values of the identified rig, so the actor does not follow the gradient
    of the plant it was trained on."""
    evaluation_every: int = 5
    """Episodes between evaluations (the checkpoint's evaluator, in the identified simulation)."""
    evaluation_episodes: int = 0
    """Greedy episodes per evaluation; 0 = the evaluator's NumEpisodes."""
    evaluation_steps: int = 0
    """Steps per evaluation episode; 0 = the evaluator's."""
    prefill_logged: bool = True
    """Put the logged transitions in the replay memory before the first episode."""
    seed: int = 0

    def __post_init__(self) -> None:
        require_int(self, "episodes", minimum=1)
        require_int(self, "episode_steps", minimum=1)
        require_int(self, "evaluation_every", minimum=1)
        require_int(self, "critic_warmup_episodes", minimum=0)
        require_int(self, "evaluation_episodes", minimum=0)
        require_int(self, "evaluation_steps", minimum=0)
        require_int(self, "seed", minimum=0)
        require_non_negative(self, "exploration_std", "actor_learn_rate", "critic_learn_rate")
        if not isinstance(self.prefill_logged, bool):
            raise ConfigError("SimFinetuneOptions.prefill_logged must be true or false")


def _set_learn_rate(optimizer: Any, rate: float) -> None:
    if rate > 0.0:
        for group in optimizer.optimizer.param_groups:
            group["lr"] = rate


def _prefill(agent: Any, dataset: Any) -> int:
    """Logged transitions into the replay memory, episode by episode (n-step returns never cross an
    episode's end or a gap: the dataset marks both as truncated)."""
    count = _transitions(dataset)
    episodes = np.asarray(getattr(dataset, "episode_ids", np.zeros(count, dtype=np.int64)))
    for i in range(count):
        agent.buffer.add(
            dataset.observations[i],
            dataset.actions[i],
            float(dataset.rewards[i]),
            dataset.next_observations[i],
            bool(dataset.terminated[i]),
            bool(dataset.truncated[i]),
        )
        if i + 1 == count or episodes[i + 1] != episodes[i]:
            agent.buffer.end_episode()
    return count


def _transitions(dataset: Any) -> int:
    return len(np.asarray(dataset.rewards))


def finetune_in_simulation(
    checkpoint: str | Path,
    dataset: Any,
    out_dir: str | Path,
    options: SimFinetuneOptions | dict | None = None,
    *,
    env_config: dict[str, Any] | None = None,
    identification: Any = None,
    progress: bool = False,
) -> FinetuneResult:
    """Continue the agent of ``checkpoint`` in a simulation of the rig ``dataset`` was logged on
    (module docstring); ``env_config`` (an env config to merge instead of identifying) or
    ``identification`` (an :class:`rl_hil.sim2real.identification.Identification` already made) skip step 1."""
    from rl_hil.sim2real.identification import IdentificationError, identify_dataset
    from rl_hil.training.config import train_config_from_mapping
    from rl_hil.training.deploy import agent_from_checkpoint
    from rl_hil.training.trainer import Trainer, resolved_env_config

    options = from_mapping(SimFinetuneOptions, options or {})
    checkpoint, out_dir = Path(checkpoint), Path(out_dir)
    try:
        _, config, env, payload = agent_from_checkpoint(checkpoint)
    except (OSError, ValueError, KeyError, RuntimeError, pickle.UnpicklingError) as error:
        raise FinetuneError(f"{checkpoint}: cannot load the agent to fine-tune ({error})") from None
    if config.env_id != "rl_hil/QubeSwingUp-v0":
        raise FinetuneError(
            f"{checkpoint}: fine-tuning in an identified simulation needs a QUBE agent, not {config.env_id}"
        )
    check_dataset_fits(dataset, config, env)
    if _transitions(dataset) == 0:
        raise FinetuneError("the dataset holds no transitions: nothing to identify the rig from or to replay")

    started = time.perf_counter()
    identified: dict[str, Any] | None = None
    if env_config is None:
        try:
            identification = identification or identify_dataset(dataset)
        except IdentificationError as error:
            raise FinetuneError(f"cannot identify the rig from the logs: {error}") from None
        env_config = identification.env_config()
        identified = {k: v for k, v in identification.as_dict().items() if k != "candidates"}
    raw = copy.deepcopy(payload["config"])
    raw["env_config"] = {**(raw.get("env_config") or {}), **env_config}
    raw["seed"] = options.seed
    training = raw.setdefault("training_options", {})
    training["MaxEpisodes"] = int(payload["episode"]) + options.episodes
    training["MaxStepsPerEpisode"] = options.episode_steps
    training["SaveAgentCriteria"] = "None"
    training.pop("SaveAgentValue", None)
    if raw.get("evaluator") is not None:
        evaluator = {**raw["evaluator"], "EvaluationFrequency": options.evaluation_every}
        if options.evaluation_episodes:
            evaluator["NumEpisodes"] = options.evaluation_episodes
        if options.evaluation_steps:
            evaluator["max_steps_per_episode"] = options.evaluation_steps
        raw["evaluator"] = evaluator
    try:
        train_config = train_config_from_mapping(raw)
        resolved = resolved_env_config(train_config)  # builds the env: a bad env config fails here
    except ConfigError as error:
        raise FinetuneError(f"the identified simulation's training config is invalid: {error}") from None
    if train_config.evaluator is None:
        raise FinetuneError(f"{checkpoint}: its config has no evaluator, so there is no best agent to keep")

    import shutil
    import tempfile

    out_dir.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.train.", dir=out_dir.parent))
    try:
        # Full checkpoints only at the end (the trainer always saves the last one): the best agent
        # is kept in memory, and the scratch directory goes away.
        trainer = Trainer(train_config, raw, scratch / "sim_training", progress=progress, checkpoint_every=10**9)
        agent = trainer.agent
        agent.load_state_dict({**payload["agent_state"], "buffer": None})
        trainer.episode, trainer.total_steps = int(payload["episode"]), int(payload["total_steps"])
        agent.buffer.clear()  # the checkpoint's experience is of another plant
        prefilled = _prefill(agent, dataset) if options.prefill_logged else 0
        noise = getattr(agent, "noise", None)
        if options.exploration_std > 0.0 and noise is not None and hasattr(noise, "std"):
            noise.std = float(options.exploration_std)
        actor_optimizer = agent.optimizers["actor"]
        _set_learn_rate(actor_optimizer, options.actor_learn_rate)
        actor_rate = actor_optimizer.optimizer.param_groups[0]["lr"]
        for name, optimizer in agent.optimizers.items():
            if name.startswith("critic"):
                _set_learn_rate(optimizer, options.critic_learn_rate)
        if options.critic_warmup_episodes:
            for group in actor_optimizer.optimizer.param_groups:
                group["lr"] = 0.0

        first_episode = trainer.episode
        best: dict[str, Any] = {"value": -math.inf, "episode": None, "state": None}
        evaluations: list[dict[str, float]] = []

        def consider(evaluation: float | None, episode: int) -> None:
            if evaluation is None:
                return
            evaluations.append({"episode": episode, "evaluation": float(evaluation)})
            if evaluation > best["value"]:
                best.update(value=float(evaluation), episode=episode, state=agent.state_dict(include_buffer=False))

        # The start agent's own evaluation in the identified simulation: fine-tuning keeps it unless
        # an agent trained there scores higher.
        consider(trainer.evaluate(), first_episode)

        def on_episode(record: Any) -> None:
            if record.episode == first_episode + options.critic_warmup_episodes:
                for group in actor_optimizer.optimizer.param_groups:
                    group["lr"] = actor_rate  # the warm-up is over: the actor learns from here on
            consider(record.EvaluationStatistic, record.episode)

        result = trainer.run(on_episode=on_episode)
        if evaluations[-1]["episode"] != trainer.episode:  # the last agent is a candidate too
            consider(trainer.evaluate(), trainer.episode)
        agent.load_state_dict(best["state"])
        records = [r for r in trainer.manager.records if r.episode > first_episode]  # this run's episodes
        kept_steps = int(payload["total_steps"]) + sum(
            r.EpisodeSteps for r in records[: best["episode"] - first_episode]
        )
        summary = {
            "method": "identified_simulation",
            "checkpoint_in": str(checkpoint),
            "options": asdict(options),
            "env_config": env_config,
            "identified": identified,
            "logged_transitions": _transitions(dataset),
            "prefilled_transitions": prefilled,
            "episodes": result.episodes - first_episode,
            "env_steps": result.total_steps - int(payload["total_steps"]),
            "status": result.status,
            "evaluations": evaluations,
            "best_episode": best["episode"],
            "best_evaluation": best["value"],
            "kept_start_agent": best["episode"] == first_episode,
            "episode_rewards": [r.EpisodeReward for r in records],
            "wall_time_s": time.perf_counter() - started,
            "bags": [str(p) for p in getattr(dataset, "bag_paths", ()) or ()],
        }
        provenance = {
            "from_checkpoint": str(checkpoint),
            "method": "identified_simulation",
            "env_config": env_config,
            "episodes": summary["episodes"],
            "best_episode": best["episode"],
            "logged_transitions": _transitions(dataset),
            "bags": summary["bags"],
        }
        new_payload = {
            **{k: v for k, v in payload.items() if k != "agent_state"},
            "config": raw,
            "env_config_resolved": resolved,
            "agent_state": agent.state_dict(include_buffer=False),
            "episode": int(best["episode"]),
            "total_steps": kept_steps,
            "finetuned": list(payload.get("finetuned", [])) + [provenance],
        }
        written = write_outputs(new_payload, summary, out_dir, plot=plot_sim_report)
        log_dir = out_dir / "sim_training"
        if log_dir.exists():
            shutil.rmtree(log_dir)
        shutil.move(str(scratch / "sim_training"), str(log_dir))
        # the trainer's own last checkpoint (replay memory and all) is not the agent kept: drop it
        (log_dir / "checkpoint.pt").unlink(missing_ok=True)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return written


def plot_sim_report(summary: dict, out: Path) -> Path:
    """Training rewards and evaluations in the identified simulation (Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    rewards = summary["episode_rewards"]
    ax.plot(range(1, len(rewards) + 1), rewards, lw=0.8, label="training episode reward")
    if summary["evaluations"]:
        first = summary["evaluations"][0]["episode"]
        xs = [e["episode"] - first for e in summary["evaluations"]]
        ax.plot(xs, [e["evaluation"] for e in summary["evaluations"]], "o-", label="evaluation (kept: best)")
    ax.set_xlabel("fine-tuning episode in the identified simulation")
    ax.set_ylabel("reward")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


__all__ = ["SimFinetuneOptions", "finetune_in_simulation", "plot_sim_report"]

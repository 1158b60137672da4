"""Retraining in a simulation of the identified rig: ``rl-hil finetune``'s default method.

Offline TD3+BC (:mod:`rl_hil.sim2real.td3bc`) can only move a policy toward what the logged runs show. When
the logs show *why* the policy fails — a delay, a dead zone, friction, other plant coefficients —
the stronger move is to fit that rig (:mod:`rl_hil.sim2real.identification`, from the same logged samples),
and continue the agent's own training online in a simulation of it: no hour on the motor, and the
agent meets every state of the task, not only those the logged runs visited.

:func:`finetune_in_simulation`, per call:

1. **Identify** the rig from the dataset (unless an env config is passed): plant parameters,
   Coulomb friction, dead zone and transport delay, with their standard errors; the env config of
   that simulation (:meth:`rl_hil.sim2real.identification.Identification.env_config`) goes over the
   checkpoint's own env config (reward, observation scales and the rest stay the training's, but
   the reward's energy term takes the fitted pendulum's natural frequency: its target is this rig's
   upright energy).
2. **Randomize around the fit** (``randomize``, :func:`randomization_around`): per episode the
   fitted plant factors, friction, dead zone and delay are drawn from ranges set by the fit's
   standard errors, floored (no fit is exact) and capped. The policy learns the rig the logs show
   and the rigs the logs cannot tell from it.
3. **Warm start**: the agent, its normalization statistics and optimizers from the checkpoint.
   PPO (the recipe of ``config/train/ppo_qube.yaml``): its σ restarts at ``initial_std`` and it
   trains ``env_steps`` more env steps; the logs enter through the model only (an on-policy agent
   has no replay memory to hold them). DDPG/TD3/SAC: the replay memory is cleared of the
   checkpoint's simulated experience and filled with the logged transitions, rebuilt with the
   training's observation and reward (:mod:`rl_hil.data.dataset`), exploration restarts at
   ``exploration_std``, and it trains ``episodes`` more episodes.
4. **Keep the best**: the agent whose evaluation (the checkpoint's evaluator on the fit itself, not
   randomized; a swing-up evaluator's success time set to ``upright_within_s`` for any rig) scored
   highest — by its statistic, then its mean upright fraction — not merely the last: greedy quality
   swings between updates. The start agent is evaluated first, and kept if nothing trained beats it.
   A PPO agent is retrained once per discount of ``discount_factors`` (the recipe's 1 s horizon and
   a 2 s one by default), side by side in processes of their own, and the same rule picks among
   their kept agents: which horizon suits a rig is read off its identified simulation.
5. **Check against the logs**: the candidate's export replays the bags
   (:func:`rl_hil.sim2real.replay.replay`): how far its commands are from the logged ones, and the
   cutoffs it would have met that the logged run did not.
6. **Write** ``checkpoint.pt``, ``policy.npz``, ``finetune_report.json`` (the fit and its σ, the
   ranges, every evaluation, the start agent's and the kept one's in the identified simulation,
   the replay check) and ``finetune.png`` into ``out_dir`` all or nothing
   (:func:`rl_hil.sim2real.td3bc.write_outputs`), and the training log (episodes, figure) under
   ``out_dir/sim_training``.

Nothing here reads a board's config: only the logs. Nowhere does the policy act on the rig itself
during fine-tuning.
"""

from __future__ import annotations

import copy
import math
import pickle
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from rl_hil.config.checks import ConfigError, from_mapping, require_int, require_non_negative, require_positive
from rl_hil.sim2real.identification import FITTED_PARAMETERS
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
    """Put the logged transitions in the replay memory before the first episode (off-policy agents)."""
    env_steps: int = 5_120_000
    """PPO: env steps of retraining in the identified simulation (twenty of the recipe's evaluations,
    256,000 steps apart; about 6 min on one core). On the 30 ms board the best evaluation was still
    rising at 4.9 M steps (0.896 at 2.56 M, 0.911 at 4.86 M). Off-policy agents count ``episodes`` instead."""
    discount_factors: tuple[float, ...] = (0.0, 0.995)
    """PPO: one retraining per discount, side by side (a process each, as many at once as the
    machine has cores), and the kept agent is the best of all of them by step 4's rule: the
    identified simulation picks the horizon, not a board's config. 0 = the checkpoint's (the
    recipe's 0.99: a 1 s horizon at 100 Hz); 0.995 is 2 s, the length of a swing-up. Neither alone
    recovers 80 % of the gap on every board (docs/finetune.md: 0.99 left the weak unit at 77 %,
    0.995 the 30 ms board at 79 %); with both, 12 of 12 rows. One value: one retraining (half the
    compute)."""
    final_learn_rate_fraction: float = 1.0
    """PPO: the learn rates fall linearly over the ``env_steps`` budget to this fraction of their
    start (1: constant)."""
    initial_std: float = 0.5
    """PPO: the policy's σ restarts here [normalized action units] so the warm start explores the new
    plant (the deployed policy's σ has shrunk to about 0.3 over its training); 0 keeps it."""
    upright_within_s: float = 5.0
    """A swing-up evaluation's success time [s] in the identified simulation, for any rig: upright
    by then and held to the end (a board's own target is never read: the method sees only logs)."""
    randomize: bool = True
    """Train with domain randomization around the fit (:func:`randomization_around`): ranges from
    the identification's standard errors, floored and capped below. Evaluations run the fit itself."""
    randomization_sigmas: float = 2.0
    """Half-width of each range in standard errors of the fit."""
    plant_floor: float = 0.05
    """Least half-width of a fitted plant factor's range (log scale: 0.05 ≈ ±5 %)."""
    plant_cap: float = 0.3
    """Largest half-width of a fitted plant factor's range (log scale), whatever its σ."""
    effect_floor: float = 0.3
    """Least half-width of the friction's and the dead zone's ranges (log scale: 0.3 ≈ −26 %/+35 %)."""
    effect_cap: float = 0.7
    """Largest half-width of the friction's and the dead zone's ranges (log scale)."""
    delay_margin_s: float = 0.002
    """The delay's range: the fit ± this [s] (the fit has no σ for it: it is searched on a grid)."""
    max_wall_time_s: float | None = None
    """Stop retraining after this much wall time [s] (None: the step or episode budget alone)."""
    seed: int = 0

    def __post_init__(self) -> None:
        require_int(self, "episodes", minimum=1)
        require_int(self, "episode_steps", minimum=1)
        require_int(self, "evaluation_every", minimum=1)
        require_int(self, "critic_warmup_episodes", minimum=0)
        require_int(self, "evaluation_episodes", minimum=0)
        require_int(self, "evaluation_steps", minimum=0)
        require_int(self, "seed", minimum=0)
        require_int(self, "env_steps", minimum=1)
        require_non_negative(
            self, "exploration_std", "actor_learn_rate", "critic_learn_rate", "initial_std", "randomization_sigmas",
            "plant_floor", "plant_cap", "effect_floor", "effect_cap", "delay_margin_s",
        )  # fmt: skip
        require_positive(self, "upright_within_s")
        factors = self.discount_factors
        if isinstance(factors, (int, float)) and not isinstance(factors, bool):
            factors = (factors,)
        if (
            not isinstance(factors, (list, tuple))
            or not factors
            or not all(isinstance(g, (int, float)) and not isinstance(g, bool) and 0.0 <= g < 1.0 for g in factors)
        ):
            raise ConfigError(
                f"SimFinetuneOptions.discount_factors must be one or more numbers in [0, 1), got {self.discount_factors!r}"
            )
        object.__setattr__(self, "discount_factors", tuple(float(g) for g in factors))
        if not 0.0 <= self.final_learn_rate_fraction <= 1.0:
            raise ConfigError(
                f"SimFinetuneOptions.final_learn_rate_fraction must lie in [0, 1], got {self.final_learn_rate_fraction!r}"
            )
        for name in ("prefill_logged", "randomize"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"SimFinetuneOptions.{name} must be true or false")
        if self.plant_floor > self.plant_cap or self.effect_floor > self.effect_cap:
            raise ConfigError(
                "SimFinetuneOptions: a floor above its cap (plant_floor/plant_cap, effect_floor/effect_cap)"
            )
        if self.max_wall_time_s is not None:
            require_positive(self, "max_wall_time_s")


def randomization_around(identification: Any, options: SimFinetuneOptions) -> dict[str, Any]:
    """The domain randomization of a retraining around ``identification`` (a
    :class:`rl_hil.sim2real.identification.Identification`), as ``QubeEnvConfig.randomization``:

    - each fitted plant parameter times a factor e^(±w), w = ``randomization_sigmas`` × its log σ,
      kept within [``plant_floor``, ``plant_cap``] (a fit is never exact, and a poorly excited
      direction must not widen the task beyond what the rig can be);
    - friction and dead zone the fitted value × e^(±w), w within [``effect_floor``, ``effect_cap``];
    - the delay the fit ± ``delay_margin_s`` (not below 0).

    Nothing from a board's config: only the fit, its σ and these options."""
    k = options.randomization_sigmas

    def half_width(name: str, floor: float, cap: float) -> float:
        return min(max(k * float(identification.log_std.get(name, cap)), floor), cap)

    plant = {}
    for name in FITTED_PARAMETERS:
        w = half_width(name, options.plant_floor, options.plant_cap)
        plant[name] = [math.exp(-w), math.exp(w)]
    ranges: dict[str, Any] = {"plant": plant}
    for name in ("coulomb_friction_nm", "dead_zone_v"):
        w = half_width(name, options.effect_floor, options.effect_cap)
        value = float(getattr(identification, name))
        ranges[name] = [value * math.exp(-w), value * math.exp(w)]
    delay = float(identification.transport_delay_s)
    ranges["transport_delay_s"] = [max(0.0, delay - options.delay_margin_s), delay + options.delay_margin_s]
    return ranges


ON_POLICY = ("ppo",)
"""Agents retrained for a step budget, without the logs in a replay memory (they have none)."""
OFF_POLICY = ("ddpg", "td3", "sac")
"""Agents retrained for an episode budget, the logged transitions in their replay memory."""


def replay_check(bags: list[str], policy: Path) -> dict[str, Any] | None:
    """The candidate ``policy`` against the logs (:func:`rl_hil.sim2real.replay.replay`): how far
    its commands are from the logged ones, and the cutoffs it would have met that the logged run did
    not (and the reverse). None when there are no bags to replay (a dataset built in memory)."""
    if not bags:
        return None
    from rl_hil.sim2real.replay import replay

    summary = replay(bags, policy).summary()
    logged = {(e["stamp_s"], e["reason"]) for e in summary["logged_cutoffs"]}
    candidate = {(e["stamp_s"], e["reason"]) for e in summary["candidate_cutoffs"]}
    return {
        "samples_compared": summary["samples_compared"],
        "command_v_abs_diff": summary["command_v_abs_diff"],
        "raw_action_abs_diff": summary["raw_action_abs_diff"],
        "logged_cutoffs": len(logged),
        "candidate_cutoffs": len(candidate),
        "new_cutoffs": sorted(reason for _, reason in candidate - logged),
        "cutoffs_avoided": sorted(reason for _, reason in logged - candidate),
    }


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
    options = from_mapping(SimFinetuneOptions, options or {})
    checkpoint, out_dir = Path(checkpoint), Path(out_dir)
    payload = _load_qube_checkpoint(checkpoint, dataset)
    discounts = _discounts(payload, options)
    if len(discounts) > 1:
        if progress:
            print(f"retraining with discounts {', '.join(f'{g:g}' for g in discounts)} side by side", flush=True)
        return _retrain_side_by_side(
            checkpoint, payload, dataset, out_dir, options, discounts, env_config, identification
        )
    requested, options = options, replace(options, discount_factors=discounts)
    started = time.perf_counter()
    env_config, identified, randomization = _simulated_rig(dataset, env_config, identification, options)
    raw, train_config, resolved = _training_config(checkpoint, payload, env_config, randomization, options)

    import shutil
    import tempfile

    from rl_hil.training.trainer import Trainer

    out_dir.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.train.", dir=out_dir.parent))
    try:
        # Full checkpoints only at the end (the trainer always saves the last one): the best agent
        # is kept in memory, and the scratch directory goes away.
        trainer = Trainer(train_config, raw, scratch / "sim_training", progress=progress, checkpoint_every=10**9)
        prefilled = _start_agent(trainer, payload, dataset, options)
        first_episode = trainer.episode
        result, best = _train_keeping_best(trainer, options, payload["agent_kind"] in ON_POLICY)
        records = [r for r in trainer.manager.records if r.episode > first_episode]  # this run's episodes
        summary = {
            "method": "identified_simulation",
            "agent": payload["agent_kind"],
            "checkpoint_in": str(checkpoint),
            "options": asdict(requested),
            "discount_factor": discounts[0] if discounts[0] > 0.0 else _own_discount(payload),
            "env_config": env_config,
            "randomization": randomization,
            "identified": identified,
            "logged_transitions": _transitions(dataset),
            "prefilled_transitions": prefilled,
            "episodes": result.episodes - first_episode,
            "env_steps": result.total_steps - int(payload["total_steps"]),
            "status": result.status,
            "evaluations": best.evaluations,
            "start_evaluation": best.evaluations[0],
            "best_episode": best.episode,
            "best_evaluation": best.value,
            "best": best.best_entry,
            "kept_start_agent": best.episode == first_episode,
            "episode_rewards": [r.EpisodeReward for r in records],
            "training_wall_s": result.wall_time_s,
            "bags": [str(p) for p in getattr(dataset, "bag_paths", ()) or ()],
        }
        summary["retrainings"] = [_retraining_entry(summary, kept=True)]
        kept_steps = int(payload["total_steps"]) + sum(r.EpisodeSteps for r in records[: best.episode - first_episode])
        new_payload = _finetuned_payload(payload, raw, resolved, trainer.agent, best, kept_steps, summary)

        def check_against_logs(policy: Path, report: dict[str, Any]) -> None:
            report["replay"] = replay_check(report["bags"], policy)
            report["wall_time_s"] = time.perf_counter() - started

        written = write_outputs(new_payload, summary, out_dir, plot=plot_sim_report, check=check_against_logs)
        _keep_training_log(scratch / "sim_training", out_dir / "sim_training")
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return written


def _load_qube_checkpoint(checkpoint: Path, dataset: Any) -> dict[str, Any]:
    """The checkpoint's payload, refused unless it is a QUBE agent ``dataset`` fits and has transitions."""
    from rl_hil.training.deploy import agent_from_checkpoint

    try:
        _, config, env, payload = agent_from_checkpoint(checkpoint)
    except (OSError, ValueError, KeyError, RuntimeError, pickle.UnpicklingError) as error:
        raise FinetuneError(f"{checkpoint}: cannot load the agent to fine-tune ({error})") from None
    if config.env_id != "rl_hil/QubeSwingUp-v0":
        raise FinetuneError(
            f"{checkpoint}: fine-tuning in an identified simulation needs a QUBE agent, not {config.env_id}"
        )
    if config.agent not in ON_POLICY + OFF_POLICY:
        raise FinetuneError(
            f"{checkpoint}: fine-tuning in an identified simulation takes a {', '.join(ON_POLICY + OFF_POLICY)} "
            f"agent, not {config.agent}"
        )
    check_dataset_fits(dataset, config, env)
    if _transitions(dataset) == 0:
        raise FinetuneError("the dataset holds no transitions: nothing to identify the rig from or to replay")
    return payload


def _own_discount(payload: dict[str, Any]) -> float:
    """The checkpoint's own discount (its config's DiscountFactor; the toolbox default 0.99 if unset)."""
    return float((payload["config"].get("agent_options") or {}).get("DiscountFactor", 0.99))


def _discounts(payload: dict[str, Any], options: SimFinetuneOptions) -> tuple[float, ...]:
    """The discounts to retrain with, each once, in the order given (0 read as the checkpoint's own);
    an off-policy agent keeps its checkpoint's (a single retraining)."""
    if payload["agent_kind"] not in ON_POLICY:
        return (0.0,)
    return tuple(dict.fromkeys(g if g > 0.0 else _own_discount(payload) for g in options.discount_factors))


def _identified(dataset: Any, identification: Any) -> Any:
    """``identification``, or the rig identified from ``dataset`` (a failure as a FinetuneError)."""
    from rl_hil.sim2real.identification import IdentificationError, identify_dataset

    try:
        return identification or identify_dataset(dataset)
    except IdentificationError as error:
        raise FinetuneError(f"cannot identify the rig from the logs: {error}") from None


RETRAINING_NICENESS = 10
"""Added to a side-by-side retraining's niceness (:func:`_retrain_one`)."""


def _retrain_one(job_file: str) -> None:
    """One retraining of :func:`_retrain_side_by_side`, in a process of its own: the pickled job
    (the arguments of :func:`finetune_in_simulation`) in, its summary pickled next to it out; a
    FinetuneError's message goes to ``error.txt`` (exit status 2). It stops when its parent does."""
    import os
    import sys
    import threading

    def exit_with_parent() -> None:
        # The parent holds this process's stdin open and never writes to it: end of file means the
        # parent is gone (killed, crashed), and nobody waits for minutes more of training. The raw
        # descriptor, not sys.stdin: a daemon thread holding its buffer's lock stops the interpreter's exit.
        while os.read(0, 4096):
            pass
        os._exit(3)

    threading.Thread(target=exit_with_parent, daemon=True).start()
    try:
        # Below the caller's priority: a control loop on the same machine keeps its deadlines
        # while two retrainings fill the cores (nothing else running, they lose nothing).
        os.nice(RETRAINING_NICENESS)
    except OSError:
        pass
    job_path = Path(job_file)
    checkpoint, dataset, out_dir, options, env_config, identification = pickle.loads(job_path.read_bytes())
    try:
        result = finetune_in_simulation(
            checkpoint, dataset, out_dir, options, env_config=env_config, identification=identification
        )
    except FinetuneError as error:
        (job_path.parent / "error.txt").write_text(str(error))
        sys.exit(2)
    (job_path.parent / "summary.pkl").write_bytes(pickle.dumps(result.summary))


def _cores() -> int:
    """Cores this process may run on (its affinity where the OS tells it, else the machine's)."""
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _failure(directory: Path, name: str) -> FinetuneError:
    """The error of a retraining that ended without a summary: its own message, or its stderr's last lines."""
    if (directory / "error.txt").exists():
        return FinetuneError((directory / "error.txt").read_text())
    tail = (directory / "stderr.txt").read_text(errors="replace").strip().splitlines()[-5:]
    return FinetuneError(f"the retraining with {name} failed: " + (" / ".join(tail) or "no output"))


def _run_side_by_side(jobs: list[bytes], dirs: list[Path], names: list[str]) -> list[dict[str, Any]]:
    """Each pickled job in a fresh interpreter (``python -c``, not multiprocessing: a caller's script
    needs no ``if __name__ == "__main__"`` guard, and nothing of the caller's threads is forked), as
    many at once as this process has cores; their summaries, in order. The first that fails stops
    the others and fails the call; so does an interrupt, and a parent that dies takes them along
    (:func:`_retrain_one` watches its stdin)."""
    import subprocess
    import sys

    import rl_hil

    root = str(Path(rl_hil.__file__).resolve().parents[1])  # this rl_hil, ahead of the working directory's
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]); "
        "from rl_hil.sim2real.identified_sim import _retrain_one; _retrain_one(sys.argv[2])"
    )
    for directory, job in zip(dirs, jobs):
        directory.mkdir(parents=True)
        (directory / "job.pkl").write_bytes(job)
    at_once = max(1, min(len(jobs), _cores()))
    pending, running, started = list(range(len(jobs))), {}, []
    try:
        while pending or running:
            while pending and len(running) < at_once:
                i = pending.pop(0)
                with open(dirs[i] / "stderr.txt", "wb") as stderr:
                    process = subprocess.Popen(
                        [sys.executable, "-c", code, root, str(dirs[i] / "job.pkl")],
                        stdin=subprocess.PIPE,
                        stdout=subprocess.DEVNULL,
                        stderr=stderr,
                    )
                running[i] = process
                started.append(process)
            time.sleep(0.2)
            for i, process in list(running.items()):
                status = process.poll()
                if status is not None:
                    del running[i]
                    if status != 0:
                        raise _failure(dirs[i], names[i])
    finally:
        for process in started:
            if process.poll() is None:  # a failure or an interrupt: no retraining is left running
                process.kill()
                process.wait()
            process.stdin.close()
    return [pickle.loads((directory / "summary.pkl").read_bytes()) for directory in dirs]


def _retraining_entry(summary: dict[str, Any], kept: bool) -> dict[str, Any]:
    """A retraining's line in the report's ``retrainings``."""
    shown = ("best", "kept_start_agent", "env_steps", "training_wall_s")
    return {"discount_factor": summary["discount_factor"], "kept": kept, **{k: summary[k] for k in shown}}


def _evaluation_key(entry: dict[str, Any]) -> tuple[float, float]:
    """Step 4's rank of an evaluation: its statistic, then its mean upright fraction."""
    upright = entry.get("mean_upright_fraction")
    return float(entry["evaluation"]), -math.inf if upright is None else float(upright)


def kept_candidate(summaries: list[dict[str, Any]]) -> int:
    """Index of the retraining whose kept agent ranks highest in the identified simulation (step 4's
    rule, :func:`_evaluation_key`); a tie goes to the earlier one (the checkpoint's discount first)."""
    return max(range(len(summaries)), key=lambda i: (_evaluation_key(summaries[i]["best"]), -i))


def _retrain_side_by_side(
    checkpoint: Path,
    payload: dict[str, Any],
    dataset: Any,
    out_dir: Path,
    options: SimFinetuneOptions,
    discounts: tuple[float, ...],
    env_config: dict[str, Any] | None,
    identification: Any,
) -> FinetuneResult:
    """Steps 2–6 once per discount, in parallel processes, on one identification (step 1, done
    here once); the outputs of the retraining :func:`kept_candidate` picks go to ``out_dir`` (all or
    nothing, as :func:`rl_hil.sim2real.td3bc.write_outputs`), its report listing every retraining."""
    import json
    import shutil
    import tempfile

    from rl_hil.sim2real.td3bc import OUTPUT_FILES
    from rl_hil.training.deploy import export_checkpoint

    started = time.perf_counter()
    if env_config is None:
        identification = _identified(dataset, identification)  # every retraining trains around the same fit
    # Each retraining's config is checked here, before any process starts: a bad env config or a
    # checkpoint without an evaluator is one clear error at once, not two interpreters later.
    rig, _, randomization = _simulated_rig(dataset, env_config, identification, options)
    singles = [replace(options, discount_factors=(g,)) for g in discounts]
    for single in singles:
        _training_config(checkpoint, payload, rig, randomization, single)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.retrainings.", dir=out_dir.parent))
    try:
        dirs = [scratch / f"retraining_{i}" for i in range(len(discounts))]
        try:
            jobs = [
                pickle.dumps((checkpoint, dataset, d / "out", single, env_config, identification))
                for single, d in zip(singles, dirs)
            ]
        except (pickle.PicklingError, AttributeError, TypeError) as error:
            raise FinetuneError(
                f"cannot hand the retrainings to processes of their own ({error}); "
                "one discount (discount_factors with one value) retrains in this process"
            ) from None
        summaries = _run_side_by_side(jobs, dirs, [f"discount {g:g}" for g in discounts])
        kept = kept_candidate(summaries)
        summary = summaries[kept]
        summary["options"] = asdict(options)
        summary["retrainings"] = [_retraining_entry(s, kept=i == kept) for i, s in enumerate(summaries)]
        summary["wall_time_s"] = time.perf_counter() - started
        chosen = dirs[kept] / "out"
        # its export names the checkpoint where it ends up, not the scratch copy
        export_checkpoint(chosen / "checkpoint.pt", chosen / "policy.npz", checkpoint_name=out_dir / "checkpoint.pt")
        (chosen / "finetune_report.json").write_text(json.dumps(summary, indent=2, default=str))
        out_dir.mkdir(parents=True, exist_ok=True)
        for name in OUTPUT_FILES:
            (chosen / name).replace(out_dir / name)
        _keep_training_log(chosen / "sim_training", out_dir / "sim_training")
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return FinetuneResult(out_dir / "checkpoint.pt", out_dir / "policy.npz", out_dir / "finetune_report.json", summary)


def _simulated_rig(
    dataset: Any, env_config: dict[str, Any] | None, identification: Any, options: SimFinetuneOptions
) -> tuple[dict[str, Any], dict[str, Any] | None, dict[str, Any] | None]:
    """Step 1: (the env config of the identified rig, the identification without its candidates,
    the randomization around it or None); a given ``env_config`` is taken as it is (nothing
    identified, nothing randomized: None, None)."""
    if env_config is not None:
        return env_config, None, None
    identification = _identified(dataset, identification)
    identified = {k: v for k, v in identification.as_dict().items() if k != "candidates"}
    randomization = randomization_around(identification, options) if options.randomize else None
    return identification.env_config(), identified, randomization


def _training_config(
    checkpoint: Path,
    payload: dict[str, Any],
    env_config: dict[str, Any],
    randomization: dict[str, Any] | None,
    options: SimFinetuneOptions,
) -> tuple[dict[str, Any], Any, dict[str, Any]]:
    """(the raw training config of the run, its TrainConfig, the resolved env config): the checkpoint's
    config in the identified rig's simulation, randomized around it, for ``options.env_steps`` more
    env steps (PPO) or ``options.episodes`` more episodes (off-policy); evaluations on the fit itself."""
    from rl_hil.plants.qube import parameters_from
    from rl_hil.training.config import train_config_from_mapping
    from rl_hil.training.trainer import resolved_env_config

    raw = copy.deepcopy(payload["config"])
    raw["env_config"] = {**(raw.get("env_config") or {}), **env_config}
    reward = raw["env_config"].get("reward")
    if isinstance(reward, dict) and reward.get("energy") and "plant" in env_config:
        # The energy term's target is the upright energy of this rig's pendulum, so its ω_p is the
        # fit's, not the training plant's: on a rig whose pendulum was 15 % shorter and heavier
        # (ω_p 11.7 rad/s against 10.8) the term rewarded pumping to 85 % of the energy upright
        # needs, and the retrained policy swung up slower than it could (67 % of the gap; 85 %
        # with the fit's ω_p).
        frequency = parameters_from(env_config["plant"]).constants().pendulum_frequency_rad_s
        raw["env_config"]["reward"] = {**reward, "pendulum_frequency_rad_s": frequency}
    if randomization is not None:
        raw["env_config"]["randomization"] = randomization
    raw["seed"] = options.seed
    training = raw.setdefault("training_options", {})
    training["SaveAgentCriteria"] = "None"
    training.pop("SaveAgentValue", None)
    if options.max_wall_time_s is not None:
        training["max_wall_time_s"] = options.max_wall_time_s
    evaluator = raw.get("evaluator")
    if evaluator is not None:
        # Evaluations score the fit itself (no randomization): the best estimate of the rig.
        evaluator = {**evaluator, "env_config": {**(evaluator.get("env_config") or {}), "randomization": {}}}
        if str(evaluator.get("EvaluationStatisticType", "")).lower() == "swingupsuccesses":
            evaluator["upright_within_s"] = options.upright_within_s
    if payload["agent_kind"] in ON_POLICY:
        discount = options.discount_factors[0]  # one retraining's (finetune_in_simulation splits the candidates)
        if discount > 0.0:
            raw.setdefault("agent_options", {})["DiscountFactor"] = discount
        # A step budget, not a criterion: a warm start may pass every start at once, and then goes
        # on improving how fast it swings up (the kept agent is the best evaluated).
        training["MaxEpisodes"] = 10**9
        training["StopTrainingCriteria"] = "GlobalStepCount"
        training["StopTrainingValue"] = int(payload["total_steps"]) + options.env_steps
    else:
        training["MaxEpisodes"] = int(payload["episode"]) + options.episodes
        training["MaxStepsPerEpisode"] = options.episode_steps
        if evaluator is not None:
            evaluator["EvaluationFrequency"] = options.evaluation_every
    if evaluator is not None:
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
    return raw, train_config, resolved


def _start_agent(trainer: Any, payload: dict[str, Any], dataset: Any, options: SimFinetuneOptions) -> int:
    """Steps 2 and 3's start: the trainer's agent and counters from the checkpoint, its replay memory
    holding the logged transitions only, exploration and learn rates from ``options``. Returns the
    number of transitions prefilled."""
    agent = trainer.agent
    agent.load_state_dict({**payload["agent_state"], "buffer": None})
    trainer.episode, trainer.total_steps = int(payload["episode"]), int(payload["total_steps"])
    trainer._evaluated_at_steps = trainer.total_steps  # evaluations every N env steps count from here
    if payload["agent_kind"] in ON_POLICY:
        # No replay memory: the logs enter through the identified model only.
        if options.initial_std > 0.0:
            import torch

            with torch.no_grad():
                agent.actor.log_std.fill_(math.log(options.initial_std))
        _set_learn_rate(agent.optimizers["actor"], options.actor_learn_rate)
        _set_learn_rate(agent.optimizers["critic"], options.critic_learn_rate)
        return 0
    agent.buffer.clear()  # the checkpoint's experience is of another plant
    prefilled = _prefill(agent, dataset) if options.prefill_logged else 0
    noise = getattr(agent, "noise", None)
    if options.exploration_std > 0.0 and noise is not None and hasattr(noise, "std"):
        noise.std = float(options.exploration_std)
    _set_learn_rate(agent.optimizers["actor"], options.actor_learn_rate)
    for name, optimizer in agent.optimizers.items():
        if name.startswith("critic"):
            _set_learn_rate(optimizer, options.critic_learn_rate)
    return prefilled


@dataclass
class _Best:
    """The best-evaluated agent so far (step 4) and every evaluation seen. Agents are ranked by the
    evaluation statistic, then (a swing-up evaluation's) mean upright fraction: once every start
    succeeds, the faster swing-up is the better agent."""

    value: float = -math.inf
    episode: int | None = None
    state: dict[str, Any] | None = None
    evaluations: list[dict[str, Any]] = field(default_factory=list)
    key: tuple[float, float] = (-math.inf, -math.inf)
    best_entry: dict[str, Any] | None = None

    def consider(self, agent: Any, evaluation: float | None, episode: int, trials: dict | None = None,
                 env_steps: int | None = None) -> None:  # fmt: skip
        if evaluation is None:
            return
        upright = None if not trials else trials.get("mean_upright_fraction")
        entry = {"episode": episode, "evaluation": float(evaluation), "env_steps": env_steps}
        if upright is not None:
            entry["mean_upright_fraction"] = float(upright)
        self.evaluations.append(entry)
        key = _evaluation_key(entry)
        if key > self.key:
            self.key, self.value, self.episode, self.best_entry = key, float(evaluation), episode, entry
            self.state = agent.state_dict(include_buffer=False)


def _train_keeping_best(trainer: Any, options: SimFinetuneOptions, on_policy: bool) -> tuple[Any, _Best]:
    """Steps 3 and 4: train, the actor frozen over the critic's warm-up; the agent left is the best
    evaluated one (the start agent first, then every evaluation, then the last agent)."""
    agent, first_episode = trainer.agent, trainer.episode
    actor_groups = agent.optimizers["actor"].optimizer.param_groups
    actor_rate = actor_groups[0]["lr"]
    if options.critic_warmup_episodes:
        for group in actor_groups:
            group["lr"] = 0.0
    best = _Best()
    first_steps = trainer.total_steps

    def consider(evaluation: float | None, episode: int) -> None:
        best.consider(agent, evaluation, episode, trainer.last_trials, trainer.total_steps - first_steps)

    # The start agent's own evaluation in the identified simulation: fine-tuning keeps it unless
    # an agent trained there scores higher.
    consider(trainer.evaluate(), first_episode)

    groups = [group for optimizer in agent.optimizers.values() for group in optimizer.optimizer.param_groups]
    start_rates = [group["lr"] for group in groups]
    decay = on_policy and options.final_learn_rate_fraction < 1.0

    def on_episode(record: Any) -> None:
        if record.episode == first_episode + options.critic_warmup_episodes:
            for group in actor_groups:
                group["lr"] = actor_rate  # the warm-up is over: the actor learns from here on
        if decay:
            done = min(1.0, (trainer.total_steps - first_steps) / options.env_steps)
            factor = 1.0 - (1.0 - options.final_learn_rate_fraction) * done
            for group, rate in zip(groups, start_rates):
                group["lr"] = rate * factor
        consider(record.EvaluationStatistic, record.episode)

    result = trainer.run(on_episode=on_episode)
    if best.evaluations[-1]["episode"] != trainer.episode:  # the last agent is a candidate too
        consider(trainer.evaluate(), trainer.episode)
    agent.load_state_dict(best.state)
    return result, best


def _finetuned_payload(
    payload: dict[str, Any],
    raw: dict[str, Any],
    resolved: dict[str, Any],
    agent: Any,
    best: _Best,
    kept_steps: int,
    summary: dict[str, Any],
) -> dict[str, Any]:
    """The checkpoint of the kept agent, its provenance appended to the checkpoint's."""
    provenance = {
        "from_checkpoint": summary["checkpoint_in"],
        "method": "identified_simulation",
        "env_config": summary["env_config"],
        "episodes": summary["episodes"],
        "best_episode": best.episode,
        "logged_transitions": summary["logged_transitions"],
        "bags": summary["bags"],
    }
    return {
        **{k: v for k, v in payload.items() if k != "agent_state"},
        "config": raw,
        "env_config_resolved": resolved,
        "agent_state": agent.state_dict(include_buffer=False),
        "episode": int(best.episode),
        "total_steps": kept_steps,
        "finetuned": list(payload.get("finetuned", [])) + [provenance],
    }


def _keep_training_log(scratch_log: Path, log_dir: Path) -> None:
    """Move the trainer's log (episodes, figure) to ``log_dir``, without its last checkpoint."""
    import shutil

    if log_dir.exists():
        shutil.rmtree(log_dir)
    shutil.move(str(scratch_log), str(log_dir))
    # the trainer's own last checkpoint (replay memory and all) is not the agent kept: drop it
    (log_dir / "checkpoint.pt").unlink(missing_ok=True)


def plot_sim_report(summary: dict, out: Path) -> Path:
    """The retraining in the identified simulation (Agg backend): training episode rewards, and each
    evaluation (the start agent's first) with, for a swing-up evaluator, its mean upright fraction;
    the kept agent marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    evaluations = summary["evaluations"]
    upright = [e.get("mean_upright_fraction") for e in evaluations]
    fig, axes = plt.subplots(2 if any(u is not None for u in upright) else 1, 1, figsize=(8, 6), squeeze=False)
    axes = axes[:, 0]
    by_steps = all(e.get("env_steps") is not None for e in evaluations)
    xs = [e["env_steps"] if by_steps else e["episode"] - evaluations[0]["episode"] for e in evaluations]
    kept = next(i for i, e in enumerate(evaluations) if e["episode"] == summary["best_episode"])
    axes[0].plot(xs, [e["evaluation"] for e in evaluations], "o-", label="evaluation in the identified simulation")
    axes[0].plot(xs[kept], evaluations[kept]["evaluation"], "r*", ms=14, label="kept")
    if not by_steps:
        rewards = summary["episode_rewards"]
        axes[0].plot(range(1, len(rewards) + 1), rewards, lw=0.8, label="training episode reward")
    axes[0].set_ylabel("evaluation statistic")
    axes[0].legend()
    if len(axes) > 1:
        axes[1].plot(xs, [float("nan") if u is None else u for u in upright], "o-")
        axes[1].plot(xs[kept], upright[kept], "r*", ms=14)
        axes[1].set_ylabel("mean upright fraction")
    axes[-1].set_xlabel("env steps of retraining" if by_steps else "fine-tuning episode in the identified simulation")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


__all__ = ["SimFinetuneOptions", "finetune_in_simulation", "kept_candidate", "plot_sim_report"]

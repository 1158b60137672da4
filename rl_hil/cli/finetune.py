"""``rl-hil finetune CHECKPOINT BAG...``: fine-tuning from logged runs.

Transitions from the bags (rebuilt with the checkpoint's own observation and reward), then by
default (``--method identified-sim``) the rig identified from them and the agent retrained in its
simulation, warm-started and randomized around the fit, checked against the logs; or TD3+BC offline
on the transitions (``--method td3bc``). A new checkpoint, its export and a report under ``--out``
(docs/finetune.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rl_hil.cli.arguments import add_bags, add_out, add_seed, fail

METHODS = ("identified-sim", "td3bc")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "checkpoint", type=Path, metavar="CHECKPOINT", help="training checkpoint or saved agent (ppo, ddpg, td3, sac)"
    )
    add_bags(parser, "rosbag2 directories written by the recorder")
    add_out(parser, "the new checkpoint, its export and the report", default=Path("out/finetune"))
    add_seed(parser, 0)
    parser.add_argument(
        "--method",
        choices=METHODS,
        default="identified-sim",
        help="identified-sim (default): fit the rig to the logs (rl-hil identify), retrain the agent in its simulation "
        "warm-started and randomized around the fit, keep the best and replay the logs through it; td3bc: offline on "
        "the logged transitions (ddpg, td3)",
    )
    sim = parser.add_argument_group("identified-sim")
    sim.add_argument(
        "--sim-env-steps", type=int, metavar="N", help="PPO: env steps of retraining (SimFinetuneOptions.env_steps)"
    )
    sim.add_argument(
        "--sim-initial-std", type=float, metavar="S", help="PPO: the policy's sigma restarts here (0 keeps it)"
    )
    sim.add_argument(
        "--sim-discount-factors",
        type=float,
        nargs="+",
        metavar="G",
        help="PPO: one retraining per discount, side by side, the best kept (default 0 0.995: the checkpoint's "
        "and a 2 s horizon; one value retrains once; docs/finetune.md)",
    )
    sim.add_argument(
        "--sim-randomization-sigmas",
        type=float,
        metavar="K",
        help="half-width of each randomized range in standard errors of the fit",
    )
    sim.add_argument(
        "--no-randomization", action="store_true", help="retrain on the fit alone, without domain randomization"
    )
    sim.add_argument("--sim-max-wall-time-s", type=float, metavar="S", help="stop retraining after this much wall time")
    sim.add_argument("--sim-episodes", type=int, metavar="N", help="ddpg/td3/sac: training episodes")
    sim.add_argument(
        "--sim-episode-steps",
        type=int,
        metavar="N",
        help="ddpg/td3/sac: steps per training episode (default SimFinetuneOptions.episode_steps: 10 s at 100 Hz)",
    )
    sim.add_argument(
        "--sim-exploration-std", type=float, metavar="S", help="ddpg/td3/sac: exploration noise std at the start"
    )
    offline = parser.add_argument_group("td3bc")
    offline.add_argument(
        "--alpha", type=float, default=2.5, help="TD3+BC alpha: lambda = alpha / mean|Q| (0 = cloning)"
    )
    offline.add_argument("--updates", type=int, default=5000, help="TD3+BC gradient updates")
    offline.add_argument("--mini-batch-size", type=int, default=0, help="0 = the agent's MiniBatchSize")
    offline.add_argument(
        "--sim-replay-fraction", type=float, default=0.0, help="share of each batch from the checkpoint's replay"
    )


SIM_FLAGS = {
    "sim_env_steps": "env_steps",
    "sim_initial_std": "initial_std",
    "sim_discount_factors": "discount_factors",
    "sim_randomization_sigmas": "randomization_sigmas",
    "sim_max_wall_time_s": "max_wall_time_s",
    "sim_episodes": "episodes",
    "sim_episode_steps": "episode_steps",
    "sim_exploration_std": "exploration_std",
}
"""Flag -> SimFinetuneOptions field; a flag not given leaves the option's default."""


def _progress(step: int, total: int, info: dict) -> None:
    """TD3+BC's progress: about ten lines over the run."""
    if step % max(100, total // 1000 * 100) == 0 or step == total:
        print(
            f"  update {step}/{total}: critic loss {info['critic_loss']:.4g}, Q {info['q_mean']:.3g}, "
            f"BC loss {info.get('bc_loss', float('nan')):.4g}",
            flush=True,
        )


def _finetune(args: argparse.Namespace) -> Any:
    """Check the options, rebuild the dataset with the checkpoint's own code, and run the method."""
    import tempfile

    from rl_hil.data.dataset import build_dataset
    from rl_hil.sim2real.identified_sim import SimFinetuneOptions, finetune_in_simulation
    from rl_hil.sim2real.td3bc import FinetuneOptions, finetune
    from rl_hil.training.deploy import export_checkpoint

    # Both option sets are checked before the (slow) dataset is built, whichever method runs.
    given = {field: getattr(args, flag) for flag, field in SIM_FLAGS.items() if getattr(args, flag) is not None}
    sim_options = SimFinetuneOptions(seed=args.seed, randomize=not args.no_randomization, **given)
    options = FinetuneOptions(
        alpha=args.alpha,
        updates=args.updates,
        mini_batch_size=args.mini_batch_size,
        sim_replay_fraction=args.sim_replay_fraction,
        seed=args.seed,
    )
    with tempfile.TemporaryDirectory() as scratch:
        # The checkpoint's own export names the observation function and reward weights the
        # dataset must be rebuilt with (the training code, never a copy).
        policy = export_checkpoint(args.checkpoint, Path(scratch) / "policy.npz")
        dataset, _ = build_dataset(args.bags, policy)
    print(
        f"rl-hil finetune: {len(dataset)} transitions in {len(dataset.episodes())} episodes from {len(args.bags)} bag(s)"
    )
    if args.method == "identified-sim":
        return finetune_in_simulation(args.checkpoint, dataset, args.out, sim_options, progress=True)
    return finetune(args.checkpoint, dataset, args.out, options, progress=_progress)


def _evaluation_text(entry: dict[str, Any]) -> str:
    upright = entry.get("mean_upright_fraction")
    return f"{entry['evaluation']:.4g}" + ("" if upright is None else f" (upright fraction {upright:.3f})")


def sim_summary(summary: dict[str, Any]) -> str:
    """What an identified-sim run found and did, in a few lines."""
    rig = summary["env_config"]
    rms = (summary.get("identified") or {}).get("rms_counts")
    lines = [
        f"identified: delay {rig['transport_delay_s'] * 1e3:.0f} ms, dead zone {rig['dead_zone_v']:.2f} V, "
        f"friction {rig['coulomb_friction_nm'] * 1e3:.2f} mN·m"
        + ("" if rms is None else f", residual {rms:.2f} counts rms"),
    ]
    ranges = summary.get("randomization")
    if ranges:
        plant = ", ".join(f"{name} ×[{lo:.2f}, {hi:.2f}]" for name, (lo, hi) in ranges["plant"].items())
        lines.append(
            f"randomized around the fit: {plant}; delay {[round(d * 1e3) for d in ranges['transport_delay_s']]} ms"
        )
    lines.append(
        f"retrained {summary['env_steps']} env steps ({summary['episodes']} episodes) in {summary['training_wall_s']:.0f} s; "
        f"in the identified simulation the start agent scored {_evaluation_text(summary['start_evaluation'])}, "
        f"the kept one {_evaluation_text(summary['best'])}{' (the start agent)' if summary['kept_start_agent'] else ''}"
    )
    retrainings = summary.get("retrainings") or []
    if len(retrainings) > 1:
        lines.append(
            "retrained side by side: "
            + "; ".join(
                f"discount {r['discount_factor']:g} {_evaluation_text(r['best'])}{' (kept)' if r['kept'] else ''}"
                for r in retrainings
            )
        )
    check = summary.get("replay")
    if check:
        shift = check["command_v_abs_diff"]
        lines.append(
            f"replayed on the logs: |Δ command| mean {shift['mean']:.2f} V, p99 {shift['p99']:.2f} V; cutoffs it would "
            f"have met that the logged run did not: {', '.join(check['new_cutoffs']) or 'none'}"
        )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    import pickle

    from rl_hil.config.checks import ConfigError
    from rl_hil.data.transitions import DatasetError
    from rl_hil.sim2real.td3bc import FinetuneError

    try:
        result = _finetune(args)
    except (
        ConfigError,
        DatasetError,
        FinetuneError,
        ValueError,
        OSError,
        KeyError,
        RuntimeError,
        pickle.UnpicklingError,
    ) as error:
        return fail("finetune", error)
    summary = result.summary
    if args.method == "identified-sim":
        print(sim_summary(summary))
    else:
        shift = summary["action_shift_vs_original_policy"]
        print(
            f"fine-tuned in {summary['wall_time_s']:.1f} s: action shift vs the original policy mean {shift['mean']:.3f} "
            f"(p95 {shift['p95']:.3f}) of the [-1, 1] range; Q(s, μ(s)) mean {summary['q_policy_actions_mean']:.3g}"
        )
    print(f"checkpoint {result.checkpoint}\nexport     {result.export}\nreport     {result.report}")
    return 0

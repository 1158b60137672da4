"""``rl-hil finetune CHECKPOINT BAG...``: fine-tuning from logged runs.

Transitions from the bags (rebuilt with the checkpoint's own observation and reward), then TD3+BC
offline (``--method td3bc``) or training in the simulation of the rig identified from them
(``--method identified-sim``); a new checkpoint, its export and a report under ``--out``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rl_hil.cli.arguments import add_bags, add_out, add_seed, fail

METHODS = ("td3bc", "identified-sim")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "checkpoint", type=Path, metavar="CHECKPOINT", help="training checkpoint or saved agent (ddpg, td3)"
    )
    add_bags(parser, "rosbag2 directories written by the recorder")
    add_out(parser, "the new checkpoint, its export and the report", default=Path("out/finetune"))
    add_seed(parser, 0)
    parser.add_argument(
        "--method",
        choices=METHODS,
        default="td3bc",
        help="td3bc: offline on the logged transitions; identified-sim: fit the rig to the logs (rl-hil identify) "
        "and continue training in its simulation, the logged transitions in the replay memory",
    )
    parser.add_argument("--alpha", type=float, default=2.5, help="TD3+BC alpha: lambda = alpha / mean|Q| (0 = cloning)")
    parser.add_argument("--updates", type=int, default=5000, help="TD3+BC gradient updates")
    parser.add_argument("--mini-batch-size", type=int, default=0, help="0 = the agent's MiniBatchSize")
    parser.add_argument(
        "--sim-replay-fraction", type=float, default=0.0, help="share of each batch from the checkpoint's replay"
    )
    parser.add_argument("--sim-episodes", type=int, default=60, help="identified-sim: training episodes")
    parser.add_argument(
        "--sim-episode-steps",
        type=int,
        metavar="N",
        help="identified-sim: steps per training episode (default SimFinetuneOptions.episode_steps: 10 s at 100 Hz)",
    )
    parser.add_argument(
        "--sim-exploration-std", type=float, default=0.3, help="identified-sim: exploration noise std at the start"
    )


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
    steps = {} if args.sim_episode_steps is None else {"episode_steps": args.sim_episode_steps}
    sim_options = SimFinetuneOptions(
        episodes=args.sim_episodes, exploration_std=args.sim_exploration_std, seed=args.seed, **steps
    )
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
        ident = summary["env_config"]
        print(
            f"identified: delay {ident['transport_delay_s'] * 1e3:.0f} ms, dead zone {ident['dead_zone_v']:.2f} V, "
            f"friction {ident['coulomb_friction_nm'] * 1e3:.2f} mN·m; {summary['episodes']} episodes in its simulation, "
            f"{summary['wall_time_s']:.0f} s; kept the agent of episode {summary['best_episode']} "
            f"(evaluation {summary['best_evaluation']:.1f}{', the start agent' if summary['kept_start_agent'] else ''})"
        )
    else:
        shift = summary["action_shift_vs_original_policy"]
        print(
            f"fine-tuned in {summary['wall_time_s']:.1f} s: action shift vs the original policy mean {shift['mean']:.3f} "
            f"(p95 {shift['p95']:.3f}) of the [-1, 1] range; Q(s, μ(s)) mean {summary['q_policy_actions_mean']:.3g}"
        )
    print(f"checkpoint {result.checkpoint}\nexport     {result.export}\nreport     {result.report}")
    return 0

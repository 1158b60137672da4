"""``rl-hil`` command line: run the classical baselines and validate them like an RL policy.

    rl-hil bringup [--duration 20]                 main job: the ROS 2 loop on the virtual QUBE (docs/ros2.md)
    rl-hil swingup [--out DIR]                     energy swing-up + LQR on both profiles
    rl-hil validate motor-lqt [--out DIR]          LQ tracking of a 1 rad/s step (the motor yardstick)
    rl-hil validate qube-lqr [--alpha0-deg 10]     LQR balance from a tilted start
    rl-hil validate qube-swingup [--profile P]     energy swing-up from hanging
    rl-hil dataset BAG... --policy EXPORT          transitions rebuilt from loop bags (docs/data.md)
    rl-hil replay BAG... --policy EXPORT           a candidate policy replayed offline on logged runs
    rl-hil finetune CHECKPOINT BAG... [--out DIR]  fine-tuning from logged runs (TD3+BC, or --method
                                                   identified-sim: in a simulation of the rig; docs/finetune.md)
    rl-hil identify BAG... --policy EXPORT         the plant, friction, dead zone and delay fitted to logged runs
    rl-hil bag recover BAG...                      make a bag whose recorder died readable again (docs/data.md)

The baselines print a metrics table and write a PNG of the response and a JSON of the metrics under
--out; the other commands say what they write in their --help.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rl_hil.evaluation.response import (
    format_metrics,
    pendulum_metrics,
    plot_motor,
    plot_qube,
    simulate,
    tracking_metrics,
    write_metrics_json,
)

PROFILE_NAMES = ("tutorial", "courseware")


def _qube_runs(kind: str, profiles: Sequence[str], seed: int, alpha0_deg: float) -> dict[str, tuple[Any, dict]]:
    from rl_hil.control.adapters import QubePolicy
    from rl_hil.control.qube_baselines import EnergySwingUp, QubeLQR
    from rl_hil.envs.qube import QubeSwingUpEnv
    from rl_hil.plants.qube import profile

    runs = {}
    for name in profiles:
        params = profile(name)
        env = QubeSwingUpEnv({"plant": name})
        if kind == "qube-lqr":
            controller: Any = QubeLQR(params)
            options = {"state": [0.0, math.radians(alpha0_deg), 0.0, 0.0]}
        else:
            controller = EnergySwingUp(params)
            options = None
        traj = simulate(env, QubePolicy(controller, env), seed=seed, options=options)
        runs[name] = (traj, pendulum_metrics(traj))
    return runs


def _motor_runs(seed: int) -> dict[str, tuple[Any, dict]]:
    from rl_hil.control.adapters import MotorPolicy
    from rl_hil.control.motor_lqt import MotorLQT
    from rl_hil.envs.motor import DCMotorDQNEnv, DCMotorTrackingEnv

    envs = {
        "DQN task (1201 voltages)": DCMotorDQNEnv(),
        "tracking task (continuous)": DCMotorTrackingEnv(
            {"reference": {"kind": "step", "amplitude": 1.0}, "episode_steps": 1000}
        ),
    }
    runs = {}
    for name, env in envs.items():
        controller = MotorLQT(env.config.motor, env.config.sample_time_s)
        traj = simulate(env, MotorPolicy(controller, env), seed=seed, options={"speed_rad_s": 0.0})
        runs[name] = (traj, tracking_metrics(traj))
    return runs


def run_validation(kind: str, out: Path, profiles: Sequence[str], seed: int, alpha0_deg: float, stem: str) -> dict:
    if kind == "motor-lqt":
        runs = _motor_runs(seed)
        title = "LQ tracking (integral action + feedforward, Kalman-estimated current), 1.0 rad/s step"
        png = plot_motor({k: v[0] for k, v in runs.items()}, out / f"{stem}.png", title)
    else:
        runs = _qube_runs(kind, profiles, seed, alpha0_deg)
        title = f"LQR balance from α₀ = {alpha0_deg:g}°" if kind == "qube-lqr" else "energy swing-up + LQR catch"
        png = plot_qube({k: v[0] for k, v in runs.items()}, out / f"{stem}.png", f"{title}: {', '.join(profiles)}")
    for name, (_, metrics) in runs.items():
        print(format_metrics(f"{kind} — {name}", metrics))
        print()
    payload = {"kind": kind, "seed": seed, "runs": {k: v[1] for k, v in runs.items()}}
    write_metrics_json(out / f"{stem}.json", payload)
    print(f"plot: {png}")
    print(f"metrics: {out / f'{stem}.json'}")
    return payload


def run_train(args: argparse.Namespace) -> int:
    from rl_hil.agents.options import load_train_config, load_yaml
    from rl_hil.config.checks import ConfigError
    from rl_hil.training.deploy import export_checkpoint, save_agent
    from rl_hil.training.trainer import Trainer

    try:
        config = load_train_config(args.config)
    except (ConfigError, OSError) as error:
        print(f"rl-hil train: {error}", file=sys.stderr)
        return 2
    raw = load_yaml(args.config)
    out = Path(args.output_dir) if args.output_dir else Path(config.output_dir)
    trainer = Trainer(config, raw, out, progress=not args.no_progress)
    if args.resume:
        trainer.resume(Path(args.resume))
    result = trainer.run()
    print(
        f"{result.status}: {result.episodes} episodes, {result.total_steps} env steps, "
        f"{result.wall_time_s:.0f} s ({result.total_steps / max(result.wall_time_s, 1e-9):.0f} steps/s)"
    )
    print(f"checkpoint: {result.checkpoint}")
    if result.best_checkpoint:
        print(f"last agent meeting SaveAgentCriteria: {result.best_checkpoint}")
    print(f"episode log: {trainer.manager.jsonl_path}  figure: {trainer.manager.png_path}")
    agent_file = save_agent(result.checkpoint, out / "agent.pt")
    print(f"last agent without its replay memory (to ship, validate, fine-tune): {agent_file}")
    if config.agent in ("dqn", "ddpg", "td3"):
        print(f"policy export (last agent): {export_checkpoint(agent_file, out / 'policy.npz')}")
        if result.best_checkpoint:
            best = export_checkpoint(result.best_checkpoint, out / "policy_saved_agent.npz")
            print(f"policy export (last agent meeting SaveAgentCriteria): {best}")
    return 0


def run_export(args: argparse.Namespace) -> int:
    from rl_hil.training.deploy import export_checkpoint

    checkpoint = Path(args.checkpoint)
    out = Path(args.out) if args.out else checkpoint.with_name("policy.npz")
    try:
        path = export_checkpoint(checkpoint, out)
    except (ValueError, OSError) as error:
        print(f"rl-hil export: {error}", file=sys.stderr)
        return 2
    print(f"policy export: {path}")
    return 0


def run_sim(args: argparse.Namespace) -> int:
    from rl_hil.evaluation.compare import format_rows, validate_policy
    from rl_hil.evaluation.response import write_metrics_json

    path = Path(args.policy)
    try:
        if path.suffix == ".npz":
            from rl_hil.agents.export import load_policy

            numpy_policy = load_policy(path)
            policy, env_id = numpy_policy, numpy_policy.env_id
            env_config = dict(numpy_policy.metadata.get("env_config") or {})
        else:
            from rl_hil.training.deploy import agent_from_checkpoint, greedy_policy

            agent, config, _, _ = agent_from_checkpoint(path)
            policy, env_id, env_config = greedy_policy(agent), config.env_id, dict(config.env_config)
    except (ValueError, OSError) as error:
        print(f"rl-hil sim: {error}", file=sys.stderr)
        return 2
    rows = validate_policy(policy, env_id, env_config, args.out)
    print(format_rows(rows))
    write_metrics_json(args.out / "sim.json", {"policy": str(path), "env_id": env_id, "rows": rows})
    print(f"plots and metrics: {args.out}")
    return 0


def run_dataset(args: argparse.Namespace) -> int:
    """``rl-hil dataset``: summary table of the transitions in the bags; JSON and .npz when asked."""
    from rl_hil.data.dataset import DatasetError, build_dataset, format_summary, summarize, write_json

    try:
        dataset, report = build_dataset(args.bags, args.policy)
    except DatasetError as error:
        print(f"rl-hil dataset: {error}", file=sys.stderr)
        return 2
    summary = summarize(dataset, report)
    print(format_summary(summary))
    if args.save:
        print(f"dataset: {dataset.save(args.save)}")
    if args.json:
        write_json(args.json, summary)
        print(f"summary: {args.json}")
    return 0


def run_bag(args: argparse.Namespace) -> int:
    """``rl-hil bag recover BAG...``: the open split a dead recorder left becomes an indexed, listed split."""
    from rl_hil.bag import BagError, recover

    status = 0
    for bag in args.bags:
        try:
            print(recover(bag).format())
        except BagError as error:
            print(f"rl-hil bag recover: {error}", file=sys.stderr)
            status = 2
    return status


def run_identify(args: argparse.Namespace) -> int:
    """``rl-hil identify``: fit the QUBE's parameters, friction, dead zone and delay to the bags' samples."""
    from rl_hil.config.checks import ConfigError
    from rl_hil.data.dataset import DatasetError, build_dataset, write_json
    from rl_hil.sim2real.identification import (
        IdentificationError,
        IdentificationOptions,
        format_identification,
        identify_dataset,
    )

    try:
        options = IdentificationOptions(
            horizon_steps=args.horizon_steps,
            max_windows=args.max_windows,
            screening_windows=min(IdentificationOptions.screening_windows, args.max_windows),
            search_windows=min(IdentificationOptions.search_windows, args.max_windows),
            delay_steps=tuple(args.delay_steps),
        )
        dataset, report = build_dataset(args.bags, args.policy)
        result = identify_dataset(dataset, options)
    except (ConfigError, DatasetError, IdentificationError) as error:
        print(f"rl-hil identify: {error}", file=sys.stderr)
        return 2
    print(format_identification(result))
    if args.json:
        write_json(args.json, {**result.as_dict(), "bags": [str(b) for b in args.bags], "dropped": report.as_dict()})
        print(f"identification: {args.json} (its 'env_config' simulates the identified rig: train or validate on it)")
    return 0


def run_replay(args: argparse.Namespace) -> int:
    """``rl-hil replay``: offline (table, replay.json, replay.png under --out) or ``--live``."""
    if args.live:
        return run_replay_live(args.bags, args.speed)
    if args.speed is not None:
        print("rl-hil replay: --speed applies to --live only", file=sys.stderr)
        return 2
    if args.policy is None:
        print("rl-hil replay: --policy EXPORT is required (the candidate to replay), unless --live", file=sys.stderr)
        return 2
    from rl_hil.data.dataset import DatasetError
    from rl_hil.sim2real.replay import ReplayError, format_replay_summary, replay

    try:
        report = replay(args.bags, args.policy, checkpoint=args.checkpoint)
    except (DatasetError, ReplayError) as error:
        print(f"rl-hil replay: {error}", file=sys.stderr)
        return 2
    print(format_replay_summary(report.summary()))
    json_path, png_path = report.write(args.out)
    print(f"report: {json_path}  plot: {png_path}")
    return 0


def run_replay_live(bags: Sequence[Path], speed: float | None) -> int:
    """Play the bags into a ROS graph (``rl_hil_nodes.replay_live``, which imports rclpy; this
    package never does) in a process whose discovery stays on this host, in the caller's domain."""
    import subprocess

    speed = 1.0 if speed is None else speed
    if not (math.isfinite(speed) and speed >= 0):
        print(f"rl-hil replay: --speed must be finite and >= 0 (0 = as fast as possible), got {speed}", file=sys.stderr)
        return 2
    missing = [str(bag) for bag in bags if not (Path(bag) / "metadata.yaml").is_file()]
    if missing:
        print(f"rl-hil replay: not rosbag2 bags (no metadata.yaml): {', '.join(missing)}", file=sys.stderr)
        return 2
    env = dict(os.environ)
    if not env.get("ROS_DOMAIN_ID"):
        print(
            "rl-hil replay --live: set ROS_DOMAIN_ID to a domain of your own (the replayed topics must not reach "
            "a running loop)",
            file=sys.stderr,
        )
        return 2
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    argv = [sys.executable, "-m", "rl_hil_nodes.replay_live", *(str(bag) for bag in bags), "--speed", repr(speed)]
    return subprocess.run(argv, env=env, check=False).returncode


def run_finetune(args: argparse.Namespace) -> int:
    """``rl-hil finetune CHECKPOINT BAG…``: transitions from the bags (rebuilt with the checkpoint's own
    observation and reward), TD3+BC offline or training in the simulation of the rig identified from
    them (``--method identified-sim``), a new checkpoint + export + report in ``--out``."""
    import pickle
    import tempfile

    from rl_hil.config.checks import ConfigError
    from rl_hil.data.dataset import DatasetError, build_dataset
    from rl_hil.sim2real.identified_sim import SimFinetuneOptions, finetune_in_simulation
    from rl_hil.sim2real.td3bc import FinetuneError, FinetuneOptions, finetune
    from rl_hil.training.deploy import export_checkpoint

    try:
        sim_options = SimFinetuneOptions(
            episodes=args.sim_episodes, exploration_std=args.sim_exploration_std, seed=args.seed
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
            dataset, drops = build_dataset(args.bags, policy)
        print(
            f"rl-hil finetune: {len(dataset)} transitions in {len(dataset.episodes())} episodes from {len(args.bags)} bag(s)"
        )

        def progress(step: int, total: int, info: dict) -> None:
            if step % max(100, total // 1000 * 100) == 0 or step == total:  # about ten lines
                print(
                    f"  update {step}/{total}: critic loss {info['critic_loss']:.4g}, Q {info['q_mean']:.3g}, "
                    f"BC loss {info.get('bc_loss', float('nan')):.4g}",
                    flush=True,
                )

        if args.method == "identified-sim":
            result = finetune_in_simulation(args.checkpoint, dataset, args.out, sim_options, progress=True)
        else:
            result = finetune(args.checkpoint, dataset, args.out, options, progress=progress)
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
        print(f"rl-hil finetune: {error}", file=sys.stderr)
        return 2
    if args.method == "identified-sim":
        summary = result.summary
        ident = summary["env_config"]
        print(
            f"identified: delay {ident['transport_delay_s'] * 1e3:.0f} ms, dead zone {ident['dead_zone_v']:.2f} V, "
            f"friction {ident['coulomb_friction_nm'] * 1e3:.2f} mN·m; {summary['episodes']} episodes in its simulation, "
            f"{summary['wall_time_s']:.0f} s; kept the agent of episode {summary['best_episode']} "
            f"(evaluation {summary['best_evaluation']:.1f}{', the start agent' if summary['kept_start_agent'] else ''})"
        )
        print(f"checkpoint {result.checkpoint}\nexport     {result.export}\nreport     {result.report}")
        return 0
    shift = result.summary["action_shift_vs_original_policy"]
    print(
        f"fine-tuned in {result.summary['wall_time_s']:.1f} s: action shift vs the original policy mean {shift['mean']:.3f} "
        f"(p95 {shift['p95']:.3f}) of the [-1, 1] range; Q(s, μ(s)) mean {result.summary['q_policy_actions_mean']:.3g}"
    )
    print(f"checkpoint {result.checkpoint}\nexport     {result.export}\nreport     {result.report}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rl-hil", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)

    swing = sub.add_parser("swingup", help="main job: classical swing-up of the simulated QUBE, plot of the response")
    swing.add_argument("--out", type=Path, default=Path("out"))
    swing.add_argument("--seed", type=int, default=1)
    swing.add_argument("--profile", choices=PROFILE_NAMES, action="append", help="default: both profiles")

    val = sub.add_parser("validate", help="run a classical baseline on its env and report the metrics")
    val.add_argument("baseline", choices=("motor-lqt", "qube-lqr", "qube-swingup"))
    val.add_argument("--out", type=Path, default=Path("out"))
    val.add_argument("--seed", type=int, default=1)
    val.add_argument("--profile", choices=PROFILE_NAMES, action="append", help="QUBE profiles (default: both)")
    val.add_argument("--alpha0-deg", type=float, default=10.0, help="initial pendulum angle for qube-lqr [deg]")

    train = sub.add_parser("train", help="train an agent from a YAML config (the toolbox's train)")
    train.add_argument("config", type=Path)
    train.add_argument("--resume", type=Path, help="continue from this checkpoint")
    train.add_argument("--output-dir", type=Path, help="override the config's output_dir")
    train.add_argument("--no-progress", action="store_true", help="no progress bar (logs and figure still written)")

    sim = sub.add_parser("sim", help="validate a checkpoint or exported policy next to the classical baseline")
    sim.add_argument("policy", type=Path, help="checkpoint.pt or policy.npz")
    sim.add_argument("--out", type=Path, default=Path("out/sim"))

    bringup = sub.add_parser(
        "bringup",
        help="main job: virtual QUBE, plant node, policy node and recorder as processes (ROS 2), bag and figure",
        add_help=False,
    )
    bringup.add_argument("bringup_args", nargs=argparse.REMAINDER, help="see rl-hil bringup --help")

    tune = sub.add_parser(
        "finetune",
        help="fine-tune a checkpoint from logged loop bags: offline TD3+BC, or in a simulation of the rig identified from them",
    )
    tune.add_argument("checkpoint", type=Path, help="training checkpoint or saved agent (ddpg, td3)")
    tune.add_argument("bags", type=Path, nargs="+", help="rosbag2 directories written by the recorder")
    tune.add_argument("--out", type=Path, default=Path("out/finetune"))
    tune.add_argument("--alpha", type=float, default=2.5, help="TD3+BC alpha: lambda = alpha / mean|Q| (0 = cloning)")
    tune.add_argument("--updates", type=int, default=5000)
    tune.add_argument("--mini-batch-size", type=int, default=0, help="0 = the agent's MiniBatchSize")
    tune.add_argument(
        "--sim-replay-fraction", type=float, default=0.0, help="share of each batch from the checkpoint's replay"
    )
    tune.add_argument("--seed", type=int, default=0)
    tune.add_argument(
        "--method",
        choices=("td3bc", "identified-sim"),
        default="td3bc",
        help="td3bc: offline on the logged transitions; identified-sim: fit the rig to the logs (rl-hil identify) "
        "and continue training in its simulation, the logged transitions in the replay memory",
    )
    tune.add_argument("--sim-episodes", type=int, default=60, help="identified-sim: training episodes")
    tune.add_argument(
        "--sim-exploration-std", type=float, default=0.3, help="identified-sim: exploration noise std at the start"
    )

    export = sub.add_parser("export", help="write the self-contained numpy policy of a checkpoint")
    export.add_argument("checkpoint", type=Path)
    export.add_argument("--out", type=Path, help="default: policy.npz next to the checkpoint")

    dataset = sub.add_parser("dataset", help="transitions rebuilt from loop bags with the policy's training code")
    dataset.add_argument("bags", nargs="+", type=Path, metavar="BAG", help="rosbag2 bag directories of the loop")
    dataset.add_argument("--policy", type=Path, required=True, help="the exported policy (.npz) that ran")
    dataset.add_argument("--json", type=Path, help="write the summary as JSON here")
    dataset.add_argument("--save", type=Path, help="write the transitions here (.npz)")

    bag = sub.add_parser("bag", help="bag maintenance: recover a bag whose recorder died")
    bag_sub = bag.add_subparsers(dest="bag_command", required=True)
    bag_recover = bag_sub.add_parser(
        "recover",
        help="rebuild an indexed, listed split from the open split a killed recorder left (like ros2 bag reindex); "
        "refuses a bag still being recorded",
    )
    bag_recover.add_argument("bags", nargs="+", type=Path, metavar="BAG", help="rosbag2 bag directories")

    identify = sub.add_parser("identify", help="fit the plant, friction, dead zone and delay to logged loop bags")
    identify.add_argument("bags", nargs="+", type=Path, metavar="BAG", help="rosbag2 bag directories of the loop")
    identify.add_argument("--policy", type=Path, required=True, help="the exported policy (.npz) that ran")
    identify.add_argument("--json", type=Path, help="write the fitted values and every candidate fit as JSON here")
    identify.add_argument("--horizon-steps", type=int, default=20, help="samples predicted from each window's start")
    identify.add_argument("--max-windows", type=int, default=600, help="windows of the final fit")
    identify.add_argument(
        "--delay-steps", type=int, nargs="+", default=[0, 1, 2, 3, 4], help="whole-period delays to screen"
    )

    replay = sub.add_parser("replay", help="replay a candidate policy on logged runs (offline, or --live into ROS)")
    replay.add_argument("bags", nargs="+", type=Path, metavar="BAG", help="rosbag2 bag directories of the loop")
    replay.add_argument("--policy", type=Path, help="the candidate export (.npz); required offline")
    replay.add_argument("--checkpoint", type=Path, help="a training checkpoint whose critic scores both actions")
    replay.add_argument("--out", type=Path, default=Path("out/replay"), help="where replay.json and replay.png go")
    replay.add_argument("--live", action="store_true", help="play the bags into ROS (rl_hil_nodes.replay_live)")
    replay.add_argument("--speed", type=float, help="--live playback speed (default 1; 2 = twice as fast, 0 = at once)")
    return parser


def run_bringup(arguments: Sequence[str]) -> int:
    """Hand over to the ROS side (``rl_hil_nodes.bringup``, which imports rclpy; this package never
    does) in a process whose DDS discovery stays on this host, in a domain of its own."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_DOMAIN_ID", None)  # bringup draws a fresh one (or takes --domain-id)
    argv = [sys.executable, "-m", "rl_hil_nodes.bringup", *arguments]
    os.execve(sys.executable, argv, env)
    return 0  # not reached


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["bringup"]:
        return run_bringup(argv[1:])
    args = build_parser().parse_args(argv)
    if args.command == "train":
        return run_train(args)
    if args.command == "export":
        return run_export(args)
    if args.command == "finetune":
        return run_finetune(args)
    if args.command == "sim":
        return run_sim(args)
    if args.command == "dataset":
        return run_dataset(args)
    if args.command == "replay":
        return run_replay(args)
    if args.command == "identify":
        return run_identify(args)
    if args.command == "bag":
        return run_bag(args)
    profiles = tuple(args.profile) if args.profile else PROFILE_NAMES
    if args.command == "swingup":
        payload = run_validation("qube-swingup", args.out, profiles, args.seed, 0.0, "swingup")
    else:
        if not math.isfinite(args.alpha0_deg):
            print("error: --alpha0-deg must be finite", file=sys.stderr)
            return 2
        stem = args.baseline.replace("-", "_")
        payload = run_validation(args.baseline, args.out, profiles, args.seed, args.alpha0_deg, stem)
    if args.command == "swingup":
        failed = [k for k, m in payload["runs"].items() if not (m["held_to_end"] and m["max_abs_theta_deg"] < 150.0)]
        if failed:
            print(f"swing-up did not reach and hold upright within the arm limit on: {', '.join(failed)}")
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

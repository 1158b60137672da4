"""``rl-hil`` command line: run the classical baselines and validate them like an RL policy.

    rl-hil bringup [--duration 20]                 main job: the ROS 2 loop on the virtual QUBE (docs/ros2.md)
    rl-hil swingup [--out DIR]                     energy swing-up + LQR on both profiles
    rl-hil validate motor-lqt [--out DIR]          LQ tracking of a 1 rad/s step (the motor yardstick)
    rl-hil validate qube-lqr [--alpha0-deg 10]     LQR balance from a tilted start
    rl-hil validate qube-swingup [--profile P]     energy swing-up from hanging

Each prints a metrics table, writes a PNG of the response and a JSON of the metrics under --out.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rl_hil.validate import (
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
    from rl_hil._validation import ConfigError
    from rl_hil.agents.options import load_train_config, load_yaml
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
    from rl_hil.training.validation import format_rows, validate_policy
    from rl_hil.validate import write_metrics_json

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

    export = sub.add_parser("export", help="write the self-contained numpy policy of a checkpoint")
    export.add_argument("checkpoint", type=Path)
    export.add_argument("--out", type=Path, help="default: policy.npz next to the checkpoint")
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
    if args.command == "sim":
        return run_sim(args)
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

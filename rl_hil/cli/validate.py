"""``rl-hil validate TARGET``: a trained policy next to the classical baseline, or a baseline alone.

TARGET is a checkpoint (``.pt``) or an export (``.npz``), validated with its baseline on every
scenario of :mod:`rl_hil.evaluation.compare`; or a baseline name, run on its env and scored like an
RL policy (:mod:`rl_hil.evaluation.response`): ``motor-lqt`` (LQ tracking of a 1 rad/s step, the
motor yardstick), ``qube-lqr`` (LQR balance from a tilted start), ``qube-swingup`` (energy swing-up
+ LQR catch from hanging; exit 1 unless it reaches and holds upright within the arm limit).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from rl_hil.cli.arguments import PROFILE_NAMES, add_out, add_profile, add_seed, fail
from rl_hil.plants.qube import ARM_TRAVEL_DEG  # a swing-up past it would hit the stop on a rig

BASELINES = ("motor-lqt", "qube-lqr", "qube-swingup")
BASELINE_SEED = 1


def target(text: str) -> str | Path:
    """A baseline name, or the path of a checkpoint/export (whether it loads is checked when run)."""
    if text in BASELINES:
        return text
    path = Path(text)
    if path.suffix in (".pt", ".npz") or path.exists():
        return path
    raise argparse.ArgumentTypeError(
        f"invalid target {text!r}: a baseline ({', '.join(BASELINES)}) or a checkpoint.pt / policy.npz"
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "target",
        type=target,
        metavar="TARGET",
        help=f"checkpoint.pt, policy.npz, or a baseline: {', '.join(BASELINES)}",
    )
    add_out(parser, "the metrics JSON and the figures (default out, or out/sim for a policy)")
    add_seed(parser, None, f"{BASELINE_SEED}; baselines only")
    add_profile(parser)
    parser.add_argument(
        "--alpha0-deg", type=float, metavar="DEG", help="qube-lqr: initial pendulum angle [deg] (default 10)"
    )
    parser.add_argument(
        "--upright-within",
        type=float,
        metavar="S",
        help="a QUBE policy: a run succeeds when upright from some time <= S s to the end (default 5)",
    )


def run(args: argparse.Namespace) -> int:
    if isinstance(args.target, Path):
        options = (("--seed", args.seed), ("--profile", args.profile), ("--alpha0-deg", args.alpha0_deg))
        given = [flag for flag, value in options if value is not None]
        if given:
            return fail("validate", f"only a baseline takes {', '.join(given)} (a policy's scenarios fix them)")
        from rl_hil.evaluation.compare import UPRIGHT_WITHIN_S

        within = UPRIGHT_WITHIN_S if args.upright_within is None else args.upright_within
        if not (math.isfinite(within) and within > 0):
            return fail("validate", "--upright-within must be a positive number of seconds")
        return run_policy(args.target, args.out or Path("out/sim"), within)
    if args.upright_within is not None:
        return fail("validate", "only a policy takes --upright-within (a baseline's runs are judged by its table)")
    alpha0_deg = 10.0 if args.alpha0_deg is None else args.alpha0_deg
    if not math.isfinite(alpha0_deg):
        return fail("validate", "--alpha0-deg must be finite")
    profiles = tuple(args.profile) if args.profile else PROFILE_NAMES
    seed = BASELINE_SEED if args.seed is None else args.seed
    payload = run_baseline(args.target, args.out or Path("out"), profiles, seed, alpha0_deg)
    if args.target == "qube-swingup":
        failed = [
            name
            for name, metrics in payload["runs"].items()
            if not (metrics["held_to_end"] and metrics["max_abs_theta_deg"] < ARM_TRAVEL_DEG)
        ]
        if failed:
            print(f"swing-up did not reach and hold upright within the arm limit on: {', '.join(failed)}")
            return 1
    return 0


def policy_target(path: Path) -> tuple[Callable[[Any], Any], str, dict[str, Any]]:
    """What ``rl-hil validate PATH`` runs: (policy, env id, env config) of an export (``.npz``: the
    numpy policy and its metadata) or a checkpoint (any other suffix: its agent's greedy actions and
    its training config). Raises ValueError or OSError when the file does not load."""
    if path.suffix == ".npz":
        from rl_hil.agents.export import load_policy

        numpy_policy = load_policy(path)
        return numpy_policy, numpy_policy.env_id, dict(numpy_policy.metadata.get("env_config") or {})
    from rl_hil.training.deploy import agent_from_checkpoint, greedy_policy

    agent, config, _, _ = agent_from_checkpoint(path)
    return greedy_policy(agent), config.env_id, dict(config.env_config)


def run_policy(path: Path, out: Path, upright_within_s: float) -> int:
    """Every scenario for the policy and its baseline: a table, ``sim.json`` and a figure per scenario."""
    from rl_hil.evaluation.compare import format_rows, validate_policy
    from rl_hil.evaluation.response import write_metrics_json

    try:
        if path.suffix != ".npz":
            import torch

            # One thread, as the trainer runs: for a network this small threads only add hand-offs, and
            # with the cores busy each 4x64 layer took 6 ms (1,000x its idle time) waiting for them.
            torch.set_num_threads(1)
        policy, env_id, env_config = policy_target(path)
    except (ValueError, OSError) as error:
        return fail("validate", error)
    rows = validate_policy(policy, env_id, env_config, out, upright_within_s)
    print(format_rows(rows))
    write_metrics_json(out / "sim.json", {"policy": str(path), "env_id": env_id, "rows": rows})
    print(f"plots and metrics: {out}")
    return 0


def _qube_runs(kind: str, profiles: Sequence[str], seed: int, alpha0_deg: float) -> dict[str, tuple[Any, dict]]:
    from rl_hil.control.adapters import QubePolicy
    from rl_hil.control.qube_baselines import EnergySwingUp, QubeLQR
    from rl_hil.envs.qube import QubeSwingUpEnv
    from rl_hil.evaluation.response import pendulum_metrics, simulate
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
    from rl_hil.evaluation.response import simulate, tracking_metrics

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


def run_baseline(kind: str, out: Path, profiles: Sequence[str], seed: int, alpha0_deg: float) -> dict:
    """Run one baseline, print its metrics, write ``<kind>.json`` and ``<kind>.png`` (dashes as
    underscores) under ``out``; return the JSON payload."""
    from rl_hil.evaluation.response import format_metrics, plot_motor, plot_qube, write_metrics_json

    stem = kind.replace("-", "_")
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

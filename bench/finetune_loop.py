"""Sim-to-real loop on the virtual QUBE's real-style profile: deploy, log, fine-tune, redeploy, measure.

    python bench/finetune_loop.py [--loop lockstep|ros] [--device YAML] [--seeds 0 1 2] [--rounds 5]
                                  [--collect-episodes 6] [--episode-s 10] [--eval-episodes 5]
                                  [--exploration-std-v 1.0] [--method td3bc|identified-sim]
                                  [--each-round-from last|start]
                                  [--alpha 2.5] [--updates 5000] [--sim-replay-fraction 0]
                                  [--sim-episodes 60] [--sim-exploration-std 0.3] [--sim-eval-episodes 5]
                                  [--identify] [--out DIR] [--json PATH]

Per seed, with the shipped swing-up policy (``models/ddpg_qube``) as the start:

1. **sim**: the policy on the board it trained against (tutorial profile, no real-style effects),
   ``--eval-episodes`` greedy episodes from hanging at rest: the performance to recover.
2. **before**: the same episodes on the real-style board (courseware plant, arm Coulomb friction,
   0.3 V dead zone, encoder noise, 20 ms transport delay; ``config/devices/virtual_qube_real_style.yaml``),
   or on the board of ``--device``.
3. ``--rounds`` rounds of: deploy the current policy on the real-style board with bounded exploration
   noise on its voltage (inside the safety layer: the band cutoff and the clamp see it), record
   ``--collect-episodes`` episodes of ``--episode-s`` to a rosbag2 bag, rebuild the transitions of
   every bag so far (:func:`rl_hil.data.dataset.build_dataset`), fine-tune the current checkpoint
   (``--method td3bc``: offline, :func:`rl_hil.sim2real.td3bc.finetune`; ``identified-sim``: fit the rig to
   the data and train in its simulation, :func:`rl_hil.sim2real.identified_sim.finetune_in_simulation`), export,
   redeploy. Logged data in all rounds
   together: rounds × collect episodes × episode length ≤ 10 min (checked).
4. **after**: the evaluation episodes on the real-style board with the final policy.
5. with ``--identify``: :func:`rl_hil.sim2real.identification.identify_dataset` on all the seed's logged data
   (what ``rl-hil identify`` prints): which plant, friction, dead zone and delay the logs show, next
   to the simulation the policy trained in — what the gap is made of.

Metric: the upright fraction of an episode (share of samples with |wrap(α)| < 10°), mean over the
evaluation episodes; also time to upright (median, of episodes that got there) and cutoffs.
Recovered share of the gap = (after − before) / (sim − before). Target (issue 6): ≥ 0.8 on every seed.

``--loop lockstep`` runs the loop in this process on the ``sim`` backend (:mod:`rl_hil.loop.lockstep`: the
policy runtime, safety monitor and exploration noise the policy node runs, the bag layout the recorder
writes), many times faster than real time. ``--loop ros`` runs the same workflow through the ROS 2
processes (virtual QUBE over slcan, plant node, policy node, recorder, started by
:class:`rl_hil_nodes.bringup.Bringup`) in real time and redeploys through the policy node's
lifecycle without restarting the plant node.

Prints a table per seed and the wall time of the whole loop; writes JSON (``--json``).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

from bench._harness import REPO as ROOT
from bench._harness import machine_info, machine_line, write_json
from rl_hil.board.virtual_qube import VirtualQubeConfig
from rl_hil.config.checks import from_mapping
from rl_hil.data.dataset import build_dataset
from rl_hil.loop.lockstep import LockstepConfig, run_episodes
from rl_hil.plants.qube import profile
from rl_hil.sim2real.identification import IdentificationError, identify_dataset
from rl_hil.sim2real.identified_sim import SimFinetuneOptions, finetune_in_simulation
from rl_hil.sim2real.td3bc import FinetuneOptions, finetune

START_CHECKPOINT = ROOT / "models" / "ddpg_qube" / "agent.pt"
"""The shipped saved agent (weights, optimizers, options; no replay memory: --sim-replay-fraction needs a
training checkpoint, which `rl-hil train config/train/ddpg_qube.yaml` writes)."""
START_POLICY = ROOT / "models" / "ddpg_qube" / "policy.npz"
REAL_STYLE_DEVICE = ROOT / "config" / "devices" / "virtual_qube_real_style.yaml"
MAX_LOGGED_S = 600.0
"""Issue 6: fine-tuning on at most 10 minutes of logged real-style data."""
TARGET_RECOVERY = 0.8


def real_style_device(path: Path = REAL_STYLE_DEVICE) -> VirtualQubeConfig:
    """The board the policy is deployed on, from a device YAML (``config/devices/``)."""
    import yaml

    return from_mapping(VirtualQubeConfig, yaml.safe_load(Path(path).read_text()))


def summarize(results) -> dict:
    """Mean upright fraction, median time to upright (of episodes that got there), cutoffs."""
    times = [r.time_to_upright_s for r in results if r.time_to_upright_s is not None]
    return {
        "upright_fraction": float(np.mean([r.upright_fraction for r in results])),
        "time_to_upright_s": float(np.median(times)) if times else None,
        "reached_upright": len(times),
        "held_to_end": sum(bool(r.held_to_end) for r in results),
        "episodes": len(results),
        "cutoffs": sorted({r.cutoff for r in results if r.cutoff}),
        "mean_return": float(np.mean([r.episode_return for r in results])),
    }


class LockstepLoop:
    """The workflow's deploy/record/measure steps on the in-process sim board. A loop (this one or
    ``bench._finetune_ros.RosLoop``) returns each episode's metrics; :func:`summarize` sums them up."""

    name = "lockstep"

    def __init__(self, episode_s: float) -> None:
        self.episode_s = episode_s

    def evaluate(self, policy: Path, device: VirtualQubeConfig, episodes: int, seed: int) -> list:
        config = LockstepConfig(policy_file=str(policy), device=device)
        return run_episodes(config, episodes, self.episode_s, seed)

    def collect(
        self, policy: Path, device: VirtualQubeConfig, episodes: int, seed: int, bag: Path, std_v: float
    ) -> tuple[list, Path]:
        """Run with exploration noise, recording into a new bag at ``bag``: (episodes, bag)."""
        config = LockstepConfig(policy_file=str(policy), device=device, exploration_std_v=std_v)
        return run_episodes(config, episodes, self.episode_s, seed, bag_path=bag), bag

    def close(self) -> None:
        pass


def run_seed(args, seed: int, loop, out: Path) -> dict:
    started = time.perf_counter()
    sim_device = VirtualQubeConfig()
    real_device = real_style_device(args.device)
    eval_seed = 10_000 + seed  # evaluation starts differ from the collection starts
    row: dict = {"seed": seed}
    row["sim"] = summarize(loop.evaluate(START_POLICY, sim_device, args.eval_episodes, eval_seed))
    row["before"] = summarize(loop.evaluate(START_POLICY, real_device, args.eval_episodes, eval_seed))
    checkpoint, policy = START_CHECKPOINT, START_POLICY
    bags: list[Path] = []
    rounds = []
    for index in range(args.rounds):
        bag = out / f"seed{seed}" / f"round{index}_bag"
        episodes, recorded = loop.collect(
            policy, real_device, args.collect_episodes, seed * 100 + index, bag, args.exploration_std_v
        )
        collected = summarize(episodes)
        if recorded not in bags:  # the ROS loop records one bag per session
            bags.append(recorded)
        dataset, drops = build_dataset(bags, policy)
        # The ROS loop's session bag also holds the evaluation episodes: they count as logged data.
        logged_s = len(dataset) * dataset.sample_time_s  # one transition per control period
        if logged_s > MAX_LOGGED_S:
            raise SystemExit(f"seed {seed} round {index}: {logged_s:.0f} s of logged data exceeds {MAX_LOGGED_S:g} s")
        round_dir = out / f"seed{seed}" / f"round{index}"
        if args.each_round_from == "start":  # fine-tune the sim-trained agent again, on all data so far
            checkpoint = START_CHECKPOINT
        if args.method == "identified-sim":
            options = replace(args.sim_options, seed=seed * 100 + index)
            result = finetune_in_simulation(checkpoint, dataset, round_dir, options)
        else:
            options = replace(args.finetune_options, seed=seed * 100 + index)
            result = finetune(checkpoint, dataset, round_dir, options)
        checkpoint, policy = result.checkpoint, result.export
        progress = (
            summarize(loop.evaluate(policy, real_device, args.eval_episodes, eval_seed))
            if args.eval_every_round
            else None
        )
        rounds.append(
            {
                "round": index,
                "collect": collected,
                "transitions": len(dataset),
                "logged_s": logged_s,
                "dropped": dict(getattr(drops, "counts", {}) or {}),
                "finetune_s": result.summary["wall_time_s"],
                "action_shift_mean": result.summary.get("action_shift_vs_original_policy", {}).get("mean"),
                "q_policy_mean": result.summary.get("q_policy_actions_mean"),
                "identified_env_config": result.summary.get("env_config"),
                "sim_best_episode": result.summary.get("best_episode"),
                "sim_evaluations": result.summary.get("evaluations"),
                "eval": progress,
            }
        )
        ident = result.summary.get("env_config")
        print(
            f"  seed {seed} round {index}: {len(dataset)} transitions, fine-tune {result.summary['wall_time_s']:.0f} s"
            + (
                f" (identified: delay {ident['transport_delay_s'] * 1e3:.0f} ms, dead zone {ident['dead_zone_v']:.2f} V, "
                f"friction {ident['coulomb_friction_nm'] * 1e3:.2f} mN·m; kept episode {result.summary['best_episode']})"
                if ident
                else ""
            )
            + (f", upright fraction {progress['upright_fraction']:.2f}" if progress else ""),
            flush=True,
        )
    row["after"] = summarize(loop.evaluate(policy, real_device, args.eval_episodes, eval_seed))
    if args.identify:
        row["identified"] = identified(dataset)
        print(f"  seed {seed}: {describe_identified(row['identified'])}", flush=True)
    row["rounds"] = rounds
    row["final_policy"] = str(policy)
    gap = row["sim"]["upright_fraction"] - row["before"]["upright_fraction"]
    row["gap"] = gap
    row["recovered"] = (row["after"]["upright_fraction"] - row["before"]["upright_fraction"]) / gap if gap > 0 else None
    row["wall_s"] = time.perf_counter() - started
    return row


def identified(dataset) -> dict:
    """The identification of the seed's logged data, with its coefficients as ratios to the sim's."""
    try:
        result = identify_dataset(dataset)
    except IdentificationError as error:
        return {"error": str(error)}
    plant = dataset.env_config.get("plant", "tutorial")
    if not isinstance(plant, str):  # a parameter mapping, not a named profile: nothing to compare by name
        return {**result.as_dict(), "constants_vs_sim": None}
    sim = profile(plant).constants()
    fitted = result.params.constants()
    ratios = {
        n: (getattr(fitted, n) / fitted.gravity_torque) / (getattr(sim, n) / sim.gravity_torque) for n in sim._fields
    }
    return {**result.as_dict(), "constants_vs_sim": ratios}


def describe_identified(ident: dict) -> str:
    if "error" in ident:
        return f"identification refused: {ident['error']}"
    ratios = ident["constants_vs_sim"]
    if ratios is None:
        return f"delay {ident['transport_delay_s'] * 1e3:.0f} ms, residual {ident['rms_counts']:.2f} counts"
    return (
        f"the logs show a {ident['transport_delay_s'] * 1e3:.0f} ms delay, a {ident['dead_zone_v']:.2f} V dead zone, "
        f"{ident['coulomb_friction_nm'] * 1e3:.2f} mN·m arm friction; against the sim: torque per volt "
        f"×{ratios['torque_per_volt']:.2f}, arm damping ×{ratios['arm_viscous']:.2f}, pendulum damping "
        f"×{ratios['pendulum_viscous']:.1f} (per gravity torque); residual {ident['rms_counts']:.2f} counts, "
        f"{ident['wall_s']:.0f} s"
    )


def format_table(rows: list[dict]) -> str:
    def fmt_time(value):
        return "never" if value is None else f"{value:.2f}"

    lines = [
        "| seed | sim upright / t_up | before | after | recovered | wall s |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        recovered = "n/a" if r["recovered"] is None else f"{100 * r['recovered']:.0f} %"
        cells = [
            str(r["seed"]),
            f"{r['sim']['upright_fraction']:.2f} / {fmt_time(r['sim']['time_to_upright_s'])}",
            f"{r['before']['upright_fraction']:.2f} / {fmt_time(r['before']['time_to_upright_s'])}",
            f"{r['after']['upright_fraction']:.2f} / {fmt_time(r['after']['time_to_upright_s'])}",
            recovered,
            f"{r['wall_s']:.0f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--loop", choices=("lockstep", "ros"), default="lockstep")
    parser.add_argument(
        "--device",
        type=Path,
        default=REAL_STYLE_DEVICE,
        help="device YAML of the board to deploy on (default: the real-style board)",
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--collect-episodes", type=int, default=6)
    parser.add_argument("--episode-s", type=float, default=10.0)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument(
        "--eval-every-round", action="store_true", help="also measure after every round (not counted as logged data)"
    )
    parser.add_argument("--exploration-std-v", type=float, default=1.0)
    parser.add_argument(
        "--method",
        choices=("td3bc", "identified-sim"),
        default="td3bc",
        help="fine-tuning: offline TD3+BC on the logs (rl_hil.sim2real.td3bc), or identify the rig from the logs and "
        "continue training in its simulation (rl_hil.sim2real.identified_sim)",
    )
    parser.add_argument(
        "--each-round-from",
        choices=("last", "start"),
        default="last",
        help="fine-tune the last round's agent (last) or the sim-trained agent (start) on all data so far; "
        "the data is collected with the last round's policy either way",
    )
    parser.add_argument("--sim-episodes", type=int, default=SimFinetuneOptions.episodes)
    parser.add_argument("--sim-exploration-std", type=float, default=SimFinetuneOptions.exploration_std)
    parser.add_argument(
        "--sim-eval-episodes",
        type=int,
        default=5,
        help="identified-sim: greedy episodes of --episode-s per evaluation in the identified simulation",
    )
    parser.add_argument("--alpha", type=float, default=2.5)
    parser.add_argument("--updates", type=int, default=5000)
    parser.add_argument("--sim-replay-fraction", type=float, default=0.0)
    parser.add_argument("--identify", action="store_true", help="fit the plant to each seed's logged data too")
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "bench_finetune")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    logged_s = args.rounds * args.collect_episodes * args.episode_s
    if logged_s > MAX_LOGGED_S:
        parser.error(
            f"rounds × collect episodes × episode length = {logged_s:g} s of logged data; the budget is {MAX_LOGGED_S:g} s"
        )
    if min(args.rounds, args.collect_episodes, args.eval_episodes) < 1 or not (0 < args.episode_s <= 60):
        parser.error("rounds, collect and eval episodes must be >= 1 and the episode length in (0, 60] s")
    args.logged_s = logged_s
    args.finetune_options = FinetuneOptions(
        alpha=args.alpha, updates=args.updates, sim_replay_fraction=args.sim_replay_fraction
    )
    args.sim_options = SimFinetuneOptions(
        episodes=args.sim_episodes,
        exploration_std=args.sim_exploration_std,
        evaluation_episodes=args.sim_eval_episodes,
        evaluation_steps=max(1, round(args.episode_s * 100)),  # the evaluation episodes' length, at 100 Hz
    )
    args.json = args.json or args.out / "bench_finetune_loop.json"
    return args


def make_loop(args):
    if args.loop == "lockstep":
        return LockstepLoop(args.episode_s)
    from bench._finetune_ros import RosLoop  # rclpy only on this path

    return RosLoop(args.episode_s, args.out)


def main(argv=None) -> int:
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    info = machine_info(numpy=np.__version__)
    print(machine_line("finetune_loop", info, f"loop {args.loop}, method {args.method}"))
    started = time.perf_counter()
    loop = make_loop(args)
    rows = []
    try:
        for seed in args.seeds:
            rows.append(run_seed(args, seed, loop, args.out))
    finally:
        loop.close()
    wall = time.perf_counter() - started
    print(format_table(rows))
    met = all(r["recovered"] is not None and r["recovered"] >= TARGET_RECOVERY for r in rows)
    print(
        f"logged real-style data per seed: {args.logged_s:g} s; whole loop wall time {wall:.0f} s ({args.loop}); "
        f"target recovered >= {TARGET_RECOVERY:.0%} on every seed: {'met' if met else 'NOT met'}"
    )
    payload = {
        "loop": args.loop,
        "machine": info,
        "options": {k: v for k, v in vars(args).items() if k not in ("finetune_options", "sim_options", "out", "json")},
        "finetune_options": asdict(args.sim_options if args.method == "identified-sim" else args.finetune_options),
        "rows": rows,
        "wall_s": wall,
        "target_met": met,
    }
    write_json(args.json, payload, default=str)
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())

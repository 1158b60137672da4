"""Sim-to-real loop on real-style boards: deploy, log, fine-tune, redeploy, measure.

    python bench/finetune_loop.py [--loop lockstep|ros] [--devices YAML ...] [--seeds 0 1 2]
                                  [--checkpoint PT] [--collect-s 120] [--collect-episode-s 20]
                                  [--exploration-std-v 1.0] [--eval-starts 10] [--eval-episode-s 20]
                                  [--method identified-sim|td3bc] [--sim-env-steps N] [--rounds 1]
                                  [--sim-discount-factors G ...] [--out DIR] [--json PATH]

Per board (default: every real-style board under ``config/devices/`` except the infeasible example)
and seed, with the shipped swing-up policy (``models/ppo_qube``, trained on the tutorial's plant)
as the start:

1. **sim**: the policy in its training simulation (the env of its checkpoint's config,
   :func:`rl_hil.evaluation.swingup_trials.swingup_trials`) from ``--eval-starts`` randomized
   starts from hanging: the performance to recover.
2. **before**: the policy on the board from the same starts, ``--eval-episode-s`` each.
3. **log**: the policy deployed on the board with bounded exploration noise on its voltage
   (inside the safety layer: the band cutoff and the clamp see it), ``--collect-s`` seconds in
   episodes of ``--collect-episode-s`` from hanging at rest, recorded to a rosbag2 bag.
4. **fine-tune**: ``rl-hil finetune``'s default (:func:`rl_hil.sim2real.identified_sim.finetune_in_simulation`:
   identify the rig from the logs, retrain warm-started and randomized around the fit once per
   discount, side by side, keep the best, replay the logs through it), or ``--method td3bc``. It
   reads the bags, never the board's config.
5. **after**: the new policy redeployed (through the policy node's lifecycle with ``--loop ros``,
   the plant node left running) and measured as in 2.

``--rounds N`` repeats 3–4, each round logging with the last round's policy and fine-tuning its
checkpoint on every bag so far; all logs together stay within 10 minutes (checked).

Performance: successes of the starts (upright by 5 s and held to the end within ±150°, no cutoff:
``EpisodeResult.succeeded``) and the mean upright fraction (share of samples with \\|wrap(α)\\| < 10°).
Gap recovered = (after − before) / (sim − before) on the upright fraction. A board on which the
policy degrades (its upright fraction more than 0.02 below sim, or fewer successes) must recover
≥ 80 %; on one where it does not, fine-tuning must do no harm (after ≥ before − 0.02, successes not
fewer). The loop's wall time covers 2–5 (before, log, fine-tune, redeploy and measure), not 1.

``--loop lockstep`` runs the loop in this process on the ``sim`` backend (:mod:`rl_hil.loop.lockstep`: the
policy runtime, safety monitor and exploration noise the policy node runs, the bag layout the recorder
writes), many times faster than real time. ``--loop ros`` runs the same workflow through the ROS 2
processes (virtual QUBE over slcan, plant node, policy node, recorder, started by
:class:`rl_hil_nodes.bringup.Bringup`) in real time; its starts are wherever the pendulum settles,
and its one session bag also holds the evaluation episodes before a round, which then count as logs.

Prints a row per board and seed and a verdict per board; writes JSON (``--json``).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repo root: bench._harness; rl_hil without an install

from bench._harness import REPO as ROOT
from bench._harness import machine_info, machine_line, write_json
from rl_hil.board.virtual_qube import VirtualQubeConfig
from rl_hil.config.checks import from_mapping
from rl_hil.data.dataset import build_dataset
from rl_hil.loop.lockstep import LockstepConfig, run_episodes
from rl_hil.sim2real.identified_sim import SimFinetuneOptions, finetune_in_simulation
from rl_hil.sim2real.td3bc import FinetuneOptions, finetune

START_CHECKPOINT = ROOT / "models" / "ppo_qube" / "agent.pt"
"""The shipped swing-up agent (PPO on the tutorial's plant)."""
DEVICES = ROOT / "config" / "devices"
MAX_LOGGED_S = 600.0
"""Logged data per board and seed, all rounds together, at most this [s] (10 minutes)."""
TARGET_RECOVERY = 0.8
NO_HARM_MARGIN = 0.02
"""Upright fraction a board may lose and still count as not degraded (or not harmed)."""
SUCCESS_WITHIN_S = 5.0
"""A start succeeds if upright by this time [s] and held (the real-style boards' target)."""
LOOP_WALL_TARGET_S = 20 * 60.0


def feasible_boards() -> list[Path]:
    """Every real-style board under config/devices/ but the infeasible example."""
    boards = []
    for path in sorted(DEVICES.glob("virtual_qube*.yaml")):
        if "infeasible_example" not in path.stem and load_device(path).real_style.enabled:
            boards.append(path)
    return boards


def load_device(path: Path) -> VirtualQubeConfig:
    """The board a policy is deployed on, from a device YAML (``config/devices/``)."""
    return from_mapping(VirtualQubeConfig, yaml.safe_load(Path(path).read_text()) or {})


def start_seeds(seed: int, count: int) -> list[int]:
    """The env seeds of bench seed ``seed``'s evaluation starts; seed 0's ten are validation's (100–109)."""
    first = 100 + seed * max(10, count)
    return list(range(first, first + count))


def summarize(results) -> dict:
    """Successes, mean upright fraction, median time to upright (of episodes that got there), cutoffs."""
    times = [r.time_to_upright_s for r in results if r.time_to_upright_s is not None]
    return {
        "successes": sum(r.succeeded(SUCCESS_WITHIN_S) for r in results),
        "episodes": len(results),
        "upright_fraction": float(np.mean([r.upright_fraction for r in results])),
        "time_to_upright_s": float(np.median(times)) if times else None,
        "held_to_end": sum(bool(r.held_to_end) for r in results),
        "cutoffs": sorted({r.cutoff for r in results if r.cutoff}),
        "mean_return": float(np.mean([r.episode_return for r in results])),
    }


def training_simulation(policy: Path, seeds: list[int], episode_s: float) -> tuple[dict, np.ndarray]:
    """(the policy's performance in its training simulation from the starts of ``seeds``, those
    starts (N, 4) [θ, α, θ̇, α̇]): the env of the export's resolved config, ``episode_s`` long."""
    from rl_hil.agents.export import load_policy
    from rl_hil.evaluation.swingup_trials import starting_states, swingup_trials

    actor = load_policy(policy)
    env_config = dict(actor.metadata["env_config_resolved"])
    env_config["episode_steps"] = round(episode_s / float(env_config["sample_time_s"]))
    report = swingup_trials(actor, env_config, SUCCESS_WITHIN_S, seeds)
    times = [m["time_to_upright_s"] for m in report.metrics if np.isfinite(m["time_to_upright_s"])]
    summary = {
        "successes": report.successes,
        "episodes": report.starts,
        "upright_fraction": report.mean_upright_fraction,
        "time_to_upright_s": float(np.median(times)) if times else None,
    }
    return summary, starting_states(env_config, seeds).T


class LockstepLoop:
    """The workflow's deploy/record/measure steps on the in-process sim board. A loop (this one or
    ``bench._finetune_ros.RosLoop``) returns each episode's metrics; :func:`summarize` sums them up."""

    name = "lockstep"

    def __init__(self, eval_episode_s: float, collect_episode_s: float) -> None:
        self.eval_episode_s, self.collect_episode_s = eval_episode_s, collect_episode_s

    def evaluate(self, policy: Path, device: VirtualQubeConfig, starts: np.ndarray, seed: int) -> list:
        config = LockstepConfig(policy_file=str(policy), device=device)
        return run_episodes(config, len(starts), self.eval_episode_s, seed, initial_states=starts)

    def collect(
        self, policy: Path, device: VirtualQubeConfig, episodes: int, seed: int, bag: Path, std_v: float
    ) -> tuple[list, Path]:
        """Run with exploration noise from hanging at rest, recording into a new bag at ``bag``: (episodes, bag)."""
        config = LockstepConfig(policy_file=str(policy), device=device, exploration_std_v=std_v)
        return run_episodes(config, episodes, self.collect_episode_s, seed, bag_path=bag), bag

    def close(self) -> None:
        pass


def run_board_seed(args, board: Path, seed: int, loop, out: Path) -> dict:
    """One row: sim, before, the rounds of log and fine-tune, after, the gap recovered, the phases' wall times."""
    from rl_hil.training.deploy import export_checkpoint

    device = load_device(board)
    work = out / board.stem / f"seed{seed}"
    work.mkdir(parents=True, exist_ok=True)
    start_policy = export_checkpoint(args.checkpoint, work / "start_policy.npz")
    row: dict = {"board": board.stem, "seed": seed}
    row["sim"], starts = training_simulation(start_policy, start_seeds(seed, args.eval_starts), args.eval_episode_s)
    phases: dict[str, float] = {}
    started = time.perf_counter()
    eval_seed = 10_000 + seed  # the device's noise in evaluations differs from the collection's
    row["before"] = summarize(loop.evaluate(start_policy, device, starts, eval_seed))
    phases["before"] = time.perf_counter() - started
    checkpoint, policy = args.checkpoint, start_policy
    bags: list[Path] = []
    rounds = []
    for index in range(args.rounds):
        mark = time.perf_counter()
        episodes, recorded = loop.collect(
            policy,
            device,
            args.collect_episodes,
            seed * 100 + index,
            work / f"round{index}_bag",
            args.exploration_std_v,
        )
        if recorded not in bags:  # the ROS loop records one bag per session
            bags.append(recorded)
        phases["log"] = phases.get("log", 0.0) + time.perf_counter() - mark
        mark = time.perf_counter()
        dataset, drops = build_dataset(bags, policy)
        logged_s = len(dataset) * dataset.sample_time_s  # one transition per control period
        if logged_s > MAX_LOGGED_S + 1.0:
            raise SystemExit(
                f"{board.stem} seed {seed} round {index}: {logged_s:.0f} s of logs exceed {MAX_LOGGED_S:g} s"
            )
        round_dir = work / f"round{index}"
        if args.method == "identified-sim":
            result = finetune_in_simulation(
                checkpoint, dataset, round_dir, replace(args.sim_options, seed=seed * 100 + index)
            )
        else:
            result = finetune(checkpoint, dataset, round_dir, replace(args.finetune_options, seed=seed * 100 + index))
        phases["finetune"] = phases.get("finetune", 0.0) + time.perf_counter() - mark
        checkpoint, policy = result.checkpoint, result.export
        s = result.summary
        rounds.append(
            {
                "round": index,
                "collect": summarize(episodes),
                "transitions": len(dataset),
                "logged_s": logged_s,
                "dropped": dict(getattr(drops, "counts", {}) or {}),
                "finetune_s": s["wall_time_s"],
                "identified": s.get("identified"),
                "randomization": s.get("randomization"),
                "env_steps": s.get("env_steps"),
                "start_evaluation": s.get("start_evaluation"),
                "best": s.get("best"),
                "kept_start_agent": s.get("kept_start_agent"),
                "retrainings": s.get("retrainings"),  # PPO: one per discount, the kept one marked
                "replay": s.get("replay"),
            }
        )
        print(f"  {board.stem} seed {seed} round {index}: {describe_round(rounds[-1])}", flush=True)
    mark = time.perf_counter()
    row["after"] = summarize(loop.evaluate(policy, device, starts, eval_seed))
    phases["after"] = time.perf_counter() - mark
    row["loop_wall_s"] = time.perf_counter() - started
    row["phases_s"] = phases
    row["rounds"] = rounds
    row["logged_s"] = rounds[-1]["logged_s"]
    row["final_policy"] = str(policy)
    row.update(verdict(row))
    return row


def describe_round(r: dict) -> str:
    text = f"{r['transitions']} transitions ({r['logged_s'] / 60:.1f} min of logs), fine-tune {r['finetune_s']:.0f} s"
    ident = r.get("identified")
    if ident:
        text += (
            f"; identified delay {ident['transport_delay_s'] * 1e3:.0f} ms, dead zone {ident['dead_zone_v']:.2f} V, "
            f"friction {ident['coulomb_friction_nm'] * 1e3:.2f} mN·m, residual {ident['rms_counts']:.2f} counts"
        )
    if r.get("best"):
        start, best = r["start_evaluation"], r["best"]
        text += (
            f"; in its simulation {start['evaluation']:.0f} → {best['evaluation']:.0f} successes, upright "
            f"{start.get('mean_upright_fraction', float('nan')):.3f} → {best.get('mean_upright_fraction', float('nan')):.3f}"
        )
    kept = next((x for x in r.get("retrainings") or () if x["kept"]), None)
    if kept:
        tried = ", ".join(f"{x['discount_factor']:g}" for x in r["retrainings"])
        text += f" (discount {kept['discount_factor']:g} kept of {tried})"
    return text


def verdict(row: dict) -> dict:
    """Whether the board degraded the policy, the gap recovered, and whether the row meets its target."""
    sim, before, after = row["sim"], row["before"], row["after"]
    gap = sim["upright_fraction"] - before["upright_fraction"]
    degraded = gap > NO_HARM_MARGIN or before["successes"] < sim["successes"]
    recovered = (after["upright_fraction"] - before["upright_fraction"]) / gap if gap > 0 else None
    no_harm = (
        after["upright_fraction"] >= before["upright_fraction"] - NO_HARM_MARGIN
        and after["successes"] >= before["successes"]
    )
    if degraded:
        met = recovered is not None and recovered >= TARGET_RECOVERY
    else:
        met = no_harm
    met = met and row["loop_wall_s"] <= LOOP_WALL_TARGET_S
    return {"gap": gap, "degraded": degraded, "recovered": recovered, "no_harm": no_harm, "met": met}


def format_table(rows: list[dict]) -> str:
    def perf(p: dict) -> str:
        return f"{p['successes']}/{p['episodes']}, {p['upright_fraction']:.3f}"

    lines = [
        "| board | seed | sim | before | after | gap recovered | logs [min] | loop wall [min] | target |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        if r["degraded"]:
            recovered = "n/a" if r["recovered"] is None else f"{100 * r['recovered']:.0f} %"
            target = f"≥ {TARGET_RECOVERY:.0%}"
        else:
            recovered, target = "(not degraded)", "no harm"
        cells = [
            r["board"], str(r["seed"]), perf(r["sim"]), perf(r["before"]), perf(r["after"]), recovered,
            f"{r['logged_s'] / 60:.1f}", f"{r['loop_wall_s'] / 60:.1f}", f"{target}: {'met' if r['met'] else 'NOT met'}",
        ]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def parse_args(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--loop", choices=("lockstep", "ros"), default="lockstep")
    parser.add_argument(
        "--devices", type=Path, nargs="+", help="board YAMLs (default: every feasible real-style board)"
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--checkpoint", type=Path, default=START_CHECKPOINT, help="the deployed agent")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("--collect-s", type=float, default=120.0, help="seconds of logs per round")
    parser.add_argument("--collect-episode-s", type=float, default=20.0)
    parser.add_argument("--exploration-std-v", type=float, default=1.0)
    parser.add_argument("--eval-starts", type=int, default=10)
    parser.add_argument("--eval-episode-s", type=float, default=20.0)
    parser.add_argument(
        "--method",
        choices=("identified-sim", "td3bc"),
        default="identified-sim",
        help="rl-hil finetune's method (identified-sim, its default; td3bc needs an off-policy checkpoint)",
    )
    parser.add_argument("--sim-env-steps", type=int, default=SimFinetuneOptions.env_steps)
    parser.add_argument(
        "--sim-discount-factors",
        type=float,
        nargs="+",
        default=list(SimFinetuneOptions.discount_factors),
        help="PPO: one retraining per discount, side by side, the best in the identified simulation kept",
    )
    parser.add_argument("--sim-episodes", type=int, default=SimFinetuneOptions.episodes, help="off-policy agents")
    parser.add_argument("--no-randomization", action="store_true")
    parser.add_argument("--alpha", type=float, default=2.5)
    parser.add_argument("--updates", type=int, default=5000)
    parser.add_argument("--out", type=Path, default=ROOT / "out" / "bench_finetune")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    if min(args.rounds, args.eval_starts) < 1 or not (0 < args.collect_episode_s <= 60) or args.eval_episode_s <= 0:
        parser.error("rounds and eval starts must be >= 1, the collection episodes in (0, 60] s, evaluations > 0 s")
    args.collect_episodes = max(1, round(args.collect_s / args.collect_episode_s))
    args.logged_s = args.rounds * args.collect_episodes * args.collect_episode_s
    if args.logged_s > MAX_LOGGED_S:
        parser.error(f"rounds × collect-s = {args.logged_s:g} s of logged data; the budget is {MAX_LOGGED_S:g} s")
    args.devices = args.devices or feasible_boards()
    args.finetune_options = FinetuneOptions(alpha=args.alpha, updates=args.updates)
    args.sim_options = SimFinetuneOptions(
        env_steps=args.sim_env_steps,
        episodes=args.sim_episodes,
        randomize=not args.no_randomization,
        discount_factors=tuple(args.sim_discount_factors),
    )
    args.json = args.json or args.out / "bench_finetune_loop.json"
    return args


def make_loop(args):
    if args.loop == "lockstep":
        return LockstepLoop(args.eval_episode_s, args.collect_episode_s)
    from bench._finetune_ros import RosLoop  # rclpy only on this path

    return RosLoop(args.eval_episode_s, args.collect_episode_s, args.out)


def main(argv=None) -> int:
    args = parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    info = machine_info(numpy=np.__version__)
    print(machine_line("finetune_loop", info, f"loop {args.loop}, method {args.method}"))
    started = time.perf_counter()
    loop = make_loop(args)
    rows = []

    def document(wall: float, met: bool | None) -> dict:
        return {
            "loop": args.loop,
            "machine": info,
            "options": {
                k: v for k, v in vars(args).items() if k not in ("finetune_options", "sim_options", "out", "json")
            },
            "finetune_options": asdict(args.sim_options if args.method == "identified-sim" else args.finetune_options),
            "rows": rows,
            "wall_s": wall,
            "target_met": met,
        }

    try:
        for board in args.devices:
            for seed in args.seeds:
                rows.append(run_board_seed(args, Path(board), seed, loop, args.out))
                print(format_table(rows[-1:]).splitlines()[-1], flush=True)
                # the rows so far, "target_met" null until the last: a stopped bench keeps what it measured
                write_json(args.json, document(time.perf_counter() - started, None), default=str)
    finally:
        loop.close()
    wall = time.perf_counter() - started
    print(format_table(rows))
    met = all(r["met"] for r in rows)
    print(
        f"logs per board and seed: {args.logged_s / 60:g} min; bench wall time {wall:.0f} s ({args.loop}); "
        f"every row meets its target (≥ {TARGET_RECOVERY:.0%} of the gap, or no harm; loop ≤ "
        f"{LOOP_WALL_TARGET_S / 60:.0f} min): {'met' if met else 'NOT met'}"
    )
    write_json(args.json, document(wall, met), default=str)
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
